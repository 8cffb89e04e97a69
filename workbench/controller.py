"""The simulation thread: the one owner of the CompressionTest.

UI callbacks (viser runs them on a thread pool) never touch the test: they call the Controller's
command methods, which put a command on a queue. The simulation thread applies queued commands at
step boundaries, advances the current job in short chunks, and publishes immutable Frame snapshots
into a "latest wins" slot that the UI thread reads at its own pace.
"""
from __future__ import annotations

import dataclasses
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dem.config import BED, LIVE, SETTINGS, settings_applied
from dem.errors import InputError

BUSY_PHASES = ("rainfall", "settling", "trimming", "pressing")
LIVE_SETTINGS = settings_applied(LIVE)
"""Settings the running test takes at the next step (CompressionTest.set_<name>)."""
BED_SETTINGS = ("n_main", "layer_thickness")
"""The BED settings the workbench sets: only a new bed can take them."""
WORKBENCH_SETTINGS = LIVE_SETTINGS + BED_SETTINGS
"""Every setting the workbench sets (a slider each); bounds and help: dem.config.SETTINGS."""
assert all(SETTINGS[k].applies == BED for k in BED_SETTINGS)


@dataclass(frozen=True)
class Frame:
    """One published state of the simulation (arrays are copies; nothing here is shared with the thread).

    clump_pos (N, 3) [m], clump_quat (N, 4) w-x-y-z, clump_template (N,), clump_vel (N, 3) [m/s],
    clump_contacts (N,) active contacts per clump; chain_a, chain_b (M, 3) [m] centres of two clumps in
    contact and chain_force (M,) [N] (in no order) the magnitude of the summed force between them; plate_center (3,)
    [m] centre of the plate's lower face; record: 'displacement_mm', 'force_N' arrays.
    """

    seq: int
    phase: str
    progress: float
    paused: bool
    steps: int
    time_s: float
    n_contacts: int
    porosity: float | None
    steps_per_s: float
    error: str | None
    message: str
    settings: dict
    pending_bed: dict
    library_version: int
    templates: tuple = ()
    clump_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    clump_quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    clump_template: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    clump_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    clump_contacts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    chain_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    chain_b: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    chain_force: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    plate_center: np.ndarray | None = None
    plate_size: tuple = (0.1, 0.1)
    plate_thickness: float = 0.01
    box_size: tuple = (0.343, 0.236, 0.1635)
    record: dict = field(default_factory=dict)
    n_spheres: int = 0

    @property
    def n_clumps(self) -> int:
        return int(len(self.clump_pos))


class LatestSlot:
    """Holds only the newest item; readers never block the writer."""

    def __init__(self):
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._item = None

    def put(self, item) -> None:
        with self._cond:
            self._item = item
            self._cond.notify_all()

    def get(self):
        with self._lock:
            return self._item

    def wait_newer(self, seq: int, timeout: float):
        """The newest item with item.seq > seq, or None after timeout seconds."""
        end = time.monotonic() + timeout
        with self._cond:
            while self._item is None or self._item.seq <= seq:
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._item


def force_chains(sim, max_chains: int | None = None, contacts=None):
    """Clump-to-clump force chains of a Simulation: (a (M, 3), b (M, 3), |F| (M,)), in no order;
    max_chains keeps the strongest.

    Sphere contacts between the same two clumps are summed into one chain between their centres.
    contacts: sim.active_contacts() if already at hand.
    """
    i, j, f, _ = contacts if contacts is not None else sim.active_contacts()
    if len(i) == 0:
        z = np.zeros((0, 3), np.float32)
        return z, z.copy(), np.zeros(0, np.float32)
    n = sim.n_clumps
    oi, oj = sim.s_owner[i], sim.s_owner[j]
    swap = oi > oj
    lo, hi = np.where(swap, oj, oi), np.where(swap, oi, oj)
    key = lo.astype(np.int64) * n + hi
    order = np.argsort(key)
    ks = key[order]
    first = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    fo = f[order]
    fo[swap[order]] *= -1.0
    fs = np.add.reduceat(fo, first, axis=0)
    mag = np.sqrt(np.einsum("ij,ij->i", fs, fs))
    uniq = ks[first]
    if max_chains is not None and len(mag) > max_chains:
        top = np.argpartition(-mag, max_chains)[:max_chains]
        uniq, mag = uniq[top], mag[top]
    a, b = uniq // n, uniq % n
    return sim.c_pos[a].astype(np.float32), sim.c_pos[b].astype(np.float32), mag.astype(np.float32)


