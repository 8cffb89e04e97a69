"""Ball filling: the paper's equations (mode ``paper``) and a corrected fill (mode ``fitted``).

Both work in the assembly frame [mm]: x along the length, y along the width, z along the height, each
view centred on its bounding box (main = (x, z), left = (y, z), top = (x, y)).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from . import voxels
from .curves import circles_between, n_left_rule


@dataclass
class ViewGeometry:
    """One view's outline in centred view coordinates.

    outline: (N, 2) [mm] centred on its bounding box; size: (2,) [mm] extents (horizontal, vertical);
    x, y_up, y_down: (n,) measured edge curves [mm], centred; upper, lower: fitted polynomials of the
    uncentred edge curves (x from 0 at the left tip, y from 0 at the bottom).
    """

    outline: np.ndarray
    size: np.ndarray
    x: np.ndarray
    y_up: np.ndarray
    y_down: np.ndarray
    upper: object
    lower: object

    def fit_up(self, xc):
        """Fitted upper edge at centred x [mm] -> centred y [mm]."""
        return self.upper(xc + 0.5 * self.size[0]) - 0.5 * self.size[1]

    def fit_down(self, xc):
        return self.lower(xc + 0.5 * self.size[0]) - 0.5 * self.size[1]

    def edge_at(self, xc):
        """Measured (y_down, y_up) at centred x [mm] (linear interpolation, 0 thickness outside)."""
        lo = np.interp(xc, self.x, self.y_down, left=np.nan, right=np.nan)
        hi = np.interp(xc, self.x, self.y_up, left=np.nan, right=np.nan)
        return lo, hi


# ---------------------------------------------------------------- paper mode

def paper_fill(main: ViewGeometry, left: ViewGeometry, top: ViewGeometry, n_main: int,
               length: float, width: float):
    """Spheres by the published equations.

    Eqs. 2-3 on the main view give n_main circles at the centres of equal parts of the length; Eq. 6 gives
    n_left; the left-view circles (Eqs. 2-3) are copied to every main x (Fig. 7a); Eqs. 4-5 then set
    every sphere of a slice to the main-view radius and centre height at that x (Fig. 7b); the y positions
    are re-spread over the top-view width at that x in n_left equal parts (Fig. 7c).
    Returns centres (S, 3) [mm], radii (S,) [mm], and a dict of the 2-D circles of Fig. 6.
    """
    n_left = n_left_rule(n_main, length, width)
    Lm = main.size[0]
    xm = -0.5 * Lm + (np.arange(n_main) + 0.5) * Lm / n_main
    zc, rm = circles_between(xm, main.fit_up, main.fit_down)
    Wl = left.size[0]
    yl = -0.5 * Wl + (np.arange(n_left) + 0.5) * Wl / n_left
    zl, rl = circles_between(yl, left.fit_up, left.fit_down)
    y_hi, y_lo = top.fit_up(xm), top.fit_down(xm)
    centres, radii = [], []
    for i in range(n_main):
        for j in range(n_left):
            y = y_lo[i] + (j + 0.5) * (y_hi[i] - y_lo[i]) / n_left
            centres.append((xm[i], y, zc[i]))
            radii.append(rm[i])
    centres, radii = np.asarray(centres, float), np.asarray(radii, float)
    ok = radii > 1e-3 * max(length, 1e-9)
    circles = {"main": np.column_stack([xm, zc, rm]), "left": np.column_stack([yl, zl, rl]),
               "n_left": n_left}
    return centres[ok], radii[ok], circles


# ---------------------------------------------------------------- fitted mode

def _raster(outline: np.ndarray, lo, h: float, shape) -> np.ndarray:
    """Rasterise a closed polygon (N, 2) [mm] on a grid: cell (i, j) centre = lo + (i + 0.5, j + 0.5) h.

    Returns (shape[0], shape[1]) bool indexed [i along the first coordinate, j along the second].
    """
    shift = 8
    p = (outline - np.asarray(lo)[None, :]) / h - 0.5
    pts = np.round(p * (1 << shift)).astype(np.int32)
    img = np.zeros((shape[1], shape[0]), np.uint8)  # rows = second coordinate
    cv2.fillPoly(img, [pts.reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=shift)
    return img.T.astype(bool)


@dataclass
class SolidGrid:
    """Voxel reconstruction. solid: (nx, ny, nz) bool; lo: (3,) corner [mm]; h: cell [mm];
    hull: the three-view visual hull (nx, ny, nz) bool."""

    solid: np.ndarray
    hull: np.ndarray
    lo: np.ndarray
    h: float

    def centres(self, idx):
        """Cell centres (k, 3) [mm] of flat indices idx."""
        ijk = np.column_stack(np.unravel_index(idx, self.solid.shape))
        return self.lo[None, :] + (ijk + 0.5) * self.h


def reconstruct_solid(main: ViewGeometry, left: ViewGeometry, top: ViewGeometry,
                      target_cells: float = 4.0e5, min_cells_short: int = 24) -> SolidGrid:
    """The pebble as voxels: visual hull of the three outlines intersected with a section sweep.

    The section sweep takes the left-view outline (normalised to its box) as the cross-section at every x,
    stretched to the top-view width and main-view thickness at that x; it is exact for ellipsoids and
    superellipsoids and removes the visual hull's square shoulders (+12 % volume on an ellipsoid).
    """
    ext = np.array([max(main.size[0], top.size[0]), max(left.size[0], top.size[1]),
                    max(main.size[1], left.size[1])])
    h = min(float(np.cbrt(np.prod(ext) / target_cells)), float(ext.min()) / min_cells_short)
    shape = np.ceil(ext / h).astype(int) + 4
    lo = -0.5 * shape * h
    m_xz = _raster(main.outline, lo[[0, 2]], h, shape[[0, 2]])
    l_yz = _raster(left.outline, lo[[1, 2]], h, shape[[1, 2]])
    t_xy = _raster(top.outline, lo[[0, 1]], h, shape[[0, 1]])
    hull = m_xz[:, None, :] & l_yz[None, :, :] & t_xy[:, :, None]

    xs = lo[0] + (np.arange(shape[0]) + 0.5) * h
    ys = lo[1] + (np.arange(shape[1]) + 0.5) * h
    zs = lo[2] + (np.arange(shape[2]) + 0.5) * h
    y_lo, y_hi = top.edge_at(xs)
    z_lo, z_hi = main.edge_at(xs)
    nres = 256
    unit = (left.outline / left.size[None, :] + 0.5) * nres
    lmask = _raster(unit, (0.0, 0.0), 1.0, (nres, nres))
    valid = np.isfinite(y_lo) & np.isfinite(z_lo) & (y_hi > y_lo) & (z_hi > z_lo)
    with np.errstate(invalid="ignore", divide="ignore"):
        un = (ys[None, :] - y_lo[:, None]) / (y_hi - y_lo)[:, None]
        vn = (zs[None, :] - z_lo[:, None]) / (z_hi - z_lo)[:, None]
    iu = np.where(np.isfinite(un), np.floor(un * nres), -1).astype(int)
    iv = np.where(np.isfinite(vn), np.floor(vn * nres), -1).astype(int)
    okay_u = (iu >= 0) & (iu < nres) & valid[:, None]
    okay_v = (iv >= 0) & (iv < nres) & valid[:, None]
    sweep = lmask[np.clip(iu, 0, nres - 1)[:, :, None], np.clip(iv, 0, nres - 1)[:, None, :]]
    sweep &= okay_u[:, :, None] & okay_v[:, None, :]
    return SolidGrid(solid=hull & sweep, hull=hull, lo=lo, h=h)


SMALL_BUDGET = 40
"""Budgets up to this use the net-gain greedy (fitted_fill_small); larger ones the inscribed cover."""


def fitted_fill(grid: SolidGrid, max_spheres: int, coverage: float = 0.995, refine: bool = True):
    """Spheres for the voxel solid within a budget of max_spheres (exactly max_spheres unless the
    inscribed cover reaches `coverage` earlier). Small budgets (<= SMALL_BUDGET): fitted_fill_small;
    larger: fitted_fill_cover."""
    if max_spheres < 1:
        raise ValueError("max_spheres must be at least 1")
    if max_spheres <= SMALL_BUDGET:
        return fitted_fill_small(grid, max_spheres, refine=refine)
    return fitted_fill_cover(grid, max_spheres, coverage=coverage, refine=refine)


def _solid_box(grid: SolidGrid):
    """Bounding box (lo (3,), hi (3,)) [mm] of the solid's cells."""
    lo, hi = np.empty(3), np.empty(3)
    for ax in range(3):
        occ = np.flatnonzero(grid.solid.any(axis=tuple(a for a in range(3) if a != ax)))
        lo[ax] = grid.lo[ax] + occ[0] * grid.h
        hi[ax] = grid.lo[ax] + (occ[-1] + 1) * grid.h
    return lo, hi


