"""Numba kernels of the voxel ball filling (shapes.filling): painting balls, gain histograms, greedy cover.

Grid convention (shapes.filling.SolidGrid): cell (i, j, k) has its centre at lo + ((i, j, k) + 0.5) h [mm];
the cells looked at for a ball (c, r) run from floor((c - r - lo) / h - 0.5) to ceil((c + r - lo) / h - 0.5)
on each axis, clipped to the grid. solid: (nx, ny, nz) bool; count: (nx, ny, nz) int16, how many placed
balls cover each cell (0 = uncovered). All kernels are compiled once and cached on disk (cache=True) and
release the GIL.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np


# Distances between cell centres are h sqrt(n), so a distance over a bin of h / 4 is often an exact
# integer, which rounding noise in h (its last bits differ between BLAS kernels) puts on either side:
# bins are taken with a tolerance far below the nearest non-integer value (1 / (2 m) for bin m).
BIN_TOL = 1e-7


@nb.njit(cache=True, nogil=True)
def _bin_floor(x):
    return int(math.floor(x + BIN_TOL))


@nb.njit(cache=True, nogil=True)
def _bin_ceil(x):
    return int(math.ceil(x - BIN_TOL))


@nb.njit(cache=True, nogil=True)
def _span(lo, h, n, c, r):
    """First and one-past-last cell index along one axis of the box around [c - r, c + r]."""
    a = max(int(math.floor((c - r - lo) / h - 0.5)), 0)
    b = min(int(math.ceil((c + r - lo) / h - 0.5)) + 1, n)
    return a, b


@nb.njit(cache=True, nogil=True)
def _zspan(lo, h, k0, k1, c, r, g2):
    """Cells [a, b) of one z-row, within [k0, k1), that can lie within r of c given the squared
    in-plane distance g2 (a little wider than the exact range; callers still test every cell)."""
    rest = r * r * (1.0 + 1e-9) - g2
    if rest < 0.0:
        return k0, k0
    s = math.sqrt(rest)
    a = max(int(math.floor((c - s - lo) / h - 0.5)), k0)
    b = min(int(math.floor((c + s - lo) / h - 0.5)) + 2, k1)
    return a, b


@nb.njit(cache=True, nogil=True)
def paint(count, lo, h, c, r, delta):
    """count += delta on every cell whose centre is within r [mm] of c (3,) [mm]."""
    nx, ny, nz = count.shape
    i0, i1 = _span(lo[0], h, nx, c[0], r)
    j0, j1 = _span(lo[1], h, ny, c[1], r)
    k0, k1 = _span(lo[2], h, nz, c[2], r)
    for i in range(i0, i1):
        gx = lo[0] + (i + 0.5) * h - c[0]
        for j in range(j0, j1):
            gy = lo[1] + (j + 0.5) * h - c[1]
            a, b = _zspan(lo[2], h, k0, k1, c[2], r, gx * gx + gy * gy)
            for k in range(a, b):
                gz = lo[2] + (k + 0.5) * h - c[2]
                if math.sqrt(gx * gx + gy * gy + gz * gz) <= r:
                    count[i, j, k] += delta


@nb.njit(cache=True, nogil=True)
def union_mask(shape, lo, h, centres, radii):
    """(nx, ny, nz) bool: cells whose centre lies in at least one ball (centres (S, 3), radii (S,) [mm])."""
    count = np.zeros((shape[0], shape[1], shape[2]), np.int32)
    for s in range(len(radii)):
        paint(count, lo, h, centres[s], radii[s], 1)
    return count > 0


@nb.njit(cache=True, nogil=True)
def radial_gain(solid, count, lo, h, c, r_box, r_own, r_hi, step):
    """Net gain of a ball at c against its radius: cumulative sum over distance bins of step [mm] of
    +1 (solid) / -1 (outside) for the cells within r_hi that no other ball covers (count minus this
    ball's own cover, the cells within r_own, is 0). Returns (int(r_hi / step) + 2,) float64; entry k
    is the gain of radius (k + 1) step."""
    nx, ny, nz = solid.shape
    nb_ = int(r_hi / step) + 2
    hist = np.zeros(nb_, np.float64)
    i0, i1 = _span(lo[0], h, nx, c[0], r_box)
    j0, j1 = _span(lo[1], h, ny, c[1], r_box)
    k0, k1 = _span(lo[2], h, nz, c[2], r_box)
    for i in range(i0, i1):
        gx = lo[0] + (i + 0.5) * h - c[0]
        for j in range(j0, j1):
            gy = lo[1] + (j + 0.5) * h - c[1]
            a, b = _zspan(lo[2], h, k0, k1, c[2], r_hi, gx * gx + gy * gy)
            for k in range(a, b):
                gz = lo[2] + (k + 0.5) * h - c[2]
                d = math.sqrt(gx * gx + gy * gy + gz * gz)
                if d > r_hi:
                    continue
                others = count[i, j, k] - (1 if d <= r_own else 0)
                if others == 0:
                    hist[_bin_floor(d / step)] += 1.0 if solid[i, j, k] else -1.0
    for b in range(1, nb_):
        hist[b] += hist[b - 1]
    return hist


@nb.njit(cache=True, nogil=True)
def best_candidate(solid, count, lo, h, pts, r0, box_lo, box_hi, step, ids, memo, placed_c, placed_r, n_placed):
    """The best new ball among candidate centres pts (K, 3) [mm] with inscribed radii r0 (K,) [mm]:
    radius from 0.5 to 1.6 x r0 (+ 2 h), within the solid's box [box_lo, box_hi] [mm], maximising the
    net gain (uncovered solid cells - uncovered outside cells). Returns (gain, index, radius [mm]);
    index -1 when no candidate has a valid radius range. Ties keep the earlier candidate.

    Incremental: memo (M, 3) float64 holds, per candidate id (ids (K,) int), its best (gain, radius,
    number of balls placed when it was computed; -1 = never); it is reused unless one of the balls
    placed since (placed_c (P, 3), placed_r (P,) [mm], the first n_placed valid) reaches within the
    candidate's largest radius, since only those change its uncovered cells. count must only grow."""
    best_gain = -np.inf
    best_k = -1
    best_r = 0.0
    for q in range(len(r0)):
        c = pts[q]
        cap = np.inf
        for a in range(3):
            cap = min(cap, c[a] - box_lo[a], box_hi[a] - c[a])
        cap = max(cap, 0.5 * h)
        r_hi = min(1.6 * r0[q] + 2 * h, max(cap, r0[q]))
        m = ids[q]
        fresh = memo[m, 2] >= 0
        if fresh:
            for t in range(int(memo[m, 2]), n_placed):
                dx = c[0] - placed_c[t, 0]
                dy = c[1] - placed_c[t, 1]
                dz = c[2] - placed_c[t, 2]
                if math.sqrt(dx * dx + dy * dy + dz * dz) <= r_hi + placed_r[t] + 2 * h:
                    fresh = False
                    break
        if not fresh:
            gain = radial_gain(solid, count, lo, h, c, r_hi, -1.0, r_hi, step)
            lo_bin = _bin_ceil(min(0.5 * r0[q], r_hi) / step)
            hi_bin = _bin_floor(r_hi / step)
            memo[m, 2] = n_placed
            if hi_bin < lo_bin:
                memo[m, 1] = -1.0
            else:
                j = lo_bin
                for b in range(lo_bin + 1, hi_bin + 1):
                    if gain[b] > gain[j]:
                        j = b
                memo[m, 0] = gain[j]
                memo[m, 1] = (j + 1) * step - 1e-9
        if memo[m, 1] < 0:
            continue
        if best_k < 0 or memo[m, 0] > best_gain:
            best_gain = memo[m, 0]
            best_k = q
            best_r = memo[m, 1]
    return best_gain, best_k, best_r


@nb.njit(cache=True, nogil=True)
def refine_pass(solid, count, lo, h, centres, radii, order, r_cap, step):
    """One pass of radius refinement, balls in `order`: each radius moves within
    [max(0.5 h, r - max(2 h, 0.3 r)), min(r + max(2 h, 0.3 r), r_cap)] to the value that maximises
    (solid - outside) cells covered by it alone; count and radii (S,) [mm] are updated in place.
    Returns the number of radii changed."""
    changed = 0
    for i in order:
        c = centres[i]
        r = radii[i]
        grow = max(2 * h, 0.3 * r)
        r_hi = min(r + grow, r_cap[i])
        r_lo = max(0.5 * h, r - grow)
        gain = radial_gain(solid, count, lo, h, c, max(r_hi, r), r, r_hi, step)
        b0 = _bin_ceil(r_lo / step)
        b1 = _bin_floor(r_hi / step)
        if b1 < b0:
            continue
        best = b0
        for b in range(b0 + 1, b1 + 1):
            if gain[b] > gain[best]:
                best = b
        r_new = min(max((best + 1) * step - 1e-9, r_lo), r_hi)
        if abs(r_new - r) > 1e-12:
            paint(count, lo, h, c, r, -1)
            paint(count, lo, h, c, r_new, 1)
            radii[i] = r_new
            changed += 1
    return changed


@nb.njit(cache=True, nogil=True)
def _cover_gain(solid, count, lo, h, c, r, mark):
    """Solid uncovered cells with |centre - c|^2 <= r^2; with mark, every cell of the ball gets count 1."""
    nx, ny, nz = solid.shape
    i0, i1 = _span(lo[0], h, nx, c[0], r)
    j0, j1 = _span(lo[1], h, ny, c[1], r)
    k0, k1 = _span(lo[2], h, nz, c[2], r)
    rr = r * r
    n = 0
    for i in range(i0, i1):
        gx = lo[0] + (i + 0.5) * h - c[0]
        for j in range(j0, j1):
            gy = lo[1] + (j + 0.5) * h - c[1]
            a, b = _zspan(lo[2], h, k0, k1, c[2], r, gx * gx + gy * gy)
            for k in range(a, b):
                gz = lo[2] + (k + 0.5) * h - c[2]
                if gx * gx + gy * gy + gz * gz <= rr:
                    if solid[i, j, k] and count[i, j, k] == 0:
                        n += 1
                    if mark:
                        count[i, j, k] = 1
    return n


@nb.njit(cache=True, nogil=True)
def greedy_cover(solid, count, lo, h, pts, rr, cells, by_depth, placed_c, placed_r, n_have, max_spheres, target,
                 n_covered, n_probe):
    """Greedy inscribed-ball cover: repeatedly add, among the n_probe deepest uncovered cells (by_depth:
    indices into pts (N, 3) [mm] / rr (N,) [mm] / cells (N, 3) sorted by decreasing depth, ties by
    index), the ball covering most uncovered solid cells (ties: the deeper), until max_spheres balls or
    target covered cells. placed_c (max_spheres, 3) / placed_r (max_spheres,) [mm] hold the n_have balls
    already placed and receive the new ones; count is updated. A probe's gain is reused until a ball
    placed since reaches within its radius. Returns the chosen indices into pts."""
    chosen = np.empty(max(max_spheres - n_have, 0), np.int64)
    memo_gain = np.zeros(len(rr), np.int64)
    memo_at = np.full(len(rr), -1, np.int64)
    n_new = 0
    start = 0
    probe = np.empty(n_probe, np.int64)
    while n_have + n_new < max_spheres and n_covered < target:
        while start < len(by_depth):
            q = by_depth[start]
            if count[cells[q, 0], cells[q, 1], cells[q, 2]] == 0:
                break
            start += 1
        m = 0
        pos = start
        while pos < len(by_depth) and m < n_probe:
            q = by_depth[pos]
            if count[cells[q, 0], cells[q, 1], cells[q, 2]] == 0:
                probe[m] = q
                m += 1
            pos += 1
        if m == 0:
            break
        n_placed = n_have + n_new
        best, best_gain = -1, -1
        for t in range(m):
            q = probe[t]
            c = pts[q]
            fresh = memo_at[q] >= 0
            if fresh:
                for u in range(memo_at[q], n_placed):
                    dx = c[0] - placed_c[u, 0]
                    dy = c[1] - placed_c[u, 1]
                    dz = c[2] - placed_c[u, 2]
                    if math.sqrt(dx * dx + dy * dy + dz * dz) <= rr[q] + placed_r[u] + 2 * h:
                        fresh = False
                        break
            if not fresh:
                memo_gain[q] = _cover_gain(solid, count, lo, h, c, rr[q], False)
                memo_at[q] = n_placed
            if memo_gain[q] > best_gain:
                best, best_gain = q, memo_gain[q]
        n_covered += _cover_gain(solid, count, lo, h, pts[best], rr[best], True)
        placed_c[n_placed] = pts[best]
        placed_r[n_placed] = rr[best]
        chosen[n_new] = best
        n_new += 1
    return chosen[:n_new]


@nb.njit(cache=True, nogil=True)
def add_cover_ball(solid, count, lo, h, c, r):
    """Mark the ball (c (3,), r) [mm] covered; returns the solid cells it newly covers."""
    return _cover_gain(solid, count, lo, h, c, r, True)


@nb.njit(cache=True, nogil=True)
def _lower_envelope(f, n, out, v, z):
    """1-D squared distance transform (Felzenszwalb & Huttenlocher): out[q] = min_p (q - p)^2 + f[p]."""
    k = 0
    v[0] = 0
    z[0] = -np.inf
    z[1] = np.inf
    for q in range(1, n):
        p = v[k]
        s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * q - 2.0 * p)
        while s <= z[k]:  # stops at k = 0, z[0] = -inf (f is finite)
            k -= 1
            p = v[k]
            s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * q - 2.0 * p)
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = np.inf
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        p = v[k]
        out[q] = (q - p) * (q - p) + f[p]


