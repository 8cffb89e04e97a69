"""Verlet neighbour lists on a cell grid, with the shear history carried over between rebuilds.

Counting kernels fill preallocated arrays; the orchestrator in engine.py sizes them from the counts.
"""
import numba as nb
import numpy as np
from numba import prange

from .kernels import JIT, wall_gap


@nb.njit(**JIT)
def bin_points(pts, lo, cell, dims, cell_of, cell_start, cell_items):
    """Counting sort of points (N, 3) [m] into cells. cell_start: (ncells + 1,), cell_items: (N,)."""
    ncell = dims[0] * dims[1] * dims[2]
    cell_start[:] = 0
    for i in range(pts.shape[0]):
        ix = min(max(int((pts[i, 0] - lo[0]) / cell), 0), dims[0] - 1)
        iy = min(max(int((pts[i, 1] - lo[1]) / cell), 0), dims[1] - 1)
        iz = min(max(int((pts[i, 2] - lo[2]) / cell), 0), dims[2] - 1)
        c = (ix * dims[1] + iy) * dims[2] + iz
        cell_of[i] = c
        cell_start[c + 1] += 1
    for c in range(ncell):
        cell_start[c + 1] += cell_start[c]
    for c in range(ncell):
        cell_items[cell_start[c]:cell_start[c + 1]] = -1
    for i in range(pts.shape[0]):
        c = cell_of[i]
        k = cell_start[c]
        while cell_items[k] != -1:
            k += 1
        cell_items[k] = i


@nb.njit(parallel=True, **JIT)
def clump_bounds(c_pos, c_sph_start, s_pos, s_rad, c_bound):
    """Bounding radius [m] of each clump about its centre c_pos: max |s_pos - c_pos| + s_rad."""
    for c in prange(c_pos.shape[0]):
        R = 0.0
        for i in range(c_sph_start[c], c_sph_start[c + 1]):
            d = np.sqrt((s_pos[i, 0] - c_pos[c, 0]) ** 2 + (s_pos[i, 1] - c_pos[c, 1]) ** 2
                        + (s_pos[i, 2] - c_pos[c, 2]) ** 2) + s_rad[i]
            if d > R:
                R = d
        c_bound[c] = R