def _inscribed(grid: SolidGrid):
    """Distance to the outside (Euclidean distance transform) and inscribed radius of every cell
    (EDT - h/2, at least h/2, 0 outside), both (nx, ny, nz) float64 [mm]."""
    solid = grid.solid
    if not solid.any():
        raise ValueError("empty reconstruction")
    if solid[:, :, 0].any() or solid[:, :, -1].any():  # no empty margin: every z-row must hold an empty cell
        edt = ndimage.distance_transform_edt(solid) * grid.h
    else:
        edt = voxels.edt(solid) * grid.h
    return edt, np.where(solid, np.maximum(edt - 0.5 * grid.h, 0.5 * grid.h), 0.0)


def _tip_cell(pts: np.ndarray, rr: np.ndarray, axis: int, sign: float, h: float) -> int:
    """Index of the cell whose inscribed sphere reaches furthest along sign x axis (pts (k, 3),
    rr (k,) [mm]; the first index among equal reaches). Many cells reach equally far (cell index plus
    the square root of an integer distance take equal values), so the reach is rounded to 1e-6 cells
    first: unrounded, the last bits of the cell size h, which differ between BLAS kernels (the
    outlines are rotated by a matrix product), chose among them and changed the whole fill."""
    reach = np.round((sign * pts[:, axis] + rr) / h * 1e6)
    return int(np.argmax(reach))


