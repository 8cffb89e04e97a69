"""The Discover tab: upload a measured CSV, run the discovery (dem/discovery.py), watch its progress,
read the answer, the report and the plot.

Threads: viser's callbacks (upload, Run) only check input and put a command on the panel's queue;
the panel's own worker thread takes commands one at a time and owns the running discovery. It never
touches the Controller or its simulation (the live test on the Test tab keeps running); it pushes
progress, status, answer, report and plot to GUI handles that were made when the tab was built,
several at once inside ``server.atomic()``.

Files: the upload is checked (size, UTF-8 text) and written only as ``<work_dir>/discover/measured.csv``
(temporary file, then rename; the user's file name is never used as a path). Each run writes into
``<work_dir>/discover/run_<n>/`` (report.json, report.md, discovery.png and a copy of the measured file);
simulations and beds are cached in ``<work_dir>/discover/runs`` and ``.../beds``, so a repeated run,
or one with a wider design, reuses every press it has already made.
"""
from __future__ import annotations

import queue
import re
import shutil
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from dem.errors import InputError, Stopped

MAX_UPLOAD_BYTES = 20 * 1024 * 1024
SCENE_CHOICES = ("tiny test scene", "tiny poured scene", "quick preset", "paper preset")
# scene choice -> preset of the tiny scenes, which design with dem.discovery's tiny settings
TINY_SCENES = {"tiny test scene": "tiny", "tiny poured scene": "tiny_poured"}
DEFAULT_SCENE = "quick preset"
LOG_LINES = 6


def check_csv_upload(name: str, content: bytes) -> str:
    """The text of an uploaded measured file after checking size and encoding; raises InputError."""
    if len(content) == 0:
        raise InputError(f"{name}: the upload is empty")
    if len(content) > MAX_UPLOAD_BYTES:
        raise InputError(f"{name}: {len(content) / 2**20:.1f} MB is over the {MAX_UPLOAD_BYTES // 2**20} MB limit")
    try:
        text = content.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{name}: not UTF-8 text (byte {exc.start} cannot be decoded); "
                         "upload a CSV file") from None
    if "\x00" in text:
        raise InputError(f"{name}: not a text file (it contains NUL bytes); upload a CSV file")
    return text


def save_csv_upload(folder: Path, name: str, content: bytes) -> Path:
    """Write a checked upload as <folder>/measured.csv (UTF-8, no byte-order mark) via a temporary file."""
    text = check_csv_upload(name, content)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "measured.csv"
    tmp = folder / ".measured.part"
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


def parse_friction_range(text: str) -> tuple[float, float]:
    """The tab's friction range: 'LO:HI' -> (lo, hi); one number, a friction measured on its own,
    -> (f, f), kept fixed (dem.config.parse_range, as the command line's --friction-range and --friction)."""
    from dem.config import parse_range
    return parse_range(text.replace(",", ":"), "friction range", setting="friction", fixed_as="")


def scene_config(scene: str):
    """The checked config of a scene choice."""
    from dem.config import preset

    if scene in TINY_SCENES:
        return preset(TINY_SCENES[scene]).check()
    if scene == "quick preset":
        return preset("quick").check()
    if scene == "paper preset":
        return preset("paper").check()
    raise InputError(f"unknown scene {scene!r}; choose one of {', '.join(SCENE_CHOICES)}")


def shown_name(name: str) -> str:
    """A user's file name, safe to put in markdown."""
    clean = "".join(ch for ch in Path(str(name)).name if ch.isprintable() and ch not in "`<>&")[:80]
    return f"`{clean or 'upload'}`"


