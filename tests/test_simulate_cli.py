"""`arrester simulate` on a bench-format scene: output keys, JSON line, bad input."""
import json

import numpy as np
import pytest

from workbench.cli import main


def _scene(path, n=12):
    rng = np.random.default_rng(0)
    pos, radii, owner = [], [], []
    for c in range(n):
        centre = np.array([0.02 + 0.03 * (c % 4), 0.02 + 0.03 * (c // 4), 0.01])
        for k in range(3):
            pos.append(centre + [0.004 * (k - 1), 0, 0])
            radii.append(0.004)
            owner.append(c)
    np.savez(path, pos=np.array(pos), radii=np.array(radii), owner=np.array(owner),
             box=np.array([0.13, 0.1, 0.1]), density=2777.0)


def test_simulate_writes_final_scene_and_one_json_line(tmp_path, capsys):
    scene, out = tmp_path / "scene.npz", tmp_path / "final.npz"
    _scene(scene)
    rc = main(["simulate", str(scene), "--time", "0.2", "--threads", "1", "--out", str(out)])
    assert rc == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("spheres", "clumps", "steps", "dt", "wall_s", "sphere_steps_per_s", "contacts", "kinetic_energy"):
        assert key in line
    assert line["spheres"] == 36 and line["clumps"] == 12
    assert line["steps"] * line["dt"] == pytest.approx(0.2, rel=1e-3)
    z = np.load(out)
    for key in ("pos", "radii", "owner", "box", "density", "clump_pos", "clump_vel", "clump_angvel"):
        assert key in z.files
    # the clumps fell onto the floor: lowest sphere bottoms touch z = 0
    assert (z["pos"][:, 2] - z["radii"]).min() == pytest.approx(0.0, abs=1e-4)
    assert z["clump_pos"].shape == (12, 3)


@pytest.mark.parametrize("args, words", [
    (["--time", "-1"], "--time"),
    (["--time", "0.01", "--dt", "1"], "critical"),
    (["--time", "0.01", "--threads", "99"], "--threads"),
])
def test_simulate_bad_input(tmp_path, capsys, args, words):
    scene = tmp_path / "scene.npz"
    _scene(scene)
    rc = main(["simulate", str(scene), *args, "--out", str(tmp_path / "f.npz")])
    assert rc == 2 and words in capsys.readouterr().err
    assert not (tmp_path / "f.npz").exists()


def test_simulate_missing_keys(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    np.savez(bad, pos=np.zeros((3, 3)))
    assert main(["simulate", str(bad), "--time", "0.01", "--out", str(tmp_path / "f.npz")]) == 2
    assert "radii" in capsys.readouterr().err


def test_an_unstable_run_is_reported_without_a_traceback(tmp_path, capsys):
    """Two pebbles placed half inside each other fly apart faster than the speed limit: the
    SimulationError's message, exit code 1, no traceback and no half-written output."""
    scene, out = tmp_path / "overlap.npz", tmp_path / "f.npz"
    pos = np.array([[0.05, 0.05, 0.01], [0.054, 0.05, 0.01]])
    np.savez(scene, pos=pos, radii=np.array([0.004, 0.004]), owner=np.array([0, 1]),
             box=np.array([0.1, 0.1, 0.1]), density=2777.0)
    rc = main(["simulate", str(scene), "--time", "0.05", "--threads", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "unstable" in err and "overlaps" in err and "Traceback" not in err
    assert not out.exists()


def test_an_unstable_bed_or_press_of_a_study_names_its_run(tmp_path, monkeypatch):
    """A study's bed or press that blows up says which one (file and settings), not only why."""
    from dem.config import preset
    from dem.errors import SimulationError
    from dem.procedure import CompressionTest
    from dem import studies

    def blow_up(self, *a, **k):
        raise SimulationError("simulation unstable at t=0.5 s")

    cfg = preset("tiny").check()
    monkeypatch.setattr(CompressionTest, "build_bed", blow_up)
    with pytest.raises(SimulationError, match=r"laying bed_x\.npz \(seed 1, layer 0\.06 m, 0\.2 m/s, friction 0\.4, "
                                              r"effects none\): simulation unstable"):
        studies.ensure_bed(cfg, tmp_path / "bed_x.npz")
    assert not (tmp_path / "bed_x.npz").exists()
    monkeypatch.setattr(studies, "press_from_bed", lambda c, p, progress=None: blow_up(None))
    with pytest.raises(SimulationError, match=r"pressing run_y \(.*effects viscous_damping 0\.9\)"):
        studies._press_job({**cfg.to_dict(), "effects": {"viscous_damping": 0.9}}, "bed.npz",
                           str(tmp_path / "run_y"), 0)
