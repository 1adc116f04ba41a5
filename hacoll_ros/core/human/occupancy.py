"""
Human occupancy map H (the paper's eq. 1), accumulated from body sample points.

Two counting modes:

- ``points`` (eq. 1 exactly): every sample point p_m^n of every link increments the voxel
  m(p) it falls in, so a voxel can gain several counts from one frame.
- ``voxels_once``: the links are rasterized exactly - a voxel belongs to a link when its centre
  lies within the link radius of the link's axis segment (a capsule: the cylinder with
  hemispherical end caps) - and each voxel gains at most 1 per frame, whatever the number of
  links covering it.

Points (or covered voxel centres) outside the grid are counted in ``dropped`` and never clipped
into the border. NaN sample points (links whose joints a profile lacks) are not points: they are
neither added nor dropped.

Where the skeleton joints themselves fall is kept beside H (:class:`JointCoverage`): how many
finite joints of the accumulated frames lie inside / outside the grid and their extent. When
most lie outside (more than :data:`OFF_GRID_WARN_SHARE`: a camera extrinsic that puts the
person elsewhere) the map is nearly empty for a reason no count shows; ``hacoll build-map``
warns (an error with ``--strict``) and ``occupancy_mapper`` reports it (``~/stats``
``joints``, a ``/diagnostics`` WARN), both naming the share and the joints' extent against the
grid's.

Counts are int64 and saturate at :data:`COUNT_MAX` (2^63 - 1) instead of wrapping: increments
beyond it are counted in :attr:`OccupancyMap.saturated_increments` and logged. (The UINT32
``count`` field of the ``/human/occupancy`` cloud is narrower; ``occupancy_mapper`` clips to it
and counts the clipped voxels.)
"""

from __future__ import annotations

import logging

import numpy as np

from hacoll_ros.core.errors import ConfigError, GridError
from hacoll_ros.core.grid import VoxelGrid

_LOG = logging.getLogger(__name__)

MODES = ('points', 'voxels_once')

#: Frames processed per batch (bounds the memory of the vectorized update).
BATCH_FRAMES = 128

#: Largest count a voxel holds; increments beyond it are counted, not wrapped.
COUNT_MAX = int(np.iinfo(np.int64).max)

#: Share of the skeleton joints outside the grid above which a capture is "off the grid".
OFF_GRID_WARN_SHARE = 0.5


def _box(lo: np.ndarray, hi: np.ndarray) -> str:
    return ', '.join(f'{ax} [{a:.2f}, {b:.2f}]' for ax, a, b in zip('xyz', lo, hi))


class JointCoverage:
    """
    Finite skeleton joints inside / outside a grid, and their extent (metres, grid frame).

    Parameters
    ----------
    grid
        The grid the joints are compared with.

    """

    def __init__(self, grid: VoxelGrid) -> None:
        self.grid = grid
        self.reset()

    def reset(self) -> None:
        """Forget every joint."""
        self.inside = 0
        self.outside = 0
        self.lower = np.full(3, np.inf)
        self.upper = np.full(3, -np.inf)

    def add(self, joints: np.ndarray) -> None:
        """Count the finite joints of ``joints`` (..., 3), metres; NaN joints are skipped."""
        pts = np.asarray(joints, dtype=float).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if not pts.size:
            return
        _, inside = self.grid.flat_index(pts)
        n_in = int(np.count_nonzero(inside))
        self.inside += n_in
        self.outside += int(pts.shape[0]) - n_in
        self.lower = np.minimum(self.lower, pts.min(axis=0))
        self.upper = np.maximum(self.upper, pts.max(axis=0))

    def merge(self, other: 'JointCoverage') -> None:
        """Add the joints counted by ``other`` (same grid)."""
        self.inside += other.inside
        self.outside += other.outside
        self.lower = np.minimum(self.lower, other.lower)
        self.upper = np.maximum(self.upper, other.upper)

    def copy(self) -> 'JointCoverage':
        """Independent copy."""
        out = JointCoverage(self.grid)
        out.merge(self)
        return out

    @property
    def total(self) -> int:
        """Finite joints counted."""
        return self.inside + self.outside

    @property
    def share_outside(self) -> float:
        """Share of the counted joints outside the grid (0 when none was counted)."""
        return self.outside / self.total if self.total else 0.0

    @property
    def off_grid(self) -> bool:
        """Tell whether more than :data:`OFF_GRID_WARN_SHARE` of the joints are outside."""
        return self.share_outside > OFF_GRID_WARN_SHARE

    def extent(self) -> str:
        """Return the joints' bounding box as text ('none' before the first joint)."""
        return _box(self.lower, self.upper) if self.total else 'none'

    def grid_extent(self) -> str:
        """Return the grid's box as text."""
        return _box(self.grid.origin, self.grid.upper)

    def message(self) -> str:
        """Say how many joints fell outside, and where they were against the grid."""
        return (f'{self.share_outside:.1%} of the skeleton joints ({self.outside} of '
                f'{self.total}) are outside the grid: the joints span {self.extent()} m, the '
                f'grid {self.grid_extent()} m ({self.grid.frame!r}); check the camera '
                'extrinsic of the scene')

    def stats(self) -> dict:
        """Counters for ``~/stats`` and ``/diagnostics``."""
        return {'inside': self.inside, 'outside': self.outside,
                'outside_share': round(self.share_outside, 4), 'extent': self.extent(),
                'grid': self.grid_extent()}


