"""Import of the synthetic photo sets in assets/photos against their ground truth (truth.json)."""
import json
from pathlib import Path

import numpy as np
import pytest

from shapes.pipeline import Scale, high_budget, import_pebble, import_views, load_views, paper_budget

PHOTOS = Path(__file__).resolve().parents[1] / "assets" / "photos"
SETS = ["ellipsoid", "superellipsoid", "pebble_a", "pebble_b", "fractured"]


@pytest.fixture(scope="module")
def photo_views():
    return {name: load_views(*(PHOTOS / name / f"{v}.png" for v in ("main", "left", "top"))) for name in SETS}


def _truth(name):
    return json.loads((PHOTOS / name / "truth.json").read_text())


@pytest.fixture(scope="module")
def results(photo_views):
    """n_main 5: "fitted" = the default import (fitted mode, budget "high" = 20 x n_main = 100 spheres),
    "paper" and "fitted_pb" (fitted at the paper budget n_main x n_left) at 5 x n_left; n_main 3: "paper3"
    and "fitted_pb3"."""
    out = {}
    for name in SETS:
        sc = Scale(marker_mm=_truth(name)["marker_mm"])
        v = photo_views[name]
        out[name, "fitted"] = import_views(v, sc).report  # the defaults
        out[name, "paper"] = import_views(v, sc, n_main=5, mode="paper").report
        out[name, "fitted_pb"] = import_views(v, sc, n_main=5, mode="fitted", budget="paper").report
        out[name, "paper3"] = import_views(v, sc, n_main=3, mode="paper").report
        out[name, "fitted_pb3"] = import_views(v, sc, n_main=3, mode="fitted", budget="paper").report
    return out


DIMS_TOL, IOU_MIN, VOLUME_TOL = 0.02, 0.95, 0.05
"""The issue's targets for the default (corrected) import against the ground truth."""
DEFAULT_MEASURED = {  # (min per-view IoU, volume error vs truth) of the default import, as measured
    "ellipsoid": (0.9528, -0.0225), "superellipsoid": (0.9615, -0.0469), "pebble_a": (0.9551, -0.0166),
    "pebble_b": (0.9597, -0.0249), "fractured": (0.9578, +0.0476)}


@pytest.mark.parametrize("name", SETS)
def test_default_import_matches_truth(results, name):
    """Default import (fitted, n_main 5, 100 spheres): dimensions within 2 %, IoU >= 0.95 in every view,
    volume within 5 % of the ground truth (see DEFAULT_MEASURED and docs/shapes.md)."""
    t, r = _truth(name), results[name, "fitted"]
    assert r["mode"] == "fitted" and r["n_main"] == 5 and r["budget"] == "high"
    assert r["n_spheres"] == r["sphere_budget"] == high_budget(5) == 100  # the cover stops at 99.5 % only later
    for d in ("length", "width", "height"):
        assert abs(r[f"{d}_mm"] / t[f"{d}_mm"] - 1) < DIMS_TOL, (d, r[f"{d}_mm"], t[f"{d}_mm"])
        assert abs(r[f"photo_{d}_mm"] / t[f"{d}_mm"] - 1) < DIMS_TOL
    for v in ("main", "left", "top"):
        assert r["iou"][v] >= IOU_MIN, (v, r["iou"][v])
    iou_min, v_err = DEFAULT_MEASURED[name]
    assert min(r["iou"].values()) == pytest.approx(iou_min, abs=0.005)
    err = r["volume_mm3"] / t["volume_mm3"] - 1
    assert err == pytest.approx(v_err, abs=0.005)
    if name == "fractured":
        # the known exception (the paper's stated limit): a flat oblique fracture face is not seen by
        # three orthogonal outlines, so the three-view solid and estimate overshoot there (+6 %); the
        # clump lands at +4.8 %, inside 5 % by a thin margin, so it is held to 6 %.
        assert 0.0 < err < 0.06
        assert 0.0 < r["volume_3view_mm3"] / t["volume_mm3"] - 1 < 0.08
    else:
        assert abs(err) < VOLUME_TOL, err
        assert abs(r["volume_3view_mm3"] / t["volume_mm3"] - 1) < 0.03


