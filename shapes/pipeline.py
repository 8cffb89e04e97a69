"""Three photos (or three silhouettes) of a pebble -> clump template plus an accuracy report.

    photos --segment--> outlines [px] --align, scale--> outlines [mm] --edge curves, Eq. 1 fits-->
    --ball filling (paper | fitted)--> spheres [mm] --ClumpTemplate.from_spheres--> template [m]

Every import measures its own accuracy: clump length/width/height, per-view IoU of the clump's projection
against the photo outline, clump volume against the three-view volume estimate, and the sphere count.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .curves import edge_curves, fit_view, n_left_rule, EdgeFit
from .errors import InputError
from .filling import (ViewGeometry, paper_fill, reconstruct_solid, fitted_fill, projection_iou,
                      project_spheres)
from .perspective import apply_homography, marker_perspective
from .photo_io import read_photo
from .silhouette import align_contour, segment
from .template import ClumpTemplate

VIEWS = ("main", "left", "top")
MODES = ("paper", "fitted")
DEFAULT_MODE = "fitted"
DEFAULT_N_MAIN = 5
AGREEMENT_LIMIT = 0.10
SHARED = (("length", "main", 0, "top", 0), ("height", "main", 1, "left", 1), ("width", "left", 0, "top", 1))
"""(dimension, view a, axis in a, view b, axis in b): the dimensions two views both show."""


@dataclass(frozen=True)
class Scale:
    """Exactly one of: mm_per_px of the original photos; marker_mm, the side of a square marker in each
    photo; dims_mm (L, W, H) caliper dimensions."""

    mm_per_px: float | None = None
    marker_mm: float | None = None
    dims_mm: tuple | None = None

    def validate(self) -> "Scale":
        given = [k for k in ("mm_per_px", "marker_mm", "dims_mm") if getattr(self, k) is not None]
        if not given:
            raise InputError("missing scale: give one of --mm-per-px X, --marker-mm S (square marker side) "
                             "or --dims-mm L,W,H (caliper dimensions)")
        if len(given) > 1:
            raise InputError(f"give only one scale, not {' and '.join(given)}")
        if self.mm_per_px is not None and not (np.isfinite(self.mm_per_px) and self.mm_per_px > 0):
            raise InputError(f"--mm-per-px must be a positive number, got {self.mm_per_px}")
        if self.marker_mm is not None and not (np.isfinite(self.marker_mm) and self.marker_mm > 0):
            raise InputError(f"--marker-mm must be a positive number, got {self.marker_mm}")
        if self.dims_mm is not None:
            d = np.asarray(self.dims_mm, float)
            if d.shape != (3,) or not np.all(np.isfinite(d)) or np.any(d <= 0):
                raise InputError(f"--dims-mm needs three positive numbers L,W,H, got {self.dims_mm}")
        return self


@dataclass
class View:
    """One view's outline before scaling.

    outline_px: (N, 2) [px] aligned (major axis horizontal, up positive, bbox corner at 0);
    reduction: working-pixel size / original-pixel size; affine: (2, 3) image px -> aligned px;
    marker_side_px: side of the square marker [working px] or None; image: working photo or None.
    homography: None, or (3, 3) image px -> rectified px, the marker's plane seen square-on (then
    outline_px, affine, angle_deg and marker_side_px are in rectified px, and `plain` holds the photo's
    own: a View without homography); perspective: the marker's MarkerPerspective or None;
    segmentation: the Segmentation's figures (shapes.silhouette.Segmentation.quality) or None;
    image_outline_px: (N, 2) [px] the pebble's outline in the photo itself (col, row), or None.
    """

    name: str
    source: str
    outline_px: np.ndarray
    angle_deg: float
    reduction: float = 1.0
    affine: np.ndarray | None = None
    marker_side_px: float | None = None
    image: np.ndarray | None = None
    homography: np.ndarray | None = None
    perspective: object = None
    plain: "View | None" = None
    segmentation: dict | None = None
    image_outline_px: np.ndarray | None = None

    @property
    def size_px(self) -> np.ndarray:
        return self.outline_px.max(axis=0) - self.outline_px.min(axis=0)

    def image_to_aligned(self) -> np.ndarray | None:
        """(3, 3) image px -> aligned px (affine after the homography), or None without an affine."""
        if self.affine is None:
            return None
        A = np.vstack([self.affine, [0.0, 0.0, 1.0]])
        return A @ self.homography if self.homography is not None else A

    def unrectified(self) -> "View":
        """The view measured in the photo's own pixels (itself when it has no homography)."""
        return self.plain if self.plain is not None else self


