"""
A kinematic standing human: 32 Azure Kinect (K4ABT) joints from hand targets.

The person stands on the floor with both feet fixed, facing the table. Given where the hands
should be at every frame, the body bends forward at the hips as far as the hands need (a
comfortable reach), sways a little and turns the head towards the hands; each arm is a two-bone
chain solved in closed form with the elbow pointing out and down. Segment lengths are close to
the usual fractions of body height (Winter, *Biomechanics and Motor Control of Human Movement*,
Fig. 4.1: thigh 0.245 H, shank 0.246 H, forearm 0.146 H; the upper arm here is 0.166 H, a little
shorter than Winter's 0.186 H), given for a 1.75 m reference and scaled with height.

Everything is vectorized over frames: arrays are (F, 3) per joint and (F, 32, 3) per skeleton,
in metres, in the workspace frame. No randomness here (see :mod:`hacoll_ros.sim.human_demos`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.human.skeleton import CANONICAL_JOINTS

#: K4ABT joint names in driver order (index = joint id in the Azure Kinect MarkerArray).
K4ABT_JOINTS: tuple[str, ...] = CANONICAL_JOINTS
J = {name: i for i, name in enumerate(K4ABT_JOINTS)}

REFERENCE_HEIGHT = 1.75  # m; the lengths below are for this height and scale linearly

# Reference lengths (m) for a 1.75 m person.
PELVIS_HEIGHT = 0.93       # pelvis joint above the floor
NAVEL = 0.11               # along the trunk from the pelvis
CHEST = 0.28
NECK = 0.47
CLAVICLE = (0.43, 0.035)   # along the trunk, lateral
SHOULDER = (0.44, 0.18)
UPPER_ARM = 0.29
FOREARM = 0.25
WRIST_TO_HAND = 0.08
HAND_TO_TIP = 0.07
THUMB = 0.05
HIP_LATERAL = 0.09
HIP_DROP = 0.03
THIGH = 0.43
SHANK = 0.43
ANKLE_HEIGHT = 0.08
FOOT = 0.14
HEAD = 0.13                # neck to head centre
COMFORT_REACH = 0.88       # fraction of the arm's length the trunk bends to keep


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


@dataclass(frozen=True)
class StandingHuman:
    """
    Where and how tall the person is.

    Attributes
    ----------
    stand_xy : tuple of float
        Pelvis position on the floor plane, workspace frame, metres.
    facing_yaw : float
        Heading of the person's front about +z, radians (0 = +x).
    floor_z : float
        Floor height in the workspace frame, metres.
    height : float
        Body height, metres.

    """

    stand_xy: tuple[float, float]
    facing_yaw: float
    floor_z: float
    height: float = REFERENCE_HEIGHT

    def __post_init__(self):
        if not (1.2 <= self.height <= 2.2):
            raise ConfigError(f'human height must be in [1.2, 2.2] m, got {self.height}')
        if len(self.stand_xy) != 2 or not np.all(np.isfinite(self.stand_xy)):
            raise ConfigError(f'stand_xy must be two finite numbers, got {self.stand_xy}')
        if not (np.isfinite(self.facing_yaw) and np.isfinite(self.floor_z)):
            raise ConfigError('facing_yaw and floor_z must be finite')

    @classmethod
    def from_config(cls, human: dict) -> 'StandingHuman':
        """Build from the ``human:`` section of ``config/scene.yaml``."""
        try:
            return cls(stand_xy=tuple(float(v) for v in human['stand_xy']),
                       facing_yaw=float(human['facing_yaw']),
                       floor_z=float(human['floor_z']),
                       height=float(human.get('height', REFERENCE_HEIGHT)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f'bad human config: {exc}') from None

    @property
    def scale(self) -> float:
        """Height relative to the 1.75 m reference."""
        return self.height / REFERENCE_HEIGHT

    @property
    def forward(self) -> np.ndarray:
        """Horizontal unit vector the person faces."""
        return np.array([np.cos(self.facing_yaw), np.sin(self.facing_yaw), 0.0])

    @property
    def left(self) -> np.ndarray:
        """Horizontal unit vector to the person's left."""
        return np.cross([0.0, 0.0, 1.0], self.forward)

    @property
    def arm_length(self) -> float:
        """Shoulder to hand joint with a straight arm, metres."""
        return (UPPER_ARM + FOREARM + WRIST_TO_HAND) * self.scale

    def rest_hands(self) -> tuple[np.ndarray, np.ndarray]:
        """Hand positions at rest: on the table near its edge, in front of the hips."""
        s = self.scale
        base = np.array([*self.stand_xy, 0.0]) + 0.26 * s * self.forward
        base[2] = 0.03
        return base + 0.17 * s * self.left, base - 0.17 * s * self.left

    # -------------------------------------------------------------------------------------
    def _trunk(self, lean: np.ndarray, tilt: np.ndarray, twist: np.ndarray,
               shift: np.ndarray):
        """Pelvis position and trunk frame (axis d, lateral lt, forward ft) per frame."""
        s = self.scale
        u = np.array([0.0, 0.0, 1.0])
        f, left = self.forward, self.left
        lean = lean[:, None]
        pelvis = (np.array([*self.stand_xy, self.floor_z + PELVIS_HEIGHT * s])
                  - 0.06 * s * np.sin(lean) * f            # hips go back as the trunk bends
                  - 0.04 * s * (1 - np.cos(lean)) * u
                  + shift[:, :1] * left + shift[:, 1:2] * f)
        d = np.cos(lean) * u + np.sin(lean) * f
        d = _unit(d * np.cos(tilt)[:, None] + left * np.sin(tilt)[:, None])
        lt = left * np.cos(twist)[:, None] - f * np.sin(twist)[:, None]
        lt = _unit(lt - np.sum(lt * d, axis=-1, keepdims=True) * d)
        ft = np.cross(lt, d)
        return pelvis, d, lt, ft

    def shoulders(self, lean, tilt, twist, shift):
        """Left and right shoulder positions (F, 3) for the given trunk posture."""
        s = self.scale
        pelvis, d, lt, _ = self._trunk(lean, tilt, twist, shift)
        along, lat = SHOULDER
        return (pelvis + along * s * d + lat * s * lt, pelvis + along * s * d - lat * s * lt)

    def lean_for(self, hand_left: np.ndarray, hand_right: np.ndarray, tilt: np.ndarray,
                 twist: np.ndarray, shift: np.ndarray, max_lean: float = 1.2) -> np.ndarray:
        """
        Forward bend (rad) that brings the hands to a comfortable reach, per frame.

        The smallest lean at which both shoulder-to-hand distances are at most
        ``COMFORT_REACH`` of the arm length (or the lean minimizing the larger distance when
        none suffices), searched on a 0.5 degree grid up to ``max_lean``.
        """
        angles = np.arange(0.0, max_lean, np.radians(0.5))
        F = len(hand_left)
        want = COMFORT_REACH * self.arm_length
        worst = np.empty((F, len(angles)))
        for k, a in enumerate(angles):
            sl, sr = self.shoulders(np.full(F, a), tilt, twist, shift)
            worst[:, k] = np.maximum(np.linalg.norm(hand_left - sl, axis=1),
                                     np.linalg.norm(hand_right - sr, axis=1))
        ok = worst <= want
        first = np.where(ok.any(axis=1), ok.argmax(axis=1), worst.argmin(axis=1))
        return angles[first]

    def skeleton(self, hand_left: np.ndarray, hand_right: np.ndarray, *,
                 lean: np.ndarray | None = None, tilt: np.ndarray | None = None,
                 twist: np.ndarray | None = None, shift: np.ndarray | None = None,
                 gaze: np.ndarray | None = None) -> np.ndarray:
        """
        All 32 joints (F, 32, 3) for hand targets (F, 3) each.

        Parameters
        ----------
        hand_left, hand_right : ndarray, shape (F, 3)
            Hand joint targets, workspace frame, metres. A target out of reach leaves the hand
            on the line towards it at full arm length.
        lean : ndarray, shape (F,), optional
            Forward trunk bend, radians; default :meth:`lean_for` the targets.
        tilt, twist : ndarray, shape (F,), optional
            Sideways trunk tilt and trunk yaw, radians (default 0).
        shift : ndarray, shape (F, 2), optional
            Pelvis shift (left, forward), metres (default 0).
        gaze : ndarray, shape (F, 3), optional
            Point the head turns towards (default: between the hands).

        """
        hl = np.asarray(hand_left, dtype=float)
        hr = np.asarray(hand_right, dtype=float)
        if hl.shape != hr.shape or hl.ndim != 2 or hl.shape[1] != 3:
            raise ConfigError(f'hand targets must both be (F, 3), got {hl.shape}, {hr.shape}')
        F = len(hl)
        z = np.zeros(F)
        tilt = z if tilt is None else np.asarray(tilt, dtype=float)
        twist = z if twist is None else np.asarray(twist, dtype=float)
        shift = np.zeros((F, 2)) if shift is None else np.asarray(shift, dtype=float)
        if lean is None:
            lean = self.lean_for(hl, hr, tilt, twist, shift)
        lean = np.asarray(lean, dtype=float)
        gaze = 0.5 * (hl + hr) if gaze is None else np.asarray(gaze, dtype=float)
        s = self.scale
        u = np.array([0.0, 0.0, 1.0])
        out = np.empty((F, 32, 3))
        pelvis, d, lt, ft = self._trunk(lean, tilt, twist, shift)
        out[:, J['pelvis']] = pelvis
        out[:, J['spine_navel']] = pelvis + NAVEL * s * d
        out[:, J['spine_chest']] = pelvis + CHEST * s * d
        neck = pelvis + NECK * s * d
        out[:, J['neck']] = neck
        for side, sign in (('left', 1.0), ('right', -1.0)):
            out[:, J[f'clavicle_{side}']] = (pelvis + CLAVICLE[0] * s * d
                                             + sign * CLAVICLE[1] * s * lt)
            sh = pelvis + SHOULDER[0] * s * d + sign * SHOULDER[1] * s * lt
            out[:, J[f'shoulder_{side}']] = sh
            target = hl if side == 'left' else hr
            pole = sign * 0.6 * lt - 1.0 * u - 0.3 * ft
            elbow, hand = _two_bone(sh, target, UPPER_ARM * s, (FOREARM + WRIST_TO_HAND) * s,
                                    pole)
            fore = _unit(hand - elbow)
            out[:, J[f'elbow_{side}']] = elbow
            out[:, J[f'wrist_{side}']] = elbow + FOREARM * s * fore
            out[:, J[f'hand_{side}']] = hand
            out[:, J[f'handtip_{side}']] = hand + HAND_TO_TIP * s * _unit(fore - 0.8 * u)
            thumb_dir = _unit(0.4 * fore - sign * lt + 0.4 * u)   # towards the midline
            out[:, J[f'thumb_{side}']] = hand + THUMB * s * thumb_dir
        # legs: feet fixed on the floor, knees solved between hips and ankles
        f, left = self.forward, self.left
        for side, sign in (('left', 1.0), ('right', -1.0)):
            hip = pelvis + sign * HIP_LATERAL * s * left - HIP_DROP * s * u
            ankle = np.array([*self.stand_xy, self.floor_z + ANKLE_HEIGHT * s]) \
                + sign * 0.11 * s * left + 0.02 * s * f
            ankle = np.broadcast_to(ankle, (F, 3))
            knee, ankle_reached = _two_bone(hip, ankle, THIGH * s, SHANK * s,
                                            np.broadcast_to(f, (F, 3)))
            out[:, J[f'hip_{side}']] = hip
            out[:, J[f'knee_{side}']] = knee
            out[:, J[f'ankle_{side}']] = ankle_reached
            out[:, J[f'foot_{side}']] = ankle_reached + FOOT * s * _unit(
                np.broadcast_to(f + 0.15 * sign * left - 0.35 * u, (F, 3)))
        # head turned towards the gaze point
        look = _unit(gaze - neck)
        hd = _unit(d + 0.35 * look)
        head = neck + HEAD * s * hd
        fh = look - np.sum(look * hd, axis=-1, keepdims=True) * hd
        fh = _unit(np.where(np.linalg.norm(fh, axis=-1, keepdims=True) > 1e-6, fh, ft))
        lh = np.cross(hd, fh)
        out[:, J['head']] = head
        out[:, J['nose']] = head + 0.09 * s * fh - 0.01 * s * hd
        out[:, J['eye_left']] = head + 0.07 * s * fh + 0.03 * s * hd + 0.032 * s * lh
        out[:, J['eye_right']] = head + 0.07 * s * fh + 0.03 * s * hd - 0.032 * s * lh
        out[:, J['ear_left']] = head - 0.01 * s * fh + 0.075 * s * lh
        out[:, J['ear_right']] = head - 0.01 * s * fh - 0.075 * s * lh
        return out


def _two_bone(root: np.ndarray, target: np.ndarray, l1: float, l2: float,
              pole: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Closed-form two-bone IK: (middle joint, reached end) per frame.

    The middle joint lies in the plane of root, target and ``pole`` (a direction), on the
    pole's side. Targets beyond reach are approached along the root-target line.
    """
    v = target - root
    dist = np.linalg.norm(v, axis=-1)
    n = _unit(v)
    dc = np.clip(dist, abs(l1 - l2) + 1e-6, (l1 + l2) * 0.9999)
    a = (l1 ** 2 - l2 ** 2 + dc ** 2) / (2 * dc)
    h = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    p = pole - np.sum(pole * n, axis=-1, keepdims=True) * n
    p = _unit(p)
    mid = root + a[:, None] * n + h[:, None] * p
    end = root + dc[:, None] * n
    return mid, end
