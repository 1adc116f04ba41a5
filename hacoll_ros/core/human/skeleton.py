"""
Human skeletons: joint profiles, the canonical skeleton, validity checks and ingestion.

The canonical skeleton is the 32-joint Azure Kinect Body Tracking (K4ABT) layout in the driver's
order (:data:`CANONICAL_JOINTS`): an array of shape (32, 3), metres, with NaN rows for joints the
source does not provide. Every source profile (``azure_kinect``, ``kinect_v2``, ``openni`` or a
YAML file) names its joints in source order and maps each to a canonical joint.

:class:`SkeletonIngestor` is the one place where a decoded body becomes a canonical skeleton in
the workspace frame: frame check -> canonical re-ordering -> camera extrinsic -> validity check.
Both the ``skeleton_ingest`` node and ``hacoll build-map`` use it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import enum
import logging
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
from hacoll_ros.core import pose_math
from hacoll_ros.core.config import load_yaml_mapping
from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.grid import VoxelGrid

_LOG = logging.getLogger(__name__)

#: The 32 K4ABT joints, lower-case, in the Azure Kinect driver's order (marker id % 100).
CANONICAL_JOINTS: tuple[str, ...] = (
    'pelvis', 'spine_navel', 'spine_chest', 'neck',
    'clavicle_left', 'shoulder_left', 'elbow_left', 'wrist_left', 'hand_left', 'handtip_left',
    'thumb_left',
    'clavicle_right', 'shoulder_right', 'elbow_right', 'wrist_right', 'hand_right',
    'handtip_right', 'thumb_right',
    'hip_left', 'knee_left', 'ankle_left', 'foot_left',
    'hip_right', 'knee_right', 'ankle_right', 'foot_right',
    'head', 'nose', 'eye_left', 'ear_left', 'eye_right', 'ear_right',
)
NUM_JOINTS = len(CANONICAL_JOINTS)
JOINT_INDEX: Mapping[str, int] = {name: i for i, name in enumerate(CANONICAL_JOINTS)}

#: K4ABT joint hierarchy as (parent, child) canonical names: the bones checked for length.
BONES: tuple[tuple[str, str], ...] = (
    ('pelvis', 'spine_navel'), ('spine_navel', 'spine_chest'), ('spine_chest', 'neck'),
    ('spine_chest', 'clavicle_left'), ('clavicle_left', 'shoulder_left'),
    ('shoulder_left', 'elbow_left'), ('elbow_left', 'wrist_left'), ('wrist_left', 'hand_left'),
    ('hand_left', 'handtip_left'), ('wrist_left', 'thumb_left'),
    ('spine_chest', 'clavicle_right'), ('clavicle_right', 'shoulder_right'),
    ('shoulder_right', 'elbow_right'), ('elbow_right', 'wrist_right'),
    ('wrist_right', 'hand_right'), ('hand_right', 'handtip_right'),
    ('wrist_right', 'thumb_right'),
    ('pelvis', 'hip_left'), ('hip_left', 'knee_left'), ('knee_left', 'ankle_left'),
    ('ankle_left', 'foot_left'),
    ('pelvis', 'hip_right'), ('hip_right', 'knee_right'), ('knee_right', 'ankle_right'),
    ('ankle_right', 'foot_right'),
    ('neck', 'head'), ('head', 'nose'), ('head', 'eye_left'), ('head', 'ear_left'),
    ('head', 'eye_right'), ('head', 'ear_right'),
)
_BONE_INDEX = np.array([[JOINT_INDEX[a], JOINT_INDEX[b]] for a, b in BONES], dtype=np.intp)

#: Joints every built-in profile provides; the default set a frame must contain.
CORE_JOINTS: tuple[str, ...] = (
    'neck', 'head', 'shoulder_left', 'elbow_left', 'hand_left',
    'shoulder_right', 'elbow_right', 'hand_right',
)


#: The 24 links of the body model (:mod:`hacoll_ros.core.human.body_model`) as (name, end a, end
#: b); an end lists the canonical joint and the fallbacks taken, in order, when it is not usable.
LINK_ENDS: tuple[tuple[str, tuple[str, ...], tuple[str, ...]], ...] = (
    ('abdomen', ('pelvis',), ('spine_navel',)),
    ('chest', ('spine_navel',), ('spine_chest', 'neck')),
    ('neck', ('spine_chest',), ('neck',)),
    ('head', ('neck',), ('head',)),
) + tuple(
    item for side in ('left', 'right') for item in (
        (f'clavicle_{side}', ('spine_chest',), (f'clavicle_{side}',)),
        (f'shoulder_{side}', (f'clavicle_{side}', 'spine_chest', 'neck'), (f'shoulder_{side}',)),
        (f'upper_arm_{side}', (f'shoulder_{side}',), (f'elbow_{side}',)),
        (f'forearm_{side}', (f'elbow_{side}',), (f'wrist_{side}', f'hand_{side}')),
        (f'hand_{side}', (f'wrist_{side}',), (f'hand_{side}',)),
        (f'fingers_{side}', (f'hand_{side}',), (f'handtip_{side}',)),
    )
) + tuple(
    item for side in ('left', 'right') for item in (
        (f'hip_{side}', ('pelvis', 'spine_navel'), (f'hip_{side}',)),
        (f'thigh_{side}', (f'hip_{side}',), (f'knee_{side}',)),
        (f'shank_{side}', (f'knee_{side}',), (f'ankle_{side}', f'foot_{side}')),
        (f'foot_{side}', (f'ankle_{side}',), (f'foot_{side}',)),
    )
)


_LINK_END_INDEX = tuple((tuple(JOINT_INDEX[j] for j in a), tuple(JOINT_INDEX[j] for j in b))
                        for _, a, b in LINK_ENDS)


def _resolve_end(usable: list, candidates: tuple[int, ...]) -> int:
    for i in candidates:
        if usable[i]:
            return i
    return -1


def _link_formed(usable: list, ends: tuple[tuple[int, ...], tuple[int, ...]]) -> bool:
    a, b = _resolve_end(usable, ends[0]), _resolve_end(usable, ends[1])
    return a >= 0 and b >= 0 and a != b


def formed_links(usable: np.ndarray) -> np.ndarray:
    """
    (24,) bool: the links of :data:`LINK_ENDS` whose two ends (or fallbacks) are usable.

    Parameters
    ----------
    usable
        (32,) bool, canonical joints with a usable position.

    """
    use = np.asarray(usable, dtype=bool).reshape(NUM_JOINTS).tolist()
    return np.array([_link_formed(use, ends) for ends in _LINK_END_INDEX], dtype=bool)


def has_link(usable: np.ndarray) -> bool:
    """Return whether any link of :data:`LINK_ENDS` is formed (:func:`formed_links`)."""
    use = np.asarray(usable, dtype=bool).reshape(NUM_JOINTS).tolist()
    return any(_link_formed(use, ends) for ends in _LINK_END_INDEX)


#: Where a profile's per-joint confidence comes from (see :class:`SkeletonProfile`).
CONFIDENCE_SOURCES: tuple[str, ...] = ('none', 'marker_alpha')


# -- profiles -------------------------------------------------------------------------------
@dataclass(frozen=True)
class SkeletonProfile:
    """
    Joint layout of a skeleton source.

    Parameters
    ----------
    name
        Profile name.
    joints
        Source joint names in source order (the PoseArray order, or marker id % 100).
    canonical_index
        Canonical index (into :data:`CANONICAL_JOINTS`) of each source joint; -1 = none.
    confidence_source
        Where the decoders read a per-joint confidence: ``'none'`` (the source has none: every
        joint is confident) or ``'marker_alpha'`` (the ``color.a`` of each joint's marker in a
        MarkerArray; a PoseArray has no such field).
    confidence_levels
        Optional ``(raw, confidence)`` pairs mapping the raw values the source writes (e.g. the
        Kinect v2 TrackingState 0, 1, 2) to a confidence in [0, 1]. A raw value not listed
        (within 1e-3) gets confidence 0. Empty: the raw value is the confidence (values
        outside [0, 1] or NaN get 0).

    """

    name: str
    joints: tuple[str, ...]
    canonical_index: tuple[int, ...]
    confidence_source: str = 'none'
    confidence_levels: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.confidence_source not in CONFIDENCE_SOURCES:
            raise ConfigError(f'profile {self.name!r}: confidence source must be one of '
                              f'{list(CONFIDENCE_SOURCES)}, got {self.confidence_source!r}')
        try:
            levels = tuple((float(r), float(c)) for r, c in self.confidence_levels)
        except (TypeError, ValueError):
            raise ConfigError(f'profile {self.name!r}: confidence levels must map numbers '
                              'to numbers') from None
        if any(not (np.isfinite(r) and 0.0 <= c <= 1.0) for r, c in levels):
            raise ConfigError(f'profile {self.name!r}: confidence levels map finite raw '
                              'values to a confidence in [0, 1]')
        object.__setattr__(self, 'confidence_levels', levels)
        joints = tuple(str(j) for j in self.joints)
        index = tuple(int(i) for i in self.canonical_index)
        if not joints:
            raise ConfigError(f'profile {self.name!r} has no joints')
        if len(index) != len(joints):
            raise ConfigError(f'profile {self.name!r}: {len(joints)} joints but '
                              f'{len(index)} canonical indices')
        if len(set(joints)) != len(joints):
            raise ConfigError(f'profile {self.name!r} repeats a joint name')
        used = [i for i in index if i >= 0]
        if any(i >= NUM_JOINTS or i < -1 for i in index):
            raise ConfigError(f'profile {self.name!r}: canonical index out of range')
        if len(set(used)) != len(used):
            raise ConfigError(f'profile {self.name!r} maps two joints to one canonical joint')
        object.__setattr__(self, 'joints', joints)
        object.__setattr__(self, 'canonical_index', index)
        src = np.array([k for k, i in enumerate(index) if i >= 0], dtype=np.intp)
        dst = np.array([i for i in index if i >= 0], dtype=np.intp)
        object.__setattr__(self, '_src', src)
        object.__setattr__(self, '_dst', dst)

    @property
    def num_joints(self) -> int:
        """Return the number of source joints."""
        return len(self.joints)

    @property
    def canonical_mask(self) -> np.ndarray:
        """(32,) bool: canonical joints this profile can provide."""
        mask = np.zeros(NUM_JOINTS, dtype=bool)
        mask[self._dst] = True
        return mask

    def to_canonical(self, positions: np.ndarray) -> np.ndarray:
        """
        Re-order source joints into canonical skeleton(s).

        Parameters
        ----------
        positions
            Joint positions in profile order, metres, shape (J, 3) or (F, J, 3).

        Returns
        -------
        numpy.ndarray
            Shape (32, 3) or (F, 32, 3); NaN rows for joints without a source.

        """
        pos = np.asarray(positions, dtype=float)
        if pos.shape[-2:] != (self.num_joints, 3):
            raise SkeletonError(f'profile {self.name} needs ({self.num_joints}, 3) positions, '
                                f'got {pos.shape}')
        out = np.full(pos.shape[:-2] + (NUM_JOINTS, 3), np.nan)
        out[..., self._dst, :] = pos[..., self._src, :]
        return out

    @property
    def has_confidence(self) -> bool:
        """Return whether the profile declares a per-joint confidence."""
        return self.confidence_source != 'none'

    def confidence_from_raw(self, raw: np.ndarray) -> np.ndarray:
        """Map raw per-joint values of the source to confidences in [0, 1] (see the class)."""
        val = np.asarray(raw, dtype=float)
        if not self.confidence_levels:
            ok = np.isfinite(val) & (val >= 0.0) & (val <= 1.0)
            return np.where(ok, val, 0.0)
        out = np.zeros(val.shape)
        for r, c in self.confidence_levels:
            out[np.abs(val - r) <= 1e-3] = c
        return out

    def confidence_to_canonical(self, confidence: np.ndarray | None) -> np.ndarray:
        """Map a source (J,) confidence to canonical (32,); ``None`` = all 1, unmapped = 1."""
        out = np.ones(NUM_JOINTS)
        if confidence is None:
            return out
        conf = np.asarray(confidence, dtype=float).reshape(-1)
        if conf.shape != (self.num_joints,):
            raise SkeletonError(f'profile {self.name} needs ({self.num_joints},) confidences, '
                                f'got {conf.shape}')
        out[self._dst] = conf[self._src]
        return out

    def provided_to_canonical(self, provided: np.ndarray) -> np.ndarray:
        """Map a source (J,) or (F, J) provided mask to the canonical (32,) / (F, 32) mask."""
        prov = np.asarray(provided, dtype=bool)
        if prov.shape[-1:] != (self.num_joints,):
            raise SkeletonError(f'profile {self.name} needs ({self.num_joints},) mask, '
                                f'got {prov.shape}')
        out = np.zeros(prov.shape[:-1] + (NUM_JOINTS,), dtype=bool)
        out[..., self._dst] = prov[..., self._src]
        return out


def _profile_from_names(name: str, joints: Iterable[str],
                        canonical: Mapping[str, str | None],
                        confidence: Mapping[str, Any] | None = None) -> SkeletonProfile:
    joints = tuple(joints)
    index = []
    for j in joints:
        target = canonical.get(j)
        if target is None:
            index.append(-1)
            continue
        target = str(target).lower()
        if target not in JOINT_INDEX:
            raise ConfigError(f'profile {name!r}: joint {j!r} maps to unknown canonical '
                              f'joint {target!r}')
        index.append(JOINT_INDEX[target])
    conf = dict(confidence or {})
    unknown = sorted(set(conf) - {'source', 'levels'})
    if unknown:
        raise ConfigError(f'profile {name!r}: unknown confidence keys {unknown} '
                          '(use source, levels)')
    levels = conf.get('levels') or {}
    if not isinstance(levels, Mapping):
        raise ConfigError(f'profile {name!r}: confidence levels must map raw values to '
                          'confidences in [0, 1]')
    return SkeletonProfile(name, joints, tuple(index),
                           confidence_source=str(conf.get('source', 'none')),
                           confidence_levels=tuple(levels.items()))


_AZURE = SkeletonProfile('azure_kinect', CANONICAL_JOINTS, tuple(range(NUM_JOINTS)))

_KINECT_V2_JOINTS = (
    'SpineBase', 'SpineMid', 'Neck', 'Head', 'ShoulderLeft', 'ElbowLeft', 'WristLeft',
    'HandLeft', 'ShoulderRight', 'ElbowRight', 'WristRight', 'HandRight', 'HipLeft',
    'KneeLeft', 'AnkleLeft', 'FootLeft', 'HipRight', 'KneeRight', 'AnkleRight', 'FootRight',
    'SpineShoulder', 'HandTipLeft', 'ThumbLeft', 'HandTipRight', 'ThumbRight',
)
_KINECT_V2_CANONICAL = {
    'SpineBase': 'pelvis', 'SpineMid': 'spine_navel', 'Neck': 'neck', 'Head': 'head',
    'ShoulderLeft': 'shoulder_left', 'ElbowLeft': 'elbow_left', 'WristLeft': 'wrist_left',
    'HandLeft': 'hand_left', 'ShoulderRight': 'shoulder_right', 'ElbowRight': 'elbow_right',
    'WristRight': 'wrist_right', 'HandRight': 'hand_right', 'HipLeft': 'hip_left',
    'KneeLeft': 'knee_left', 'AnkleLeft': 'ankle_left', 'FootLeft': 'foot_left',
    'HipRight': 'hip_right', 'KneeRight': 'knee_right', 'AnkleRight': 'ankle_right',
    'FootRight': 'foot_right', 'SpineShoulder': 'spine_chest', 'HandTipLeft': 'handtip_left',
    'ThumbLeft': 'thumb_left', 'HandTipRight': 'handtip_right', 'ThumbRight': 'thumb_right',
}
_KINECT_V2 = _profile_from_names('kinect_v2', _KINECT_V2_JOINTS, _KINECT_V2_CANONICAL)

# openni_tracker's frames in the order it publishes them. The OpenNI torso sits mid-trunk
# (K4ABT spine_navel); its hand and foot are taken as K4ABT hand and foot.
_OPENNI_JOINTS = (
    'head', 'neck', 'torso', 'left_shoulder', 'left_elbow', 'left_hand', 'right_shoulder',
    'right_elbow', 'right_hand', 'left_hip', 'left_knee', 'left_foot', 'right_hip',
    'right_knee', 'right_foot',
)
_OPENNI_CANONICAL = {
    'head': 'head', 'neck': 'neck', 'torso': 'spine_navel',
    'left_shoulder': 'shoulder_left', 'left_elbow': 'elbow_left', 'left_hand': 'hand_left',
    'right_shoulder': 'shoulder_right', 'right_elbow': 'elbow_right',
    'right_hand': 'hand_right', 'left_hip': 'hip_left', 'left_knee': 'knee_left',
    'left_foot': 'foot_left', 'right_hip': 'hip_right', 'right_knee': 'knee_right',
    'right_foot': 'foot_right',
}
_OPENNI = _profile_from_names('openni', _OPENNI_JOINTS, _OPENNI_CANONICAL)

BUILTIN_PROFILES: Mapping[str, SkeletonProfile] = {
    p.name: p for p in (_AZURE, _KINECT_V2, _OPENNI)
}


def profile_from_mapping(cfg: Mapping[str, Any], default_name: str = 'custom'
                         ) -> SkeletonProfile:
    """
    Build a profile from ``{name, joints: [...], canonical: {source: canonical}}``.

    A source joint missing from ``canonical`` (or mapped to null) has no canonical counterpart;
    when ``canonical`` is absent, joints are matched by (lower-case) canonical name. An
    optional ``confidence: {source: marker_alpha, levels: {raw: confidence}}`` declares a
    per-joint confidence (see :class:`SkeletonProfile`). ``base: kinect_v2`` (a built-in
    profile name) takes the joints and canonical mapping of that profile (then ``joints`` and
    ``canonical`` must not be given), e.g. to add a confidence declaration to it.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError('a skeleton profile must be a mapping')
    unknown = sorted(set(cfg) - {'name', 'joints', 'canonical', 'confidence', 'base'})
    if unknown:
        raise ConfigError(f'unknown skeleton profile keys {unknown} '
                          '(use name, joints, canonical, confidence, base)')
    if cfg.get('base') is not None:
        base = BUILTIN_PROFILES.get(str(cfg['base']))
        if base is None:
            raise ConfigError(f'profile base must be one of {sorted(BUILTIN_PROFILES)}, '
                              f'got {cfg["base"]!r}')
        if 'joints' in cfg or 'canonical' in cfg:
            raise ConfigError('a profile with `base` takes its joints and canonical mapping '
                              'from it: remove `joints` and `canonical`')
        cfg = {**cfg, 'joints': list(base.joints),
               'canonical': {j: (CANONICAL_JOINTS[i] if i >= 0 else None)
                             for j, i in zip(base.joints, base.canonical_index)}}
    joints = cfg.get('joints')
    if not isinstance(joints, (list, tuple)) or not joints:
        raise ConfigError('a skeleton profile needs a non-empty list `joints`')
    canonical = cfg.get('canonical')
    if canonical is None:
        canonical = {j: str(j).lower() for j in joints if str(j).lower() in JOINT_INDEX}
    if not isinstance(canonical, Mapping):
        raise ConfigError('profile `canonical` must map source names to canonical names')
    unknown = set(canonical) - {str(j) for j in joints}
    if unknown:
        raise ConfigError(f'profile `canonical` names unknown source joints {sorted(unknown)}')
    confidence = cfg.get('confidence')
    if confidence is not None and not isinstance(confidence, Mapping):
        raise ConfigError('profile `confidence` must be a mapping {source, levels}')
    return _profile_from_names(str(cfg.get('name', default_name)), [str(j) for j in joints],
                               canonical, confidence)