def view_from_photo(path, name: str) -> View:
    """Read, segment and align one photo. Raises InputError naming the file on any problem."""
    img, reduction = read_photo(path)
    return view_from_photo_array(img, name, str(path), reduction)


def view_from_photo_array(img: np.ndarray, name: str, source: str, reduction: float = 1.0) -> View:
    """A view from an already decoded photo (H, W, 3) uint8 BGR."""
    seg = segment(img, source=source)
    outline, affine, angle = align_contour(seg.pebble.contour)
    quality = seg.quality() if hasattr(seg, "quality") else None
    plain = View(name=name, source=source, outline_px=outline, angle_deg=angle, reduction=reduction,
                 affine=affine, marker_side_px=seg.marker_side_px, image=img, segmentation=quality,
                 image_outline_px=seg.pebble.contour)
    persp = marker_perspective(seg.marker.contour, img.shape) if seg.marker is not None else None
    plain.perspective = persp
    if persp is None or not persp.seen:
        return plain  # no perspective the marker can show: measured in the photo's own pixels
    r_outline, r_affine, r_angle = align_contour(apply_homography(persp.homography, seg.pebble.contour))
    return View(name=name, source=source, outline_px=r_outline, angle_deg=r_angle, reduction=reduction,
                affine=r_affine, marker_side_px=persp.side_px, image=img, homography=persp.homography,
                perspective=persp, plain=plain, segmentation=quality, image_outline_px=seg.pebble.contour)


def view_from_contour(contour_px: np.ndarray, name: str, source: str) -> View:
    """A view from an image-space contour (N, 2) [px] (col, row), e.g. a rendered silhouette."""
    outline, affine, angle = align_contour(contour_px)
    return View(name=name, source=source, outline_px=outline, angle_deg=angle, affine=affine)


def view_scales(views: dict, scale: Scale) -> dict:
    """mm per working pixel for each view."""
    scale.validate()
    out = {}
    for name, v in views.items():
        if scale.mm_per_px is not None:
            out[name] = float(scale.mm_per_px) * v.reduction
        elif scale.marker_mm is not None:
            if v.marker_side_px is None:
                raise InputError(f"{v.source}: no square scale marker found; --marker-mm needs a square of "
                                 "known side in every photo (or use --mm-per-px / --dims-mm)")
            if v.perspective is not None and v.perspective.problem:
                raise InputError(f"{v.source}: the scale marker is not a square seen in perspective: "
                                 f"{v.perspective.problem}. Use a flat, fully visible square of known side "
                                 "(or --mm-per-px / --dims-mm)")
            out[name] = float(scale.marker_mm) / v.marker_side_px
        else:
            L, W, H = (float(d) for d in scale.dims_mm)
            want = {"main": (L, H), "left": (W, H), "top": (L, W)}[name]
            sz = v.size_px
            out[name] = float(np.sqrt(want[0] / sz[0] * want[1] / sz[1]))
    return out