def test_default_import_from_photo_paths():
    """import_pebble with only the scale given is the same default import (fitted, 20 x n_main)."""
    t = _truth("pebble_b")
    _, r = import_pebble(*(PHOTOS / "pebble_b" / f"{v}.png" for v in ("main", "left", "top")),
                         marker_mm=t["marker_mm"])
    assert (r["mode"], r["budget"], r["n_spheres"]) == ("fitted", "high", 100)
    assert min(r["iou"].values()) >= IOU_MIN and abs(r["volume_mm3"] / t["volume_mm3"] - 1) < VOLUME_TOL
    for d in ("length", "width", "height"):
        assert abs(r[f"{d}_mm"] / t[f"{d}_mm"] - 1) < DIMS_TOL


@pytest.mark.parametrize("name", SETS)
def test_paper_mode_is_measured_and_not_better(results, name):
    p, f = results[name, "paper"], results[name, "fitted"]
    assert p["n_spheres"] == 5 * p["n_left"]
    assert p["n_left"] == int(np.ceil(5 * p["photo_width_mm"] / p["photo_length_mm"]))
    for v in ("main", "left", "top"):
        assert 0.5 < p["iou"][v] <= f["iou"][v]
    # the published r = (y_up - y_down)/2 on every ball of a slice spills over the top-view width
    assert p["width_mm"] > 1.15 * _truth(name)["width_mm"]


@pytest.mark.parametrize("name", ["ellipsoid", "superellipsoid"])
def test_rotation_is_undone(photo_views, name):
    # symmetric shapes: the silhouette's major axis is the body axis, so the angle is known exactly
    t = _truth(name)
    for v in ("main", "left", "top"):
        assert abs(photo_views[name][v].angle_deg - t["rotation_deg"][v]) < 0.5


def test_rotated_pebble_gives_the_same_outline():
    from shapes import synthetic
    from shapes.pipeline import view_from_photo_array

    spec = synthetic.PHOTO_SETS["pebble_a"]
    mesh = synthetic.make_pebble(spec).mesh(5)
    sizes, angles = [], []
    for ang in (0.0, 55.0):
        img = synthetic.render_photo(mesh, "main", np.random.default_rng(3), 0.06, size=(640, 480),
                                     angle_deg=ang, marker_mm=None)
        v = view_from_photo_array(img, "main", f"rotated {ang}")
        sizes.append(v.size_px * 0.06)
        angles.append(v.angle_deg)
    assert abs(angles[1] - angles[0] - 55.0) < 0.5
    np.testing.assert_allclose(sizes[1], sizes[0], rtol=0.015)  # measured 1.0 % on the height
    np.testing.assert_allclose(sizes[0], [spec["dims"][0], spec["dims"][2]], rtol=0.02)


def test_scale_modes_agree(photo_views):
    t = _truth("pebble_a")
    views = photo_views["pebble_a"]
    a = import_views(views, Scale(marker_mm=t["marker_mm"])).report
    b = import_views(views, Scale(mm_per_px=t["mm_per_px"])).report
    c = import_views(views, Scale(dims_mm=(t["length_mm"], t["width_mm"], t["height_mm"]))).report
    for r in (a, b, c):
        assert abs(r["photo_length_mm"] / t["length_mm"] - 1) < 0.01
        assert abs(r["volume_mm3"] / t["volume_mm3"] - 1) < 0.05
    assert abs(a["mm_per_px"]["main"] / t["mm_per_px"] - 1) < 0.01
    assert b["mm_per_px"]["top"] == pytest.approx(t["mm_per_px"])


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("n_main", [3, 5])
def test_fitted_budget_is_the_paper_count_exactly(results, name, n_main):
    sfx = "3" if n_main == 3 else ""
    p, f = results[name, "paper" + sfx], results[name, "fitted_pb" + sfx]
    assert f["n_spheres"] == p["n_spheres"] == n_main * p["n_left"] == f["sphere_budget"]
    assert f["n_spheres"] == paper_budget(n_main, f["photo_length_mm"], f["photo_width_mm"])