def get_profile(name_or_path: str) -> SkeletonProfile:
    """Profile by name (``azure_kinect``, ``kinect_v2``, ``openni``) or YAML file path."""
    key = str(name_or_path)
    if key in BUILTIN_PROFILES:
        return BUILTIN_PROFILES[key]
    path = Path(key)
    if path.suffix.lower() in ('.yaml', '.yml') or path.exists():
        cfg = load_yaml_mapping(path, 'skeleton profile')
        if 'profile' in cfg:
            cfg = cfg['profile']
        return profile_from_mapping(cfg, default_name=path.stem)
    raise ConfigError(f'unknown skeleton profile {key!r}: use one of '
                      f'{sorted(BUILTIN_PROFILES)} or a YAML file path')


# -- checks ---------------------------------------------------------------------------------
class RejectReason(str, enum.Enum):
    """Why a skeleton frame was not used (values are counter keys)."""

    EMPTY = 'empty'
    NON_FINITE = 'non_finite'
    MISSING_JOINTS = 'missing_joints'
    BONE_LENGTH = 'bone_length'
    WRONG_FRAME = 'wrong_frame'
    OUTSIDE_GRID = 'outside_grid'
    NO_LINKS = 'no_links'
    NO_CONFIDENCE = 'no_confidence'


class JointDropReason(str, enum.Enum):
    """Why one joint of an otherwise usable body was dropped (values are counter keys)."""

    NON_FINITE = 'non_finite'
    LOW_CONFIDENCE = 'low_confidence'
    SHORT_BONE = 'short_bone'
    SPEED = 'speed'