def check_agreement(sizes: dict, sources: dict, limit: float = AGREEMENT_LIMIT) -> dict:
    """Relative disagreement of the shared dimensions; InputError above `limit`.

    sizes: view -> (2,) [mm]. Returns {dimension: relative difference}.
    """
    out = {}
    for dim, a, ia, b, ib in SHARED:
        va, vb = float(sizes[a][ia]), float(sizes[b][ib])
        rel = abs(va - vb) / max(va, vb)
        out[dim] = rel
        if rel > limit:
            raise InputError(f"{sources[a]} and {sources[b]} disagree on the pebble {dim}: {va:.2f} mm vs "
                             f"{vb:.2f} mm ({100 * rel:.0f} %, limit {100 * limit:.0f} %); check that the "
                             "photos show the same pebble in the main/left/top views and the scale, and that no "
                             "hard shadow lies beside the pebble in the larger one")
    return out


AGREEMENT_WARNING = 0.03
"""Shared dimensions more than this far apart are reported (a warning naming the views): a clean set's
views agree within 1-2 % (the edge tracing), an inconsistent scale or a shadow shows first here."""
PERSPECTIVE_WARNING = 0.05
"""The marker's residual scale error at the pebble (2 x 3 sigma_g x distance; shapes.perspective) above
which a warning is given: the size targets' 5 %."""
CONTRAST_WARNING = 1.0
"""A contrast margin (shapes.silhouette.contrast_margin) below this: the pebble's inside is no farther
from the background than the border's own 99th percentile, so its outline is uncertain."""
SHADOW_WARNING = 0.10
"""Shadow-like pixels (the background's chroma, darker) inside the outline above this share of its area:
a shadow may have been counted in, or the pebble is as grey as a shadow."""


def import_checks(views: dict, sizes: dict, agreement: dict):
    """(warnings: list of sentences, quality: dict of figures) of one import: the shared dimensions'
    agreement, each view's segmentation figures (method, contrast margin, shadow-like shares), and with
    a marker the perspective's residual error bound at the pebble."""
    warnings, quality = [], {"view_agreement": dict(agreement), "views": {}}
    for dim, a, ia, b, ib in SHARED:
        if agreement[dim] > AGREEMENT_WARNING:
            warnings.append(f"the {a} and {b} views disagree on the {dim} by {100 * agreement[dim]:.1f} % "
                            f"({sizes[a][ia]:.2f} vs {sizes[b][ib]:.2f} mm, warning above "
                            f"{100 * AGREEMENT_WARNING:.0f} %): check each photo's marker and scale, and for a "
                            "shadow beside the pebble")
    for k in VIEWS:
        v = views[k]
        q = dict(v.segmentation or {})
        persp = v.perspective
        if persp is not None and v.image_outline_px is not None and v.marker_side_px is not None:
            d = float(np.linalg.norm(v.image_outline_px.mean(axis=0) - persp.corners.mean(axis=0)))
            q["marker_distance_px"] = d
            q["perspective_error_bound"] = 2.0 * persp.unseen_error(d)
            if q["perspective_error_bound"] > PERSPECTIVE_WARNING:
                warnings.append(f"{v.source}: the marker, {d:.0f} px from the pebble, fixes the scale there only "
                                f"to {100 * q['perspective_error_bound']:.0f} % (a tilt under "
                                f"{persp.tilt_resolution_deg:.1f} deg cannot be seen): use a larger marker, "
                                "place it nearer the pebble, or hold the camera square")
        if q.get("contrast_margin") is not None and q["contrast_margin"] < CONTRAST_WARNING:
            warnings.append(f"{v.source}: low contrast (margin {q['contrast_margin']:.2f}, warning below "
                            f"{CONTRAST_WARNING:g}): the outline may be wrong; use a background that differs "
                            "from the pebble in colour or brightness")
        if q.get("shadow_suspect_inside_share", 0.0) > SHADOW_WARNING:
            warnings.append(f"{v.source}: {100 * q['shadow_suspect_inside_share']:.0f} % of the outline has a "
                            "shadow's colour (the background's, darker): a shadow may be counted in, or the "
                            "pebble is as grey as a shadow; light the scene from above")
        quality["views"][k] = q
    return warnings, quality