def test_fitted_at_paper_budget_at_least_as_accurate_as_paper(results):
    """Same sphere count (n_main x n_left): fitted vs paper, per set, mean per-view IoU and |volume error|.

    Measured (n_main 3 / 5), mean IoU paper -> fitted: ellipsoid 0.700 -> 0.779 / 0.792 -> 0.922,
    superellipsoid 0.804 -> 0.893 / 0.775 -> 0.925, pebble_a 0.760 -> 0.819 / 0.772 -> 0.926, pebble_b
    0.779 -> 0.869 / 0.797 -> 0.933, fractured 0.777 -> 0.839 / 0.782 -> 0.917; |V err| paper -> fitted at
    n_main 3: 40.4 -> 3.9, 4.5 -> 3.2, 27.3 -> 1.4, 12.0 -> 1.8, 23.7 -> 5.1 %. The fractured set at
    n_main 5 is +8.2 % (its three-view solid already
    overshoots by +6 %, docs/shapes.md), so it is held to 9 %, the others to 8 %.
    """
    for name in SETS:
        vol = _truth(name)["volume_mm3"]
        for sfx in ("3", ""):
            p, f = results[name, "paper" + sfx], results[name, "fitted_pb" + sfx]
            iou_p, iou_f = np.mean(list(p["iou"].values())), np.mean(list(f["iou"].values()))
            ev_p, ev_f = abs(p["volume_mm3"] / vol - 1), abs(f["volume_mm3"] / vol - 1)
            assert iou_f >= iou_p + 0.03, (name, sfx, iou_p, iou_f)
            assert ev_f <= ev_p, (name, sfx, ev_p, ev_f)
            assert ev_f < (0.09 if name == "fractured" else 0.08), (name, sfx, ev_f)
        f5 = results[name, "fitted_pb"]
        assert min(f5["iou"].values()) > 0.88, (name, f5["iou"])
        for d in ("length", "width", "height"):
            assert abs(f5["dims_error"][d]) < 0.05, (name, d, f5["dims_error"])


def test_max_spheres_is_respected_exactly(photo_views):
    v, sc = photo_views["pebble_a"], Scale(marker_mm=_truth("pebble_a")["marker_mm"])
    for n_main, ms in ((4, 1), (4, 7), (2, 33), (3, 45)):
        r = import_views(v, sc, n_main=n_main, mode="fitted", max_spheres=ms, budget="paper").report
        assert r["n_spheres"] == ms == r["sphere_budget"], (ms, r["n_spheres"])
        assert r["budget"] == "max_spheres" and r["mode"] == "fitted"
    r = import_views(v, sc, n_main=4, mode="paper", max_spheres=7).report  # ignored by the paper mode
    assert r["n_spheres"] == 4 * r["n_left"]
    from shapes.errors import InputError
    with pytest.raises(InputError, match="max_spheres"):
        import_views(v, sc, n_main=4, max_spheres=0)
    with pytest.raises(InputError, match="unknown budget"):
        import_views(v, sc, n_main=4, budget="large")


@pytest.mark.parametrize("name", ["superellipsoid", "fractured"])
def test_the_import_does_not_depend_on_the_last_bits_of_the_cell_size(photo_views, name):
    """Outlines moved by a few units in the last place (as another BLAS kernel rotates them) give the
    very same clump: the fill must not let rounding noise choose between equally good cells."""
    from dataclasses import replace
    sc = Scale(marker_mm=_truth(name)["marker_mm"])
    views = photo_views[name]
    ref = import_views(views, sc)
    for factor in (1 + 4e-16, 1 - 7e-16):
        moved = {k: replace(v, outline_px=v.outline_px * factor) for k, v in views.items()}
        res = import_views(moved, sc)
        assert np.allclose(res.centres_mm, ref.centres_mm, rtol=0, atol=1e-12)
        assert np.allclose(res.radii_mm, ref.radii_mm, rtol=0, atol=1e-12)
        assert res.report["volume_mm3"] == pytest.approx(ref.report["volume_mm3"], rel=1e-12)