@dataclass(frozen=True)
class SkeletonCheckOptions:
    """
    Validity rules for a canonical skeleton.

    A *delivered* joint is one the message contains (a marker, a pose); a *usable* joint is a
    delivered joint that survives the per-joint checks (NaN coordinate, confidence, short
    bone, speed). A dropped joint only removes the body-model links that need it.

    Parameters
    ----------
    required_joints
        Canonical joints the message must deliver (else MISSING_JOINTS: the layout does not
        match the profile). A delivered required joint that is then dropped does not reject.
    min_bone_length
        Shortest plausible bone, metres: a bone of :data:`BONES` shorter than this drops its
        distal (child) joint (counted ``short_bone``), e.g. a 2 mm hand-tip bone drops the
        hand tip only.
    max_bone_length
        Longest plausible bone, metres: a longer bone between two usable joints rejects the
        whole body (BONE_LENGTH: a wrong profile or garbage).
    max_abs_coordinate
        Largest allowed absolute coordinate of a joint, metres; a larger or infinite value
        rejects the body (NON_FINITE: garbage). A NaN coordinate drops only that joint.
    min_confidence
        Joints whose confidence (in [0, 1], from profiles that declare one) is below this are
        dropped (``low_confidence``). The default 0.5 keeps Kinect v2 *inferred* joints
        (0.5) and drops *not tracked* ones (0); 1.0 drops inferred joints too; 0 keeps all.
    max_joint_speed
        Fastest plausible joint speed, m/s: a joint that moved farther than
        ``max_joint_speed * dt`` since its last accepted position in the same tracked body is
        dropped (``speed``). 0 disables the check.
    track_timeout
        Seconds (of message stamps) after which a body id not seen is forgotten: its next
        frame starts a new track (counted ``tracks_expired``).

    """

    # metadata['help']: the one-line help of the generated build-map flag
    required_joints: tuple[str, ...] = field(default=CORE_JOINTS, metadata={
        'help': 'canonical joints the message must deliver (else missing_joints), comma '
                'separated'})
    min_bone_length: float = field(default=0.01, metadata={
        'help': 'shortest plausible bone, m: a shorter bone drops its distal joint '
                '(joints_dropped short_bone)'})
    max_bone_length: float = field(default=0.8, metadata={
        'help': 'longest plausible bone, m: a longer bone rejects the body (bone_length)'})
    max_abs_coordinate: float = 100.0
    min_confidence: float = field(default=0.5, metadata={
        'help': 'joints below this confidence (profiles that declare one) are dropped; 0.5 '
                'keeps Kinect v2 inferred joints, 1.0 drops them'})
    max_joint_speed: float = field(default=5.0, metadata={
        'help': 'fastest plausible joint speed, m/s, since its last accepted position in '
                'the same body id (joints_dropped speed); 0 = off'})
    track_timeout: float = field(default=1.0, metadata={
        'help': 'a body id unseen this long (message stamps, s) starts a new speed track'})

    def __post_init__(self) -> None:
        req = tuple(str(j).lower() for j in self.required_joints)
        bad = [j for j in req if j not in JOINT_INDEX]
        if bad:
            raise ConfigError(f'unknown required joints {bad}')
        object.__setattr__(self, 'required_joints', req)
        lo, hi = float(self.min_bone_length), float(self.max_bone_length)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo < hi):
            raise ConfigError(f'bone lengths need 0 <= min < max, got {lo}, {hi}')
        object.__setattr__(self, 'min_bone_length', lo)
        object.__setattr__(self, 'max_bone_length', hi)
        mac = float(self.max_abs_coordinate)
        if not mac > 0:
            raise ConfigError('max_abs_coordinate must be > 0 m')
        object.__setattr__(self, 'max_abs_coordinate', mac)
        conf = float(self.min_confidence)
        if not 0.0 <= conf <= 1.0:
            raise ConfigError(f'min_confidence must be in [0, 1], got {self.min_confidence}')
        object.__setattr__(self, 'min_confidence', conf)
        speed = float(self.max_joint_speed)
        if not (np.isfinite(speed) and speed >= 0.0):
            raise ConfigError(f'max_joint_speed must be >= 0 m/s (0 = off), got '
                              f'{self.max_joint_speed}')
        object.__setattr__(self, 'max_joint_speed', speed)
        timeout = float(self.track_timeout)
        if not (np.isfinite(timeout) and timeout > 0.0):
            raise ConfigError(f'track_timeout must be > 0 s, got {self.track_timeout}')
        object.__setattr__(self, 'track_timeout', timeout)
        object.__setattr__(self, '_required_index',
                           np.array([JOINT_INDEX[j] for j in req], dtype=np.intp))


