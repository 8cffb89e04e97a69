"""CLI outputs, template frame, the bundled library and the accuracy sweep."""
import json
from pathlib import Path

import numpy as np

from shapes import load_library
from shapes.library import MIN_BALL_FRACTION, make_library, sample_dims
from workbench.cli import main as cli_main

SET = Path(__file__).resolve().parents[1] / "assets" / "photos" / "pebble_b"


def test_cli_import_writes_all_outputs(tmp_path):
    out = tmp_path / "peb"
    rc = cli_main(["shape", "import", "--main", str(SET / "main.png"), "--left", str(SET / "left.png"),
                   "--top", str(SET / "top.png"), "--marker-mm", "5", "--mode", "paper", "--out", str(out)])
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert {"template.json", "template.csv", "curves.csv", "coefficients.csv", "figure.png", "clump.glb",
            "clump.stl", "report.json"} <= names
    rep = json.loads((out / "report.json").read_text())
    assert rep["mode"] == "paper" and rep["n_main"] == 5 and set(rep["iou"]) == {"main", "left", "top"}
    assert rep["n_spheres"] == 5 * rep["n_left"] and rep["volume_3view_mm3"] > 0
    coef = (out / "coefficients.csv").read_text().splitlines()
    assert len(coef) == 7 and coef[0].startswith("view,edge,p1")
    t = json.loads((out / "template.json").read_text())
    sph = np.asarray(t["spheres"])
    assert sph.shape == (rep["n_spheres"], 4) and np.all(sph[:, 3] > 0) and np.all(sph[:, 3] < 0.01)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_cli_import_default_is_the_accurate_budget(tmp_path, capsys):
    """`shape import` without --mode/--budget: fitted, 20 x n_main = 100 spheres, IoU >= 0.95 per view
    and dims within 2 % / volume within 5 % of pebble_b's truth; --budget paper and --max-spheres override."""
    truth = json.loads((SET / "truth.json").read_text())
    photos = ["--main", str(SET / "main.png"), "--left", str(SET / "left.png"), "--top", str(SET / "top.png"),
              "--marker-mm", "5"]
    assert cli_main(["shape", "import", *photos, "--out", str(tmp_path / "a")]) == 0
    rep = json.loads((tmp_path / "a" / "report.json").read_text())
    assert (rep["mode"], rep["n_main"], rep["budget"], rep["n_spheres"]) == ("fitted", 5, "high", 100)
    assert min(rep["iou"].values()) >= 0.95, rep["iou"]
    for d in ("length", "width", "height"):
        assert abs(rep[f"{d}_mm"] / truth[f"{d}_mm"] - 1) < 0.02
    assert abs(rep["volume_mm3"] / truth["volume_mm3"] - 1) < 0.05
    t = json.loads((tmp_path / "a" / "template.json").read_text())
    assert t["meta"]["budget"] == "high" and len(t["spheres"]) == 100
    assert cli_main(["shape", "import", *photos, "--budget", "paper", "--out", str(tmp_path / "b")]) == 0
    rep = json.loads((tmp_path / "b" / "report.json").read_text())
    assert rep["budget"] == "paper" and rep["n_spheres"] == 5 * rep["n_left"] == 20
    assert cli_main(["shape", "import", *photos, "--max-spheres", "30", "--out", str(tmp_path / "c")]) == 0
    rep = json.loads((tmp_path / "c" / "report.json").read_text())
    assert rep["budget"] == "max_spheres" and rep["n_spheres"] == 30
    capsys.readouterr()


def test_template_is_in_principal_frame(tmp_path):
    from shapes.pipeline import import_pebble
    t, r = import_pebble(SET / "main.png", SET / "left.png", SET / "top.png", marker_mm=5.0)
    assert r["n_spheres"] == 100  # default budget: high_budget(5) = 20 x n_main
    from shapes.massprops import mass_properties
    mp = mass_properties(t.centers, t.radii, t.density)
    np.testing.assert_allclose(mp.com, 0.0, atol=2e-6)
    np.testing.assert_allclose(np.abs(np.diag(mp.axes)), 1.0, atol=1e-3)
    assert t.inertia[0] <= t.inertia[1] <= t.inertia[2]
    assert abs(t.mass / (t.volume * 2777.0) - 1) < 1e-12
    assert abs(t.extent[0] * 1e3 / 13.5 - 1) < 0.03


