"""Bed measurements: porosity on a voxel grid (overlaps counted once), surface height."""
from __future__ import annotations

import numba as nb
import numpy as np

from .kernels import JIT


# voxel columns along x marked at a time: the scratch grid stays a few MB on the paper's bed
SLAB = 32


@nb.njit(**JIT)
def _solid_voxels(s_pos, s_rad, order, x_first, span, lo, h, dims, slab):
    """Count voxel centres of the grid (lo, h, dims) that lie inside at least one sphere.
    order: the spheres to mark, by ascending first voxel column x_first; span: the most columns a
    sphere reaches past its first; slab: (SLAB, dims[1], dims[2]) uint8 scratch. Slab by slab
    along x, each sphere marks the centres within it."""
    total = 0
    first = 0
    for s0 in range(0, dims[0], slab.shape[0]):
        s1 = min(s0 + slab.shape[0], dims[0]) - 1
        slab[:] = 0
        while first < order.shape[0] and x_first[order[first]] + span < s0:
            first += 1
        for m in range(first, order.shape[0]):
            i = order[m]
            if x_first[i] > s1:
                break
            px, py, pz, r = s_pos[i, 0], s_pos[i, 1], s_pos[i, 2], s_rad[i]
            # centres x = lo + (k + 0.5) h within r of p, with one voxel to spare for rounding
            x0 = max(x_first[i], s0)
            x1 = min(int(np.ceil((px + r - lo[0]) / h - 0.5)) + 1, s1)
            if x1 < x0:
                continue
            y0 = max(int(np.floor((py - r - lo[1]) / h - 0.5)) - 1, 0)
            y1 = min(int(np.ceil((py + r - lo[1]) / h - 0.5)) + 1, dims[1] - 1)
            z0 = max(int(np.floor((pz - r - lo[2]) / h - 0.5)) - 1, 0)
            z1 = min(int(np.ceil((pz + r - lo[2]) / h - 0.5)) + 1, dims[2] - 1)
            for ix in range(x0, x1 + 1):
                dx = px - (lo[0] + (ix + 0.5) * h)
                for iy in range(y0, y1 + 1):
                    dy = py - (lo[1] + (iy + 0.5) * h)
                    for iz in range(z0, z1 + 1):
                        dz = pz - (lo[2] + (iz + 0.5) * h)
                        if slab[ix - s0, iy, iz] == 0 and dx * dx + dy * dy + dz * dz <= r * r:
                            slab[ix - s0, iy, iz] = 1
                            total += 1
    return total


def solid_fraction(s_pos, s_rad, lo, hi, voxel: float) -> float:
    """Volume fraction of the box [lo, hi] (3,) [m] inside the union of spheres, on a voxel grid
    of voxel [m] (a centre counts as solid when it lies inside a sphere)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dims = np.maximum(np.round((hi - lo) / voxel).astype(np.int64), 1)
    h = float(np.min((hi - lo) / dims))
    dims = np.maximum(np.floor((hi - lo) / h).astype(np.int64), 1)
    near = np.flatnonzero(np.all((s_pos + s_rad[:, None] >= lo) & (s_pos - s_rad[:, None] <= hi), axis=1))
    x_first = np.zeros(len(s_rad), np.int64)
    x_first[near] = np.maximum(np.floor((s_pos[near, 0] - s_rad[near] - lo[0]) / h - 0.5).astype(np.int64) - 1, 0)
    order = near[np.argsort(x_first[near], kind="stable")]
    slab = np.empty((min(SLAB, int(dims[0])), int(dims[1]), int(dims[2])), np.uint8)
    span = int(np.ceil(2.0 * float(s_rad.max(initial=0.0)) / h)) + 3
    n = _solid_voxels(s_pos, s_rad, order, x_first, span, lo, h, dims, slab)
    return n / float(np.prod(dims))


def bed_surface(s_pos, s_rad) -> float:
    """Height of the bed surface [m]: mean of the highest sphere tops over a 2-cm grid of columns."""
    top = s_pos[:, 2] + s_rad
    key = np.floor(s_pos[:, :2] / 0.02).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    highest = np.full(inv.max() + 1, -np.inf)
    np.maximum.at(highest, inv.ravel(), top)
    return float(highest.mean())
