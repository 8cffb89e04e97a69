"""Overlap-aware mass properties of a union of spheres, integrated on a voxel grid.

The volume of a clump of overlapping spheres is not the sum of the sphere volumes; here every voxel
centre inside at least one sphere counts once.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np


@dataclass(frozen=True)
class MassProperties:
    """volume [m3], mass [kg], com (3,) [m], inertia (3,) principal moments [kg m2] ascending,
    axes (3, 3) columns = principal axes in the input frame."""

    volume: float
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    axes: np.ndarray


@nb.njit(cache=True, nogil=True)
def _voxel_moments(centers, radii, lo, h, shape, out):
    """Accumulate [V, Sx, Sy, Sz, Sxx, Syy, Szz, Sxy, Sxz, Syz] of the union of spheres into out (10,).

    centers: (S, 3) [m]; radii: (S,) [m]; lo: (3,) grid corner [m]; h: voxel edge [m]; shape: (3,) cells.
    """
    nx, ny, nz = shape[0], shape[1], shape[2]
    inside = np.zeros(nx * ny * nz, dtype=np.bool_)
    for s in range(centers.shape[0]):
        cx, cy, cz, r = centers[s, 0], centers[s, 1], centers[s, 2], radii[s]
        r2 = r * r
        i0 = max(int((cx - r - lo[0]) / h) - 1, 0)
        i1 = min(int((cx + r - lo[0]) / h) + 1, nx - 1)
        j0 = max(int((cy - r - lo[1]) / h) - 1, 0)
        j1 = min(int((cy + r - lo[1]) / h) + 1, ny - 1)
        k0 = max(int((cz - r - lo[2]) / h) - 1, 0)
        k1 = min(int((cz + r - lo[2]) / h) + 1, nz - 1)
        for i in range(i0, i1 + 1):
            dx = lo[0] + (i + 0.5) * h - cx
            for j in range(j0, j1 + 1):
                dy = lo[1] + (j + 0.5) * h - cy
                rest = r2 - dx * dx - dy * dy
                if rest < 0.0:
                    continue
                base = (i * ny + j) * nz
                for k in range(k0, k1 + 1):
                    dz = lo[2] + (k + 0.5) * h - cz
                    if dz * dz <= rest:
                        inside[base + k] = True
    dv = h * h * h
    for i in range(nx):
        x = lo[0] + (i + 0.5) * h
        for j in range(ny):
            y = lo[1] + (j + 0.5) * h
            base = (i * ny + j) * nz
            for k in range(nz):
                if inside[base + k]:
                    z = lo[2] + (k + 0.5) * h
                    out[0] += dv
                    out[1] += x * dv
                    out[2] += y * dv
                    out[3] += z * dv
                    out[4] += x * x * dv
                    out[5] += y * y * dv
                    out[6] += z * z * dv
                    out[7] += x * y * dv
                    out[8] += x * z * dv
                    out[9] += y * z * dv


def mass_properties(centers, radii, density: float = 2777.0, cells_on_short_side: int = 40,
                    overlap: bool = True) -> MassProperties:
    """Mass properties of a clump.

    centers: (S, 3) [m]; radii: (S,) [m]; density [kg/m3].
    overlap=True integrates the union on a voxel grid with ``cells_on_short_side`` cells along the
    bounding box's shortest side (about 0.1 % at 40). overlap=False sums the spheres as if disjoint
    (sphere volumes plus parallel-axis inertia), which is what YADE's plain ``appendClumped`` does.
    """
    centers = np.ascontiguousarray(centers, dtype=np.float64).reshape(-1, 3)
    radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
    if len(radii) == 0 or np.any(~np.isfinite(radii)) or np.any(radii <= 0):
        raise ValueError("mass_properties needs at least one sphere and positive finite radii")
    if overlap and len(radii) > 1:
        lo = (centers - radii[:, None]).min(axis=0)
        hi = (centers + radii[:, None]).max(axis=0)
        h = float((hi - lo).min()) / cells_on_short_side
        shape = np.ceil((hi - lo) / h).astype(np.int64) + 1
        m = np.zeros(10)
        _voxel_moments(centers, radii, lo, h, shape, m)
        vol = m[0]
        com = m[1:4] / vol
        sxx, syy, szz = m[4] - vol * com[0] ** 2, m[5] - vol * com[1] ** 2, m[6] - vol * com[2] ** 2
        sxy = m[7] - vol * com[0] * com[1]
        sxz = m[8] - vol * com[0] * com[2]
        syz = m[9] - vol * com[1] * com[2]
        tensor = density * np.array([[syy + szz, -sxy, -sxz],
                                     [-sxy, sxx + szz, -syz],
                                     [-sxz, -syz, sxx + syy]])
    else:
        vols = 4.0 / 3.0 * np.pi * radii ** 3
        vol = float(vols.sum())
        com = (vols[:, None] * centers).sum(axis=0) / vol
        d = centers - com
        tensor = np.zeros((3, 3))
        for v, r, di in zip(vols, radii, d):
            mi = density * v
            tensor += mi * (0.4 * r * r * np.eye(3) + (di @ di) * np.eye(3) - np.outer(di, di))
    moments, axes = np.linalg.eigh(tensor)
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1.0
    return MassProperties(volume=float(vol), mass=float(vol * density), com=np.asarray(com, float),
                          inertia=moments, axes=axes)