def score_union(grid: SolidGrid, centres: np.ndarray, radii: np.ndarray) -> float:
    """Voxel accuracy of a sphere union against the solid: mean IoU of the three axis projections
    minus 2 |volume error| minus half the summed |L/W/H error| (higher is better)."""
    solid = grid.solid
    union = voxels.union_mask(np.array(solid.shape), grid.lo, grid.h, np.ascontiguousarray(centres, float),
                              np.ascontiguousarray(radii, float))
    ious = []
    for ax in range(3):
        a, b = solid.any(axis=ax), union.any(axis=ax)
        ious.append(np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1))
    vs = max(np.count_nonzero(solid), 1)
    verr = abs(np.count_nonzero(union) - vs) / vs
    box_lo, box_hi = _solid_box(grid)
    ext_u = (centres + radii[:, None]).max(axis=0) - (centres - radii[:, None]).min(axis=0)
    return float(np.mean(ious) - 2.0 * verr - 0.5 * np.sum(np.abs(ext_u / (box_hi - box_lo) - 1)))


def fitted_fill_small(grid: SolidGrid, max_spheres: int, refine: bool = True, n_probe: int = 40):
    """Exactly max_spheres spheres minimising the voxel symmetric difference, for small budgets.

    With ~10 spheres inscribed spheres leave a third of the volume empty, so every sphere here may poke
    out of the solid: greedily, the candidate (centre on the medial surface of the uncovered solid, radius
    from 0.5 to 1.6 x its inscribed radius; candidates are the n_probe/2 deepest and n_probe drawn with
    weight r^3 from a fixed-seed generator, so the result is deterministic, within the solid's bounding
    box) that adds most (uncovered solid cells - new cells outside) is placed; then refine_radii. Tried
    with 0, 2 (+-x) and 6 (+-x, +-y, +-z) tip spheres placed first (the variants run on threads);
    the variant with the best score_union is kept, and finally all radii are scaled by the factor in
    [1, 1.2] with the best score_union (the scallops between few spheres otherwise leave the volume
    5-15 % short). Returns centres (S, 3) [mm], radii (S,) [mm], S = max_spheres.
    """
    solid = grid.solid
    h = grid.h
    edt, radius = _inscribed(grid)
    medial = np.zeros(solid.shape, bool)  # ridge cells: a local maximum of the EDT along some axis
    for ax in range(3):
        fwd, back = np.roll(edt, 1, axis=ax), np.roll(edt, -1, axis=ax)
        medial |= (edt >= fwd) & (edt >= back)
    medial &= solid
    inside = np.flatnonzero(solid.ravel())
    pts_all = grid.centres(inside)
    rr_all = radius.ravel()[inside]
    med_idx = np.flatnonzero(medial.ravel())
    med_pts = grid.centres(med_idx)
    med_r = radius.ravel()[med_idx]
    med_w = med_r ** 3
    med_order = np.argsort(-med_r, kind="stable")  # deepest first, ties by index
    box_lo, box_hi = _solid_box(grid)
    step = 0.25 * h
    lo = np.ascontiguousarray(grid.lo, float)

    def run(n_tips):
        rng = np.random.default_rng(0)
        count = np.zeros(solid.shape, np.int16)
        centres, radii = [], []
        memo = np.full((len(med_idx), 3), -1.0)  # per medial cell: best gain, radius, balls placed then
        placed_c, placed_r = np.zeros((max_spheres, 3)), np.zeros(max_spheres)

        def place(c, r):
            voxels.paint(count, lo, h, c, r, 1)
            placed_c[len(radii)], placed_r[len(radii)] = c, r
            centres.append(c)
            radii.append(r)

        tips = [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (2, 1.0), (2, -1.0)][:n_tips]
        for axis, sgn in tips:
            if len(radii) >= max_spheres:
                break
            k = _tip_cell(pts_all, rr_all, axis, sgn, h)
            place(pts_all[k], rr_all[k])
        flat = count.reshape(-1)
        while len(radii) < max_spheres:
            free = flat[med_idx] == 0
            cand = np.flatnonzero(free)
            if len(cand) == 0:
                cand, free = np.arange(len(med_idx)), np.ones(len(med_idx), bool)
            deep = med_order[free[med_order]][:n_probe // 2]
            w = med_w[cand]
            spread = rng.choice(cand, size=min(n_probe, len(cand)), replace=False, p=w / w.sum())
            cand = np.unique(np.concatenate([deep, spread]))
            _, q, r = voxels.best_candidate(solid, count, lo, h, med_pts[cand], med_r[cand], box_lo, box_hi,
                                            step, cand, memo, placed_c, placed_r, len(radii))
            if q < 0:
                break
            place(med_pts[cand[q]], r)
        centres, radii = np.asarray(centres, float), np.asarray(radii, float)
        if refine:
            radii = refine_radii(grid, centres, radii)
        return centres, radii

    variants = [n for n in (0, 2, 6) if not (n and n > max_spheres // 2)]
    with ThreadPoolExecutor(max_workers=len(variants)) as pool:  # the kernels release the GIL
        runs = list(pool.map(run, variants))
    best = None
    for c, r in runs:
        sc = score_union(grid, c, r)
        if best is None or sc > best[0]:
            best = (sc, c, r)
    # few spheres leave scallops between them: a common radius factor that trades some spill for volume
    _, c, r = best
    for f in (1.02, 1.04, 1.06, 1.08, 1.10, 1.13, 1.16, 1.20):
        sc = score_union(grid, c, r * f)
        if sc > best[0]:
            best = (sc, c, r * f)
    return best[1], best[2]


def fitted_fill_cover(grid: SolidGrid, max_spheres: int, coverage: float = 0.995, refine: bool = True):
    """Greedy inscribed-sphere cover of the voxel solid (large budgets).

    Radii are the distance to the outline (Euclidean distance transform, so every sphere lies inside the
    reconstruction). The six extreme spheres (tips along +-x, +-y, +-z: the inscribed sphere reaching
    furthest that way) are placed first, so length, width and height are kept; then the sphere that
    covers most not-yet-covered cells (among centres at the 24 deepest uncovered cells, ties by index) is
    added until `coverage` of the volume is covered or max_spheres are placed.
    Returns centres (S, 3) [mm], radii (S,) [mm].
    """
    solid = grid.solid
    h = grid.h
    _, radius = _inscribed(grid)
    inside = np.flatnonzero(solid.ravel())
    pts = grid.centres(inside)
    rr = radius.ravel()[inside]
    lo = np.ascontiguousarray(grid.lo, float)
    count = np.zeros(solid.shape, np.int16)
    n_cov = 0
    chosen = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            if len(chosen) >= max_spheres:
                break
            k = _tip_cell(pts, rr, axis, sign, h)
            n_cov += voxels.add_cover_ball(solid, count, lo, h, pts[k], rr[k])
            chosen.append(k)
    cells = np.column_stack(np.unravel_index(inside, solid.shape)).astype(np.int64)
    by_depth = np.argsort(-rr, kind="stable")
    placed_c, placed_r = np.zeros((max_spheres, 3)), np.zeros(max_spheres)
    placed_c[:len(chosen)], placed_r[:len(chosen)] = pts[chosen], rr[chosen]
    more = voxels.greedy_cover(solid, count, lo, h, pts, rr, cells, by_depth, placed_c, placed_r, len(chosen),
                               int(max_spheres), coverage * len(inside), n_cov, 24)
    idx = np.concatenate([np.asarray(chosen, np.int64), more])
    centres, radii = pts[idx], rr[idx]
    if refine:
        radii = refine_radii(grid, centres, radii)
    return centres, radii


def refine_radii(grid: SolidGrid, centres: np.ndarray, radii: np.ndarray, passes: int = 3) -> np.ndarray:
    """Grow or shrink each radius to minimise the voxel symmetric difference between union and solid.

    Inscribed spheres leave the thin rim and the scallops between spheres empty (-10 % volume on a flat
    ellipsoid even with 400 spheres); letting a sphere poke out where that fills more than it spills
    fixes most of it. Radii stay within the solid's bounding box, so length, width and height are kept.
    Each pass visits the spheres largest first. centres: (S, 3) [mm]; radii: (S,) [mm].
    Returns new radii (S,) [mm].
    """
    h = grid.h
    centres = np.ascontiguousarray(centres, float)
    radii = np.array(radii, float)
    lo = np.ascontiguousarray(grid.lo, float)
    box_lo, box_hi = _solid_box(grid)
    r_cap = np.maximum(np.min(np.minimum(centres - box_lo, box_hi - centres), axis=1), 0.5 * h)
    count = np.zeros(grid.solid.shape, np.int16)
    for c, r in zip(centres, radii):
        voxels.paint(count, lo, h, c, r, 1)
    for _ in range(passes):
        order = np.argsort(-radii, kind="stable")
        if not voxels.refine_pass(grid.solid, count, lo, h, centres, radii, order, r_cap, 0.25 * h):
            break
    return radii


# ---------------------------------------------------------------- accuracy

def projection_iou(outline: np.ndarray, circles: np.ndarray, cells: int = 600) -> float:
    """IoU of a union of circles (K, 3) [(u, v, r) mm] against a closed outline (N, 2) [mm]."""
    lo = np.minimum(outline.min(axis=0), (circles[:, :2] - circles[:, 2:3]).min(axis=0))
    hi = np.maximum(outline.max(axis=0), (circles[:, :2] + circles[:, 2:3]).max(axis=0))
    h = float((hi - lo).max()) / cells
    shape = np.ceil((hi - lo) / h).astype(int) + 2
    lo = lo - h
    a = _raster(outline, lo, h, shape)
    b = np.zeros((shape[1], shape[0]), np.uint8)
    shift = 6
    for u, v, r in circles:
        cx, cy = (u - lo[0]) / h - 0.5, (v - lo[1]) / h - 0.5
        cv2.circle(b, (int(round(cx * (1 << shift))), int(round(cy * (1 << shift)))),
                   int(round(r / h * (1 << shift))), 1, -1, lineType=cv2.LINE_8, shift=shift)
    b = b.T.astype(bool)
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0


def project_spheres(centres: np.ndarray, radii: np.ndarray, view: str) -> np.ndarray:
    """Circles (S, 3) [(u, v, r) mm] of spheres seen in a view (main=(x,z), left=(y,z), top=(x,y))."""
    hu, hv = {"main": (0, 2), "left": (1, 2), "top": (0, 1)}[view]
    return np.column_stack([centres[:, hu], centres[:, hv], radii])