class OccupancyMap:
    """
    Integer occupancy counts H[i, j, k] on a voxel grid.

    Parameters
    ----------
    grid
        Geometry of the map.
    counts
        Initial counts, shape ``grid.shape``, non-negative integers; default zeros.
    frames, dropped
        Initial values of the frame and dropped-point counters.

    """

    def __init__(self, grid: VoxelGrid, counts: np.ndarray | None = None, frames: int = 0,
                 dropped: int = 0) -> None:
        self.grid = grid
        if counts is None:
            self._H = np.zeros(grid.shape, dtype=np.int64)
        else:
            arr = grid.check_array(counts, 'occupancy counts')
            if arr.dtype.kind not in 'iub':
                if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
                    raise GridError('occupancy counts must be integers')
            if arr.dtype.kind == 'f' and np.any(arr > COUNT_MAX):
                raise GridError('occupancy counts must be <= 2^63 - 1')
            if arr.dtype.kind == 'u' and arr.size and int(arr.max()) > COUNT_MAX:
                raise GridError('occupancy counts must be <= 2^63 - 1')
            arr = arr.astype(np.int64)
            if np.any(arr < 0):
                raise GridError('occupancy counts must be >= 0')
            self._H = np.ascontiguousarray(arr)
        self._flat = self._H.reshape(-1)
        self._frames = int(frames)
        self._dropped = int(dropped)
        self._skipped = 0
        self._saturated = 0
        self._bound = self.max_count    # upper bound of the largest count (saturation check)
        self._revision = 0
        #: Where the joints of the frames added by :meth:`add_skeletons` fell.
        self.joints = JointCoverage(grid)

    # -- state ----------------------------------------------------------------------------
    @property
    def counts(self) -> np.ndarray:
        """H as a read-only int64 view, shape ``grid.shape``."""
        view = self._H.view()
        view.setflags(write=False)
        return view

    @property
    def max_count(self) -> int:
        """Largest count, the maxH of eq. (2)."""
        return int(self._H.max()) if self._H.size else 0

    @property
    def total(self) -> int:
        """Sum of all counts (increments so far; exact also beyond the int64 range)."""
        if self._bound <= COUNT_MAX // max(1, self._H.size):
            return int(self._H.sum())
        return int(self._H.sum(dtype=object))

    @property
    def frames(self) -> int:
        """Skeleton frames accumulated."""
        return self._frames

    @property
    def dropped(self) -> int:
        """Points (or covered voxels) that fell outside the grid."""
        return self._dropped

    @property
    def skipped_nonfinite(self) -> int:
        """Non-finite points passed to :meth:`add_points` (not counted anywhere else)."""
        return self._skipped

    @property
    def saturated_increments(self) -> int:
        """Increments not made because their voxel already held :data:`COUNT_MAX`."""
        return self._saturated

    @property
    def revision(self) -> int:
        """Increases whenever the counts change (for "recompute only when changed")."""
        return self._revision

    def reset(self) -> None:
        """Set every count and counter to zero."""
        self._H[...] = 0
        self._frames = 0
        self._dropped = 0
        self._skipped = 0
        self._saturated = 0
        self._bound = 0
        self.joints.reset()
        self._revision += 1

    def copy(self) -> 'OccupancyMap':
        """Independent copy."""
        out = OccupancyMap(self.grid, self._H.copy(), self._frames, self._dropped)
        out._skipped = self._skipped
        out._saturated = self._saturated
        out.joints = self.joints.copy()
        return out

    def merge(self, other: 'OccupancyMap') -> None:
        """Add the counts and counters of a map with the same geometry."""
        self.grid.require_same(other.grid)
        if self._bound + other._bound > COUNT_MAX:
            self._add_saturating(other._H.reshape(-1))
        else:
            self._H += other._H
            self._bound += other._bound
        self._saturated += other._saturated
        self._frames += other.frames
        self._dropped += other.dropped
        self._skipped += other.skipped_nonfinite
        self.joints.merge(other.joints)
        self._revision += 1

    # -- updates --------------------------------------------------------------------------
    def _add_saturating(self, add: np.ndarray) -> None:
        """``H += add`` (flat, non-negative) with every voxel clipped at COUNT_MAX, counted."""
        room = COUNT_MAX - self._flat
        over = add > room
        lost = int((add[over] - room[over]).sum(dtype=object)) if over.any() else 0
        np.add(self._flat, np.minimum(add, room), out=self._flat)
        self._bound = self.max_count
        if lost:
            self._saturated += lost
            _LOG.warning('%d occupancy increment(s) beyond the count limit 2^63 - 1 were not '
                         'made (%d in total)', lost, self._saturated)

    def _add_flat(self, flat: np.ndarray) -> None:
        if not flat.size:
            return
        if self._bound + flat.size > COUNT_MAX:   # only near the limit: exact clipping
            self._add_saturating(np.bincount(flat, minlength=self._flat.size))
            self._revision += 1
            return
        self._bound += int(flat.size)
        if 8 * flat.size >= self._flat.size:
            self._flat += np.bincount(flat, minlength=self._flat.size)
        else:   # few increments on a large grid: count by sorting, not a full-size bincount
            idx = np.sort(flat)
            start = np.flatnonzero(np.concatenate(([True], idx[1:] != idx[:-1])))
            counts = np.diff(np.append(start, idx.size))
            self._flat[idx[start]] += counts
        self._revision += 1

    def add_points(self, points: np.ndarray) -> tuple[int, int]:
        """
        Eq. (1): increment the voxel of every point.

        Parameters
        ----------
        points
            Points in the grid frame, metres, shape (..., 3).

        Returns
        -------
        added, dropped
            Points counted, and finite points outside the grid (not counted). Non-finite
            points are in neither number (see :attr:`skipped_nonfinite`).

        """
        pts = np.asarray(points, dtype=float)
        if pts.shape[-1:] != (3,):
            raise GridError(f'points must have shape (..., 3), got {pts.shape}')
        pts = pts.reshape(-1, 3)
        finite = np.all(np.isfinite(pts), axis=1)
        flat, inside = self.grid.flat_index(pts)
        added = int(inside.sum())
        dropped = int(finite.sum()) - added
        self._skipped += int((~finite).sum())
        self._add_flat(flat[inside])
        self._dropped += dropped
        return added, dropped

    def add_skeletons(self, skeletons: np.ndarray, body_model, mode: str = 'points'
                      ) -> tuple[int, int]:
        """
        Accumulate canonical skeleton frames through a body model.

        Parameters
        ----------
        skeletons
            Canonical skeletons in the grid frame, metres, shape (F, 32, 3) or (32, 3).
        body_model
            A :class:`hacoll_ros.core.human.body_model.BodyModel`.
        mode
            ``points`` (eq. 1) or ``voxels_once`` (see the module docstring).

        Returns
        -------
        added, dropped
            Increments made and points (voxels for ``voxels_once``) outside the grid.

        """
        if mode not in MODES:
            raise ConfigError(f'occupancy mode must be one of {MODES}, got {mode!r}')
        skel = np.asarray(skeletons, dtype=float)
        if skel.ndim == 2:
            skel = skel[None]
        if skel.ndim != 3 or skel.shape[1:] != (32, 3):
            raise GridError(f'skeletons must be (F, 32, 3), got {skel.shape}')
        self.joints.add(skel)
        added = dropped = 0
        for start in range(0, skel.shape[0], BATCH_FRAMES):
            batch = skel[start:start + BATCH_FRAMES]
            if mode == 'points':
                a, d = self._add_points_batch(batch, body_model)
            else:
                a, d = self._add_voxels_once_batch(batch, body_model)
            added += a
            dropped += d
        self._frames += skel.shape[0]
        self._dropped += dropped
        return added, dropped

    def _add_points_batch(self, skel: np.ndarray, body_model) -> tuple[int, int]:
        g = self.grid
        shape = np.asarray(g.shape, dtype=float)
        strides = np.array([g.shape[1] * g.shape[2], g.shape[2], 1], dtype=float)
        # link frames in voxel units: floor of a point's coordinates is its voxel m(p)
        scale = 1.0 / g.resolution
        a, d, u, v = body_model.axis_frames(skel, offset=g.origin, scale=scale)
        flats: list[np.ndarray] = []
        dropped = 0
        for n, coef in enumerate(body_model.link_coefficients):
            ok = ~np.isnan(a[:, n, 0]) & ~np.isnan(d[:, n, 0])
            if not ok.any():
                continue
            # a link whose bounding box lies inside the grid needs no per-point bound check
            r = float(np.max(np.abs(coef[:, 1:]))) * scale + 1e-6
            lo = np.minimum(a[:, n], a[:, n] + d[:, n]) - r
            hi = np.maximum(a[:, n], a[:, n] + d[:, n]) + r
            safe = ok & np.all(lo >= 0, axis=1) & np.all(hi < shape - 1e-9, axis=1)
            risky = ok & ~safe
            c4 = np.concatenate([np.ones((coef.shape[0], 1)), coef], axis=1)   # (P_l, 4)
            for sel, check in ((safe, False), (risky, True)):
                if not sel.any():
                    continue
                M = np.stack([a[sel, n], d[sel, n], u[sel, n], v[sel, n]], axis=0)  # (4, m, 3)
                # one small matrix product per coordinate: contiguous (P_l, m) arrays
                X, Y, Z = (np.floor(c4 @ M[:, :, k]) for k in range(3))
                if check:
                    inside = ((X >= 0) & (X < shape[0]) & (Y >= 0) & (Y < shape[1])
                              & (Z >= 0) & (Z < shape[2]))
                    n_in = int(np.count_nonzero(inside))
                    dropped += inside.size - n_in
                    if n_in < inside.size:
                        X, Y, Z = X[inside], Y[inside], Z[inside]
                X *= strides[0]
                Y *= strides[1]
                X += Y
                X += Z
                flats.append(X.astype(np.intp).ravel())
        flat = np.concatenate(flats) if flats else np.zeros(0, dtype=np.intp)
        self._add_flat(flat)
        return int(flat.size), dropped

    def _add_voxels_once_batch(self, skel: np.ndarray, body_model) -> tuple[int, int]:
        keys, outside_keys = rasterize_capsules(self.grid, *body_model.cylinders(skel))
        flat = keys % self.grid.size
        self._add_flat(flat)
        return int(flat.size), int(outside_keys)


