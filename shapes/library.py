"""A library of random pebble templates following the paper's size distribution.

Each pebble is a smooth random 3-D solid (shapes.synthetic.random_pebble); its three view silhouettes
are rendered as clean images and go through exactly the photo path (segment -> align -> edge curves ->
Eq. 1 fits -> ball filling -> mass properties).
"""
from __future__ import annotations

import numpy as np
from scipy import stats

from . import synthetic
from .errors import InputError
from .template import ClumpTemplate
from .pipeline import BUDGETS, DEFAULT_MODE, LIBRARY_BUDGET, Scale, import_views, view_from_photo_array

PAPER_SIZES = {
    "length": (7.77, 29.17, 15.98),
    "width": (6.61, 22.20, 11.82),
    "height": (2.81, 12.70, 6.77),
}
"""(min, max, mean) [mm] of the paper's 100 measured pebbles."""


def sample_dims(rng: np.random.Generator, count: int, correlation: float = 0.75) -> np.ndarray:
    """(count, 3) L, W, H [mm]: Beta marginals on the paper's [min, max] with its means (shape a = 2.2),
    linked by a Gaussian copula, then ordered so L >= W >= H (about 5 % apart at least)."""
    cov = np.full((3, 3), correlation) + (1 - correlation) * np.eye(3)
    z = rng.multivariate_normal(np.zeros(3), cov, size=count)
    u = stats.norm.cdf(z)
    out = np.empty((count, 3))
    for j, key in enumerate(("length", "width", "height")):
        lo, hi, mean = PAPER_SIZES[key]
        m = (mean - lo) / (hi - lo)
        a = 2.2
        b = a * (1 - m) / m
        out[:, j] = lo + (hi - lo) * stats.beta.ppf(u[:, j], a, b)
    out[:, 1] = np.minimum(out[:, 1], 0.95 * out[:, 0])
    out[:, 2] = np.minimum(out[:, 2], 0.95 * out[:, 1])
    return out


def silhouette_photo(mesh, view: str, mm_per_px: float) -> np.ndarray:
    """Clean rendered silhouette (H, W, 3) uint8: grey pebble on white, 15 % margin all round."""
    tri2d, _ = synthetic.project_view(mesh, view)
    pts = tri2d.reshape(-1, 2)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = hi - lo
    margin = 0.15 * size.max()
    w, h = (np.ceil((size + 2 * margin) / mm_per_px)).astype(int)
    centre_px = ((margin - lo[0]) / mm_per_px, (margin + hi[1]) / mm_per_px)
    cover = synthetic.silhouette_mask(tri2d, mm_per_px, (h, w), centre_px)
    img = 240.0 - 150.0 * cover
    return np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


# A ball that the fit shrank below this fraction of its pebble's largest ball is left out of a library
# template at the compact DEM budget: it adds under 0.02 % of a ball's volume to the union, and a ball that small at a pebble's
# tip cannot keep a contact's overlap at 10 % of its radius in a rainfall (docs/engine.md, "Laying").
MIN_BALL_FRACTION = 0.05

LIBRARY_META = ("mode", "n_main", "max_spheres", "budget", "coefficients", "metrics")
"""Template meta kept in library files (the photo sources, scale and frame are the same for all)."""


def _without_specks(t: ClumpTemplate) -> ClumpTemplate:
    """t without the balls smaller than MIN_BALL_FRACTION of its largest, mass properties anew."""
    keep = t.radii >= MIN_BALL_FRACTION * t.radii.max()
    if keep.all():
        return t
    return ClumpTemplate.from_spheres(t.centers[keep], t.radii[keep], t.density, name=t.name,
                                      meta=dict(t.meta))


def make_library(count: int = 50, seed: int = 1, n_main: int = 4, mode: str = DEFAULT_MODE,
                 density: float = 2777.0, px_per_length: int = 400, max_spheres: int | None = None,
                 budget: str = LIBRARY_BUDGET):
    """Random pebble templates. Returns a list of (ClumpTemplate, report with the true dims/volume).

    Sphere count per template: n_main x n_left (both modes; DEM cost scales with it), or in the fitted
    mode max_spheres if given, or high_budget(n_main) = 20 x n_main with budget "high"."""
    if count < 1 or count > 10000:
        raise InputError(f"--count must be from 1 to 10000, got {count}")
    if budget not in BUDGETS:
        raise InputError(f"unknown budget {budget!r}; choose one of {', '.join(BUDGETS)}")
    rng = np.random.default_rng(seed)
    dims = sample_dims(rng, count)
    out = []
    for i, d in enumerate(dims):
        peb = synthetic.random_pebble(rng, d, roughness=float(rng.uniform(0.03, 0.08)))
        mesh = peb.mesh(5)
        mmpp = float(d[0]) / px_per_length
        views = {}
        for k in ("main", "left", "top"):
            img = silhouette_photo(mesh, k, mmpp)
            views[k] = view_from_photo_array(img, k, f"synthetic pebble {i} ({k} silhouette)")
        name = f"pebble_{i:03d}"
        res = import_views(views, Scale(mm_per_px=mmpp), n_main=n_main, mode=mode, density=density, name=name,
                           max_spheres=max_spheres, budget=budget)
        ext = np.asarray(mesh.vertices).max(axis=0) - np.asarray(mesh.vertices).min(axis=0)
        res.report["true_dims_mm"] = [float(v) for v in ext]
        res.report["true_volume_mm3"] = float(mesh.volume)
        res.report["generator"] = {"seed": seed, "index": i, **peb.params}
        # a sphere count the caller sets is kept as set
        template = _without_specks(res.template) if max_spheres is None else res.template
        res.report["n_spheres_dropped"] = res.template.n_spheres - template.n_spheres
        res.report["n_spheres"] = template.n_spheres
        res.report["volume_mm3"] = float(template.volume * 1e9)
        res.report["mass_g"] = float(template.mass * 1e3)
        res.template = template
        meta = {k: res.template.meta[k] for k in LIBRARY_META if k in res.template.meta}
        meta["n_spheres_dropped"] = res.report["n_spheres_dropped"]
        meta["source"] = {"generator": "shapes.synthetic.random_pebble", "seed": seed, "index": i}
        meta["true_dims_mm"] = res.report["true_dims_mm"]
        meta["true_volume_mm3"] = res.report["true_volume_mm3"]
        res.template.meta.clear()
        res.template.meta.update(meta)
        out.append((res.template, res.report))
    return out
