"""CLI outputs, template frame, the bundled library and the accuracy sweep."""
import json
from pathlib import Path

import numpy as np

from shapes import load_library
from shapes.library import make_library, sample_dims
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


def test_template_is_in_principal_frame(tmp_path):
    from shapes.pipeline import import_pebble
    t, r = import_pebble(SET / "main.png", SET / "left.png", SET / "top.png", marker_mm=5.0)
    from shapes.massprops import mass_properties
    mp = mass_properties(t.centers, t.radii, t.density)
    np.testing.assert_allclose(mp.com, 0.0, atol=2e-6)
    np.testing.assert_allclose(np.abs(np.diag(mp.axes)), 1.0, atol=1e-3)
    assert t.inertia[0] <= t.inertia[1] <= t.inertia[2]
    assert abs(t.mass / (t.volume * 2777.0) - 1) < 1e-12
    assert abs(t.extent[0] * 1e3 / 13.5 - 1) < 0.03


def test_library_generation_and_bundled_library():
    items = make_library(count=2, seed=7, n_main=3)
    for t, r in items:
        assert abs(r["volume_mm3"] / r["true_volume_mm3"] - 1) < 0.08
        assert min(r["iou"].values()) > 0.9
        np.testing.assert_allclose([r["length_mm"], r["width_mm"], r["height_mm"]], r["true_dims_mm"], rtol=0.03)
    lib = load_library()
    assert len(lib) == 50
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
    assert [r["n_main"] for r in rows] == [3, 5, 10, 15, 3, 5, 10, 15]
    fitted = [r for r in rows if r["mode"] == "fitted"]
    paper = [r for r in rows if r["mode"] == "paper"]
    assert fitted[0]["n_spheres"] < fitted[-1]["n_spheres"] and paper[0]["n_spheres"] < paper[-1]["n_spheres"]
    assert min(r["iou_main"] for r in fitted) > max(r["iou_main"] for r in paper) - 0.02
    assert (out / "accuracy.png").stat().st_size > 10000 and (out / "accuracy.csv").is_file()