#: Joint drop reasons in code order (see :attr:`SkeletonAssessment.dropped`).
JOINT_DROP_REASONS: tuple[JointDropReason, ...] = tuple(JointDropReason)
_DROP_CODE = {r: k + 1 for k, r in enumerate(JOINT_DROP_REASONS)}


@dataclass(frozen=True, eq=False)
class SkeletonAssessment:
    """
    Result of :func:`assess_skeleton`.

    Parameters
    ----------
    reason
        Why the whole body is rejected, or None.
    usable
        (32,) bool, joints kept (delivered and not dropped); all False when rejected.
    dropped
        (32,) int8: 0 for a joint not dropped, else 1 + the index of its
        :class:`JointDropReason` in :data:`JOINT_DROP_REASONS`.

    """

    reason: RejectReason | None
    usable: np.ndarray
    dropped: np.ndarray

    def drop_counts(self) -> dict[str, int]:
        """Count the dropped joints by reason (counter keys)."""
        n = np.bincount(self.dropped, minlength=len(JOINT_DROP_REASONS) + 1)
        return {r.value: int(n[k + 1]) for k, r in enumerate(JOINT_DROP_REASONS)}

    def dropped_joints(self, reason: JointDropReason) -> np.ndarray:
        """(32,) bool: the joints dropped for ``reason``."""
        return self.dropped == _DROP_CODE[reason]


