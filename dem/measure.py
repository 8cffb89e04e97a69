"""Bed measurements: porosity on a voxel grid (overlaps counted once), surface height."""
from __future__ import annotations

import numba as nb
import numpy as np
from numba import prange

from .kernels import JIT


@nb.njit(parallel=True, **JIT)
def _solid_voxels(s_pos, s_rad, lo, h, dims, order, cell_start, cell, cdims):
    """Count voxel centres of the grid (lo, h, dims) that lie inside at least one sphere.
    Spheres are binned in a coarse grid (cell, cdims) given by order / cell_start."""
    total = 0
    for ix in prange(dims[0]):
        x = lo[0] + (ix + 0.5) * h
        cx = min(max(int((x - lo[0]) / cell), 0), cdims[0] - 1)
        for iy in range(dims[1]):
            y = lo[1] + (iy + 0.5) * h
            cy = min(max(int((y - lo[1]) / cell), 0), cdims[1] - 1)
            for iz in range(dims[2]):
                z = lo[2] + (iz + 0.5) * h
                cz = min(max(int((z - lo[2]) / cell), 0), cdims[2] - 1)
                hit = False
                for ax in range(max(cx - 1, 0), min(cx + 2, cdims[0])):
                    if hit:
                        break
                    for ay in range(max(cy - 1, 0), min(cy + 2, cdims[1])):
                        if hit:
                            break
                        for az in range(max(cz - 1, 0), min(cz + 2, cdims[2])):
                            c = (ax * cdims[1] + ay) * cdims[2] + az
                            for m in range(cell_start[c], cell_start[c + 1]):
                                i = order[m]
                                dx = s_pos[i, 0] - x
                                dy = s_pos[i, 1] - y
                                dz = s_pos[i, 2] - z
                                if dx * dx + dy * dy + dz * dz <= s_rad[i] * s_rad[i]:
                                    hit = True
                                    break
                            if hit:
                                break
                if hit:
                    total += 1
    return total


def solid_fraction(s_pos, s_rad, lo, hi, voxel: float) -> float:
    """Volume fraction of the box [lo, hi] (3,) [m] inside the union of spheres, on a voxel grid."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dims = np.maximum(np.round((hi - lo) / voxel).astype(np.int64), 1)
    h = float(np.min((hi - lo) / dims))
    dims = np.maximum(np.floor((hi - lo) / h).astype(np.int64), 1)
    cell = max(2 * float(s_rad.max()), h)
    cdims = np.maximum(np.ceil((hi - lo) / cell).astype(np.int64), 1)
    idx = np.clip(((s_pos - lo) / cell).astype(np.int64), -1, cdims)
    inside = np.all((idx >= 0) & (idx < cdims), axis=1)
    # spheres outside the grid can still reach in: clamp them to the border cells
    idx = np.clip(idx, 0, cdims - 1)
    near = np.all((s_pos + s_rad[:, None] >= lo) & (s_pos - s_rad[:, None] <= hi), axis=1) | inside
    keep = np.flatnonzero(near)
    flat = (idx[keep, 0] * cdims[1] + idx[keep, 1]) * cdims[2] + idx[keep, 2]
    order = keep[np.argsort(flat, kind="stable")]
    cell_start = np.zeros(int(np.prod(cdims)) + 1, np.int64)
    np.add.at(cell_start, flat + 1, 1)
    cell_start = np.cumsum(cell_start)
    n = _solid_voxels(s_pos, s_rad, lo, h, dims, order, cell_start, cell, cdims)
    return n / float(np.prod(dims))


def bed_surface(s_pos, s_rad) -> float:
    """Height of the bed surface [m]: mean of the highest sphere tops over a 2-cm grid of columns."""
    top = s_pos[:, 2] + s_rad
    key = np.floor(s_pos[:, :2] / 0.02).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    highest = np.full(inv.max() + 1, -np.inf)
    np.maximum.at(highest, inv.ravel(), top)
    return float(highest.mean())