def tests_markdown(tests) -> str:
    phi = any(t.porosity is not None for t in tests)
    floor = any(getattr(t, "base", None) is not None for t in tests)
    lines = [f"**{len(tests)} test{'s' if len(tests) != 1 else ''}** in the file:", "",
             "| test | velocity [mm/s] | layer [mm] | points | to [mm] | peak [N] |" + (" porosity |" if phi else "")
             + (" floor share |" if floor else ""),
             "|---|---|---|---|---|---|" + ("---|" if phi else "") + ("---|" if floor else "")]
    for t in tests:
        name = _escape(t.name).replace("|", "/")
        lines.append(f"| {name} | {t.plate_velocity * 1e3:.3g} | {t.layer_thickness * 1e3:.3g} | {len(t.d)} | "
                     f"{float(t.d[-1]):.3g} | {float(np.max(t.f)):.4g} |"
                     + ((" - |" if t.porosity is None else f" {t.porosity:.4f} |") if phi else "")
                     + ((" - |" if t.base is None else f" {t.base_share:.3f} |") if floor else ""))
    return "\n".join(lines)


def answer_markdown(rep: dict, out: Path) -> str:
    gap = f"gap (RMSE, real runs) **{rep['gap_before']:.4g} N → {rep['gap_after']:.4g} N**"
    if rep.get("gap_floor") is not None:
        gap += f" (the noise's own: {rep['gap_floor']:.3g} N)"
    if rep.get("porosity_gap_before") is not None:
        gap += f" · porosity gap **{rep['porosity_gap_before']:.4f} → {rep['porosity_gap_after']:.4f}**"
    if rep.get("base_share_gap_before") is not None:
        gap += f" · floor share gap **{rep['base_share_gap_before']:.3f} → {rep['base_share_gap_after']:.3f}**"
    fixed = (rep.get("settings") or {}).get("friction_fixed")
    if rep.get("missing_effect", "none") != "none":
        unit = f" {rep['strength_unit']}" if rep.get("strength_unit") else ""
        rng = rep.get("strength_range")
        span = f" (range {rng['low']:.3g} to {rng['high']:.3g})" if rng else ""
        tie = rep.get("tie")
        close = (" · as close: " + ", ".join(f"`{c['effect']}`" + (" (fit on its design edge)" if c.get("fit_on_design_edge") else "")
                                             for c in tie["contenders"]
                                             if c["effect"] != rep["missing_effect"])) if tie else ""
        head = (f"### Missing effect: `{rep['missing_effect']}`\n\nstrength **{rep['strength']:.4g}{unit}**{span} · "
                f"friction {rep['friction_with_effect']:.3f} "
                + ("(fixed)" if fixed else f"(baseline {rep['friction_baseline']:.3f})") + f"{close}  \n")
    else:
        head = (f"### No missing effect\n\n{rep.get('reason', '')} · friction {rep['friction_baseline']:.3f}"
                + (" (fixed)" if fixed else "") + "  \n")
    conf = rep.get("confidence")
    tail = f" · confidence {conf:.2f}" if conf is not None else ""
    if rep.get("design_extended"):
        grown = ", ".join(f"`{x['effect']}` {x['level']:.3g}" for x in rep["design_extended"])
        tail += f" · design grown past its end: {grown} (see the report)"
    if rep.get("unstable"):
        left = ", ".join(f"`{u['effect']}` {u['strength']:.3g}" for u in rep["unstable"])
        tail += f" · **left out, unstable: {left}** (see the report)"
    return head + gap + tail + f" · {rep.get('runs', '?')} simulations  \nfiles in `{out}`"


_IMAGE = re.compile(r"!\[[^\]]*\]\([^)]*\)")


def report_for_page(md: str) -> str:
    """The report markdown without its image link (the plot is shown below it), headings two levels
    down, HTML escaped (test names come from the user's file)."""
    out = []
    for line in _escape(_IMAGE.sub("", md)).splitlines():
        if line.startswith("#"):
            line = "##" + line
        out.append(line)
    return "\n".join(out).strip()