def _uneven(img, kind):
    """img (H, W, 3) uint8 under a lamp's fall-off across the photo (to 60 %) or a vignetting lens
    (to 50 % in the corners)."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    if kind == "fall-off":
        gain = 0.6 + 0.4 * xx / w
    else:
        gain = 1 - 0.5 * (np.hypot(xx - w / 2, yy - h / 2) / np.hypot(w / 2, h / 2)) ** 2
    return np.clip(img * gain[..., None], 0, 255).astype(np.uint8)


@pytest.mark.parametrize("kind", ["fall-off", "vignette"])
def test_unevenly_lit_photos_import_as_the_evenly_lit_ones(kind, monkeypatch):
    """The background is a fitted smooth field when the border's lighting varies: the pebble keeps its
    size and volume. With the border's median colour as the background the same photos lose a fifth
    of the volume (fall-off) or are refused (vignette)."""
    import cv2

    from shapes import silhouette
    from shapes.errors import InputError
    from shapes.pipeline import view_from_photo_array

    t = _truth("pebble_a")
    photos = {v: _uneven(cv2.imread(str(PHOTOS / "pebble_a" / f"{v}.png")), kind) for v in ("main", "left", "top")}
    b = max(3, int(round(0.02 * min(photos["main"].shape[:2]))))
    assert all(silhouette.border_unevenness(cv2.GaussianBlur(p, (0, 0), 1.0), b) > silhouette.UNEVEN_BORDER
               for p in photos.values())

    def run():
        views = {v: view_from_photo_array(p, v, f"{kind} {v}") for v, p in photos.items()}
        return import_views(views, Scale(marker_mm=t["marker_mm"])).report

    r = run()
    for key in ("length_mm", "width_mm", "height_mm"):
        assert abs(r[f"photo_{key}"] / t[key] - 1) < DIMS_TOL, key
    assert abs(r["volume_mm3"] / t["volume_mm3"] - 1) < VOLUME_TOL
    monkeypatch.setattr(silhouette, "UNEVEN_BORDER", np.inf)
    try:
        old = run()
    except InputError:
        return
    assert abs(old["volume_mm3"] / t["volume_mm3"] - 1) > 2 * VOLUME_TOL


def _hard_shadow(img, offset=6, blur=15, strength=0.35):
    """img with a shadow of everything on it (pebble and marker) cast offset px down and right,
    blurred over blur px and strength darker than the background."""
    import cv2

    bg = np.median(np.concatenate([img[:5].reshape(-1, 3), img[-5:].reshape(-1, 3)]), axis=0)
    solid = (np.linalg.norm(img.astype(float) - bg, axis=2) > 40).astype(np.uint8)
    shade = cv2.GaussianBlur(np.roll(np.roll(solid, offset, 0), offset, 1).astype(float), (blur, blur), 0)
    return np.clip(img * (1 - strength * shade * (1 - solid))[..., None], 0, 255).astype(np.uint8)


def test_a_marker_with_a_hard_shadow_is_traced_without_it():
    """A shadow 35 % darker than the background beside the marker joined it: the marker was no
    longer square in two views (the import stopped, "several pebbles") and 5.6 % too large in the
    third. Traced halfway between the background and its own darkest tenth, the marker is found in
    every view within 1.5 % of its side, and the pebble keeps its size within 2 %."""
    import cv2

    from shapes.pipeline import view_from_photo_array
    from shapes.silhouette import segment

    t = _truth("pebble_a")
    photos = {v: _hard_shadow(cv2.imread(str(PHOTOS / "pebble_a" / f"{v}.png"))) for v in ("main", "left", "top")}
    side = t["marker_mm"] / t["mm_per_px"]
    for v, p in photos.items():
        seg = segment(p, f"shadowed {v}")
        assert seg.marker is not None and abs(seg.marker_side_px / side - 1) < 0.015, v
    views = {v: view_from_photo_array(p, v, f"shadowed {v}") for v, p in photos.items()}
    r = import_views(views, Scale(marker_mm=t["marker_mm"])).report
    for key in ("length_mm", "width_mm", "height_mm"):
        assert abs(r[f"photo_{key}"] / t[key] - 1) < DIMS_TOL, key