NOTCH_WARNING = 0.05
"""A traced outline farther inside its 7th-order fit than this share of the view's height (either
edge, the tips left out) is warned of: the fit, and so the clump, fills in a notch that deep.
Measured (outline_fit_figures' notch_share): the smooth pebbles of the bundled sets and of the family's
JPEG set, seeds 1-3, 0.9-2.1 % (the fit's own waviness); the bundled pebble_b's left view 6.7 % (a dent
of its surface that the fit smooths); the family's speckled granite, read by its texture, 2.1-6.9 %
on concrete and 1.4-5.6 % on paper (one view 13.8 %): a texture outline is ragged, and the warnings
there are right to say so. A 15 % bite out of pebble_a's side measures 9.9 %."""
ROUGHNESS_WARNING = 0.025
"""The RMS distance of the outline from its fit (both edges, the tips left out) over the view's height
above which the outline is warned of as rough against its fit. Measured on the same photos: 0.40-0.81 %
for the smooth pebbles, 1.5 % for pebble_b's left view, 0.6-1.5 % for the granite but one view at
2.5 % (its notch of 13.8 %); above 2.5 % the outline is ragged or the fit misses the shape along it."""
FIT_TIP_SHARE = 0.05
"""The figures leave out the lines within this share of the length from each tip: there the edge is
near vertical, a fraction of a pixel along x moves it far in y, and the 7th-order fit overshoots a
rounded end (the bumps outside the fit are largest there: 2-5 % of the height on the smooth pebbles
with 2 % left out, 0.8-1.6 % with 5 %; reported as bump_share, not warned of). At 2 % two granite imports, among the family's and the bundled
phone-style set, were warned of a 5.2-5.3 % "notch" 0.6-0.7 mm (3-4 % of the length) from a tip: the
fit's overshoot, not the outline's."""


def outline_fit_figures(fit, curve, size) -> dict:
    """How far one view's traced outline lies from its 7th-order fit (Eq. 1), both edges, the lines
    within FIT_TIP_SHARE of the length from a tip left out: notch_mm (the largest distance inside the
    fit: a notch the fit, and so the clump, fills in), notch_share (over the view's height), notch_x_mm
    (where, from the outline's left end), bump_mm and bump_share (the largest distance outside it),
    roughness_rms_mm and roughness_share (the RMS distance). fit: EdgeFit; curve: (x, up, down) [mm]
    from edge_curves; size: (2,) [mm] the view's length and height. {} for an outline too short."""
    x, up, down = (np.asarray(a, float) for a in curve)
    length, height = float(size[0]), float(size[1])
    keep = (x > x.min() + FIT_TIP_SHARE * length) & (x < x.max() - FIT_TIP_SHARE * length)
    if not keep.any():
        return {}
    inside = np.concatenate([(fit.upper(x) - up)[keep], (down - fit.lower(x))[keep]])  # > 0: inside the fit
    xs = np.concatenate([x[keep], x[keep]]) - x.min()
    i = int(np.argmax(inside))
    rms = float(np.sqrt(np.mean(inside ** 2)))
    notch, bump = max(float(inside[i]), 0.0), max(float(-inside.min()), 0.0)
    return {"notch_mm": notch, "notch_share": notch / height, "notch_x_mm": float(xs[i]),
            "bump_mm": bump, "bump_share": bump / height, "roughness_rms_mm": rms, "roughness_share": rms / height}