def assess_skeleton(canonical: np.ndarray, provided: np.ndarray | None = None,
                    options: SkeletonCheckOptions | None = None,
                    confidence: np.ndarray | None = None) -> SkeletonAssessment:
    """
    Check one canonical skeleton joint by joint (the rules of :class:`SkeletonCheckOptions`).

    Order: EMPTY (nothing delivered) -> NON_FINITE (inf or beyond ``max_abs_coordinate``) ->
    MISSING_JOINTS (a required joint not delivered) -> drop NaN joints (``non_finite``) and
    joints below ``min_confidence`` (``low_confidence``) -> BONE_LENGTH (a too long bone
    between usable joints) -> drop the distal joint of each too short bone, parents first
    (``short_bone``) -> NO_LINKS (the usable joints form no body-model link, see
    :func:`formed_links`). The speed check needs a track; :class:`SkeletonIngestor` does it.

    Parameters
    ----------
    canonical
        Canonical skeleton, metres, shape (32, 3).
    provided
        (32,) bool, joints the source delivered. ``None`` takes every joint without a NaN
        coordinate.
    options
        Rules; default :class:`SkeletonCheckOptions`.
    confidence
        (32,) confidences in [0, 1]; ``None`` = every joint confident.

    """
    opts = options or SkeletonCheckOptions()
    skel = np.asarray(canonical, dtype=float)
    if skel.shape != (NUM_JOINTS, 3):
        raise SkeletonError(f'canonical skeleton must be ({NUM_JOINTS}, 3), got {skel.shape}')
    if provided is None:
        prov = ~np.any(np.isnan(skel), axis=1)
    else:
        prov = np.asarray(provided, dtype=bool).reshape(-1)
        if prov.shape != (NUM_JOINTS,):
            raise SkeletonError(f'provided mask must be ({NUM_JOINTS},), got {prov.shape}')
    dropped = np.zeros(NUM_JOINTS, dtype=np.int8)
    usable = prov.copy()
    reason = _body_reason(skel, prov, opts)
    if reason is not None:
        return SkeletonAssessment(reason, np.zeros(NUM_JOINTS, dtype=bool), dropped)
    nan = usable & np.isnan(skel).any(axis=1)
    dropped[nan] = _DROP_CODE[JointDropReason.NON_FINITE]
    usable &= ~nan
    if confidence is not None:
        conf = np.asarray(confidence, dtype=float).reshape(-1)
        if conf.shape != (NUM_JOINTS,):
            raise SkeletonError(f'confidence must be ({NUM_JOINTS},), got {conf.shape}')
        low = usable & ~(conf >= opts.min_confidence)
        dropped[low] = _DROP_CODE[JointDropReason.LOW_CONFIDENCE]
        usable &= ~low
    both = usable[_BONE_INDEX[:, 0]] & usable[_BONE_INDEX[:, 1]]
    length = np.full(len(BONES), np.nan)
    if both.any():
        ends = _BONE_INDEX[both]
        length[both] = np.linalg.norm(skel[ends[:, 1]] - skel[ends[:, 0]], axis=1)
        if length[both].max() > opts.max_bone_length:
            return SkeletonAssessment(RejectReason.BONE_LENGTH,
                                      np.zeros(NUM_JOINTS, dtype=bool), dropped)
        for k in np.flatnonzero(both & (length < opts.min_bone_length)):   # parents first
            parent, child = _BONE_INDEX[k]
            if usable[parent] and usable[child]:
                usable[child] = False
                dropped[child] = _DROP_CODE[JointDropReason.SHORT_BONE]
    if not has_link(usable):
        return SkeletonAssessment(RejectReason.NO_LINKS, np.zeros(NUM_JOINTS, dtype=bool),
                                  dropped)
    return SkeletonAssessment(None, usable, dropped)


def _body_reason(skel: np.ndarray, prov: np.ndarray,
                 opts: SkeletonCheckOptions) -> RejectReason | None:
    """EMPTY, NON_FINITE or MISSING_JOINTS of a whole body (see :func:`assess_skeleton`)."""
    if not prov.any():
        return RejectReason.EMPTY
    given = skel[prov]
    with np.errstate(invalid='ignore'):
        if np.isinf(given).any() or (np.abs(given) > opts.max_abs_coordinate).any():
            return RejectReason.NON_FINITE
    if not prov[opts._required_index].all():
        return RejectReason.MISSING_JOINTS
    return None


