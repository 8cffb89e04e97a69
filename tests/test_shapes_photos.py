"""Import of the synthetic photo sets in assets/photos against their ground truth (truth.json)."""
import json
from pathlib import Path

import numpy as np
import pytest

from shapes.pipeline import Scale, import_views, load_views

PHOTOS = Path(__file__).resolve().parents[1] / "assets" / "photos"
SETS = ["ellipsoid", "superellipsoid", "pebble_a", "pebble_b", "fractured"]


@pytest.fixture(scope="module")
def photo_views():
    return {name: load_views(*(PHOTOS / name / f"{v}.png" for v in ("main", "left", "top"))) for name in SETS}


def _truth(name):
    return json.loads((PHOTOS / name / "truth.json").read_text())


@pytest.fixture(scope="module")
def results(photo_views):
    out = {}
    for name in SETS:
        t = _truth(name)
        for mode in ("fitted", "paper"):
            out[name, mode] = import_views(photo_views[name], Scale(marker_mm=t["marker_mm"]), n_main=5,
                                           mode=mode).report
    return out


@pytest.mark.parametrize("name", SETS)
def test_fitted_mode_matches_truth(results, name):
    t, r = _truth(name), results[name, "fitted"]
    for d in ("length", "width", "height"):
        assert abs(r[f"{d}_mm"] / t[f"{d}_mm"] - 1) < 0.02, (d, r[f"{d}_mm"], t[f"{d}_mm"])
        assert abs(r[f"photo_{d}_mm"] / t[f"{d}_mm"] - 1) < 0.02
    for v in ("main", "left", "top"):
        assert r["iou"][v] >= 0.95, (v, r["iou"][v])
    err = r["volume_mm3"] / t["volume_mm3"] - 1
    if name == "fractured":
        # the paper's stated limit: a flat oblique fracture face is not seen by three orthogonal
        # outlines; the three-view solid overshoots there. Measured +5.1 %.
        assert 0.0 < err < 0.08
    else:
        assert abs(err) < 0.05, err
    assert abs(r["volume_3view_mm3"] / t["volume_mm3"] - 1) < (0.08 if name == "fractured" else 0.03)
    assert 40 <= r["n_spheres"] <= 100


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