def outline_checks(views: dict, fits: dict, curves: dict, sizes: dict, warnings: list, quality: dict) -> None:
    """Add each view's outline_fit_figures to quality["views"] and a warning above NOTCH_WARNING or
    ROUGHNESS_WARNING to warnings (both in place)."""
    for k in VIEWS:
        q = outline_fit_figures(fits[k], curves[k], sizes[k])
        quality["views"].setdefault(k, {}).update(q)
        if not q:
            continue
        src = views[k].source
        if q["notch_share"] > NOTCH_WARNING:
            warnings.append(f"{src}: the outline has a notch {q['notch_mm']:.2f} mm deep "
                            f"({100 * q['notch_share']:.1f} % of the height, warning above "
                            f"{100 * NOTCH_WARNING:g} %) {q['notch_x_mm']:.1f} mm from its end that "
                            "the fitted edge curves, and so the clump, smooth over; if the pebble has none, "
                            "check the outline drawn over the photo (a shadow, a reflection, a speck)")
        if q["roughness_share"] > ROUGHNESS_WARNING:
            warnings.append(f"{src}: the outline is rough against its fit (RMS {q['roughness_rms_mm']:.2f} mm, "
                            f"{100 * q['roughness_share']:.1f} % of the height, warning above "
                            f"{100 * ROUGHNESS_WARNING:g} %): check the outline drawn over the photo; "
                            "photograph the pebble on a plain background that differs from it")


def geometry(outline_mm: np.ndarray, n_lines: int = 120):
    """Edge curves, fits and centred geometry of one aligned outline (N, 2) [mm]."""
    x, up, down = edge_curves(outline_mm, n_lines)
    fit = fit_view(x, up, down)
    size = outline_mm.max(axis=0) - outline_mm.min(axis=0)
    half = 0.5 * size
    geom = ViewGeometry(outline=outline_mm - half, size=size, x=x - half[0], y_up=up - half[1],
                        y_down=down - half[1], upper=fit.upper, lower=fit.lower)
    return geom, fit, (x, up, down)


def three_view_volume(geoms: dict, n: int = 400) -> float:
    """Three-view volume estimate [mm3]: the left outline, as a fraction of its box, taken as the
    cross-section at every x, stretched to the top-view width and main-view thickness there.
    Exact for ellipsoids and superellipsoids."""
    m, l_, t = geoms["main"], geoms["left"], geoms["top"]
    L = max(m.size[0], t.size[0])
    xs = np.linspace(-0.5 * L, 0.5 * L, n)
    zl, zh = m.edge_at(xs)
    yl, yh = t.edge_at(xs)
    w = np.nan_to_num(np.maximum(yh - yl, 0.0))
    th = np.nan_to_num(np.maximum(zh - zl, 0.0))
    o = l_.outline
    area = 0.5 * abs(np.sum(o[:, 0] * np.roll(o[:, 1], -1) - np.roll(o[:, 0], -1) * o[:, 1]))
    frac = area / (l_.size[0] * l_.size[1])
    return float(np.trapezoid(frac * w * th, xs))


HIGH_BUDGET_PER_N_MAIN = 20
"""`high_budget(n_main)` = 20 x n_main spheres: the fitted mode's high-accuracy budget (IoU >= 0.95)."""
BUDGETS = ("high", "paper")
"""Default sphere budgets of the fitted mode: "high" = high_budget(n_main), "paper" = paper_budget."""
IMPORT_BUDGET = "high"
"""Default budget of a photo import (import_pebble, analyse_photos, import_views, `shape import`)."""
LIBRARY_BUDGET = "paper"
"""Default budget of template libraries (`shape library`, shapes.library.make_library, DEM beds)."""


def paper_budget(n_main: int, length: float, width: float) -> int:
    """Spheres the paper mode uses: n_main x n_left, n_left = ceil(n_main w / l) (Eq. 6)."""
    return int(n_main) * n_left_rule(n_main, length, width)


def high_budget(n_main: int) -> int:
    """The fitted mode's high-accuracy budget, 20 x n_main (the import default)."""
    return int(HIGH_BUDGET_PER_N_MAIN * n_main)


def fitted_budget(n_main: int, length: float, width: float, max_spheres: int | None = None,
                  budget: str = IMPORT_BUDGET) -> int:
    """Sphere budget of the fitted mode: max_spheres if given, else high_budget(n_main) (budget "high")
    or paper_budget(n_main, length, width) (budget "paper"); length, width [mm]."""
    if max_spheres is not None:
        return int(max_spheres)
    if budget == "high":
        return high_budget(n_main)
    if budget == "paper":
        return paper_budget(n_main, length, width)
    raise InputError(f"unknown budget {budget!r}; choose one of {', '.join(BUDGETS)}")