_OUT_BIAS = 1 << 15            # outside voxels are keyed in a (2^16)^3 virtual grid


def rasterize_capsules(grid: VoxelGrid, a: np.ndarray, b: np.ndarray, radius: np.ndarray
                       ) -> tuple[np.ndarray, int]:
    """
    Voxels whose centre lies within ``radius`` of segment a-b, each once per frame.

    Long segments are split into pieces no longer than ``max(2 r, 4)`` voxels so that the
    candidate box of each piece stays small; duplicates are removed per frame. The squared
    distance of a candidate centre c to a piece p + t s (t in [0, 1]) is computed as
    ``|w|^2 - 2 t (w.s) + t^2 |s|^2`` with ``w = c - p`` and t clamped, using two small
    matrix products per batch of pieces.

    Parameters
    ----------
    grid
        The voxel grid.
    a, b
        Segment ends, metres, shape (F, L, 3); rows with NaN are skipped.
    radius
        Radius per link, metres, shape (L,).

    Returns
    -------
    keys
        Sorted unique ``frame * grid.size + flat_index`` of the covered voxels inside the grid.
    outside
        Number of distinct (frame, voxel) pairs covered but outside the grid (voxels more than
        2^15 voxels away from the grid are merged at that distance).

    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    L = a.shape[1]
    res = grid.resolution
    shape = np.asarray(grid.shape, dtype=np.int64)
    strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)
    keys_in: list[np.ndarray] = []
    keys_out: list[np.ndarray] = []
    # voxel units: the centre of voxel i is at i + 0.5
    A = (a - grid.origin) / res
    B = (b - grid.origin) / res
    for n in range(L):
        r = float(radius[n]) / res
        ok = ~(np.isnan(A[:, n]).any(1) | np.isnan(B[:, n]).any(1))
        if not ok.any():
            continue
        fid = np.nonzero(ok)[0].astype(np.int64)
        An, Dn = A[ok, n], B[ok, n] - A[ok, n]
        piece = max(2.0 * r, 4.0)
        k = np.maximum(1, np.ceil(np.linalg.norm(Dn, axis=1) / piece)).astype(np.int64)
        row = np.repeat(np.arange(fid.size), k)
        j = np.arange(row.size) - np.repeat(np.cumsum(k) - k, k)
        step = Dn[row] / k[row, None]                         # piece axis s (R, 3)
        pa = An[row] + j[:, None] * step                      # piece start p (R, 3)
        pf = fid[row]
        lo = np.floor(np.minimum(pa, pa + step) - r - 0.5).astype(np.int64)
        hi = np.ceil(np.maximum(pa, pa + step) + r - 0.5).astype(np.int64)
        span = (hi - lo + 1).max(axis=0)
        offs = np.stack(np.meshgrid(*[np.arange(sp) for sp in span], indexing='ij'),
                        axis=-1).reshape(-1, 3)
        offs_f = offs.astype(float)
        offs_sq = np.einsum('kj,kj->k', offs_f, offs_f)
        offs_flat = offs @ strides
        w0 = lo + 0.5 - pa                                    # w of offset (0, 0, 0)
        ss = np.einsum('ij,ij->i', step, step)
        group = max(1, int(400_000 // max(1, offs.shape[0])))
        for g0 in range(0, pa.shape[0], group):
            sl = slice(g0, g0 + group)
            w, s_, ss_ = w0[sl], step[sl], ss[sl, None]
            wd = (np.einsum('ij,ij->i', w, s_)[:, None] + s_ @ offs_f.T)        # (G, K)
            ww = (np.einsum('ij,ij->i', w, w)[:, None] + 2.0 * (w @ offs_f.T)
                  + offs_sq[None, :])
            t = np.divide(wd, ss_, out=np.zeros_like(wd), where=ss_ > 0)
            np.clip(t, 0.0, 1.0, out=t)
            dist2 = ww - t * (2.0 * wd - t * ss_)
            cover = dist2 <= r * r
            if not cover.any():
                continue
            lo_g = lo[sl]
            inside = np.ones(cover.shape, dtype=bool)
            for ax in range(3):
                coord = lo_g[:, ax, None] + np.arange(span[ax])[None, :]       # (G, span)
                ok_ax = (coord >= 0) & (coord < shape[ax])
                inside &= ok_ax[:, offs[:, ax]]
            f_ = np.broadcast_to(pf[sl, None], cover.shape)
            sel = cover & inside
            if sel.any():
                flat = (lo_g @ strides)[:, None] + offs_flat[None, :]
                keys_in.append(f_[sel] * grid.size + flat[sel])
            out = cover & ~inside
            if out.any():
                gi, ki = np.nonzero(out)
                ijk = np.clip(lo_g[gi] + offs[ki] + _OUT_BIAS, 0, 2 * _OUT_BIAS - 1)
                vkey = (ijk[:, 0] << 32) | (ijk[:, 1] << 16) | ijk[:, 2]
                keys_out.append((pf[sl][gi] << 48) | vkey)
    keys = _sorted_unique(keys_in)
    n_out = int(_sorted_unique(keys_out).size)
    return keys, n_out


def _sorted_unique(parts: list[np.ndarray]) -> np.ndarray:
    """Sorted distinct values of the concatenated int64 arrays (sort based: faster here)."""
    if not parts:
        return np.zeros(0, dtype=np.int64)
    keys = np.concatenate(parts)
    keys.sort()
    if keys.size:
        keep = np.empty(keys.size, dtype=bool)
        keep[0] = True
        np.not_equal(keys[1:], keys[:-1], out=keep[1:])
        keys = keys[keep]
    return keys