@nb.njit(cache=True, nogil=True)
def edt(solid):
    """Exact Euclidean distance [cells] from every solid cell to the nearest non-solid cell, 0 outside
    (as scipy.ndimage.distance_transform_edt). solid: (nx, ny, nz) bool whose z-rows each contain a
    non-solid cell (the reconstruction grid has an empty margin). Returns (nx, ny, nz) float64."""
    nx, ny, nz = solid.shape
    d2 = np.empty((nx, ny, nz), np.float64)
    big = float(nz + 1) ** 2
    for i in range(nx):  # z: distance to the nearest empty cell along the row, two sweeps
        for j in range(ny):
            last = -1
            for k in range(nz):
                if not solid[i, j, k]:
                    last = k
                    d2[i, j, k] = 0.0
                else:
                    d2[i, j, k] = big if last < 0 else float(k - last) ** 2
            last = -1
            for k in range(nz - 1, -1, -1):
                if not solid[i, j, k]:
                    last = k
                elif last >= 0:
                    d2[i, j, k] = min(d2[i, j, k], float(last - k) ** 2)
    m = max(nx, ny)
    f = np.empty(m, np.float64)
    out = np.empty(m, np.float64)
    v = np.empty(m, np.int64)
    z = np.empty(m + 1, np.float64)
    for i in range(nx):  # y
        for k in range(nz):
            for j in range(ny):
                f[j] = d2[i, j, k]
            _lower_envelope(f, ny, out, v, z)
            for j in range(ny):
                d2[i, j, k] = out[j]
    for j in range(ny):  # x
        for k in range(nz):
            for i in range(nx):
                f[i] = d2[i, j, k]
            _lower_envelope(f, nx, out, v, z)
            for i in range(nx):
                d2[i, j, k] = out[i]
    return np.sqrt(d2)