def check_max_spheres(max_spheres) -> int | None:
    if max_spheres is None:
        return None
    if int(max_spheres) != max_spheres or not 1 <= max_spheres <= 5000:
        raise InputError(f"max_spheres must be an integer from 1 to 5000, got {max_spheres}")
    return int(max_spheres)


def build_spheres(geoms: dict, n_main: int, mode: str, dims: dict, max_spheres: int | None = None,
                  budget: str = IMPORT_BUDGET):
    """Spheres (S, 3), (S,) [mm] in the assembly frame and mode-specific extras.

    The fitted mode places exactly min(n, what the greedy cover needs) spheres, n =
    fitted_budget(n_main, L, W, max_spheres, budget); the paper mode ignores max_spheres and budget
    (n_main x n_left)."""
    if mode == "paper":
        c, r, circles = paper_fill(geoms["main"], geoms["left"], geoms["top"], n_main,
                                   dims["length"], dims["width"])
        if len(r) == 0:
            raise InputError("paper mode: the fitted edge curves give no positive radius")
        return c, r, {"paper_circles": {k: (v.tolist() if hasattr(v, "tolist") else v)
                                        for k, v in circles.items()}}
    if mode == "fitted":
        grid = reconstruct_solid(geoms["main"], geoms["left"], geoms["top"])
        n = fitted_budget(n_main, dims["length"], dims["width"], max_spheres, budget)
        c, r = fitted_fill(grid, max_spheres=n)
        return c, r, {"sphere_budget": n, "budget": "max_spheres" if max_spheres is not None else budget,
                      "voxel_mm": grid.h, "solid_volume_mm3": float(grid.solid.sum() * grid.h ** 3),
                      "visual_hull_volume_mm3": float(grid.hull.sum() * grid.h ** 3)}
    raise InputError(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}")


@dataclass
class ImportResult:
    """Everything one import produced (the CLI writes it out)."""

    template: ClumpTemplate
    report: dict
    views: dict
    geoms: dict
    fits: dict
    curves: dict
    centres_mm: np.ndarray
    radii_mm: np.ndarray
    extras: dict = field(default_factory=dict)


