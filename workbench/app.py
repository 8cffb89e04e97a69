"""The browser workbench: a viser server, its panels, and the UI thread that sends frames.

Threads: viser's event loop and callback pool (callbacks only queue commands on the Controller), the
Controller's simulation thread (owns the CompressionTest), and one UI thread here that takes the
newest Frame at up to ``rate_hz`` and sends it inside ``server.atomic()``.
"""
from __future__ import annotations

import functools
import json
import math
import os
import threading
import time
from pathlib import Path

import numpy as np

from .controller import BUSY_PHASES, Controller
from .export import paper_points
from .view import COLOUR_MODES, SceneView

BEDS = Path(__file__).with_name("beds")
SCENES = {
    "quick": ((), BEDS / "quick.npz"),
    "tiny": (("box_size=0.06,0.06,0.05", "plate_size=0.03,0.03", "layer_thickness=0.02", "press_depth=0.001",
              "max_clumps=16"), BEDS / "tiny.npz"),
}
"""Embedded scenes: quick-preset overrides and a settled bed of the bundled library built with them,
so the page opens ready to press. 'quick' is the default; 'tiny' (16 clumps) is for tests."""


@functools.lru_cache(maxsize=1)
def _paper_rig():
    """(plate_size (2,), layer_thickness, box_size (3,)) [m] of the paper preset: the rig of the paper's points."""
    from dem.config import preset
    c = preset("paper")
    return tuple(c.plate_size), float(c.layer_thickness), tuple(c.box_size)


def rig_note(plate_size, layer_thickness: float, box_size) -> str:
    """The line under the plot: the paper's points are from its own rig, and how this scene differs.
    plate_size (2,) [m], layer_thickness [m], box_size (3,) [m] of the scene."""
    plate, layer, box = _paper_rig()
    paper = f"plate {plate[0]:g} x {plate[1]:g} m, layer {layer * 1e3:g} mm, box {box[0]:g} x {box[1]:g} m"
    if np.allclose(plate_size, plate) and np.isclose(layer_thickness, layer) and np.allclose(box_size[:2], box[:2]):
        return f"_The paper's points are from its rig ({paper}), the size of this scene._"
    return (f"_The paper's points are from its rig ({paper}). This scene: plate {plate_size[0]:g} x "
            f"{plate_size[1]:g} m, layer {layer_thickness * 1e3:g} mm, box {box_size[0]:g} x {box_size[1]:g} m. "
            "Compare trends, not magnitudes._")


def default_config(overrides=(), scene: str = "quick"):
    from dem.config import apply_overrides, preset
    if scene not in SCENES:
        from dem.errors import InputError
        raise InputError(f"unknown scene {scene!r}; choose one of {', '.join(SCENES)}")
    return apply_overrides(preset("quick"), list(SCENES[scene][0]) + list(overrides)).check()


def make_controller(cfg=None, work_dir="arrester_workbench", bed=None, scene: str = "quick", **kw) -> Controller:
    """A Controller on cfg (default: the scene's settings) that opens `bed` (default: the scene's
    embedded bed; when it is missing or does not fit cfg, the controller builds a new bed)."""
    cfg = cfg or default_config(scene=scene)
    if bed is None and SCENES[scene][1].exists():
        bed = SCENES[scene][1]
    return Controller(cfg, bed=bed, work_dir=work_dir, **kw)


