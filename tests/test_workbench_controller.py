"""The workbench controller and app driven headless: settings reach the test at a step boundary, pause
pauses, frames are published, errors are shown and the app stays usable, exports and the CLI."""
from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from workbench.app import SCENES, WorkbenchApp, make_controller, run_headless

pytestmark = pytest.mark.skipif(not SCENES["tiny"][1].exists(), reason="embedded tiny bed missing")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def app(tmp_path):
    ctl = make_controller(scene="tiny", work_dir=tmp_path / "work", threads=1)
    a = WorkbenchApp(ctl, port=free_port()).start()
    ctl.wait_for(lambda f: f.phase == "ready" and f.n_clumps > 0, 60)
    yield a
    a.stop()


def sim_state(ctl, fn, timeout=10.0):
    """Evaluate fn(test) on the simulation thread (between steps) and return its value."""
    box = {}
    ctl.call(lambda t: box.setdefault("v", fn(t)))
    end = time.monotonic() + timeout
    while "v" not in box:
        assert time.monotonic() < end, "simulation thread did not run the call"
        time.sleep(0.01)
    return box["v"]


def wait_shown(app, frame, timeout=10.0):
    end = time.monotonic() + timeout
    while app.view.frame is None or app.view.frame.seq < frame.seq:
        assert time.monotonic() < end, "the UI thread did not send the frame"
        time.sleep(0.02)


def test_opens_ready_to_press_with_scene(app):
    fr = app.controller.latest()
    wait_shown(app, fr)
    assert fr.phase == "ready" and fr.n_clumps == 16 and fr.porosity is not None
    # one batched mesh per template, instances are the clumps
    shown = sum(len(g) for g in app.view._groups)
    assert shown == fr.n_clumps
    assert app.server.get_host() == "127.0.0.1"


def test_plate_speed_slider_reaches_simulation_at_step_boundary(app):
    ctl = app.controller
    ctl.press()
    ctl.wait_for(lambda f: f.phase == "pressing" and f.steps > 0, 30)
    app.plate_speed_slider.value = 7.5  # fires the callback like a browser would
    ctl.wait_for(lambda f: abs(f.settings["plate_velocity"] - 7.5e-3) < 1e-12, 10)
    name, value, step = ctl.applied_log[-1]
    assert name == "plate_velocity" and value == pytest.approx(7.5e-3) and isinstance(step, int)
    wall_v, cfg_v, phase = sim_state(ctl, lambda t: (float(t.sim.w_vel[t.sim.wall_names.index("plate"), 2]),
                                                     t.cfg.plate_velocity, t.phase))
    assert cfg_v == pytest.approx(7.5e-3)
    # the tiny bed's press can reach its depth before this check runs: the plate then stands still
    assert wall_v == pytest.approx(-7.5e-3) if phase == "pressing" else (phase == "done" and wall_v == 0.0)


def test_friction_and_damping_apply_live(app):
    ctl = app.controller
    app.friction_slider.value = 0.25
    app.damping_slider.value = 0.5
    ctl.wait_for(lambda f: f.settings["friction"] == 0.25 and f.settings["damping"] == 0.5, 10)
    mu, alpha = sim_state(ctl, lambda t: (float(t.sim.mu_tab[0, 0]), t.sim.damping))
    assert mu == pytest.approx(0.25) and alpha == pytest.approx(0.5)


def test_pause_really_pauses(app):
    ctl = app.controller
    app.plate_speed_slider.value = 0.5  # slow, so the press lasts
    ctl.press()
    s0 = ctl.wait_for(lambda f: f.phase == "pressing" and f.steps > 0, 30).steps
    ctl.wait_for(lambda f: f.steps > s0, 10)
    app.pause_button._impl.props  # the handle exists
    ctl.pause()
    paused = ctl.wait_for(lambda f: f.paused, 10)
    steps_a = sim_state(ctl, lambda t: t.sim.steps)
    time.sleep(0.6)
    steps_b = sim_state(ctl, lambda t: t.sim.steps)
    assert steps_a == steps_b, "steps advanced while paused"
    assert paused.phase == "pressing"
    ctl.resume()
    ctl.wait_for(lambda f: not f.paused and f.steps > steps_b, 10)


def test_frames_are_published_and_sent(app):
    ctl = app.controller
    sent0 = app.frames_sent
    app.plate_speed_slider.value = 0.5
    ctl.press()
    f1 = ctl.wait_for(lambda f: f.phase == "pressing" and f.steps > 0, 30)
    f2 = ctl.wait_for(lambda f: f.seq > f1.seq + 3, 10)
    assert f2.steps > f1.steps and len(f2.record["force_N"]) >= 1
    end = time.monotonic() + 5
    while app.frames_sent < sent0 + 3 and time.monotonic() < end:
        time.sleep(0.05)
    assert app.frames_sent >= sent0 + 3
    assert "pressing" in app.status.content and "steps/s" in app.status.content