def import_views(views: dict, scale: Scale, n_main: int = DEFAULT_N_MAIN, mode: str = DEFAULT_MODE,
                 density: float = 2777.0, name: str = "pebble", max_spheres: int | None = None,
                 budget: str = IMPORT_BUDGET) -> ImportResult:
    """Fit and fill from three aligned views (dict main/left/top -> View).

    Sphere count: paper mode n_main x n_left; fitted mode max_spheres if given, else by `budget`:
    "high" (default) = high_budget(n_main) = 20 x n_main (per-view IoU >= 0.95 from n_main 5), "paper" =
    n_main x n_left (the compact DEM count of the library)."""
    if mode not in MODES:
        raise InputError(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}")
    if budget not in BUDGETS:
        raise InputError(f"unknown budget {budget!r}; choose one of {', '.join(BUDGETS)}")
    if int(n_main) != n_main or n_main < 1 or n_main > 200:
        raise InputError(f"n_main must be an integer from 1 to 200, got {n_main}")
    if not (np.isfinite(density) and density > 0):
        raise InputError(f"density must be positive, got {density}")
    n_main = int(n_main)
    max_spheres = check_max_spheres(max_spheres)
    if scale.marker_mm is None:  # --mm-per-px and --dims-mm measure in the photos' own pixels
        views = {k: v.unrectified() for k, v in views.items()}
    mmpp = view_scales(views, scale)
    outlines = {k: views[k].outline_px * mmpp[k] for k in VIEWS}
    sizes = {k: o.max(axis=0) - o.min(axis=0) for k, o in outlines.items()}
    agreement = check_agreement(sizes, {k: views[k].source for k in VIEWS})
    warnings, quality = import_checks(views, sizes, agreement)
    dims = {"length": 0.5 * (sizes["main"][0] + sizes["top"][0]),
            "width": 0.5 * (sizes["left"][0] + sizes["top"][1]),
            "height": 0.5 * (sizes["main"][1] + sizes["left"][1])}
    geoms, fits, curves = {}, {}, {}
    for k in VIEWS:
        geoms[k], fits[k], curves[k] = geometry(outlines[k])
    outline_checks(views, fits, curves, sizes, warnings, quality)
    centres, radii, extras = build_spheres(geoms, n_main, mode, dims, max_spheres, budget)

    lo = (centres - radii[:, None]).min(axis=0)
    hi = (centres + radii[:, None]).max(axis=0)
    ext = hi - lo
    iou = {k: projection_iou(geoms[k].outline, project_spheres(centres, radii, k)) for k in VIEWS}
    template = ClumpTemplate.from_spheres(centres * 1e-3, radii * 1e-3, density=density, name=name)
    vol_mm3 = template.volume * 1e9
    v3 = three_view_volume(geoms)
    report = {
        "name": name,
        "mode": mode,
        "n_main": n_main,
        "n_left": n_left_rule(n_main, dims["length"], dims["width"]),
        "n_spheres": int(len(radii)),
        "length_mm": float(ext[0]), "width_mm": float(ext[1]), "height_mm": float(ext[2]),
        "photo_length_mm": dims["length"], "photo_width_mm": dims["width"], "photo_height_mm": dims["height"],
        "dims_error": {"length": float(ext[0] / dims["length"] - 1), "width": float(ext[1] / dims["width"] - 1),
                       "height": float(ext[2] / dims["height"] - 1)},
        "view_sizes_mm": {k: [float(v) for v in sizes[k]] for k in VIEWS},
        "view_agreement": agreement,
        "iou": iou,
        "volume_mm3": vol_mm3,
        "volume_3view_mm3": v3,
        "volume_vs_3view": float(vol_mm3 / v3 - 1) if v3 > 0 else None,
        "sum_sphere_volume_mm3": float(np.sum(4 / 3 * np.pi * radii ** 3)),
        "mass_g": template.mass * 1e3,
        "density_kg_m3": float(density),
        "inertia_kg_m2": [float(v) for v in template.inertia],
        "mm_per_px": {k: float(mmpp[k] / views[k].reduction) for k in VIEWS},
        "rotation_deg": {k: views[k].angle_deg for k in VIEWS},
        "rectified": {k: views[k].homography is not None for k in VIEWS},
        "tilt_deg": {k: (views[k].perspective.tilt_deg if views[k].perspective is not None else None)
                     for k in VIEWS},
        "perspective": {k: (views[k].perspective.to_dict() if views[k].perspective is not None else None)
                        for k in VIEWS},
        "sources": {k: views[k].source for k in VIEWS},
        "scale": {k: (list(v) if isinstance(v, tuple) else v) for k, v in scale.__dict__.items() if v is not None},
        "fit_rms_mm": {k: {"upper": fits[k].rms_up, "lower": fits[k].rms_down} for k in VIEWS},
        "warnings": warnings,
        "quality": quality,
    }
    report.update({k: v for k, v in extras.items() if k != "paper_circles"})
    meta = {"source": report["sources"], "mode": mode, "n_main": n_main, "scale": report["scale"],
            "max_spheres": max_spheres, "budget": extras.get("budget"),
            "coefficients": {k: fits[k].to_dict() for k in VIEWS},
            "metrics": {k: report[k] for k in ("length_mm", "width_mm", "height_mm", "iou", "volume_mm3",
                                                 "volume_3view_mm3", "n_spheres", "dims_error")}}
    template.meta.update(meta)
    return ImportResult(template=template, report=report, views=views, geoms=geoms, fits=fits,
                        curves=curves, centres_mm=centres, radii_mm=radii, extras=extras)