def check_skeleton(canonical: np.ndarray, provided: np.ndarray | None = None,
                   options: SkeletonCheckOptions | None = None) -> RejectReason | None:
    """
    Check one canonical skeleton; ``None`` when it is usable (see :func:`assess_skeleton`).

    Parameters
    ----------
    canonical
        Canonical skeleton, metres, shape (32, 3).
    provided
        (32,) bool, joints the source delivered. ``None`` takes every joint without a NaN
        coordinate.
    options
        Rules; default :class:`SkeletonCheckOptions`.

    Returns
    -------
    RejectReason or None
        EMPTY, NON_FINITE (inf or a huge value), MISSING_JOINTS, BONE_LENGTH (too long),
        NO_LINKS, else None (NaN joints and distal joints of too short bones are dropped,
        see :func:`assess_skeleton` for which).

    """
    return assess_skeleton(canonical, provided, options).reason


# -- rigid transforms -----------------------------------------------------------------------
def rotation_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of fixed-axis roll, pitch, yaw (radians): Rz(y) Ry(p) Rx(r)."""
    return pose_math.rpy_to_matrix(rpy)


def rotation_from_quat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (x, y, z, w); normalized, must be non-zero."""
    return pose_math.quat_to_matrix(quat, min_norm=1e-9, error=ConfigError)


def _vec3(value: Any, what: str) -> np.ndarray:
    return pose_math.vec3(value, what, ConfigError)