def test_bed_setting_waits_for_a_new_bed(app):
    ctl = app.controller
    app.n_main_slider.value = 6
    fr = ctl.wait_for(lambda f: "n_main" in f.pending_bed, 10)
    assert fr.phase == "ready" and "new bed" in fr.message
    wait_shown(app, fr)
    assert "needs a new bed" in app.bed_note.content
    app.n_main_slider.value = 4  # back to the bed's value: nothing pending
    ctl.wait_for(lambda f: "n_main" not in f.pending_bed, 10)


def test_simulation_error_is_shown_and_app_stays_usable(app):
    ctl = app.controller
    app.plate_speed_slider.value = 0.5
    ctl.press()
    ctl.wait_for(lambda f: f.phase == "pressing", 30)
    ctl.call(lambda t: t.sim.c_vel.__setitem__(0, np.nan))  # a broken state: the engine raises
    fr = ctl.wait_for(lambda f: f.error is not None, 20)
    assert "unstable" in fr.error
    wait_shown(app, fr)
    assert app.error_box.visible and "unstable" in app.error_box.content
    app.press_button  # the UI still answers commands:
    ctl.reset()
    fr = ctl.wait_for(lambda f: f.phase == "ready" and f.error is None, 30)
    ctl.press()
    ctl.wait_for(lambda f: f.phase == "pressing" and f.steps > fr.steps, 30)


def test_bad_command_is_shown_without_stopping(app):
    ctl = app.controller
    ctl.press()
    ctl.wait_for(lambda f: f.phase in ("pressing", "done"), 30)
    ctl.press()  # not ready any more: an error message, the run goes on
    fr = ctl.wait_for(lambda f: f.error is not None and "ready" in f.error, 10)
    assert not ctl.faulted


def test_export_writes_outputs(app, tmp_path):
    ctl = app.controller
    ctl.press()
    ctl.wait_for(lambda f: f.phase == "done", 60)
    got = {}
    ctl.export(tmp_path / "exp", done=lambda r: got.update(r=r))
    ctl.wait_for(lambda f: "r" in got, 20)
    paths = got["r"]
    assert set(paths) >= {"csv", "summary", "png", "vtk"}
    lines = (tmp_path / "exp" / "force_displacement.csv").read_text().splitlines()
    assert lines[0].startswith("test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N")
    assert len(lines) > 10
    vtk = (tmp_path / "exp" / "spheres.vtk").read_text()
    # one point per sphere of the embedded bed
    from dem.engine import Simulation
    from workbench.app import SCENES
    spheres = Simulation.load(SCENES["tiny"][1]).n_spheres
    assert f"POINTS {spheres} double" in vtk and "VECTORS velocity double" in vtk
    assert (tmp_path / "exp" / "force_displacement.png").read_bytes()[:4] == b"\x89PNG"


def test_headless_cli(tmp_path):
    from workbench.cli import main
    out = tmp_path / "hl"
    assert main(["ui", "--headless", "--scene", "tiny", "--threads", "1", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["max_displacement_mm"] == pytest.approx(1.0, abs=0.01)
    assert (out / "force_displacement.png").exists() and (out / "force_displacement.csv").exists()


def test_cli_rejects_bad_input(tmp_path, capsys):
    from workbench.cli import main
    assert main(["ui", "--headless", "--port", "0"]) == 2
    assert main(["ui", "--headless", "--bed", str(tmp_path / "nope.npz")]) == 2
    assert main(["ui", "--headless", "--set", "bogus=1"]) == 2
    assert "error:" in capsys.readouterr().err


def test_a_served_workbench_leaves_the_browser_a_core(monkeypatch, tmp_path):
    """A parallel step waits for its slowest thread: while a page is served the simulation runs on
    every core but one (benchmarks/workbench_threads.py), unless --threads says otherwise."""
    from workbench import app as app_module

    assert app_module.serving_threads(cores=2) == 1
    assert app_module.serving_threads(cores=8) == 7
    assert app_module.serving_threads(cores=1) == 1
    assert app_module.serving_threads(threads=2, cores=2) == 2
    seen = {}

    class Stop(Exception):
        pass

    class FakeApp:
        def __init__(self, controller, host, port):
            seen["threads"] = controller.threads

        def start(self):
            raise Stop

    monkeypatch.setattr(app_module, "WorkbenchApp", FakeApp)
    monkeypatch.setattr(app_module, "serving_threads", lambda threads=None, cores=None: threads or 5)
    with pytest.raises(Stop):
        app_module.serve(scene="tiny", work_dir=tmp_path)
    assert seen["threads"] == 5
    with pytest.raises(Stop):
        app_module.serve(scene="tiny", work_dir=tmp_path, threads=3)
    assert seen["threads"] == 3