def read_png_rgb(path: Path) -> np.ndarray:
    import cv2
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(f"{path.name}: cannot read the plot")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class DiscoverPanel:
    """The Discover tab (build it inside the tab's context). Handles are attributes, so tests can
    read them; ``receive`` and ``run`` are what the upload and Run callbacks call."""

    def __init__(self, server, work_dir, discover_fn=None, workers: int | None = None, scheduler=None):
        if discover_fn is None:
            from dem.discovery import discover as discover_fn
        self.server = server
        self.folder = Path(work_dir) / "discover"
        self.discover_fn = discover_fn
        self.workers, self.scheduler = workers, scheduler
        self.tests = None
        self.measured_path: Path | None = None
        self.measured_name: str | None = None  # the uploaded file as the user named it
        self.last_report: dict | None = None
        self.last_out: Path | None = None
        self.last_error: str | None = None
        self._lock = threading.Lock()
        self._running = False
        self._stop_asked = threading.Event()
        self.idle = threading.Event()
        self.idle.set()
        self._log: list[str] = []
        self._pace = None  # ((stage, total), time, done) at the first progress report of a batch
        self._commands: queue.Queue = queue.Queue()
        gui = server.gui
        gui.add_markdown("Find what the model misses: a **long-form CSV** of measured tests, columns `test`, "
                         "`plate_velocity_m_s`, `layer_thickness_m`, `displacement_mm`, `force_N` (and `porosity`, "
                         "and `base_force_N`: the box floor's load) "
                         f"(UTF-8 text, at most {MAX_UPLOAD_BYTES // 2**20} MB). The run presses every test's "
                         "condition over a friction lattice with and without each candidate effect — minutes on "
                         "the tiny scene, hours on the presets; the Test tab stays usable meanwhile.")
        self.upload = gui.add_upload_button("Upload measured CSV", icon=None, mime_type="text/csv,text/plain,.csv")
        self.upload_note = gui.add_markdown("_no measured file yet_")
        self.tests_box = gui.add_markdown("", visible=False)
        self.scene = gui.add_dropdown("Scene", SCENE_CHOICES, initial_value=DEFAULT_SCENE,
                                      hint="tiny test scene: the tiny preset, quick + dem.config.TINY_SCENE (tests the "
                                           "method, not the paper's material); tiny poured scene: the same "
                                           "bed poured with friction and little damping, effects on while "
                                           "it is laid (dashpots show in its porosity)")
        self.friction_range = gui.add_text("Friction range", "0.2:0.6", hint="LO:HI of the baseline friction "
                                           "(follows the scene's design until edited), or one friction "
                                           "measured on its own, kept fixed")
        self._suggested_range = self.friction_range.value
        self.noise_seeds = gui.add_number("Noise seeds", 2, min=1, max=10, step=1,
                                          hint="extra packing seeds for the simulation's scatter")
        self.design_seeds = gui.add_number("Design seeds", 1, min=1, max=11, step=1,
                                           hint="packings averaged in the design (1 to noise seeds + 1)")
        self.effect_seeds = gui.add_number("Effect seeds", 1, min=1, max=11, step=1,
                                           hint="packings each effect level is pressed on (1 to design seeds)")
        self.use_porosity = gui.add_checkbox("Score porosity", True,
                                             hint="when the file gives porosities: lay the design's beds with "
                                                  "each effect on and score every bed's porosity (a bed per "
                                                  "effect level and packing: slower)")
        self.plan_box = gui.add_markdown("", visible=False)
        self.run_button = gui.add_button("Run discovery", color="green", disabled=True,
                                         hint="the uploaded tests with these settings; one run at a time")
        self.stop_button = gui.add_button("Stop discovery", color="red", disabled=True,
                                          hint="stop the running discovery now; the beds and presses "
                                               "finished are kept, and a new run reuses them")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.status = gui.add_markdown("_idle_")
        self.log_box = gui.add_markdown("", visible=False)
        self.error_box = gui.add_markdown("", visible=False)
        self.answer = gui.add_markdown("", visible=False)
        self.figure = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="measured, baseline and improved curves",
                                    visible=False)
        self.report = gui.add_markdown("", visible=False)
        self.upload.on_upload(self._on_upload)
        self.scene.on_update(self._on_scene)
        self.use_porosity.on_update(lambda _: (self._suggest_friction_range(), self._update_plan()))
        for control in (self.friction_range, self.noise_seeds, self.design_seeds, self.effect_seeds):
            control.on_update(lambda _: self._update_plan())
        self.run_button.on_click(lambda _: self.run())
        self.stop_button.on_click(lambda _: self.request_stop())
        self._thread = threading.Thread(target=self._worker, name="arrester-discover", daemon=True)
        self._thread.start()

    # ----- callbacks (viser's thread pool): check, store, queue ---------------------------------
    def _on_scene(self, _event) -> None:
        """A scene brings its own design's packings: the tiny scene's (dem.discovery.tiny_settings,
        as the CI tests), one packing on the presets (each press there takes tens of seconds)."""
        design = self._design(scored_porosity=False)
        self.noise_seeds.value = design.noise_seeds
        self.design_seeds.value = design.design_seeds
        self.effect_seeds.value = design.effect_seeds
        self._suggest_friction_range()
        self._update_plan()

    def _update_plan(self) -> dict | None:
        """Show what a run with the current file and settings would simulate (Discovery.plan); the
        plan, or None (no file yet, or settings the run would refuse)."""
        with self._lock:
            tests = list(self.tests) if self.tests else None
        if tests is None:
            self.plan_box.visible = False
            return None
        from dem.discovery import Discovery
        try:
            cfg, settings = self.settings()
            plan = Discovery(cfg, tests, settings, self.folder / "plan", runs_dir=self.folder / "runs",
                             beds_dir=self.folder / "beds", source=self.measured_name).plan()
        except InputError as exc:
            self.plan_box.content = f"_cannot plan a run: {_escape(str(exc))}_"
            self.plan_box.visible = True
            return None
        self.plan_box.content = plan_markdown(plan)
        self.plan_box.visible = True
        return plan

    def _scores_porosity(self) -> bool:
        """Whether a run now would score porosities: the box is ticked and the file gives them."""
        with self._lock:
            has_phi = bool(self.tests) and any(t.porosity is not None for t in self.tests)
        return bool(self.use_porosity.value) and has_phi

    def _design(self, scored_porosity: bool):
        """The chosen scene's simulation design, no option given (discovery_settings)."""
        from dem.discovery import design_for_preset

        from .discover_commands import discovery_settings
        return discovery_settings(design_for_preset(TINY_SCENES.get(self.scene.value)), scored_porosity)

    def _suggest_friction_range(self) -> None:
        """The friction range of the scene's design (with scored porosities the tiny scenes' laid
        design, 0.1-0.6), unless the user has edited the field."""
        if self.friction_range.value != self._suggested_range:
            return
        lo, hi = self._design(self._scores_porosity()).friction_range
        self._suggested_range = self.friction_range.value = f"{lo:g}:{hi:g}"

    def _on_upload(self, _event) -> None:
        f = self.upload.value
        self.receive(f.name, f.content)

    def receive(self, name: str, content: bytes):
        """Check, store and parse one measured file; returns its tests, or None (problem shown)."""
        shown = shown_name(name)
        try:
            path = save_csv_upload(self.folder, name, content)
            from dem.discovery import load_tests
            try:
                tests = load_tests(path)
            except InputError as exc:  # name the user's file, not our storage path
                raise InputError(str(exc).replace(str(path), shown)) from None
        except InputError as exc:
            with self._lock:
                self.tests = None
                running = self._running
            with self.server.atomic():
                self.upload_note.content = f"{shown}: _refused_"
                self.tests_box.visible = False
                self._error(str(exc))
                if not running:
                    self.run_button.disabled = True
            return None
        with self._lock:
            self.tests, self.measured_path, self.measured_name = tests, path, shown
            running = self._running
        with self.server.atomic():
            self.upload_note.content = f"{shown} ({len(content) / 1024:.1f} kB)"
            self.tests_box.content = tests_markdown(tests)
            self.tests_box.visible = True
            self._error(None)
            if not running:
                self.run_button.disabled = False
        self._suggest_friction_range()
        self._update_plan()
        return tests

    def settings(self):
        """(config, DiscoverySettings) from the controls (workbench.discover_commands.discovery_settings,
        as the command line builds them); raises InputError."""
        from dem.discovery import design_for_preset

        from .discover_commands import discovery_settings
        cfg = scene_config(self.scene.value)
        try:
            noise, design = int(self.noise_seeds.value), int(self.design_seeds.value)
            per_effect = int(self.effect_seeds.value)
        except (TypeError, ValueError):
            raise InputError("noise, design and effect seeds must be whole numbers") from None
        s = discovery_settings(design_for_preset(TINY_SCENES.get(self.scene.value)), self._scores_porosity(),
                               friction_range=parse_friction_range(self.friction_range.value), noise_seeds=noise,
                               design_seeds=design, effect_seeds=per_effect,
                               use_porosity=bool(self.use_porosity.value))
        return cfg, s

    def run(self) -> bool:
        """Queue a discovery on the stored tests with the current settings; False (problem shown) when
        nothing was queued."""
        try:
            cfg, settings = self.settings()
        except InputError as exc:
            self._error(str(exc))
            return False
        with self._lock:
            if self._running:
                return False
            if not self.tests:
                tests = None
            else:
                tests, measured = list(self.tests), self.measured_path
                self._running = True
                self.idle.clear()
        if tests is None:
            self._error("upload a measured CSV first")
            return False
        self._stop_asked.clear()
        with self.server.atomic():
            self.run_button.disabled = True
            self.stop_button.disabled = False
            self._error(None)
            self.progress.value = 0.0
            self.progress.visible = True
            self.status.content = f"**queued** · {len(tests)} tests, scene {self.scene.value}"
        self._commands.put(("run", (cfg, settings, tests, measured)))
        return True

    def request_stop(self) -> bool:
        """Ask the running discovery to stop: its simulations end within a second (should_stop), and
        it ends at its next progress or log message otherwise; False when none is running."""
        with self._lock:
            if not self._running:
                return False
            self._stop_asked.set()
        with self.server.atomic():
            self.stop_button.disabled = True
            self.status.content = "**stopping**"
        return True

    def _check_stop(self) -> None:
        if self._stop_asked.is_set():
            raise Stopped("stopped on request")

    def wait_idle(self, timeout: float) -> bool:
        return self.idle.wait(timeout)

    def stop(self, timeout: float = 5.0) -> None:
        """End the worker: a running discovery is asked to stop (request_stop), then the thread ends."""
        self.request_stop()
        self._commands.put(("stop", None))
        self._thread.join(timeout)

    # ----- the worker thread: owns the discovery -----------------------------------------------
    def _worker(self) -> None:
        while True:
            kind, arg = self._commands.get()
            if kind == "stop":
                return
            if kind == "run":
                try:
                    self._run(*arg)
                except Exception as exc:  # never let the worker die
                    self._finish_error(f"{type(exc).__name__}: {exc}")

    def _next_out(self) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        nums = [int(p.name[4:]) for p in self.folder.glob("run_*") if p.name[4:].isdigit()]
        n = max(nums, default=0) + 1
        while True:
            out = self.folder / f"run_{n}"
            try:
                out.mkdir()
                return out
            except FileExistsError:
                n += 1

    def _run(self, cfg, settings, tests, measured) -> None:
        out = self._next_out()
        if measured is not None and Path(measured).exists():
            shutil.copyfile(measured, out / "measured.csv")
        self._log = []
        self._pace = None
        t0 = time.monotonic()
        with self.server.atomic():
            self.status.content = f"**running** · output `{out}`"
            self.answer.visible = False
            self.report.visible = False
            self.figure.visible = False
            self.log_box.visible = False
        try:
            rep = self.discover_fn(cfg, tests, out, settings, runs_dir=self.folder / "runs",
                                   beds_dir=self.folder / "beds", workers=self.workers, scheduler=self.scheduler,
                                   log=self._on_log, progress=self._on_progress,
                                   should_stop=self._stop_asked.is_set)
            md = (out / "report.md").read_text(encoding="utf-8") if (out / "report.md").exists() else ""
            png = out / "discovery.png"
            img = read_png_rgb(png) if png.exists() else None
        except Stopped:
            minutes = (time.monotonic() - t0) / 60.0
            with self.server.atomic():
                self.progress.visible = False
                self.status.content = (f"**stopped** after {minutes:.1f} min · no report; the beds and presses finished "
                                       "are kept, and a new run reuses them")
            self.last_report, self.last_out, self.last_error = None, out, None
            self._set_idle()
            return
        except InputError as exc:
            self._finish_error(str(exc))
            return
        except Exception as exc:  # a failed simulation or a bug: show it, keep the server up
            traceback.print_exc()
            self._finish_error(f"{type(exc).__name__}: {exc}")
            return
        minutes = (time.monotonic() - t0) / 60.0
        with self.server.atomic():
            self.progress.value = 100.0
            self.progress.visible = False
            self.status.content = f"**done** in {minutes:.1f} min · output `{out}`"
            self.log_box.visible = False  # the answer replaces the log; a failed run keeps it
            self.answer.content = answer_markdown(rep, out)
            self.answer.visible = True
            if img is not None:
                self.figure.image = img
                self.figure.visible = True
            self.report.content = report_for_page(md)
            self.report.visible = bool(md)
        self.last_report, self.last_out, self.last_error = rep, out, None
        self._set_idle()

    def _on_progress(self, stage: str, done: int, total: int, unit: str = "press") -> None:
        self._check_stop()
        now = time.monotonic()
        if self._pace is None or self._pace[0] != (stage, total) or done < self._pace[2]:
            self._pace = ((stage, total), now, done)  # a new batch of presses: its rate starts here
        frac = done / total if total else 0.0
        left = time_left(now - self._pace[1], done - self._pace[2], total - done)
        with self.server.atomic():
            self.progress.value = float(np.clip(frac * 100.0, 0.0, 100.0))
            self.progress.visible = True
            what = "beds laid" if unit == "bed" else "presses"
            self.status.content = f"**{stage}** · {done} / {total} {what}" + (f" · {left}" if left else "")

    def _on_log(self, message: str) -> None:
        self._check_stop()
        self._log = (self._log + [str(message)])[-LOG_LINES:]
        self.log_box.content = "  \n".join(f"<small>{_escape(m)}</small>" for m in self._log)
        self.log_box.visible = True

    def _finish_error(self, text: str) -> None:
        with self.server.atomic():
            self.progress.visible = False
            self.status.content = "**failed**"
            self._error(text)
        self.last_error = text
        self._set_idle()

    def _set_idle(self) -> None:
        with self._lock:
            self._running = False
            has_tests = bool(self.tests)
        self._stop_asked.clear()
        with self.server.atomic():
            self.run_button.disabled = not has_tests
            self.stop_button.disabled = True
        self._update_plan()  # the run's presses are cached now
        self.idle.set()

    def _error(self, text: str | None) -> None:
        self.error_box.content = f"**discover error:** {_escape(text)}" if text else ""
        self.error_box.visible = bool(text)