@nb.njit(parallel=True, **JIT)
def clump_pair_counts(c_pos, c_bound, skin, dims, cell_of, cell_start, cell_items, counts, out_b,
                      out_start, fill):
    """Broad phase: count (fill=False) or write (fill=True) the clumps b > a whose bounding spheres
    come within skin of clump a's (|x_a - x_b| < R_a + R_b + skin). Written segments sorted by b.
    A sphere pair within skin always belongs to such a clump pair."""
    for a in prange(c_pos.shape[0]):
        c = cell_of[a]
        iz = c % dims[2]
        iy = (c // dims[2]) % dims[1]
        ix = c // (dims[1] * dims[2])
        n = 0
        base = out_start[a] if fill else 0
        for ax in range(max(ix - 1, 0), min(ix + 2, dims[0])):
            for ay in range(max(iy - 1, 0), min(iy + 2, dims[1])):
                for az in range(max(iz - 1, 0), min(iz + 2, dims[2])):
                    cc = (ax * dims[1] + ay) * dims[2] + az
                    for m in range(cell_start[cc], cell_start[cc + 1]):
                        b = cell_items[m]
                        if b <= a:
                            continue
                        dx = c_pos[b, 0] - c_pos[a, 0]
                        dy = c_pos[b, 1] - c_pos[a, 1]
                        dz = c_pos[b, 2] - c_pos[a, 2]
                        # the margin keeps rounding from dropping a pair exactly at reach
                        reach = (c_bound[a] + c_bound[b] + skin) * (1.0 + 1e-9)
                        if dx * dx + dy * dy + dz * dz < reach * reach:
                            if fill:
                                p = base + n
                                while p > base and out_b[p - 1] > b:
                                    out_b[p] = out_b[p - 1]
                                    p -= 1
                                out_b[p] = b
                            n += 1
        counts[a] = n


@nb.njit(parallel=True, **JIT)
def pair_counts(s_pos, s_rad, s_owner, c_pos, c_bound, c_sph_start, cp_start, cp_b, skin, counts,
                out_j, out_start):
    """Narrow phase: write into out_j from out_start[i] (room for every sphere of the clumps paired
    with i's clump) the candidate partners j > i of each sphere i, the spheres of those clumps
    (cp_start, cp_b) whose gap to i is below skin, and their number into counts[i]. Spheres are
    numbered clump by clump, so the segments come out sorted by j."""
    for i in prange(s_pos.shape[0]):
        a = s_owner[i]
        xi, yi, zi, ri = s_pos[i, 0], s_pos[i, 1], s_pos[i, 2], s_rad[i]
        n = 0
        base = out_start[i]
        for m in range(cp_start[a], cp_start[a + 1]):
            b = cp_b[m]
            dx = c_pos[b, 0] - xi
            dy = c_pos[b, 1] - yi
            dz = c_pos[b, 2] - zi
            reach = (ri + c_bound[b] + skin) * (1.0 + 1e-9)
            if dx * dx + dy * dy + dz * dz >= reach * reach:
                continue
            for j in range(c_sph_start[b], c_sph_start[b + 1]):
                dx = s_pos[j, 0] - xi
                dy = s_pos[j, 1] - yi
                dz = s_pos[j, 2] - zi
                reach = ri + s_rad[j] + skin
                if dx * dx + dy * dy + dz * dz < reach * reach:
                    out_j[base + n] = j
                    n += 1
        counts[i] = n


@nb.njit(parallel=True, **JIT)
def wall_counts(s_pos, s_rad, skin, w_center, w_normal, w_u, w_v, w_half, counts, out_w, out_start,
                fill):
    """Count or write the walls within skin of each sphere (ascending wall index)."""
    for i in prange(s_pos.shape[0]):
        n = 0
        for w in range(w_center.shape[0]):
            d, nx, ny, nz, valid = wall_gap(s_pos[i, 0], s_pos[i, 1], s_pos[i, 2], w, w_center,
                                            w_normal, w_u, w_v, w_half)
            if valid and d < s_rad[i] + skin and d > -s_rad[i]:
                if fill:
                    out_w[out_start[i] + n] = w
                n += 1
        counts[i] = n


@nb.njit(parallel=True, **JIT)
def carry_shear(new_start, new_j, new_shear, old_start, old_j, old_shear):
    """Copy the shear spring of every pair present in the old list into the new list (else zero).
    Both lists are sorted by partner within each sphere's segment, as every list here is, so the
    two segments are walked side by side."""
    for i in prange(new_start.shape[0] - 1):
        m, o1 = old_start[i], old_start[i + 1]
        for k in range(new_start[i], new_start[i + 1]):
            j = new_j[k]
            while m < o1 and old_j[m] < j:
                m += 1
            if m < o1 and old_j[m] == j:
                new_shear[k, 0] = old_shear[m, 0]
                new_shear[k, 1] = old_shear[m, 1]
                new_shear[k, 2] = old_shear[m, 2]
            else:
                new_shear[k, 0] = 0.0
                new_shear[k, 1] = 0.0
                new_shear[k, 2] = 0.0


@nb.njit(parallel=True, **JIT)
def compact_segments(src, src_start, dst_start, dst):
    """dst[dst_start[i]:dst_start[i + 1]] = the first as many entries of src from src_start[i]."""
    for i in prange(dst_start.shape[0] - 1):
        o = src_start[i]
        for k in range(dst_start[i], dst_start[i + 1]):
            dst[k] = src[o + k - dst_start[i]]


@nb.njit(parallel=True, **JIT)
def mark_rows(shear, force, roll, on):
    """on[k] = 1 where row k of shear, force or roll (each (P, 3)) is non-zero, else 0."""
    for k in prange(on.shape[0]):
        set_ = False
        for a in range(3):
            if shear[k, a] != 0.0 or force[k, a] != 0.0 or roll[k, a] != 0.0:
                set_ = True
        on[k] = 1 if set_ else 0


@nb.njit(**JIT)
def reverse_index(pp_start, pp_j, rv_start, rv_pair, fill):
    """For each sphere j, the pair indices k where it is the higher sphere, ascending in k.
    fill: (S,) int64 scratch."""
    n = rv_start.shape[0] - 1
    rv_start[:] = 0
    for k in range(pp_j.shape[0]):
        rv_start[pp_j[k] + 1] += 1
    for j in range(n):
        rv_start[j + 1] += rv_start[j]
    fill[:] = 0
    for i in range(n):
        for k in range(pp_start[i], pp_start[i + 1]):
            j = pp_j[k]
            rv_pair[rv_start[j] + fill[j]] = k
            fill[j] += 1


@nb.njit(parallel=True, **JIT)
def clump_entries(c_sph_start, pp_start, rv_start, rv_pair, pw_start, ce_start, ce):
    """Each clump's contact entries in the fixed summation order (per sphere: its own pairs, the
    pairs where it is the higher sphere, its wall pairs), encoded in ce: k >= 0 pair k (+),
    -k - 1 pair k (-), P + k wall pair k, with P pairs. ce_start: (C + 1,) from the counts."""
    P = pp_start[-1]
    for c in prange(c_sph_start.shape[0] - 1):
        m = ce_start[c]
        for i in range(c_sph_start[c], c_sph_start[c + 1]):
            for k in range(pp_start[i], pp_start[i + 1]):
                ce[m] = k
                m += 1
            for r in range(rv_start[i], rv_start[i + 1]):
                ce[m] = -rv_pair[r] - 1
                m += 1
            for k in range(pw_start[i], pw_start[i + 1]):
                ce[m] = P + k
                m += 1
