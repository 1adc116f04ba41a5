"""
Human body model: 24 cylindrical links between canonical joints and their sample points.

The paper (Sec. II-A) models the body as a 17-DOF mechanism of 24 cylindrical links and updates
the occupancy map with sample points p_m^n on each link (eq. 1). Here a link is a cylinder of a
given radius whose axis joins two canonical (K4ABT) joints of the current frame, so the
transform T_n^0 of the paper is implied by the joint positions.

The 24 links: 4 along the trunk and head (abdomen, chest, neck, head), 6 per arm (clavicle,
shoulder, upper arm, forearm, hand, fingers) and 4 per leg (hip, thigh, shank, foot). An end
joint may name fallbacks used when a profile lacks it (Kinect v2 has no clavicles, so its
shoulder link starts at spine_chest; OpenNI has no wrists, so its forearm ends at the hand).
A link whose ends are missing yields NaN sample points, which are never counted.

A joint the ingestor dropped in one frame (NaN, low confidence, too short a bone, too fast;
see :func:`hacoll_ros.core.human.skeleton.assess_skeleton`) is a NaN row like a joint the profile
lacks, so exactly the same rule applies: the links with that joint as an end are skipped,
unless the end has a fallback joint that is usable (a dropped wrist: the hand link is
skipped, the forearm runs from the elbow to the hand). The link ends are
:data:`hacoll_ros.core.human.skeleton.LINK_ENDS` (the ingestor's ``no_links`` rule uses them too).

Sample points of a link, for ``n_s`` axial stations evenly spaced from one joint to the other:
the axis point and, for each of ``radial_layers`` rings (radius r k / radial_layers, k = 1..),
``max(min_ring_points, ceil(2 pi rho points_per_metre))`` points evenly spaced on the ring.
``n_s = max(2, ceil(nominal_length * points_per_metre) + 1)`` so P is fixed per model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from hacoll_ros.core.config import load_yaml_mapping
from hacoll_ros.core.errors import ConfigError, SkeletonError
from hacoll_ros.core.human.skeleton import JOINT_INDEX, LINK_ENDS, NUM_JOINTS


@dataclass(frozen=True)
class Link:
    """
    One cylindrical link of the body model.

    Parameters
    ----------
    name
        Link name (a key of ``radii`` in the config).
    joint_a, joint_b
        Canonical indices of the axis end joints.
    radius
        Cylinder radius, metres.
    fallback_a, fallback_b
        Canonical joints tried in order when ``joint_a`` / ``joint_b`` is missing.
    nominal_length
        Typical adult link length, metres; sets the number of axial samples.

    """

    name: str
    joint_a: int
    joint_b: int
    radius: float
    fallback_a: tuple[int, ...] = ()
    fallback_b: tuple[int, ...] = ()
    nominal_length: float = 0.2


# name, default radius (m), nominal length (m); the link ends are core.human.skeleton.LINK_ENDS
_LINK_GEOMETRY: Mapping[str, tuple[float, float]] = {
    'abdomen': (0.12, 0.20), 'chest': (0.13, 0.20), 'neck': (0.05, 0.15), 'head': (0.10, 0.15),
    **{k: v for side in ('left', 'right') for k, v in (
        (f'clavicle_{side}', (0.05, 0.05)), (f'shoulder_{side}', (0.05, 0.15)),
        (f'upper_arm_{side}', (0.045, 0.30)), (f'forearm_{side}', (0.04, 0.25)),
        (f'hand_{side}', (0.04, 0.08)), (f'fingers_{side}', (0.03, 0.08)),
        (f'hip_{side}', (0.08, 0.10)), (f'thigh_{side}', (0.07, 0.42)),
        (f'shank_{side}', (0.05, 0.42)), (f'foot_{side}', (0.04, 0.15)),
    )},
}
# name, joint a (+ fallbacks), joint b (+ fallbacks), default radius (m), nominal length (m)
_LINK_TABLE: tuple[tuple[str, tuple[str, ...], tuple[str, ...], float, float], ...] = tuple(
    (name, ends_a, ends_b) + _LINK_GEOMETRY[name] for name, ends_a, ends_b in LINK_ENDS)

#: Link names in model order.
LINK_NAMES: tuple[str, ...] = tuple(row[0] for row in _LINK_TABLE)
#: Default radius of each link, metres.
DEFAULT_RADII: Mapping[str, float] = {row[0]: row[3] for row in _LINK_TABLE}
#: Nominal length of each link, metres (for the number of axial samples).
DEFAULT_LENGTHS: Mapping[str, float] = {row[0]: row[4] for row in _LINK_TABLE}


def default_body_model_path() -> Path:
    """Path of the bundled ``config/body_model.yaml``."""
    from hacoll_ros.core.config import default_config_dir
    return default_config_dir() / 'body_model.yaml'


@dataclass(frozen=True)
class BodyModelOptions:
    """
    Options of :class:`BodyModel`.

    Parameters
    ----------
    points_per_metre
        Sampling density along link axes and around rings, points per metre (> 0).
    radii
        Radius per link name, metres; links not named keep :data:`DEFAULT_RADII`.
    radial_layers
        Number of rings per axial station (1 = the surface only).
    min_ring_points
        Fewest points on a ring.
    lengths
        Nominal length per link name, metres; defaults :data:`DEFAULT_LENGTHS`.

    """

    points_per_metre: float = 40.0
    radii: Mapping[str, float] = field(default_factory=dict)
    radial_layers: int = 1
    min_ring_points: int = 6
    lengths: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ppm = float(self.points_per_metre)
        if not (np.isfinite(ppm) and 0 < ppm <= 1000):
            raise ConfigError(f'points_per_metre must be in (0, 1000], got {ppm}')
        object.__setattr__(self, 'points_per_metre', ppm)
        for what, given, default in (('radii', self.radii, DEFAULT_RADII),
                                     ('lengths', self.lengths, DEFAULT_LENGTHS)):
            if not isinstance(given, Mapping):
                raise ConfigError(f'body model {what} must map link names to metres')
            unknown = sorted(set(given) - set(LINK_NAMES))
            if unknown:
                raise ConfigError(f'body model {what}: unknown links {unknown}; '
                                  f'links are {list(LINK_NAMES)}')
            merged = dict(default)
            for k, v in given.items():
                try:
                    val = float(v)
                except (TypeError, ValueError):
                    raise ConfigError(f'body model {what}[{k}] must be a number') from None
                if not (np.isfinite(val) and 0 < val <= 2.0):
                    raise ConfigError(f'body model {what}[{k}] must be in (0, 2] m, got {v}')
                merged[k] = val
            object.__setattr__(self, what, merged)
        layers, ring = int(self.radial_layers), int(self.min_ring_points)
        if not 1 <= layers <= 20:
            raise ConfigError(f'radial_layers must be in 1..20, got {self.radial_layers}')
        if not 3 <= ring <= 360:
            raise ConfigError(f'min_ring_points must be in 3..360, got {self.min_ring_points}')
        object.__setattr__(self, 'radial_layers', layers)
        object.__setattr__(self, 'min_ring_points', ring)


def _link_samples(radius: float, length: float, opts: BodyModelOptions) -> np.ndarray:
    """Per-point coefficients (t, c, s) of one link: p = a + t (b - a) + c u + s v."""
    ppm = opts.points_per_metre
    n_s = max(2, int(math.ceil(length * ppm - 1e-9)) + 1)
    ring: list[tuple[float, float]] = [(0.0, 0.0)]
    for k in range(1, opts.radial_layers + 1):
        rho = radius * k / opts.radial_layers
        n_r = max(opts.min_ring_points, int(math.ceil(2 * math.pi * rho * ppm - 1e-9)))
        ang = 2 * math.pi * np.arange(n_r) / n_r
        ring.extend(zip(rho * np.cos(ang), rho * np.sin(ang)))
    ring_arr = np.asarray(ring)
    t = np.linspace(0.0, 1.0, n_s)
    coef = np.empty((n_s, len(ring_arr), 3))
    coef[..., 0] = t[:, None]
    coef[..., 1:] = ring_arr[None, :, :]
    return coef.reshape(-1, 3)


class BodyModel:
    """The 24-link cylinder body model (see the module docstring)."""

    def __init__(self, options: BodyModelOptions | None = None) -> None:
        self.options = options or BodyModelOptions()
        links = []
        for name, ja, jb, _, _ in _LINK_TABLE:
            links.append(Link(name, JOINT_INDEX[ja[0]], JOINT_INDEX[jb[0]],
                              float(self.options.radii[name]),
                              tuple(JOINT_INDEX[j] for j in ja[1:]),
                              tuple(JOINT_INDEX[j] for j in jb[1:]),
                              float(self.options.lengths[name])))
        self.links: tuple[Link, ...] = tuple(links)
        self._coef = [_link_samples(ln.radius, ln.nominal_length, self.options)
                      for ln in self.links]
        sizes = [len(c) for c in self._coef]
        self._slices = []
        start = 0
        for s in sizes:
            self._slices.append(slice(start, start + s))
            start += s
        self.num_points = start
        #: (P,) link index of every sample point.
        self.point_link = np.repeat(np.arange(len(self.links)), sizes)
        self.radii = np.array([ln.radius for ln in self.links])
        # the joint of every axis end (the links' a ends, then their b ends) to take first,
        # then each fallback in turn (-1: none left), (1 + fallbacks, 2 L)
        ends = [(ln.joint_a,) + ln.fallback_a for ln in self.links] + \
            [(ln.joint_b,) + ln.fallback_b for ln in self.links]
        depth = max(len(e) for e in ends)
        self._end_joints = np.array([[e[k] if k < len(e) else -1 for e in ends]
                                     for k in range(depth)], dtype=np.intp)

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> 'BodyModel':
        """Build from ``{points_per_metre, radial_layers, min_ring_points, radii, lengths}``."""
        cfg = dict(cfg or {})
        if 'body_model' in cfg:
            cfg = dict(cfg['body_model'] or {})
        known = {'points_per_metre', 'radial_layers', 'min_ring_points', 'radii', 'lengths'}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigError(f'unknown body model keys {unknown}')
        return cls(BodyModelOptions(**{k: v for k, v in cfg.items() if v is not None}))

    @classmethod
    def load(cls, path: str | Path | None = None) -> 'BodyModel':
        """Load a body model YAML; ``None`` loads the bundled ``config/body_model.yaml``."""
        path = Path(path) if path else default_body_model_path()
        return cls.from_config(load_yaml_mapping(path, 'body model'))

    @classmethod
    def default(cls) -> 'BodyModel':
        """Build the built-in model (the values of the bundled ``config/body_model.yaml``)."""
        return cls()

    @property
    def num_links(self) -> int:
        """Return the number of links (24)."""
        return len(self.links)

    # -- geometry -------------------------------------------------------------------------
    @staticmethod
    def _check(skeletons: np.ndarray) -> np.ndarray:
        skel = np.asarray(skeletons, dtype=float)
        if skel.ndim == 2:
            skel = skel[None]
        if skel.ndim != 3 or skel.shape[1:] != (NUM_JOINTS, 3):
            raise SkeletonError(f'skeletons must be (F, {NUM_JOINTS}, 3), got {skel.shape}')
        return skel

    def cylinders(self, skeletons: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Link axes of each frame for exact rasterization.

        Parameters
        ----------
        skeletons
            Canonical skeletons, metres, shape (F, 32, 3) (or (32, 3)).

        Returns
        -------
        a, b
            Axis end points, metres, shape (F, L, 3); NaN for links whose ends are missing.
        radius
            Link radii, metres, shape (L,).

        """
        skel = self._check(skeletons)
        L = len(self.links)
        # each end's joint, replaced row-wise by its first present fallback
        ends = skel[:, self._end_joints[0]]                                   # (F, 2 L, 3)
        for joints in self._end_joints[1:]:
            missing = np.isnan(ends).any(axis=2) & (joints >= 0)[None]
            if not missing.any():
                break
            f, e = np.nonzero(missing)
            ends[f, e] = skel[f, joints[e]]
        a = np.ascontiguousarray(ends[:, :L])
        b = np.ascontiguousarray(ends[:, L:])
        bad = np.isnan(a).any(-1) | np.isnan(b).any(-1)
        a[bad] = np.nan
        b[bad] = np.nan
        return a, b, self.radii.copy()

    @property
    def link_coefficients(self) -> tuple[np.ndarray, ...]:
        """Per link, the (P_l, 3) coefficients (t, c, s): p = a + t (b - a) + c u + s v."""
        return tuple(self._coef)

    @property
    def link_slices(self) -> tuple[slice, ...]:
        """Per link, its slice of the P sample points."""
        return tuple(self._slices)

    def axis_frames(self, skeletons: np.ndarray, offset: np.ndarray | None = None,
                    scale: float = 1.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Axis start a, axis vector d = b - a and unit normals u, v of every link.

        Parameters
        ----------
        skeletons
            Canonical skeletons, metres, shape (F, 32, 3) (or (32, 3)).
        offset, scale
            Affine map ``(p - offset) * scale`` applied to positions (u, v scaled too).

        Returns
        -------
        a, d, u, v
            Each (F, L, 3); a and d are NaN for links with missing ends.

        """
        a, b, _ = self.cylinders(skeletons)
        if offset is not None:
            off = np.asarray(offset, dtype=float).reshape(3)
            a = a - off
            b = b - off
        if scale != 1.0:
            a = a * scale
            b = b * scale
        d = b - a
        norm = np.linalg.norm(d, axis=-1, keepdims=True)
        with np.errstate(invalid='ignore', divide='ignore'):
            axis = np.where(norm > 1e-12, d / norm, np.array([0.0, 0.0, 1.0]))
        # u: perpendicular to the axis, built from the least aligned coordinate axis
        helper = np.zeros_like(axis)
        k = np.argmin(np.abs(np.nan_to_num(axis)), axis=-1)
        np.put_along_axis(helper, k[..., None], 1.0, axis=-1)
        u = np.cross(axis, helper)
        u /= np.linalg.norm(u, axis=-1, keepdims=True)
        v = np.cross(axis, u)
        if scale != 1.0:
            u *= scale
            v *= scale
        return a, d, u, v

    def sample_points(self, skeletons: np.ndarray, offset: np.ndarray | None = None,
                      scale: float = 1.0) -> np.ndarray:
        """
        Sample points p_m^n on every link of every frame (the points of eq. 1).

        Parameters
        ----------
        skeletons
            Canonical skeletons, metres, shape (F, 32, 3) (or (32, 3)).
        offset, scale
            Optional affine map applied to the result, ``(p - offset) * scale`` (e.g. into
            voxel units); default the identity.

        Returns
        -------
        numpy.ndarray
            Shape (F, P, 3) with P = :attr:`num_points`; NaN for links with missing ends.

        """
        a, d, u, v = self.axis_frames(skeletons, offset, scale)
        F = a.shape[0]
        out = np.empty((F, self.num_points, 3))
        for n, sl in enumerate(self._slices):
            c = self._coef[n]
            blk = out[:, sl, :]
            np.multiply(c[None, :, 0:1], d[:, n, None, :], out=blk)
            blk += a[:, n, None, :]
            blk += c[None, :, 1:2] * u[:, n, None, :]
            blk += c[None, :, 2:3] * v[:, n, None, :]
        return out
