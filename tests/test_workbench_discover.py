"""The Discover tab on a real viser server, without a browser: uploads are checked and parsed (bad ones
show their problem in the page), a run goes to the panel's own worker thread, progress reaches the
handles, and the answer, report and plot are shown; errors in a run show and the tab stays usable."""
from __future__ import annotations

import json
import re
import socket
import threading

import numpy as np
import pytest

from dem.errors import InputError, Stopped
from workbench.discover_panel import (MAX_UPLOAD_BYTES, DiscoverPanel, check_csv_upload, report_for_page,
                                      scene_config, time_left)

HEADER = "test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N\n"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measured_csv(tests=(("A", 0.005, 0.03), ("B", 0.02, 0.03)), header=HEADER) -> bytes:
    rows = [f"{n},{v},{h},{0.2 * (k + 1):.3f},{10.0 * (k + 1) ** 1.5:.3f}\n"
            for n, v, h in tests for k in range(8)]
    return (header + "".join(rows)).encode()


def fake_report(out, tests) -> dict:
    """What dem.discovery.discover writes: report.json, report.md (linking discovery.png), discovery.png."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rep = {"missing_effect": "rolling_resistance", "strength": 0.123, "strength_unit": "-",
           "friction_baseline": 0.41, "friction_with_effect": 0.37, "gap_before": 12.5, "gap_after": 3.25,
           "confidence": 0.97, "reason": "rolling_resistance has the lowest AIC", "runs": 42,
           "strength_range": {"low": 0.1, "high": 0.15, "delta_chi2": 4.0, "reaches_design_edge": False},
           "tie": {"contenders": [{"effect": "rolling_resistance"}, {"effect": "wall_friction"}], "tie_aic": 2.0}}
    (out / "report.json").write_text(json.dumps(rep))
    (out / "report.md").write_text("# Discovery report\n\n**Missing effect: `rolling_resistance`**\n\n"
                                   "| test | points |\n|---|---|\n"
                                   + "".join(f"| {t.name} | {len(t.d)} |\n" for t in tests)
                                   + "\n![measured, baseline and improved curves](discovery.png)\n")
    fig, ax = plt.subplots(figsize=(4, 3), dpi=50)
    for t in tests:
        ax.plot(t.d, t.f, ".")
    fig.savefig(out / "discovery.png")
    plt.close(fig)
    return rep


@pytest.fixture()
def server():
    import viser
    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield s
    s.stop()


def test_upload_checks_and_errors_shown_in_page(server, tmp_path):
    panel = DiscoverPanel(server, tmp_path / "work", discover_fn=lambda *a, **k: pytest.fail("must not run"))
    try:
        # binary: refused before anything parses it, nothing stored
        assert panel.receive("photo.png", b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x01") is None
        assert panel.error_box.visible and "not UTF-8 text" in panel.error_box.content
        assert "photo.png" in panel.error_box.content and panel.run_button.disabled
        assert not (tmp_path / "work" / "discover" / "measured.csv").exists()
        with pytest.raises(InputError, match="upload is empty"):
            check_csv_upload("x.csv", b"")
        with pytest.raises(InputError, match="limit"):
            check_csv_upload("x.csv", b"a" * (MAX_UPLOAD_BYTES + 1))
        with pytest.raises(InputError, match="NUL"):
            check_csv_upload("x.csv", b"a,b\x00\n")
        # wrong columns: the parser's message, naming the user's file and not our storage path
        bad = measured_csv(header="test,plate_velocity_m_s,displacement_mm,force_N\n")
        assert panel.receive("lab.csv", bad) is None
        msg = panel.error_box.content
        assert "missing column(s) layer_thickness_m" in msg and "lab.csv" in msg
        assert str(tmp_path) not in msg and panel.run_button.disabled and not panel.tests_box.visible
        # run without tests: said in the page, nothing queued
        assert panel.run() is False and "upload a measured CSV first" in panel.error_box.content
        # a good file (with a byte-order mark): stored under the fixed name, tests listed, Run enabled
        tests = panel.receive("../../evil name.csv", b"\xef\xbb\xbf" + measured_csv())
        assert tests is not None and [t.name for t in tests] == ["A", "B"]
        stored = tmp_path / "work" / "discover" / "measured.csv"
        assert stored.read_bytes() == measured_csv()
        assert sorted(p.name for p in stored.parent.iterdir()) == ["measured.csv"]
        assert not panel.error_box.visible and not panel.run_button.disabled
        assert panel.tests_box.visible and "| A | 5 | 30 | 8 |" in panel.tests_box.content
        # bad settings: shown, nothing queued
        panel.friction_range.value = "0.6:0.2"
        assert panel.run() is False and "need LO &lt; HI" in panel.error_box.content
        panel.friction_range.value = "0.4"  # one friction, measured on its own: kept fixed
        _, s = panel.settings()
        assert s.fixed_friction and list(s.frictions) == [0.4]
        panel.friction_range.value = "abc"
        assert panel.run() is False and "expected LO:HI" in panel.error_box.content
    finally:
        panel.stop()


def test_a_file_with_porosities_is_designed_with_laid_beds_unless_unticked(server, tmp_path):
    from dem.discovery import TINY_LAID_LEVELS, TINY_LEVELS
    panel = DiscoverPanel(server, tmp_path / "work", discover_fn=lambda *a, **k: pytest.fail("must not run"))
    try:
        panel.scene.value = "tiny test scene"
        # the tiny scene brings the CI tests' design: 3 packings, 4 frictions (5 with porosities)
        assert (panel.design_seeds.value, panel.effect_seeds.value, panel.noise_seeds.value) == (3, 3, 2)
        assert panel.receive("m.csv", measured_csv()) is not None  # no porosity column
        assert "porosity" not in panel.tests_box.content
        _, s = panel.settings()
        assert s.levels == TINY_LEVELS and s.friction_levels == 4 and s.design_seeds == 3
        rows = measured_csv(header=HEADER.replace("\n", ",porosity\n")).decode().splitlines()
        with_phi = "\n".join([rows[0]] + [r + ",0.4123" for r in rows[1:]]) + "\n"
        assert panel.receive("m.csv", with_phi.encode()) is not None
        assert "porosity |" in panel.tests_box.content and "| 0.4123 |" in panel.tests_box.content
        _, s = panel.settings()
        assert s.use_porosity and s.levels == TINY_LAID_LEVELS and s.friction_levels == 5
        assert panel.friction_range.value == "0.1:0.6" and s.friction_range == (0.1, 0.6)  # the laid design's
        panel.use_porosity.value = False
        _, s = panel.settings()
        assert not s.use_porosity and s.levels == TINY_LEVELS
        panel.scene.value = "quick preset"  # back to one packing: a preset's press takes tens of seconds
        _, s = panel.settings()
        assert (s.design_seeds, s.effect_seeds, s.friction_levels) == (1, 1, 5)
        # the poured tiny scene: the tiny design, its beds rained with friction and little damping
        panel.scene.value = "tiny poured scene"
        panel.use_porosity.value = True
        cfg, s = panel.settings()
        assert (s.design_seeds, s.friction_levels) == (3, 5) and s.levels == TINY_LAID_LEVELS
        assert cfg.rain_damping == 0.05 and cfg.rain_friction == 0.2 and cfg.laying_effects
        assert s.friction_range == (0.1, 0.6)
        panel.friction_range.value = "0.05:0.5"  # edited by hand: kept through scene changes
        panel.scene.value = "quick preset"
        assert panel.settings()[1].friction_range == (0.05, 0.5)
    finally:
        panel.stop()


def test_the_tab_shows_what_a_run_will_simulate_and_what_is_cached(server, tmp_path):
    """The plan follows the file and the settings: the tiny design on two tests of one thickness is
    4 frictions x 3 packings x 2 tests for the baseline and 10 effect levels x 4 frictions x 3
    packings x 2 tests (264 presses) on 12 beds (a bed is settled with the friction it is pressed
    with); a press already in the runs folder is not run again, and its bed not laid."""
    from dem.discovery import Discovery, run_name
    panel = DiscoverPanel(server, tmp_path / "work", discover_fn=lambda *a, **k: pytest.fail("must not run"))
    try:
        panel.scene.value = "tiny test scene"
        assert not panel.plan_box.visible  # no file yet
        assert panel.receive("m.csv", measured_csv()) is not None
        assert panel.plan_box.visible
        assert "the design has 264 presses, 264 still to run on 12 beds still to lay;" in panel.plan_box.content
        # the design's 3 packings are the noise's too; the baseline's and the effect's real runs: 2 x 3 x 2
        assert "at least 12 presses for the noise and the real runs" in panel.plan_box.content
        assert re.search(r"The longest press takes at least [1-9][0-9,]* time steps", panel.plan_box.content)
        panel.effect_seeds.value = 1
        panel.design_seeds.value = 1
        assert "88 presses, 88 still to run on 4 beds" in panel.plan_box.content
        assert "at least 10 presses" in panel.plan_box.content  # 3 noise packings + 2 real runs, x 2 tests
        cfg, settings = panel.settings()
        base, _, _ = Discovery(cfg, panel.tests, settings, tmp_path / "x")._design_configs()
        done = tmp_path / "work" / "discover" / "runs" / run_name(base[0])
        done.mkdir(parents=True)
        (done / "summary.json").write_text("{}")
        panel.noise_seeds.value = 3  # any change plans again
        assert "88 presses, 87 still to run on 4 beds still to lay (1 reused" in panel.plan_box.content
        # after a run the plan says what the next one still needs
        def press_everything(cfg, tests, out, settings, runs_dir=None, **kw):
            base, _, fx = Discovery(cfg, tests, settings, out)._design_configs()
            for c in base + [c for _, c in fx]:
                (runs_dir / run_name(c)).mkdir(parents=True, exist_ok=True)
                (runs_dir / run_name(c) / "summary.json").write_text("{}")
            raise InputError("the fake discovery ends here")

        panel.discover_fn = press_everything
        assert panel.run() is True and panel.wait_idle(15)
        assert "88 presses, 0 still to run on 0 beds still to lay (88 reused" in panel.plan_box.content
        panel.friction_range.value = "abc"
        assert "cannot plan a run" in panel.plan_box.content and "expected LO:HI" in panel.plan_box.content
        panel.friction_range.value = "0.2:0.6"
        # a plate speed no design can afford to press: the plan says why, naming the user's file
        assert panel.receive("creep.csv", measured_csv(tests=(("A", 3e-6, 0.03),))) is not None
        assert "cannot plan a run: `creep.csv`: test 'A' is pressed at 3e-06 m/s" in panel.plan_box.content
        assert "press_mass_scale=" in panel.plan_box.content
    finally:
        panel.stop()


def test_time_left_follows_the_pace_of_the_presses_done():
    assert time_left(5.0, 3, 10) is None and time_left(30.0, 1, 10) is None  # too early to tell
    assert time_left(20.0, 4, 0) is None
    assert time_left(20.0, 4, 12) == "about 60 s left"
    assert time_left(60.0, 2, 100) == "about 50 min left"
    assert time_left(600.0, 10, 1000) == "about 16.7 h left"


def test_run_on_worker_thread_shows_progress_answer_report_and_plot(server, tmp_path):
    seen, started, release = [], threading.Event(), threading.Event()

    def fake_discover(cfg, tests, out, settings, runs_dir=None, beds_dir=None, log=print, progress=None, **kw):
        seen.append({"thread": threading.current_thread().name, "cfg": cfg, "settings": settings, "out": out,
                     "runs": runs_dir, "beds": beds_dir, "tests": [t.name for t in tests], "kw": kw})
        started.set()
        assert release.wait(10)
        log("design: 12 runs, 0 already done, 12 to run")
        progress("design: beds", 2, 5, "bed")
        seen.append((panel.progress.value, panel.status.content, panel.run_button.disabled))
        for done in (0, 3, 6):
            progress("design", done, 12)
            seen.append((panel.progress.value, panel.status.content, panel.run_button.disabled))
        progress("noise", 1, 3)
        seen.append((panel.progress.value, panel.status.content, panel.run_button.disabled))
        return fake_report(out, tests)

    panel = DiscoverPanel(server, tmp_path / "work", discover_fn=fake_discover)
    try:
        assert panel.receive("m.csv", measured_csv()) is not None
        panel.scene.value = "tiny test scene"
        panel.friction_range.value = "0.25:0.55"
        panel.noise_seeds.value = 3
        panel.design_seeds.value = 2
        panel.effect_seeds.value = 2
        assert panel.run() is True
        assert started.wait(10)
        assert panel.run_button.disabled and panel.run() is False  # one run at a time
        release.set()
        assert panel.wait_idle(15), "the discovery did not finish"
        assert panel.last_error is None, panel.last_error
        call = seen[0]
        assert call["thread"] == "arrester-discover"
        work = tmp_path / "work" / "discover"
        assert call["out"] == work / "run_1" and call["runs"] == work / "runs" and call["beds"] == work / "beds"
        assert call["tests"] == ["A", "B"] and (work / "run_1" / "measured.csv").exists()
        s = call["settings"]
        assert s.friction_range == (0.25, 0.55) and s.noise_seeds == 3 and s.design_seeds == 2
        assert s.effect_seeds == 2
        from dem.discovery import TINY_LEVELS
        assert s.levels == TINY_LEVELS and call["cfg"] == scene_config("tiny test scene")
        assert call["cfg"].kn == pytest.approx(1e5)
        # progress reached the handles while running
        assert [v for v, _, _ in seen[1:]] == pytest.approx([40.0, 0.0, 25.0, 50.0, 100 / 3])
        assert "**design: beds** · 2 / 5 beds laid" in seen[1][1]
        assert "**design** · 6 / 12 presses" in seen[4][1] and "**noise** · 1 / 3" in seen[5][1]
        assert all(disabled for _, _, disabled in seen[1:])
        assert "12 to run" in panel.log_box.content
        # the answer, the report without its image link, the plot, Run back on
        assert "**done**" in panel.status.content and not panel.progress.visible
        ans = panel.answer.content
        assert panel.answer.visible and "rolling_resistance" in ans and "0.123" in ans
        assert "12.5 N → 3.25 N" in ans and "42 simulations" in ans
        assert "range 0.1 to 0.15" in ans and "as close: `wall_friction`" in ans
        assert panel.report.visible and "Discovery report" in panel.report.content
        assert "discovery.png" not in panel.report.content and "| A | 8 |" in panel.report.content
        assert panel.figure.visible and panel.figure.image.shape == (150, 200, 3)
        assert not panel.run_button.disabled
        assert panel.last_report["missing_effect"] == "rolling_resistance"
        # a second run gets its own folder
        release.set()
        assert panel.run() is True and panel.wait_idle(15)
        assert seen[6]["out"] == work / "run_2" and (work / "run_2" / "report.md").exists()
    finally:
        panel.stop()


def test_run_error_is_shown_and_tab_stays_usable(server, tmp_path):
    calls = []

    def failing(cfg, tests, out, settings, progress=None, **kw):
        calls.append(out)
        progress("design", 1, 4)
        if len(calls) == 1:
            raise RuntimeError("press <b>blew</b> up")
        raise InputError("measured test 'A': layer thickness too large")

    panel = DiscoverPanel(server, tmp_path / "work", discover_fn=failing)
    try:
        panel.receive("m.csv", measured_csv())
        assert panel.run() and panel.wait_idle(10)
        assert panel.error_box.visible and "RuntimeError: press &lt;b&gt;blew&lt;/b&gt; up" in panel.error_box.content
        assert "**failed**" in panel.status.content and not panel.progress.visible
        assert not panel.run_button.disabled and panel._thread.is_alive()
        assert panel.run() and panel.wait_idle(10)
        assert "layer thickness too large" in panel.error_box.content and len(calls) == 2
    finally:
        panel.stop()



def test_stop_ends_a_running_discovery_at_its_next_message_and_the_tab_stays_usable(server, tmp_path):
    presses, started = [], threading.Event()

    def endless(cfg, tests, out, settings, log=print, progress=None, should_stop=None, **kw):
        started.set()
        for done in range(10 ** 6):  # a discovery that would run for hours
            if should_stop():  # as run_presses asks it while the simulations run
                presses.append("asked")
                raise Stopped("stopped on request")
            presses.append(done)
            threading.Event().wait(0.002)
        return fake_report(out, tests)

    panel = DiscoverPanel(server, tmp_path / "work", discover_fn=endless)
    try:
        assert panel.stop_button.disabled and panel.request_stop() is False  # nothing to stop
        panel.receive("m.csv", measured_csv())
        assert panel.run() and started.wait(10)
        assert not panel.stop_button.disabled and panel.run_button.disabled
        assert panel.request_stop() is True
        assert panel.wait_idle(10), "the discovery did not stop"
        assert len(presses) < 10 ** 5 and presses[-1] == "asked"
        assert "**stopped**" in panel.status.content and "reuses them" in panel.status.content
        assert panel.last_error is None and panel.last_report is None and not panel.error_box.visible
        assert not panel.answer.visible and not panel.progress.visible
        assert panel.stop_button.disabled and not panel.run_button.disabled
        assert not (tmp_path / "work" / "discover" / "run_1" / "report.json").exists()
        # a stop asked for one run does not stop the next
        panel.discover_fn = lambda cfg, tests, out, settings, progress=None, **kw: (
            progress("design", 1, 1), fake_report(out, tests))[1]
        assert panel.run() and panel.wait_idle(10)
        assert "**done**" in panel.status.content and panel.last_report["missing_effect"] == "rolling_resistance"
    finally:
        panel.stop()

def test_report_for_page_strips_image_and_escapes_html():
    md = "# Discovery report\n\n| <img src=x onerror=alert(1)> | 1 |\n\n![curves](discovery.png)\n"
    out = report_for_page(md)
    assert out.startswith("### Discovery report") and "discovery.png" not in out
    assert "<img" not in out and "&lt;img" in out


def test_workbench_has_discover_tab(tmp_path):
    from dem.config import preset
    from workbench.app import WorkbenchApp
    from workbench.controller import Controller

    app = WorkbenchApp(Controller(preset("quick"), work_dir=tmp_path / "work"), port=free_port())
    try:
        assert isinstance(app.discover_panel, DiscoverPanel)
        assert app.discover_panel.folder == tmp_path / "work" / "discover"
    finally:
        app.discover_panel.stop()
        app.server.stop()


def test_the_answer_names_a_tie_and_marks_a_fit_on_its_design_edge(tmp_path):
    from workbench.discover_panel import answer_markdown
    rep = {"missing_effect": "rig_compliance", "strength": 8.83e4, "strength_unit": "k_rig [N/m]",
           "strength_range": {"low": 8.63e4, "high": 1.09e5}, "friction_with_effect": 0.41, "friction_baseline": 0.35,
           "gap_before": 58.2, "gap_after": 4.6, "confidence": 0.47, "runs": 420,
           "tie": {"contenders": [{"effect": "hertz_contact", "aic": 21.3, "strength": 1e7, "fit_on_design_edge": True},
                                  {"effect": "rig_compliance", "aic": 21.6, "strength": 8.83e4,
                                   "fit_on_design_edge": False}], "decided_by_design_edge": True}}
    text = answer_markdown(rep, tmp_path)
    assert "Missing effect: `rig_compliance`" in text and "8.83e+04 k_rig [N/m]" in text
    assert "as close: `hertz_contact` (fit on its design edge)" in text and "`rig_compliance` (fit" not in text
    assert "porosity gap" not in text  # a file without porosities
    assert "friction 0.410 (baseline 0.350)" in text
    fixed = answer_markdown({**rep, "friction_with_effect": 0.4, "settings": {"friction_fixed": True}}, tmp_path)
    assert "friction 0.400 (fixed)" in fixed and "(baseline" not in fixed  # a friction measured on its own
    text = answer_markdown({**rep, "porosity_gap_before": 0.0362, "porosity_gap_after": 0.0041}, tmp_path)
    assert "porosity gap **0.0362 → 0.0041**" in text and "floor share gap" not in text
    text = answer_markdown({**rep, "base_share_gap_before": 0.2183, "base_share_gap_after": 0.0848}, tmp_path)
    assert "floor share gap **0.218 → 0.085**" in text
    assert "noise's own" not in text  # a report without a gap floor
    text = answer_markdown({**rep, "gap_floor": 3.912}, tmp_path)
    assert "**58.2 N → 4.6 N** (the noise's own: 3.91 N)" in text


def test_the_file_table_shows_each_tests_floor_share_where_the_file_gives_it():
    from dem.discovery import MeasuredTest
    from workbench.discover_panel import tests_markdown
    d = np.linspace(0.1, 2.0, 10)
    tests = [MeasuredTest("A", 0.2, 0.06, d, 100 * d, 0.41, 60 * d), MeasuredTest("B", 0.5, 0.06, d, 100 * d, 0.41)]
    text = tests_markdown(tests)
    assert "| porosity | floor share |" in text and "| 0.4100 | 0.600 |" in text and "| 0.4100 | - |" in text
    assert "floor share" not in tests_markdown(tests[1:])


def test_the_answer_points_out_runs_left_out_as_unstable_and_a_grown_design(tmp_path):
    from workbench.discover_panel import answer_markdown
    rep = {"missing_effect": "none", "strength": None, "reason": "rig_compliance scored best on the surrogate, but "
           "its real runs became unstable", "friction_baseline": 0.2, "gap_before": 39.2, "gap_after": 39.2,
           "confidence": None, "runs": 60,
           "unstable": [{"effect": "viscous_damping", "strength": 0.85, "message": "pressing run_x: ..."}]}
    text = answer_markdown(rep, tmp_path)
    assert "No missing effect" in text and "became unstable" in text
    assert "left out, unstable: `viscous_damping` 0.85" in text
    assert "left out" not in answer_markdown({**rep, "unstable": None}, tmp_path)
    grown = answer_markdown({**rep, "unstable": None, "design_extended": [
        {"effect": "hertz_contact", "level": 3.33e6, "end": "low"}]}, tmp_path)
    assert "design grown past its end: `hertz_contact` 3.33e+06 (see the report)" in grown