def transform_from_xyz_rpy(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """Homogeneous transform (4, 4) from a translation (m) and fixed-axis rpy (rad)."""
    R = pose_math.rpy_to_matrix(_vec3(rpy, 'rpy'))
    return pose_math.make_transform(_vec3(xyz, 'xyz'), R)


def transform_from_xyz_quat(xyz: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Homogeneous transform (4, 4) from a translation (m) and a quaternion (x, y, z, w)."""
    R = rotation_from_quat(quat)
    return pose_math.make_transform(_vec3(xyz, 'xyz'), R)


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to points (..., 3); NaN rows stay NaN."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ConfigError(f'transform must be (4, 4), got {T.shape}')
    pts = np.asarray(points, dtype=float)
    return pts @ T[:3, :3].T + T[:3, 3]


# -- ingestion ------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class DecodedBody:
    """
    One body decoded from a message, still in the source frame and profile order.

    Parameters
    ----------
    body_id
        Tracker body id (0 for sources without ids).
    frame_id
        ``header.frame_id`` of the message (or marker).
    stamp_ns
        Header stamp, nanoseconds.
    positions
        Joint positions in profile order, metres, shape (J, 3); NaN where not provided.
    provided
        (J,) bool, joints the message contained (a NaN coordinate in one of them marks the
        joint missing: it is dropped, counted ``non_finite``).
    confidence
        Optional (J,) per-joint confidence in [0, 1] (profiles that declare one); ``None`` =
        every joint confident.

    """

    body_id: int
    frame_id: str
    stamp_ns: int
    positions: np.ndarray
    provided: np.ndarray
    confidence: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class IngestedSkeleton:
    """A body that passed :class:`SkeletonIngestor`: canonical, in the workspace frame."""

    body_id: int
    stamp_ns: int
    joints: np.ndarray        # (32, 3) metres, NaN rows for joints not provided
    provided: np.ndarray      # (32,) bool


@dataclass
class IngestStats:
    """Counters of :class:`SkeletonIngestor` (accepted bodies and rejections by reason)."""

    accepted: int = 0
    empty_messages: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r.value: 0 for r in RejectReason})
    #: Bodies per ``frame_id`` seen (every body offered, accepted or not; leading ``/`` removed).
    frames_seen: dict[str, int] = field(default_factory=dict)
    #: Bodies per ``frame_id`` rejected as WRONG_FRAME (a frame no camera declares).
    wrong_frames: dict[str, int] = field(default_factory=dict)
    #: Provided source joints per body -> bodies, of bodies rejected MISSING_JOINTS / BONE_LENGTH.
    joints_seen: dict[str, dict[int, int]] = field(default_factory=dict)
    #: Bodies rejected NON_FINITE because a joint exceeded the coordinate limit only after the
    #: camera transform (valid camera coordinates, absurd in the workspace).
    outside_limit_after_transform: int = 0
    #: Joints dropped from accepted or rejected bodies, by :class:`JointDropReason`.
    joints_dropped: dict[str, int] = field(
        default_factory=lambda: {r.value: 0 for r in JointDropReason})
    #: Body tracks restarted because a stamp went backwards.
    track_resets: int = 0
    #: Body tracks forgotten after ``track_timeout`` without the body.
    tracks_expired: int = 0

    @property
    def total_rejected(self) -> int:
        """Rejected bodies over all reasons."""
        return int(sum(self.rejected.values()))


class _Track:
    """Last accepted position and stamp of every joint of one tracked body."""

    __slots__ = ('stamp_ns', 'positions', 'joint_stamp_ns')

    def __init__(self) -> None:
        self.stamp_ns = 0
        self.positions = np.full((NUM_JOINTS, 3), np.nan)
        self.joint_stamp_ns = np.zeros(NUM_JOINTS, dtype=np.int64)


class JointTracks:
    """
    Per body id state of the joint speed check (see :meth:`check`).

    Rules: a body id's first frame (or the first after its track was reset or expired) has
    nothing to compare with and is accepted as it is; a joint is compared with its own last
    accepted position and stamp, so a joint dropped for speed is accepted again once
    ``max_joint_speed * dt`` covers the jump. A stamp older than the track's last stamp
    resets the track (``track_resets``); a stamp equal to it is not speed-checked. Tracks
    not seen for ``track_timeout`` (stamp time) are forgotten (``tracks_expired``), and so is
    the least recently updated one when more than ``max_tracks`` body ids are live.
    """

    #: Most body ids tracked at once (a flood of ids cannot grow the state without bound).
    max_tracks = 4096

    def __init__(self, max_joint_speed: float, track_timeout: float) -> None:
        self.max_joint_speed = float(max_joint_speed)
        self.timeout_ns = int(float(track_timeout) * 1e9)
        self._tracks: dict[int, _Track] = {}
        self._newest_ns = 0
        self._last_prune_ns = 0

    def __len__(self) -> int:
        return len(self._tracks)

    def _prune(self, stats: IngestStats) -> None:
        if self._newest_ns - self._last_prune_ns < self.timeout_ns:
            return
        self._last_prune_ns = self._newest_ns
        stale = [k for k, t in self._tracks.items()
                 if self._newest_ns - t.stamp_ns > self.timeout_ns]
        for k in stale:
            del self._tracks[k]
        stats.tracks_expired += len(stale)

    def check(self, body_id: int, stamp_ns: int, joints: np.ndarray, usable: np.ndarray,
              stats: IngestStats) -> np.ndarray:
        """(32,) bool: usable joints that moved too fast since their last accepted position."""
        fast = np.zeros(NUM_JOINTS, dtype=bool)
        stamp_ns = int(stamp_ns)
        self._newest_ns = max(self._newest_ns, stamp_ns)
        self._prune(stats)
        track = self._tracks.get(body_id)
        if track is not None and stamp_ns - track.stamp_ns > self.timeout_ns:
            del self._tracks[body_id]
            stats.tracks_expired += 1
            track = None
        elif track is not None and stamp_ns < track.stamp_ns:
            del self._tracks[body_id]
            stats.track_resets += 1
            track = None
        if track is None or self.max_joint_speed <= 0.0 or stamp_ns == track.stamp_ns:
            return fast
        known = usable & ~np.isnan(track.positions[:, 0])
        if known.any():
            dt = (stamp_ns - track.joint_stamp_ns[known]) * 1e-9
            dist = np.linalg.norm(joints[known] - track.positions[known], axis=1)
            fast[np.flatnonzero(known)[dist > self.max_joint_speed * dt]] = True
        return fast

    def update(self, body_id: int, stamp_ns: int, joints: np.ndarray, usable: np.ndarray,
               stats: IngestStats | None = None) -> None:
        """Store the accepted joints of an accepted body."""
        track = self._tracks.pop(body_id, None)         # re-inserted: most recent last
        if track is None:
            track = _Track()
            while len(self._tracks) >= self.max_tracks:
                del self._tracks[next(iter(self._tracks))]
                if stats is not None:
                    stats.tracks_expired += 1
        self._tracks[body_id] = track
        track.stamp_ns = max(track.stamp_ns, int(stamp_ns))
        track.positions[usable] = joints[usable]
        track.joint_stamp_ns[usable] = int(stamp_ns)


class SkeletonIngestor:
    """
    Decoded body -> canonical skeleton in the workspace frame, or a counted rejection.

    Steps: (1) the body's ``frame_id`` must be one of the cameras' frames (then that camera's
    camera -> workspace transform is applied) or ``world_frame`` (identity); else WRONG_FRAME,
    and the frame is counted in ``stats.wrong_frames``. (2) Source joints are re-ordered into
    the canonical layout. (3) :func:`check_skeleton`. (4) The coordinate limit
    ``check.max_abs_coordinate`` is checked again after the transform (NON_FINITE, also counted
    in ``stats.outside_limit_after_transform``). (5) With a ``grid``, a skeleton none of whose
    provided joints lies in the grid is OUTSIDE_GRID.

    Parameters
    ----------
    profile
        Joint profile of the decoded bodies.
    camera_to_world
        (4, 4) transform of ``camera_frame`` coordinates into the workspace frame (the
        single-camera form; ignored when ``cameras`` is given).
    camera_frame
        ``frame_id`` of the camera's messages (single-camera form).
    world_frame
        The workspace frame; bodies already in it are passed through.
    check
        Validity rules.
    grid
        Optional grid for the OUTSIDE_GRID check.
    cameras
        Several sensors: ``frame_id`` -> (4, 4) camera -> workspace transform (or objects with
        ``frame_id`` and ``camera_to_world``, like
        :class:`hacoll_ros.core.maps.scene.CameraExtrinsic`). Replaces ``camera_to_world`` /
        ``camera_frame``.

    """

    def __init__(self, profile: SkeletonProfile, camera_to_world: np.ndarray | None = None,
                 camera_frame: str = 'depth_camera_link', world_frame: str = 'world',
                 check: SkeletonCheckOptions | None = None,
                 grid: VoxelGrid | None = None,
                 cameras: Mapping[str, np.ndarray] | Iterable[Any] | None = None) -> None:
        self.profile = profile
        if not world_frame or not str(world_frame).strip('/ '):
            raise ConfigError('world_frame must be non-empty')
        self.world_frame = str(world_frame)
        if cameras is None:
            cameras = {camera_frame: np.eye(4) if camera_to_world is None else camera_to_world}
        elif not isinstance(cameras, Mapping):
            cameras = {c.frame_id: c.camera_to_world for c in cameras}
        self.cameras: dict[str, np.ndarray] = {}
        for frame, T in cameras.items():
            key = str(frame or '').strip().lstrip('/')
            if not key:
                raise ConfigError('camera frame ids must be non-empty')
            T = np.asarray(T, dtype=float)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ConfigError(f'camera {key}: camera_to_world must be a finite (4, 4) '
                                  'transform')
            if key in self.cameras:
                raise ConfigError(f'camera frame {key!r} given twice')
            if key == self.world_frame.lstrip('/'):
                raise ConfigError(f'camera frame {key!r} is the workspace frame')
            self.cameras[key] = T
        if not self.cameras:
            raise ConfigError('an ingestor needs at least one camera')
        self.check = check or SkeletonCheckOptions()
        self.grid = grid
        self.stats = IngestStats()

    @property
    def camera_frame(self) -> str:
        """Frame id of the first (in the single-camera form: the only) camera."""
        return next(iter(self.cameras))

    @property
    def camera_to_world(self) -> np.ndarray:
        """Transform of the first (in the single-camera form: the only) camera."""
        return self.cameras[self.camera_frame]

    @property
    def expected_frames(self) -> tuple[str, ...]:
        """Frame ids a body may carry: the cameras' and the workspace frame."""
        return tuple(self.cameras) + (self.world_frame.lstrip('/'),)

    @classmethod
    def from_scene(cls, scene: Any, profile: SkeletonProfile,
                   check: SkeletonCheckOptions | None = None,
                   use_grid: bool = False) -> 'SkeletonIngestor':
        """Build from a :class:`hacoll_ros.core.maps.scene.Scene`: its cameras, frame and grid."""
        return cls(profile, world_frame=scene.frame, check=check,
                   grid=scene.grid if use_grid else None, cameras=scene.cameras)

    def wrong_frame_detail(self) -> str:
        """Frame ids rejected as WRONG_FRAME (with body counts) against the frames expected."""
        seen = ', '.join(f'{f!r} ({n})' for f, n in sorted(self.stats.wrong_frames.items()))
        return (f'frames seen: {seen or "none"}; expected the camera frames '
                f'{", ".join(repr(f) for f in self.cameras)} or the workspace frame '
                f'{self.world_frame!r}')

    def _reject(self, reason: RejectReason) -> RejectReason:
        self.stats.rejected[reason.value] += 1
        return reason

    def _count_joints(self, reason: RejectReason, body: DecodedBody) -> None:
        n = int(np.count_nonzero(body.provided))
        hist = self.stats.joints_seen.setdefault(reason.value, {})
        hist[n] = hist.get(n, 0) + 1

    def ingest_body(self, body: DecodedBody) -> IngestedSkeleton | RejectReason:
        """
        Process one body; returns the skeleton or the (counted) reason it was rejected.

        Per-joint quality (:func:`assess_skeleton`, then the speed check of
        :class:`JointTracks` in the workspace frame): dropped joints are NaN and not provided
        in the result and counted in ``stats.joints_dropped``; a body left without a
        body-model link is NO_LINKS. A profile that declares a confidence but a body decoded
        without one (a decoder that cannot read it) is NO_CONFIDENCE, never taken as
        confident.
        """
        frame = str(body.frame_id).lstrip('/')
        seen = self.stats.frames_seen
        seen[frame] = seen.get(frame, 0) + 1
        T = self.cameras.get(frame)
        if T is None and frame != self.world_frame.lstrip('/'):
            wrong = self.stats.wrong_frames
            wrong[frame] = wrong.get(frame, 0) + 1
            return self._reject(RejectReason.WRONG_FRAME)
        try:
            canon = self.profile.to_canonical(body.positions)
            prov = self.profile.provided_to_canonical(body.provided)
        except SkeletonError:
            return self._reject(RejectReason.MISSING_JOINTS)
        canon[~prov] = np.nan
        conf = None
        if self.profile.has_confidence:
            if body.confidence is None:
                return self._reject(RejectReason.NO_CONFIDENCE)
            conf = self.profile.confidence_to_canonical(body.confidence)
        result = assess_skeleton(canon, prov, self.check, conf)
        self._count_drops(result)
        if result.reason is not None:
            if result.reason in (RejectReason.MISSING_JOINTS, RejectReason.BONE_LENGTH):
                self._count_joints(result.reason, body)
            return self._reject(result.reason)
        prov = result.usable
        canon[~prov] = np.nan
        if T is not None:
            canon = apply_transform(T, canon)
            given = canon[prov]
            if (not np.all(np.isfinite(given))
                    or np.any(np.abs(given) > self.check.max_abs_coordinate)):
                self.stats.outside_limit_after_transform += 1
                return self._reject(RejectReason.NON_FINITE)
        tracks = self._joint_tracks()
        fast = tracks.check(int(body.body_id), int(body.stamp_ns), canon, prov, self.stats)
        if fast.any():
            self.stats.joints_dropped[JointDropReason.SPEED.value] += int(fast.sum())
            prov = prov & ~fast
            canon[fast] = np.nan
            if not has_link(prov):
                return self._reject(RejectReason.NO_LINKS)
        if self.grid is not None:
            _, inside = self.grid.index(canon[prov])
            if not inside.any():
                return self._reject(RejectReason.OUTSIDE_GRID)
        tracks.update(int(body.body_id), int(body.stamp_ns), canon, prov, self.stats)
        self.stats.accepted += 1
        return IngestedSkeleton(int(body.body_id), int(body.stamp_ns), canon, prov)

    def _count_drops(self, result: SkeletonAssessment) -> None:
        if result.dropped.any():
            for key, n in result.drop_counts().items():
                self.stats.joints_dropped[key] += n

    def _joint_tracks(self) -> JointTracks:
        """Return the speed-check state, (re)built when the check options changed."""
        tracks = getattr(self, '_tracks', None)
        key = (self.check.max_joint_speed, self.check.track_timeout)
        if tracks is None or getattr(self, '_tracks_key', None) != key:
            tracks = self._tracks = JointTracks(*key)
            self._tracks_key = key
        return tracks

    def ingest(self, bodies: Iterable[DecodedBody]) -> list[IngestedSkeleton]:
        """Process the bodies of one message; an empty message is counted in ``stats``."""
        bodies = list(bodies)
        if not bodies:
            self.stats.empty_messages += 1
            return []
        out = []
        for body in bodies:
            res = self.ingest_body(body)
            if isinstance(res, IngestedSkeleton):
                out.append(res)
        return out


# -- a reference pose -----------------------------------------------------------------------
_NEUTRAL_LEFT = {  # x forward, y to the person's left, z up; pelvis at the origin; metres
    'clavicle': (0.0, 0.05, 0.55), 'shoulder': (0.0, 0.18, 0.55), 'elbow': (0.05, 0.20, 0.28),
    'wrist': (0.30, 0.18, 0.25), 'hand': (0.38, 0.17, 0.25), 'handtip': (0.45, 0.16, 0.25),
    'thumb': (0.38, 0.12, 0.27), 'hip': (0.0, 0.10, -0.02), 'knee': (0.02, 0.10, -0.45),
    'ankle': (0.0, 0.10, -0.87), 'foot': (0.15, 0.10, -0.90), 'eye': (0.08, 0.035, 0.79),
    'ear': (0.0, 0.08, 0.76),
}
_NEUTRAL_CENTRE = {
    'pelvis': (0.0, 0.0, 0.0), 'spine_navel': (0.0, 0.0, 0.20), 'spine_chest': (0.0, 0.0, 0.40),
    'neck': (0.0, 0.0, 0.60), 'head': (0.0, 0.0, 0.75), 'nose': (0.10, 0.0, 0.75),
}


def neutral_skeleton(pelvis: np.ndarray | None = None, yaw: float = 0.0) -> np.ndarray:
    """
    Return a plausible adult canonical skeleton: standing, forearms forward (at a table).

    Parameters
    ----------
    pelvis
        Pelvis position, metres (default the origin).
    yaw
        Heading about +z, radians; at 0 the person faces +x with z up.

    Returns
    -------
    numpy.ndarray
        (32, 3) canonical skeleton, metres, every joint provided.

    """
    out = np.empty((NUM_JOINTS, 3))
    for name, xyz in _NEUTRAL_CENTRE.items():
        out[JOINT_INDEX[name]] = xyz
    for part, (x, y, z) in _NEUTRAL_LEFT.items():
        out[JOINT_INDEX[f'{part}_left']] = (x, y, z)
        out[JOINT_INDEX[f'{part}_right']] = (x, -y, z)
    T = transform_from_xyz_rpy(np.zeros(3) if pelvis is None else pelvis, (0.0, 0.0, yaw))
    return apply_transform(T, out)