def test_library_generation_and_bundled_library():
    items = make_library(count=2, seed=7, n_main=3, max_spheres=60)
    for t, r in items:
        assert abs(r["volume_mm3"] / r["true_volume_mm3"] - 1) < 0.08
        assert min(r["iou"].values()) > 0.9 and r["n_spheres"] == 60 == len(t.radii)
        np.testing.assert_allclose([r["length_mm"], r["width_mm"], r["height_mm"]], r["true_dims_mm"], rtol=0.03)
    # the library keeps the compact DEM count n_main x n_left by default (imports default to 20 x n_main)
    (t, r), = make_library(count=1, seed=7, n_main=3)
    assert r["budget"] == "paper" and t.meta["budget"] == "paper" and r["n_spheres"] == 3 * r["n_left"]
    lib = load_library()
    assert len(lib) == 50
    index = json.loads((Path(__file__).resolve().parents[1] / "assets" / "library" / "library.json").read_text())
    assert index["n_main"] == 4 and index["mode"] == "fitted" and index["max_spheres"] is None
    from shapes.curves import n_left_rule
    counts = []
    for t, e in zip(lib, index["templates"]):
        assert t.name == e["name"]
        n_left = n_left_rule(4, e["length_mm"], e["width_mm"])
        # the budget follows the photo dimensions, which agree with the clump's to ~1 %
        # less the balls the fit shrank below MIN_BALL_FRACTION of the largest, which are left out
        placed = t.n_spheres + t.meta["n_spheres_dropped"]
        assert t.n_spheres == e["n_spheres"] and placed in {4 * n_left, 4 * (n_left + 1), 4 * (n_left - 1)}
        assert t.radii.min() >= MIN_BALL_FRACTION * t.radii.max()
        assert t.meta["n_main"] == 4 and "coefficients" in t.meta and "metrics" in t.meta
        assert min(e["iou"].values()) > 0.8 and abs(e["volume_mm3"] / e["true_volume_mm3"] - 1) < 0.12
        counts.append(placed)
    n_left_mean = np.mean([n_left_rule(4, e["length_mm"], e["width_mm"]) for e in index["templates"]])
    assert abs(np.mean(counts) - 4 * n_left_mean) < 0.5 and 10 <= np.mean(counts) <= 15
    ext = np.array([t.extent for t in lib]) * 1e3
    assert 7.77 <= ext[:, 0].min() and ext[:, 0].max() <= 29.17 * 1.03
    assert abs(ext[:, 0].mean() - 15.98) < 2.0 and abs(ext[:, 2].mean() - 6.77) < 1.0
    d = sample_dims(np.random.default_rng(0), 4000)
    assert abs(d[:, 0].mean() - 15.98) < 0.4 and abs(d[:, 1].mean() - 11.82) < 0.6 and abs(d[:, 2].mean() - 6.77) < 0.4
    assert d[:, 0].min() >= 7.77 and d[:, 0].max() <= 29.17


def test_accuracy_sweep_cli(tmp_path, capsys):
    out = tmp_path / "acc"
    assert cli_main(["shape", "accuracy", "--dir", str(SET), "--out", str(out)]) == 0
    rows = json.loads((out / "accuracy.json").read_text())["rows"]
    assert [r["n_main"] for r in rows] == [3, 5, 10, 15] * 3
    assert [(r["mode"], r["budget"]) for r in rows[::4]] == [("paper", "paper"), ("fitted", "paper"), ("fitted", "high")]
    paper, fitted, high = rows[:4], rows[4:8], rows[8:]
    assert [r["n_spheres"] for r in fitted] == [r["n_spheres"] for r in paper]
    assert [r["n_spheres"] for r in high] == [60, 100, 200, 300]
    for p, f in zip(paper, fitted):
        iou = lambda r: (r["iou_main"] + r["iou_left"] + r["iou_top"]) / 3  # noqa: E731
        assert iou(f) > iou(p) and abs(f["volume_error"]) < abs(p["volume_error"])
    worst = [min(r["iou_main"], r["iou_left"], r["iou_top"]) for r in high]
    assert min(worst[1:]) >= 0.95 and worst[0] > 0.94  # 60 spheres (n_main 3): measured 0.9495
    assert (out / "accuracy.png").stat().st_size > 10000 and (out / "accuracy.csv").is_file()


def test_a_pebble_of_no_gravel_size_is_written_with_a_warning_naming_the_scale(tmp_path, capsys):
    """A marker's side typed as the pixel size (5 mm per pixel) gives a pebble metres long: it is
    written (the command did what it was told) with a warning on stderr that names the scale."""
    photos = ["--main", str(SET / "main.png"), "--left", str(SET / "left.png"), "--top", str(SET / "top.png")]
    assert cli_main(["shape", "import", *photos, "--mm-per-px", "5", "--mode", "paper", "--out", str(tmp_path / "a")]) == 0
    rep = json.loads((tmp_path / "a" / "report.json").read_text())
    err = capsys.readouterr().err
    assert rep["length_mm"] > 1000 and f"the pebble is {rep['length_mm']:.4g} mm long, outside gravel's 2-256 mm" in err
    assert "--mm-per-px 5 is the size of one pixel; a scale marker's side goes in --marker-mm" in err
    assert cli_main(["shape", "import", *photos, "--marker-mm", "5", "--mode", "paper", "--out", str(tmp_path / "b")]) == 0
    # the right scale: no size warning (the import's own checks may still print theirs: report.json warnings)
    err = capsys.readouterr().err
    rep = json.loads((tmp_path / "b" / "report.json").read_text())
    assert "gravel" not in err and "--mm-per-px" not in err
    assert err.count("warning: ") == len(rep["warnings"])