def load_views(main, left, top) -> dict:
    """Read and segment the three photos (paths) -> dict of View. The photos are decoded and segmented
    on three threads (OpenCV and numpy release the GIL); the first failing photo in main, left, top
    order is the one reported."""
    paths = {"main": main, "left": left, "top": top}
    with ThreadPoolExecutor(max_workers=3) as pool:
        views = list(pool.map(lambda kp: view_from_photo(Path(kp[1]), kp[0]), paths.items()))
    return dict(zip(paths, views))


def analyse_photos(main, left, top, scale: Scale, n_main: int = DEFAULT_N_MAIN, mode: str = DEFAULT_MODE,
                   density: float = 2777.0, name: str | None = None,
                   max_spheres: int | None = None, budget: str = IMPORT_BUDGET) -> ImportResult:
    """Full import from three photo paths; see import_pebble."""
    scale = scale.validate()
    views = load_views(main, left, top)
    return import_views(views, scale, n_main=n_main, mode=mode, density=density,
                        name=name or Path(main).parent.name or "pebble", max_spheres=max_spheres, budget=budget)


def import_pebble(main, left, top, scale: Scale | None = None, *, mm_per_px=None, marker_mm=None,
                  dims_mm=None, n_main: int = DEFAULT_N_MAIN, mode: str = DEFAULT_MODE,
                  density: float = 2777.0, name: str | None = None, max_spheres: int | None = None,
                  budget: str = IMPORT_BUDGET):
    """Photos of one pebble -> (ClumpTemplate, report dict).

    main, left, top: paths of the main (length x height), left (width x height) and top (length x width)
    photos. scale: a Scale, or give mm_per_px / marker_mm / dims_mm (L, W, H) [mm] directly.
    Fitted-mode sphere count: max_spheres if given, else budget "high" (default, high_budget(n_main) =
    20 x n_main: per-view IoU >= 0.95 at n_main 5) or "paper" (n_main x n_left, the library's count).
    """
    if scale is None:
        scale = Scale(mm_per_px=mm_per_px, marker_mm=marker_mm,
                      dims_mm=tuple(dims_mm) if dims_mm is not None else None)
    res = analyse_photos(main, left, top, scale, n_main=n_main, mode=mode, density=density, name=name,
                         max_spheres=max_spheres, budget=budget)
    return res.template, res.report


SWEEP_N_MAIN = (3, 5, 10, 15)


def accuracy_sweep(views: dict, scale: Scale, modes=MODES, n_mains=SWEEP_N_MAIN, density: float = 2777.0,
                   truth: dict | None = None, high: bool = True) -> list[dict]:
    """Accuracy against sphere count (Fig. 8): each mode at the paper budget (n_main x n_left) for every
    n_main, plus (high=True, fitted in modes) the fitted mode at high_budget(n_main) = 20 x n_main.
    Rows of plain numbers; `budget` is "paper" or "high"."""
    runs = [(m, "paper") for m in modes]
    if high and "fitted" in modes:
        runs.append(("fitted", "high"))
    rows = []
    for mode, budget in runs:
        for n in n_mains:
            r = import_views(views, scale, n_main=n, mode=mode, density=density, budget=budget).report
            row = {"mode": mode, "budget": budget, "n_main": n, "n_spheres": r["n_spheres"],
                   "length_mm": r["length_mm"], "width_mm": r["width_mm"], "height_mm": r["height_mm"],
                   "iou_main": r["iou"]["main"], "iou_left": r["iou"]["left"], "iou_top": r["iou"]["top"],
                   "volume_mm3": r["volume_mm3"], "volume_3view_mm3": r["volume_3view_mm3"],
                   "volume_vs_3view": r["volume_vs_3view"]}
            if truth:
                row["volume_error"] = r["volume_mm3"] / truth["volume_mm3"] - 1
                for d in ("length", "width", "height"):
                    row[f"{d}_error"] = r[f"{d}_mm"] / truth[f"{d}_mm"] - 1
            rows.append(row)
    return rows