def plan_markdown(plan: dict) -> str:
    """The Discovery.plan of a run, for the tab."""
    done = plan["presses"] - plan["presses_to_run"]
    return (f"**The run:** the design has {plan['presses']} presses, {plan['presses_to_run']} still to run on "
            f"{plan['beds_to_lay']} beds still to lay" + (f" ({done} reused from earlier runs)" if done else "")
            + f"; then at least {plan['later_presses']} presses for the noise and the real runs"
            + (f". The longest press takes at least {plan['press_steps_at_least']:,} time steps."
               if plan.get("press_steps_at_least") else "."))


def time_left(elapsed_s: float, done: int, remaining: int) -> str | None:
    """'about N min left' from the pace of the presses done so far in a batch (done presses in
    elapsed_s [s]); None until two presses and ten seconds have shown the pace."""
    if done < 2 or elapsed_s < 10.0 or remaining <= 0:
        return None
    seconds = remaining * elapsed_s / done
    if seconds < 90:
        return f"about {max(round(seconds / 10) * 10, 10):.0f} s left"
    return f"about {seconds / 60:.0f} min left" if seconds < 5400 else f"about {seconds / 3600:.1f} h left"


def _escape(text: str) -> str:
    """Text for viser's markdown, which renders raw HTML unsanitised: no tags from the user's file."""
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