def clump_contact_counts(sim, i=None, j=None) -> np.ndarray:
    """Active contacts (with clumps and walls) per clump (N,); i, j: active sphere pairs if known."""
    if i is None:
        i, j, _, _ = sim.active_contacts()
    n = np.bincount(sim.s_owner[i], minlength=sim.n_clumps) + np.bincount(sim.s_owner[j], minlength=sim.n_clumps)
    si, _, _, _ = sim.active_wall_contacts()
    n += np.bincount(sim.s_owner[si], minlength=sim.n_clumps)
    return n.astype(np.int32)


def _with_density(template, density: float):
    from dem.procedure import rescale_density
    return template if template.density == density else rescale_density(template, density)


def default_test_factory(cfg, templates=None):
    from dem.procedure import CompressionTest
    return CompressionTest(cfg, templates=templates)


def default_bed_loader(cfg, path):
    """A saved bed ready to press (CompressionTest.from_bed: a bed setting it cannot take is refused)."""
    from dem.procedure import CompressionTest
    return CompressionTest.from_bed(cfg, path)


class Controller:
    """Runs one CompressionTest in a background thread.

    cfg: CompressionConfig; templates: list of ClumpTemplate or None (the library named by cfg);
    bed: path of a saved bed to open ready to press (None: start empty, call build());
    work_dir: the session's own folder (exports, saved beds, uploads); threads: Numba threads of the
    simulation thread (None: Numba's default).
    """

    def __init__(self, cfg, templates=None, bed=None, work_dir="arrester_ui", frame_interval: float = 0.05,
                 chunk_seconds: float = 0.03, max_chains: int = 150_000, test_factory=None, bed_loader=None,
                 threads: int | None = None):
        self.cfg = cfg
        self.base_templates = list(templates) if templates is not None else None
        self.extra_templates: list = []
        self.library_version = 0
        self.work_dir = Path(work_dir)
        self.frame_interval = float(frame_interval)
        self.chunk_seconds = float(chunk_seconds)
        self.max_chains = max_chains
        self._factory = test_factory or default_test_factory
        self._loader = bed_loader or default_bed_loader
        self._initial_bed = Path(bed) if bed is not None else None
        self._last_bed: Path | None = None
        self._commands: queue.Queue = queue.Queue()
        self.frames = LatestSlot()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._seq = 0
        self.test = None
        self.paused = False
        self.error: str | None = None
        self.faulted = False
        self.message = ""
        self.pending_bed: dict = {}
        self.applied: dict = {k: getattr(cfg, k) for k in LIVE_SETTINGS + BED_SETTINGS}
        self._chunk = 20
        self._rate = (time.monotonic(), 0, 0.0)
        self.steps_per_s = 0.0
        self.snapshot_s = 0.0
        self._export_results: dict = {}
        self.threads = threads
        self.applied_log: list = []
        """(setting, value, sim step) for each live setting the test took, in order."""

    # ----- lifecycle --------------------------------------------------------------------------
    def start(self) -> "Controller":
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="arrester-sim", daemon=True)
            self._thread.start()
            if self._initial_bed is not None:
                self.submit("open_bed", self._initial_bed)
            else:
                self.submit("publish")
        return self

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        self._commands.put(("noop", None))
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def submit(self, name: str, arg=None) -> None:
        """Queue a command for the simulation thread (thread-safe; returns at once)."""
        self._commands.put((name, arg))

    # ----- commands (any thread) ---------------------------------------------------------------
    def build(self):
        self.submit("build")

    def press(self):
        self.submit("press")

    def pause(self):
        self.submit("pause", True)

    def resume(self):
        self.submit("pause", False)

    def toggle_pause(self):
        self.submit("toggle_pause")

    def reset(self):
        self.submit("reset")

    def set_setting(self, name: str, value):
        """Live settings apply at the next step; bed settings wait for build(). value in SI units,
        checked against the setting's bounds (dem.config.SETTINGS); raises InputError."""
        if name not in WORKBENCH_SETTINGS:
            raise InputError(f"unknown setting {name!r}; choose one of {', '.join(WORKBENCH_SETTINGS)}")
        self.submit("set", (name, SETTINGS[name].parse(value)))

    def add_template(self, template):
        self.submit("add_template", template)

    def export(self, out_dir=None, done=None):
        """Write force_displacement.csv, summary.json, the plot PNG and a VTK of the spheres into
        out_dir (default work_dir/export); done(paths dict or exception) is called from the sim thread."""
        self.submit("export", (Path(out_dir) if out_dir else self.work_dir / "export", done))

    def call(self, fn):
        """Run fn(test) on the simulation thread at the next step boundary (for tests and tools)."""
        self.submit("call", fn)

    # ----- waiting helpers -------------------------------------------------------------------
    def latest(self) -> Frame | None:
        return self.frames.get()

    def wait_for(self, predicate, timeout: float = 60.0) -> Frame:
        """Block until a published frame satisfies predicate(frame); raises TimeoutError."""
        end = time.monotonic() + timeout
        seq = -1
        while True:
            fr = self.frames.get()
            if fr is not None and predicate(fr):
                return fr
            seq = fr.seq if fr is not None else seq
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no frame matched within {timeout} s (last: phase "
                                   f"{fr.phase if fr else None}, error {fr.error if fr else None})")
            self.frames.wait_newer(seq, min(left, 0.5))

    # ----- the simulation thread -------------------------------------------------------------
    def _loop(self) -> None:
        if self.threads:
            import numba
            numba.set_num_threads(int(self.threads))  # per thread in Numba: set it here
        last_pub = 0.0
        while not self._stop.is_set():
            changed = self._drain(block=not self._running())
            if self._stop.is_set():
                break
            if self._running():
                try:
                    changed |= self._advance()
                except Exception as exc:  # the page shows it; the app stays usable
                    self._fault(exc, halt=True)
                    changed = True
            now = time.monotonic()
            # snapshots take at most ~20 % of the thread's time (paper-scale beds: ~45 ms each here)
            interval = max(self.frame_interval, 4.0 * self.snapshot_s)
            if changed and (now - last_pub >= interval or not self._running()):
                t0 = time.perf_counter()
                self._publish()
                self.snapshot_s = time.perf_counter() - t0
                last_pub = now

    def _running(self) -> bool:
        return (self.test is not None and not self.paused and not self.faulted
                and self.test.phase in BUSY_PHASES)

    def _drain(self, block: bool) -> bool:
        changed = False
        try:
            item = self._commands.get(timeout=0.05) if block else self._commands.get_nowait()
        except queue.Empty:
            return False
        while item is not None:
            name, arg = item
            try:
                changed |= self._apply(name, arg)
            except Exception as exc:
                self._fault(exc, during=name)
                changed = True
            try:
                item = self._commands.get_nowait()
            except queue.Empty:
                item = None
        return changed

    def _fault(self, exc: BaseException, during: str | None = None, halt: bool = False) -> None:
        """Show exc in the page; halt=True stops advancing until build or reset."""
        what = f" (during {during})" if during else ""
        kind = "" if isinstance(exc, InputError) else f"{type(exc).__name__}: "
        self.error = f"{kind}{exc}{what}"
        self.last_traceback = traceback.format_exc()
        if halt:
            self.faulted = True
            self.message = "the simulation stopped with an error; reset or build a new bed"

    def _apply(self, name: str, arg) -> bool:
        if name in ("noop",):
            return False
        if name == "publish":
            return True
        if name == "pause":
            self.paused = bool(arg)
            return True
        if name == "toggle_pause":
            self.paused = not self.paused
            return True
        if name == "set":
            return self._set(*arg)
        if name == "build":
            self._new_test()
            self.test.start_build()
            self.message = "building a bed: rainfall, trim, settle"
            self.error = None
            return True
        if name == "open_bed":
            try:
                self._open_bed(arg)
            except InputError as exc:  # e.g. the embedded bed does not fit the settings: build one
                self._new_test()
                self.test.start_build()
                self.message = f"{exc}; building a new bed instead"
            return True
        if name == "press":
            if self.test is None or self.test.phase != "ready":
                phase = self.test.phase if self.test is not None else "no bed"
                raise InputError(f"press needs a bed that is ready (now: {phase}); build one first")
            if self.pending_bed:
                self.message = ("pressing the current bed; the changed " + ", ".join(self.pending_bed)
                                + " waits for 'Build bed'")
            else:
                self.message = "pressing"
            self.test.start_press()
            self.error = None
            self.paused = False
            return True
        if name == "reset":
            self.error, self.faulted = None, False
            self.paused = False
            if self._last_bed is not None and self._last_bed.exists():
                self._open_bed(self._last_bed, remember=False)
                self.message = "reset to the last built bed"
            else:
                self._new_test()
                self.message = "reset: no bed yet; press 'Build bed'"
            return True
        if name == "add_template":
            self.extra_templates.append(arg)
            self.library_version += 1
            self.pending_bed["imported templates"] = len(self.extra_templates)
            self.message = (f"template {arg.name} added to the bed's library ({len(self.extra_templates)} "
                            "imported); 'Build bed' rains it with the others")
            return True
        if name == "export":
            out, done = arg
            try:
                from .export import export_all
                paths = export_all(self.test, out, self._frame())
                self.message = f"exported to {out}"
            except Exception as exc:
                paths = exc
                self.error = f"export failed: {exc}"
            self._export_results[str(out)] = paths
            if done is not None:
                done(paths)
            return True
        if name == "call":
            arg(self.test)
            return True
        raise InputError(f"unknown command {name!r}")

    def _set(self, name: str, value) -> bool:
        if name in LIVE_SETTINGS:
            if self.test is not None:
                getattr(self.test, f"set_{name}")(value)
            self.applied[name] = value
            self.cfg = dataclasses.replace(self.cfg, **{name: value})
            steps = self.test.sim.steps if self.test is not None and self.test.sim is not None else None
            self.applied_log.append((name, value, steps))
            return True
        # bed settings: remembered, used by the next build
        if value == getattr(self.cfg, name):
            self.pending_bed.pop(name, None)
        else:
            self.pending_bed[name] = value
        if self.pending_bed:
            self.message = ("changed " + ", ".join(self.pending_bed) + ": needs a new bed; press 'Build bed'")
        else:
            self.message = "bed settings match the current bed"
        return True

    def _bed_cfg(self):
        changes = {k: v for k, v in self.pending_bed.items() if k in BED_SETTINGS}
        cfg = dataclasses.replace(self.cfg, **changes)
        check = getattr(cfg, "check", None)
        return check() if check else cfg

    def _new_test(self) -> None:
        cfg = self._bed_cfg()
        templates = self.base_templates
        if self.extra_templates:
            if templates is None:
                from dem.procedure import library_for
                templates = library_for(cfg)
            templates = list(templates) + [_with_density(t, cfg.density) for t in self.extra_templates]
        self.test = self._factory(cfg, templates)
        self.cfg = cfg
        self.applied.update({k: getattr(cfg, k) for k in BED_SETTINGS})
        self.pending_bed = {}
        self.error, self.faulted = None, False
        self.paused = False

    def _open_bed(self, path, remember: bool = True) -> None:
        self.test = self._loader(self.cfg, path)
        for k in LIVE_SETTINGS:
            self._set(k, self.applied[k])
        self.error, self.faulted = None, False
        if remember:
            self._last_bed = Path(path)
            self.message = f"bed {Path(path).name} ready to press"

    def _advance(self) -> bool:
        t0 = time.perf_counter()
        s0 = self.test.sim.steps if self.test.sim is not None else 0
        phase0 = self.test.phase
        more = self.test.advance(self._chunk)
        dt = time.perf_counter() - t0
        s1 = self.test.sim.steps if self.test.sim is not None else 0
        self._count_rate(s1 - s0)
        # keep each chunk near chunk_seconds so commands apply promptly
        if dt > 0 and s1 > s0:
            want = (s1 - s0) * self.chunk_seconds / dt
            self._chunk = int(np.clip(0.5 * self._chunk + 0.5 * want, 1, 20000))
        if not more or self.test.phase != phase0:
            self._job_changed(phase0)
        return True

    def _job_changed(self, phase0: str) -> None:
        phase = self.test.phase
        if phase == "ready" and phase0 != "ready":
            path = self.work_dir / "beds" / f"bed_{int(time.time())}.npz"
            path.parent.mkdir(parents=True, exist_ok=True)
            self.test.save_bed(path)
            self._last_bed = path
            por = self.test.porosity
            self.message = (f"bed ready: {self.test.sim.n_clumps} clumps"
                            + (f", porosity {por:.3f}" if por is not None else "") + "; press 'Press'")
        elif phase == "done":
            self.message = "pressing finished; export or reset"

    def _count_rate(self, steps: int) -> None:
        t0, n, _ = self._rate
        now = time.monotonic()
        n += steps
        if now - t0 >= 0.5:
            self.steps_per_s = n / (now - t0)
            self._rate = (now, 0, self.steps_per_s)
        else:
            self._rate = (t0, n, self.steps_per_s)

    def _publish(self) -> None:
        self.frames.put(self._frame())

    def _frame(self) -> Frame:
        self._seq += 1
        t = self.test
        sim = t.sim if t is not None else None
        cfg = self.cfg
        common = dict(seq=self._seq, phase=t.phase if t is not None else "new",
                      progress=float(t.progress) if t is not None else 0.0, paused=self.paused,
                      error=self.error, message=self.message, settings=dict(self.applied),
                      pending_bed=dict(self.pending_bed), library_version=self.library_version,
                      steps_per_s=self.steps_per_s if self._running() else 0.0,
                      plate_size=tuple(cfg.plate_size), plate_thickness=float(getattr(cfg, "plate_thickness", 0.01)),
                      box_size=tuple(cfg.box_size),
                      porosity=(t.porosity if t is not None else None),
                      record={k: np.asarray(v, dtype=np.float64).copy() for k, v in (t.record.items() if t else ())})
        if sim is None:
            return Frame(steps=0, time_s=0.0, n_contacts=0, **common)
        contacts = sim.active_contacts()
        a, b, fm = force_chains(sim, self.max_chains, contacts)
        plate = None
        if "plate" in sim.wall_names:
            plate = sim.w_center[sim.wall_names.index("plate")].copy()
        return Frame(steps=int(sim.steps), time_s=float(sim.time), n_contacts=int(sim.n_contacts),
                     templates=tuple(sim.templates),
                     clump_pos=sim.c_pos.astype(np.float32), clump_quat=sim.c_quat.astype(np.float32),
                     clump_template=sim.c_template.astype(np.int32), clump_vel=sim.c_vel.astype(np.float32),
                     clump_contacts=clump_contact_counts(sim, contacts[0], contacts[1]), chain_a=a, chain_b=b, chain_force=fm,
                     plate_center=plate, n_spheres=int(sim.n_spheres), **common)