class WorkbenchApp:
    """The viser app around a Controller. Handles are attributes, so tests can set ``.value``."""

    def __init__(self, controller: Controller, host: str = "127.0.0.1", port: int = 8080, rate_hz: float = 20.0,
                 mesh_detail: int = 1, verbose: bool = False):
        import viser

        self.controller = controller
        self.rate_hz = float(rate_hz)
        self.server = viser.ViserServer(host=host, port=port, label="arrester workbench", verbose=verbose)
        self.server.scene.set_up_direction("+z")
        self.view = SceneView(self.server.scene, mesh_detail=mesh_detail, on_clump_click=self.show_clump)
        self._stop = threading.Event()
        self._shown_seq = -1
        self._record_len = -1
        self._camera_set = False
        self.frames_sent = 0
        self.last_push_s = 0.0
        self._build_gui()
        self.server.on_client_connect(self._on_connect)
        self._ui_thread = threading.Thread(target=self._ui_loop, name="arrester-ui", daemon=True)

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    def start(self) -> "WorkbenchApp":
        self.controller.start()
        self._ui_thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._ui_thread.join(5)
        self.controller.stop()
        self.discover_panel.stop()  # a running discovery stops too, and its pool's workers end
        self.server.stop()

    # ----- GUI --------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Test", icon=None):
            self.status = gui.add_markdown("starting ...")
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.error_box = gui.add_markdown("", visible=False)
            self.message_box = gui.add_markdown("")
            self.build_button = gui.add_button("Build bed", hint="rainfall, trim and settle a new bed")
            self.press_button = gui.add_button("Press", color="green", hint="press the plate into the bed")
            self.pause_button = gui.add_button("Pause", hint="pause or resume the current job")
            self.reset_button = gui.add_button("Reset", hint="back to the last built bed")
            self.export_button = gui.add_button("Export", hint="CSV, PNG plot, summary and VTK into the work folder")
            self.plot = self._make_plot()
            cfg = self.controller.cfg
            self.rig_note = gui.add_markdown(rig_note(cfg.plate_size, cfg.layer_thickness, cfg.box_size))
            with gui.add_folder("Settings"):
                self.plate_speed_slider = self._slider("plate_velocity", "Plate speed", cfg)
                self.friction_slider = self._slider("friction", "Friction", cfg)
                self.damping_slider = self._slider("damping", "Damping", cfg)
                self.n_main_slider = self._slider("n_main", "Balls per pebble (n_main)", cfg)
                # a layer up to 5 mm below the box's top
                self.thickness_slider = self._slider("layer_thickness", "Layer thickness", cfg,
                                                     hi=float(cfg.box_size[2]) - 5e-3)
                self.bed_note = gui.add_markdown("")
        with tabs.add_tab("Layers"):
            self.colour_dropdown = gui.add_dropdown("Colour clumps by", COLOUR_MODES, initial_value="clump")
            self.legend = gui.add_html("")
            self.show_clumps = gui.add_checkbox("Clumps", True)
            self.show_box = gui.add_checkbox("Box walls", True)
            self.show_chains = gui.add_checkbox("Force chains", True)
            self.chain_threshold = gui.add_slider("Chain threshold (x max force)", 0.0, 1.0, 0.01, 0.2)
            self.chain_info = gui.add_markdown("")
            self.show_arrows = gui.add_checkbox("Velocity arrows", False)
            self.arrow_length = gui.add_slider("Arrow length at max speed [mm]", 2.0, 60.0, 1.0, 15.0)
            self.clump_info = gui.add_markdown("_click a clump to inspect it_")
        with tabs.add_tab("Import"):
            from .import_panel import ImportPanel
            self.import_panel = ImportPanel(self.server, self.controller)
        with tabs.add_tab("Discover"):
            from .discover_panel import DiscoverPanel
            self.discover_panel = DiscoverPanel(self.server, self.controller.work_dir)
        self._wire()

    def _slider(self, name: str, label: str, cfg, hi: float | None = None):
        """The slider of a workbench setting: its range, step, unit and help from dem.config.SETTINGS
        (shown in the setting's display unit), hi [SI] lowering its top, the range widened to hold
        cfg's value."""
        from dem.config import LIVE, SETTINGS
        s = SETTINGS[name]
        unit, factor = s.shown
        lo_si, hi_si, step_si = s.slider
        value = getattr(cfg, name)
        hi_si = min(hi_si, hi) if hi is not None else hi_si
        lo_si, hi_si = min(lo_si, value), max(hi_si, value)
        if s.kind is int:
            lo, top, step, initial = int(lo_si), int(hi_si), int(step_si), int(value)
        else:
            # shown to a tenth of the step's leading digit; an end that rounding would carry past
            # the setting's bounds is cut inward instead
            scale = 10.0 ** (max(0, -math.floor(math.log10(step_si * factor))) + 1)
            lo, top, step, initial = (round(x * factor * scale) / scale for x in (lo_si, hi_si, step_si, value))
            if not s.within(lo / factor):
                lo = math.ceil(lo_si * factor * scale) / scale
            if not s.within(top / factor):
                top = math.floor(hi_si * factor * scale) / scale
            initial = min(max(initial, lo), top)
        when = "applies at the next step" if s.applies == LIVE else "needs a new bed"
        return self.server.gui.add_slider(f"{label} [{unit}]" if unit else label, lo, top, step, initial,
                                          hint=f"{s.help} ({when})")

    def _make_plot(self):
        from viser import uplot

        x, ys = self._plot_data({})
        pts = paper_points()["points"]
        series = [uplot.Series(label="displacement [mm]"),
                  uplot.Series(label="simulation [N]", stroke="#1f77b4", width=2)]
        for p in pts:
            series.append(uplot.Series(label=p["label"].replace("paper: ", "paper "), stroke=p["color"], width=0,
                                       points=uplot.Series_Points(show=True, size=9, fill=p["color"],
                                                                  stroke=p["color"])))
        return self.server.gui.add_uplot(
            (x, *ys), tuple(series), title="plate force against displacement",
            scales=self._plot_scales({}),
            axes=(uplot.Axis(label="displacement [mm]"), uplot.Axis(label="force [N]")),
            legend=uplot.Legend(show=True), aspect=1.2)

    @staticmethod
    def _plot_scales(record: dict) -> dict:
        """Explicit axis ranges (uPlot's auto range does not skip the NaN gaps): x to the larger of the
        record and 7 mm, y to 1.1 x the larger of the record's peak and 650 N (the paper's 4.2 mm points)."""
        from viser import uplot
        d = np.asarray(record.get("displacement_mm", []), float)
        f = np.asarray(record.get("force_N", []), float)
        xmax = max(float(d.max()) if len(d) else 0.0, 7.0)
        ymax = 1.1 * max(float(np.nanmax(f)) if len(f) else 0.0, 650.0)
        return {"x": uplot.Scale(time=False, auto=False, range=(0.0, round(xmax, 3))),
                "y": uplot.Scale(auto=False, range=(0.0, float(f"{ymax:.3g}")))}

    @staticmethod
    def _plot_data(record: dict):
        """x and y arrays for uPlot: the simulated curve and the paper's points on one sorted x axis
        (NaN where a series has no value)."""
        pts = paper_points()["points"]
        d = np.asarray(record.get("displacement_mm", []), np.float64)
        f = np.asarray(record.get("force_N", []), np.float64)
        px = np.array([p["displacement_mm"] for p in pts])
        x = np.concatenate([d, px])
        ys = [np.concatenate([f, np.full(len(px), np.nan)])]
        for k, p in enumerate(pts):
            y = np.full(len(x), np.nan)
            y[len(d) + k] = p["force_N"]
            ys.append(y)
        order = np.argsort(x, kind="stable")
        return x[order], [y[order] for y in ys]

    def _wire(self) -> None:
        c = self.controller
        self.build_button.on_click(lambda _: self._guard(c.build))
        self.press_button.on_click(lambda _: self._guard(c.press))
        self.pause_button.on_click(lambda _: self._guard(c.toggle_pause))
        self.reset_button.on_click(lambda _: self._guard(c.reset))
        self.export_button.on_click(lambda ev: self._guard(lambda: c.export(done=self._exported(ev.client))))
        for name, slider in self.sliders.items():
            slider.on_update(lambda _, name=name, slider=slider: self._guard(
                lambda: c.set_setting(name, self.slider_value(name, slider.value))))
        for h in (self.colour_dropdown, self.show_clumps, self.show_box, self.show_chains, self.chain_threshold,
                  self.show_arrows, self.arrow_length):
            h.on_update(lambda _: self._options_changed())

    @property
    def sliders(self) -> dict:
        """The setting sliders by setting name (controller.WORKBENCH_SETTINGS)."""
        return {"plate_velocity": self.plate_speed_slider, "friction": self.friction_slider,
                "damping": self.damping_slider, "n_main": self.n_main_slider,
                "layer_thickness": self.thickness_slider}

    @staticmethod
    def slider_value(name: str, shown):
        """A setting's value in SI units from its slider's shown value."""
        from dem.config import SETTINGS
        s = SETTINGS[name]
        return int(shown) if s.kind is int else float(shown) / s.shown[1]

    def _guard(self, fn) -> None:
        try:
            fn()
        except Exception as exc:  # bad input from a control: show it, keep going
            self.error_box.content = f"**error:** {exc}"
            self.error_box.visible = True

    def _exported(self, client):
        def done(result):
            if isinstance(result, Exception) or client is None:
                return
            try:
                csv_path = Path(result["csv"])
                client.send_file_download(csv_path.name, csv_path.read_bytes())
            except Exception:
                pass
        return done

    def _options_changed(self) -> None:
        o = self.view.options
        o.colour_by = self.colour_dropdown.value
        o.show_clumps = bool(self.show_clumps.value)
        o.show_box = bool(self.show_box.value)
        o.show_chains = bool(self.show_chains.value)
        o.chain_threshold = float(self.chain_threshold.value)
        o.show_arrows = bool(self.show_arrows.value)
        o.arrow_length_mm = float(self.arrow_length.value)
        with self.server.atomic():
            self.view.update()
            self._update_layer_info()

    def _update_layer_info(self) -> None:
        self.legend.content = self.view.legend.html()
        self.chain_info.content = (f"{self.view.n_chains_shown} chains shown; max force "
                                   f"{self.view.chain_fmax:.3g} N (colour and thickness follow force)")

    def show_clump(self, clump_id: int) -> None:
        """Fill the info box for a clump of the frame on show."""
        fr = self.view.frame
        if fr is None or clump_id >= fr.n_clumps:
            return
        t = fr.templates[int(fr.clump_template[clump_id])]
        speed = float(np.linalg.norm(fr.clump_vel[clump_id])) * 1e3
        p = fr.clump_pos[clump_id] * 1e3
        self.clump_info.content = (f"**clump {clump_id}** · template `{t.name}` ({t.n_spheres} spheres)  \n"
                                   f"speed {speed:.3g} mm/s · contacts {int(fr.clump_contacts[clump_id])}  \n"
                                   f"centre ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm")

    # ----- frames -----------------------------------------------------------------------------
    def _ui_loop(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            t0 = time.monotonic()
            fr = self.controller.frames.wait_newer(self._shown_seq, 0.25)
            if fr is not None:
                try:
                    self.push(fr)
                except Exception as exc:  # a broken frame must not kill the UI thread
                    self.error_box.content = f"**display error:** {type(exc).__name__}: {exc}"
                    self.error_box.visible = True
            left = period - (time.monotonic() - t0)
            if left > 0:
                time.sleep(left)

    def push(self, fr) -> None:
        """Send one frame (scene and status) in one atomic batch."""
        t0 = time.perf_counter()
        with self.server.atomic():
            self.view.update(fr)
            self._update_status(fr)
            self._update_layer_info()
            if not self._camera_set and fr.n_clumps:
                self._set_camera(fr)
        self._shown_seq = fr.seq
        self.frames_sent += 1
        self.last_push_s = time.perf_counter() - t0

    def _set_camera(self, fr) -> None:
        lx, ly, lz = fr.box_size
        self.server.initial_camera.position = (lx * 1.25, -ly * 1.3, lz * 1.9)
        self.server.initial_camera.look_at = (lx / 2, ly / 2, lz * 0.25)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        for client in self.server.get_clients().values():
            client.camera.position = self.server.initial_camera.position
            client.camera.look_at = self.server.initial_camera.look_at
        self._camera_set = True

    def _on_connect(self, client) -> None:
        # the scene and GUI state are replayed to new clients by viser; only the camera is per client
        if self._camera_set:
            client.camera.position = self.server.initial_camera.position
            client.camera.look_at = self.server.initial_camera.look_at

    def _update_status(self, fr) -> None:
        por = f"{fr.porosity:.3f}" if fr.porosity is not None else "–"
        disp = fr.record.get("displacement_mm")
        force = fr.record.get("force_N")
        press = ""
        if disp is not None and len(disp):
            press = f" · plate {disp[-1]:.3f} mm, {force[-1]:.1f} N"
        state = fr.phase + (" (paused)" if fr.paused else "")
        self.status.content = (f"**{state}** · t = {fr.time_s:.4f} s · step {fr.steps:,} · contacts "
                               f"{fr.n_contacts:,} · porosity {por} · {fr.steps_per_s:,.0f} steps/s  \n"
                               f"{fr.n_clumps:,} clumps, {fr.n_spheres:,} spheres{press}")
        busy = fr.phase in BUSY_PHASES
        self.progress.visible = busy
        if busy:
            self.progress.value = float(np.clip(fr.progress * 100.0, 0.0, 100.0))
        self.pause_button.label = "Resume" if fr.paused else "Pause"
        self.press_button.disabled = fr.phase != "ready"
        self.message_box.content = fr.message or ""
        if fr.error:
            self.error_box.content = f"**error:** {fr.error}"
            self.error_box.visible = True
        elif self.error_box.visible:
            self.error_box.visible = False
        if fr.pending_bed:
            self.bed_note.content = ("**needs a new bed:** " + ", ".join(f"{k} = {v}" for k, v in fr.pending_bed.items())
                                     + " — press *Build bed*")
        else:
            self.bed_note.content = "_plate speed, friction and damping apply at the next step_"
        note = rig_note(fr.plate_size, fr.settings.get("layer_thickness", 0.0), fr.box_size)
        if note != self.rig_note.content:
            self.rig_note.content = note
        n = len(fr.record.get("force_N", ()))
        if n != self._record_len:
            x, ys = self._plot_data(fr.record)
            self.plot.data = (x, *ys)
            self.plot.scales = self._plot_scales(fr.record)
            self._record_len = n


def serving_threads(threads: int | None = None, cores: int | None = None) -> int:
    """Numba threads of the simulation while a browser is served: `threads` when given, else every
    core but one. A parallel step waits for its slowest thread, so a thread that shares its core
    with the page or the UI thread holds up every step (2 cores, Chromium on the same machine: 210
    steps/s on 2 threads, 2,963 on 1; benchmarks/workbench_threads.py)."""
    if threads:
        return int(threads)
    if cores is None:
        import numba

        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        cores = min(cores, int(numba.config.NUMBA_NUM_THREADS))
    return max(1, int(cores) - 1)


def serve(cfg=None, host: str = "127.0.0.1", port: int = 8080, work_dir="arrester_workbench",
          bed=None, scene: str = "quick", threads: int | None = None) -> int:
    """Run the workbench until interrupted; threads: the simulation's Numba threads (default:
    serving_threads)."""
    n = serving_threads(threads)
    app = WorkbenchApp(make_controller(cfg, work_dir=work_dir, bed=bed, scene=scene, threads=n),
                       host=host, port=port)
    app.start()
    print(f"arrester workbench on http://{host}:{app.port} (work folder {Path(work_dir).resolve()}; "
          f"simulation on {n} thread{'s' if n > 1 else ''}, --threads to change); Ctrl-C to stop", flush=True)
    try:
        while True:
            time.sleep(1.0)
    finally:
        app.stop()


def run_headless(cfg=None, out="arrester_workbench", bed=None, timeout_s: float = 3600.0, log=print,
                 scene: str = "quick", threads: int | None = None) -> dict:
    """The default scene through the same Controller: open (or build) the bed, press, export.

    Returns the summary dict; writes force_displacement.csv, summary.json, force_displacement.png,
    spheres.vtk and config.toml into out.
    """
    out = Path(out)
    ctl = make_controller(cfg, work_dir=out, bed=bed, scene=scene, threads=threads)
    ctl.start()
    try:
        fr = ctl.wait_for(lambda f: f.phase in ("ready", "new") or f.error, timeout_s)
        if fr.phase != "ready":
            log("building a bed (rainfall, trim, settle) ...")
            ctl.build()
            fr = ctl.wait_for(lambda f: f.phase == "ready" or (f.error and ctl.faulted), timeout_s)
        if fr.phase != "ready":
            raise RuntimeError(f"bed failed: {fr.error}")
        log(f"bed ready: {fr.n_clumps} clumps, {fr.n_spheres} spheres, porosity {fr.porosity}")
        ctl.press()
        fr = ctl.wait_for(lambda f: f.phase == "done" or (f.error and ctl.faulted), timeout_s)
        if fr.phase != "done":
            raise RuntimeError(f"pressing failed: {fr.error}")
        result = {}
        got = threading.Event()
        ctl.export(out, done=lambda r: (result.update(r=r), got.set()))
        got.wait(timeout_s)
        if isinstance(result.get("r"), Exception):
            raise result["r"]
        summary = json.loads((out / "summary.json").read_text())
        log(f"pressed to {summary.get('max_displacement_mm')} mm: force {summary.get('force_at_max_N')} N; "
            f"outputs in {out}")
        return summary
    finally:
        ctl.stop()
