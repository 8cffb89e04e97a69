"""Compression-test studies on top of CompressionTest: one press from a saved bed, sweeps on a
process pool or a Dask cluster, calibration against a measured curve, measured-curve I/O.

Settle once, press many: every run that shares the bed-defining settings reuses one checkpoint.
"""
from __future__ import annotations

import csv
import difflib
import hashlib
import io
import itertools
import json
import math
import os
import re
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from shapes.template import atomic_write

from .config import BED, SETTINGS, CompressionConfig, apply_overrides, laid_with
from .errors import InputError, LayingError, SimulationError, Stopped
from .procedure import CompressionTest

# settings that define the bed; everything else only changes the pressing
BED_KEYS = ("seed", "box_size", "layer_thickness", "n_main", "library", "n_templates", "grid_spacing",
            "max_clumps", "kn", "ks", "density", "dt_safety", "rain_density_scale", "settle_ratio",
            "settle_speed", "settle_max_time", "porosity_voxel")
# settings the bed's own friction and damping were settled with
SETTLE_KEYS = ("friction", "wall_friction", "rain_friction", "damping")


def bed_key(cfg: CompressionConfig) -> str:
    d = cfg.to_dict()
    sub = {k: d[k] for k in BED_KEYS + SETTLE_KEYS}
    if cfg.rain_damping >= 0:  # only when set, so that the beds cached before it keep their keys
        sub["rain_damping"] = cfg.rain_damping
    laid = laid_with(d)
    if laid:  # a bed laid with effects on depends on them
        sub["laying_effects"] = laid
    return hashlib.sha1(json.dumps(sub, sort_keys=True).encode()).hexdigest()[:12]


SHARED_SETTLE_KEYS = tuple(k for k in SETTLE_KEYS if SETTINGS[k].applies != BED)
"""The press settings a study's beds are settled with from one config (friction, wall_friction,
damping), so that runs that differ only in them share a bed."""


def bed_config(cfg: CompressionConfig, settle_with: CompressionConfig | None = None) -> CompressionConfig:
    """The config a bed is settled with: cfg's own bed settings (SETTINGS' BED ones, rain_friction
    and rain_damping included, so a study that varies them lays a bed for each), and settle_with's
    press settings SHARED_SETTLE_KEYS (default: cfg's own)."""
    base = settle_with or cfg
    return replace(cfg, **{k: getattr(base, k) for k in SHARED_SETTLE_KEYS})


def _run_settings(cfg: CompressionConfig) -> str:
    """The settings that tell one run of a study from another, for messages."""
    fx = ", ".join(f"{k} {v:g}" for k, v in sorted(cfg.effects.items())) or "none"
    return (f"seed {cfg.seed}, layer {cfg.layer_thickness:g} m, {cfg.plate_velocity:g} m/s, friction "
            f"{cfg.friction:g}, effects {fx}")


def ensure_bed(cfg: CompressionConfig, path, progress=None) -> Path:
    """Build and checkpoint the bed for cfg at path unless a bed is already there. A bed that becomes
    unstable raises SimulationError naming the bed and its settings."""
    path = Path(path)
    if path.exists():
        return path
    test = CompressionTest(cfg)
    try:
        test.build_bed(progress)
    except SimulationError as exc:
        raise SimulationError(f"laying {path.name} ({_run_settings(cfg)}): {exc}") from None
    test.save_bed(path)
    return path


def press_from_bed(cfg: CompressionConfig, bed_path, progress=None) -> tuple[dict, dict]:
    """One press on a saved bed (CompressionTest.from_bed: cfg's press settings apply, a bed setting
    that differs from the bed's is refused). Returns (record, summary)."""
    t0 = time.perf_counter()
    test = CompressionTest.from_bed(cfg, bed_path)
    record = test.press(progress)
    summary = test.summary()
    summary["wall_s"] = time.perf_counter() - t0
    return record, summary


def record_csv(record: dict) -> str:
    """A press record as CSV: displacement_mm,force_N,contacts,time_s[,base_force_N]."""
    out = io.StringIO()
    base = record.get("base_force_N")
    out.write("displacement_mm,force_N,contacts,time_s" + (",base_force_N" if base is not None else "") + "\n")
    for k, (d, f, c, t) in enumerate(zip(record["displacement_mm"], record["force_N"], record["contacts"],
                                         record["time_s"])):
        out.write(f"{d:.6f},{f:.6f},{c},{t:.6f}" + (f",{base[k]:.6f}" if base is not None else "") + "\n")
    return out.getvalue()


def plot_curves(path, curves, title: str, measured=None, paper_points=None, styles=None) -> None:
    """curves: list of (label, displacement_mm, force_N); styles: optional (colour index, line-style
    index) per curve."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    dashes = ("-", "--", ":", "-.")
    for k, (label, d, f) in enumerate(curves):
        if styles:
            c, ls = styles[k]
            ax.plot(d, f, label=label, lw=1.4, color=colours[c % len(colours)], ls=dashes[ls % len(dashes)])
        else:
            ax.plot(d, f, label=label, lw=1.4)
    if measured is not None:
        for name, (d, f) in measured.items():
            ax.plot(d, f, "k.", ms=3, label=f"measured {name}")
    if paper_points:
        for label, (d, f) in paper_points.items():
            ax.plot(d, f, "r*", ms=9, label=label)
    ax.set_xlabel("plate displacement [mm]")
    ax.set_ylabel("plate force [N]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write(path, buf.getvalue(), mode="wb")


def write_run(folder, cfg: CompressionConfig, record: dict, summary: dict, title: str = "",
              plot: bool = True) -> None:
    """A run's outputs; summary.json last, so its presence marks a finished run."""
    folder = Path(folder)
    atomic_write(folder / "force_displacement.csv", record_csv(record))
    atomic_write(folder / "config.toml", cfg.to_toml())
    if plot:
        plot_curves(folder / "force_displacement.png",
                    [(title or "simulation", record["displacement_mm"], record["force_N"])],
                    title or "compression test")
    atomic_write(folder / "summary.json", json.dumps(summary, indent=1))


# ----- sweeps ---------------------------------------------------------------------------------
def parse_vary(items) -> dict[str, list[str]]:
    vary = {}
    for item in items or ():
        if "=" not in item:
            raise InputError(f"--vary {item!r}: expected key=v1,v2,..., e.g. --vary friction=0.2,0.4")
        key, values = item.split("=", 1)
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not vals:
            raise InputError(f"--vary {key}: no values")
        vary[key.strip()] = vals
    if not vary:
        raise InputError("give at least one --vary key=v1,v2,...")
    return vary


def sweep_runs(cfg: CompressionConfig, vary: dict[str, list[str]]):
    """Every combination: list of (run name, values dict, config). Checks every config first."""
    keys = list(vary)
    runs = []
    for combo in itertools.product(*(vary[k] for k in keys)):
        values = dict(zip(keys, combo))
        c = apply_overrides(cfg, [f"{k}={v}" for k, v in values.items()], source="--vary").check()
        name = "_".join(f"{k.replace('effects.', '')}-{v}" for k, v in values.items())
        runs.append((name, values, c))
    return runs


def _press_job(cfg_dict: dict, bed_path: str, folder: str, threads: int, plot: bool = True,
               progress=None) -> dict:
    """Worker entry (process pool or Dask): press and write one run; returns its summary.
    progress(phase, fraction) per chunk (in this process only)."""
    import numba
    if threads:
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    from .config import from_mapping
    cfg = from_mapping(cfg_dict)
    try:
        record, summary = press_from_bed(cfg, bed_path, progress)
    except SimulationError as exc:
        raise SimulationError(f"pressing {Path(folder).name} ({_run_settings(cfg)}): {exc}") from None
    write_run(folder, cfg, record, summary, title=Path(folder).name, plot=plot)
    return summary


def _bed_job(cfg_dict: dict, bed_path: str, threads: int) -> str:
    """Worker entry: build and checkpoint one bed."""
    import numba
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    from .config import from_mapping
    return str(ensure_bed(from_mapping(cfg_dict), bed_path))


def _exit_with_parent(parent_pid: int, period_s: float = 0.5) -> None:
    """Pool worker initializer: a daemon thread ends the worker once its parent is gone (killed
    from outside, so that no pool shutdown ran); the kernels release the GIL, so it gets to run."""
    import threading
    import time

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(period_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _process_pool(workers: int):
    """A spawn-context process pool of workers processes. Its workers exit when this process dies,
    however it dies."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    return ProcessPoolExecutor(max(1, workers), mp_context=mp.get_context("spawn"), initializer=_exit_with_parent,
                               initargs=(os.getpid(),))


_SHARED_POOL: dict = {"workers": 0, "pool": None}


def _pool_for(jobs: int, workers: int | None):
    """(the process pool of this process's studies, numba threads per job). One pool of `workers`
    processes (default one per core) is started on first use and kept: every later call reuses it,
    so its start (about a second) and each worker's first kernel load are paid once per process, not
    once per stage of a discovery. Threads: the cores shared among min(jobs, workers) jobs."""
    n = max(1, workers or os.cpu_count() or 1)
    if _SHARED_POOL["pool"] is None or _SHARED_POOL["workers"] != n:
        _drop_shared_pool()
        _SHARED_POOL["pool"] = _process_pool(n)
        _SHARED_POOL["workers"] = n
    return _SHARED_POOL["pool"], max(1, (os.cpu_count() or 1) // min(jobs, n))


def _drop_shared_pool(wait: bool = True, kill: bool = False) -> None:
    """Shut the shared pool down (a later call starts a new one); kill: end its workers now, with
    whatever job they run (every output is written atomically, so none is left half-written)."""
    pool, _SHARED_POOL["pool"], _SHARED_POOL["workers"] = _SHARED_POOL["pool"], None, 0
    if pool is None:
        return
    procs = list((getattr(pool, "_processes", None) or {}).values()) if kill else []
    pool.shutdown(wait=wait and not kill, cancel_futures=True)
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.join(5)


def _map_on_pool(fn, jobs: int, workers: int | None, *columns, tail=(), should_stop=None, poll_s: float = 0.25):
    """fn(*column values, threads, *tail values) for every job on the shared pool: the results in
    order, lazily. If anything goes wrong (a job's exception, an interrupt, a worker killed), the pool
    is dropped: a broken pool is never reused, and the next call starts a fresh one. should_stop()
    is asked every poll_s while waiting: when true, the pool's workers are ended and Stopped raised."""
    from concurrent.futures import TimeoutError as FutureTimeout
    pool, threads = _pool_for(jobs, workers)
    futures = []
    try:
        futures += [pool.submit(fn, *args) for args in zip(*columns, [threads] * jobs, *tail)]
        for fut in futures:
            while True:
                if should_stop is not None and should_stop():
                    _drop_shared_pool(kill=True)
                    raise Stopped("stopped on request")
                try:
                    result = fut.result(timeout=poll_s if should_stop is not None else None)
                    break
                except FutureTimeout:
                    continue
            yield result
    except Stopped:
        raise
    except GeneratorExit:  # the caller stopped reading (its own exception): the jobs not started are dropped
        for fut in futures:
            fut.cancel()
        raise
    except (Exception, KeyboardInterrupt):
        _drop_shared_pool(wait=False)
        raise


def _caught(job, *args):
    """job(*args), with a SimulationError or a LayingError (a bed that crossed the laying's overlap
    bound) returned instead of raised (pool workers and Dask: a study that goes on without the run
    that failed)."""
    try:
        return job(*args)
    except SimulationError as exc:
        return SimulationError(str(exc))
    except LayingError as exc:
        return LayingError(str(exc))


def run_presses(runs, out, settle_with: CompressionConfig, scheduler=None, workers: int | None = None,
                log=print, beds_dir=None, progress=None, plot: bool = True,
                failures: dict | None = None, should_stop=None, bed_progress=None) -> list[dict | None]:
    """Press every (name, config) in runs that has no out/name/summary.json yet; returns every run's
    summary in order. Beds live in beds_dir (default out/beds), one per distinct set of bed settings,
    settled with settle_with's friction and damping. progress(done, total) after each press,
    bed_progress(done, total) after each bed laid.

    should_stop() (optional) is asked while beds and presses run (per simulation chunk in this
    process, every quarter second while the process pool works, after each run on Dask): when it
    answers true, the study raises Stopped, ending the pool's workers (Dask's futures are cancelled). The beds and runs finished are kept (each is
    written atomically, a run's summary.json last), so a later call does only the rest.

    A bed or press that becomes unstable (SimulationError), or a bed that is not laid physically
    (LayingError: it crossed the laying's overlap bound), raises, unless failures (a dict) is
    given: then its runs are left out, failures[name] gets the message, their summaries are None
    and the other runs go on. Nothing is written for a failed run, so a later call tries it again."""
    out = Path(out)
    beds_dir = Path(beds_dir) if beds_dir is not None else out / "beds"
    # (name, config, bed key) of the runs still to do; only their beds are laid
    pending = [(n, c, bed_key(bed_config(c, settle_with))) for n, c in runs if not (out / n / "summary.json").exists()]
    beds = {}
    for _, c, key in pending:
        beds.setdefault(key, bed_config(c, settle_with=settle_with))
    missing = [(key, bc) for key, bc in beds.items() if not (beds_dir / f"bed_{key}.npz").exists()]
    for key, bc in missing:
        log(f"building bed {key} (layer {bc.layer_thickness} m, seed {bc.seed})")
    failed_beds: dict[str, str] = {}

    def check_stop(*_):
        if should_stop is not None and should_stop():
            raise Stopped("stopped on request")

    def outcome(result, on_fail):
        if isinstance(result, (SimulationError, LayingError)):
            if failures is None:
                raise result
            log(f"{'unstable' if isinstance(result, SimulationError) else 'not laid physically'}, left out: {result}")
            on_fail(str(result))

    def laid(count):
        if bed_progress:
            bed_progress(count, len(missing))

    if scheduler or min(len(missing), workers or os.cpu_count() or 1) <= 1:
        for i, (key, bc) in enumerate(missing):
            check_stop()
            outcome(_caught(ensure_bed, bc, beds_dir / f"bed_{key}.npz", check_stop),
                    lambda m, k=key: failed_beds.update({k: m}))
            laid(i + 1)
    else:  # several beds: one process each, one thread each (a small bed does not use two cores well)
        results = _map_on_pool(_caught, len(missing), workers, [_bed_job] * len(missing),
                               [bc.to_dict() for _, bc in missing], [str(beds_dir / f"bed_{key}.npz") for key, _ in missing],
                               should_stop=should_stop)
        for i, ((key, _), result) in enumerate(zip(missing, results)):
            outcome(result, lambda m, k=key: failed_beds.update({k: m}))
            laid(i + 1)
    todo = []
    for n, c, key in pending:
        if key in failed_beds:
            failures[n] = failed_beds[key]
        else:
            todo.append((n, c))
    log(f"{len(runs)} runs, {len(runs) - len(todo)} already done, {len(todo)} to run")
    jobs = [(c.to_dict(), str(beds_dir / f"bed_{bed_key(bed_config(c, settle_with))}.npz"), str(out / n))
            for n, c in todo]
    done = 0

    def finished(name, result):
        nonlocal done
        outcome(result, lambda m: failures.update({name: m}))
        done += 1
        if progress:
            progress(done, len(jobs))

    if jobs:
        names = [n for n, _ in todo]
        if scheduler:
            from dask.distributed import Client, as_completed
            client = Client(scheduler) if isinstance(scheduler, str) else scheduler
            try:
                futures = {client.submit(_caught, _press_job, *j, 1, plot, pure=False): n for n, j in zip(names, jobs)}
                try:
                    for f in as_completed(futures):
                        check_stop()
                        finished(futures[f], f.result())
                except (Exception, KeyboardInterrupt):
                    client.cancel(list(futures))
                    raise
            finally:
                if isinstance(scheduler, str):
                    client.close()
        elif workers == 1 or len(jobs) == 1:  # in this process, on every core: no start-up cost
            for n, j in zip(names, jobs):
                check_stop()
                finished(n, _caught(_press_job, *j, 0, plot, check_stop))
        else:
            results = _map_on_pool(_caught, len(jobs), workers, [_press_job] * len(jobs), *zip(*jobs),
                                   tail=([plot] * len(jobs),), should_stop=should_stop)
            for n, result in zip(names, results):
                finished(n, result)
    failed = failures or {}
    return [None if name in failed else json.loads((out / name / "summary.json").read_text()) for name, _ in runs]


def run_sweep(cfg: CompressionConfig, vary: dict, out, scheduler: str | None = None,
              workers: int | None = None, log=print, beds_dir=None) -> list[dict]:
    """Run every combination (only the missing ones), write sweep.csv and an overlay plot.
    Beds live in beds_dir (default out/beds), one per distinct set of bed settings."""
    out = Path(out)
    runs = sweep_runs(cfg, vary)
    summaries = run_presses([(n, c) for n, _, c in runs], out, cfg, scheduler, workers, log, beds_dir)
    rows, curves = [], []
    for (name, values, c), s in zip(runs, summaries):
        rows.append({**values, **{k: v for k, v in s.items() if not isinstance(v, dict)}, "run": name})
        d, f = read_record(out / name / "force_displacement.csv")
        curves.append((name, d, f))
    cols = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    w.writerows(rows)
    atomic_write(out / "sweep.csv", buf.getvalue())
    # one colour per value of the first varied setting, one line style per combination of the rest
    keys = list(vary)
    first = {v: k for k, v in enumerate(dict.fromkeys(vals[keys[0]] for _, vals, _ in runs))}
    rest = {v: k for k, v in enumerate(dict.fromkeys(tuple(vals[k] for k in keys[1:]) for _, vals, _ in runs))}
    styles = [(first[vals[keys[0]]], rest[tuple(vals[k] for k in keys[1:])]) for _, vals, _ in runs]
    plot_curves(out / "sweep.png", curves, "sweep: " + ", ".join(vary), styles=styles)
    return rows


def read_record(path):
    """(displacement_mm, force_N) arrays of a run's force_displacement.csv."""
    a = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(0, 1), ndmin=2)
    return a[:, 0], a[:, 1]


def _record_columns(path) -> list[str]:
    """The column names of a run's force_displacement.csv."""
    with open(path) as fh:
        return fh.readline().strip().split(",")


def forget_runs_without_base(runs_dir, names) -> list[str]:
    """Remove the summary.json of the named runs whose record has no base_force_N column (a record
    without the floor's load), so that run_presses runs them again; returns their names."""
    gone = []
    for n in names:
        csv_path, summary = Path(runs_dir) / n / "force_displacement.csv", Path(runs_dir) / n / "summary.json"
        if summary.exists() and csv_path.exists() and "base_force_N" not in _record_columns(csv_path):
            summary.unlink()
            gone.append(n)
    return gone


def read_base_record(path):
    """(displacement_mm, base_force_N) of a run's force_displacement.csv, or None for a record
    without the floor's load."""
    cols = _record_columns(path)
    if "base_force_N" not in cols:
        return None
    a = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(0, cols.index("base_force_N")), ndmin=2)
    return a[:, 0], a[:, 1]


# ----- measured curves ------------------------------------------------------------------------
def read_measured(path, long_form: bool = False) -> dict[str, dict]:
    """Measured curves. Plain: columns displacement_mm,force_N (one test). Long form: columns
    test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N[,porosity][,base_force_N].
    Returns {test: {"displacement_mm", "force_N", "plate_velocity_m_s", "layer_thickness_m", "porosity",
    "base_force_N"}}; base_force_N (the box floor's load, per sample) only for a test that gives it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet's byte-order mark is not a column name
    except FileNotFoundError:
        raise InputError(f"{path}: measured file not found") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start} cannot be decoded); save it as a CSV "
                         "file in UTF-8 (a spreadsheet's \"CSV UTF-8\")") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    need = ["displacement_mm", "force_N"]
    if long_form:
        need = ["test", "plate_velocity_m_s", "layer_thickness_m"] + need
    known = need + ["porosity", "base_force_N"]
    if not text.strip():
        raise InputError(f"{path}: the file is empty; expected the header line {','.join(need)} and one row per sample")
    reader = csv.reader(io.StringIO(text))
    header = next(reader, [])
    # a column is found whatever its case or surrounding spaces ("Force_N ")
    by_lower = {c.lower(): c for c in known}
    cols = [by_lower.get(c.strip().lower(), c.strip()) for c in header]
    twice = sorted({c for c in cols if c and cols.count(c) > 1})
    if twice:
        raise InputError(f"{path}: column(s) {', '.join(twice)} appear more than once in the header; keep one of each")
    missing = [c for c in need if c not in cols]
    if missing:
        line = text.splitlines()[0]
        sep = next((name for ch, name in ((";", "semicolons"), ("\t", "tabs")) if ch in line and "," not in line), None)
        if sep:
            hint = f"; its header is separated by {sep}: save it with commas"
        else:
            found = [c for c in cols if c]
            numeric = sum(bool(re.fullmatch(r"[-+]?[\d.]+(e[-+]?\d+)?", c, re.I)) for c in found)
            if not found or numeric >= 2:
                hint = f"; the first line holds data, not column names: add the header line {','.join(need)}"
            else:
                hint = f"; the header has {', '.join(found)}"
            spare = {f.lower(): f for f in found if f not in known}
            guesses = [] if numeric >= 2 else [f"{spare[c]!r} to {m}" for m in missing
                                               for c in difflib.get_close_matches(m.lower(), list(spare), 1, 0.6)]
            if guesses:
                hint += f" (rename {', '.join(guesses)}?)"
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}; expected {','.join(need)}{hint}")
    tests: dict[str, dict] = {}
    for row_no, values in enumerate(reader, start=2):
        if not any(v.strip() for v in values):
            continue  # a blank line
        row = {k: v.strip() for k, v in zip(cols, values) if k}
        for key in need:
            row.setdefault(key, "")
        name = row["test"] if long_form else "measured"
        if long_form and not name:
            raise InputError(f"{path}, row {row_no}: the test column is empty; name the test every row belongs to")
        t = tests.setdefault(name, {"displacement_mm": [], "force_N": [], "row": row_no})
        if long_form and "base_force_N" in cols:
            given = bool(row.get("base_force_N"))
            if t.setdefault("_base_given", given) != given:
                raise InputError(f"{path}, row {row_no}: base_force_N is {'given' if given else 'empty'} here but "
                                 f"{'empty' if given else 'given'} on the earlier rows of test {name!r}; give it on "
                                 "every row of a test or on none")
        for key in need[-2:] + (["plate_velocity_m_s", "layer_thickness_m"] if long_form else []) + \
                (["porosity"] if "porosity" in cols and row.get("porosity") else []) + \
                (["base_force_N"] if long_form and "base_force_N" in cols and row.get("base_force_N") else []):
            try:
                v = float(row[key])
            except ValueError:
                hint = ""
                if re.fullmatch(r"[-+]?\d+,\d+", row[key]):
                    hint = " (a decimal comma? write decimals with a point, e.g. 0.25)"
                elif not row[key]:
                    hint = " (the cell is empty)"
                raise InputError(f"{path}, row {row_no}: {key} = {row[key]!r} is not a number{hint}") from None
            if not math.isfinite(v):
                raise InputError(f"{path}, row {row_no}: {key} is not finite")
            if key in ("displacement_mm", "force_N"):
                t[key].append(v)
            elif key == "base_force_N":
                t.setdefault(key, []).append(v)
            else:
                if key in t and abs(t[key] - v) > 1e-12 * max(1, abs(v)):
                    raise InputError(f"{path}, row {row_no}: {key} changes within test {name!r}")
                t[key] = v
    if not tests:
        raise InputError(f"{path}: no data rows")
    for name, t in tests.items():
        d = np.asarray(t["displacement_mm"])
        f = np.asarray(t["force_N"])
        where = f"{path}, test {name!r} (from row {t['row']})"
        if len(d) < 5:
            raise InputError(f"{where}: {len(d)} points; a test needs at least 5")
        if np.any(np.diff(d) <= 0):
            bad = int(np.argmax(np.diff(d) <= 0)) + 1
            repeats, back = int(np.sum(np.diff(d) == 0)), int(np.sum(np.diff(d) < 0))
            hint = ""
            if repeats and not back:
                counted = "1 sample repeats" if repeats == 1 else f"{repeats} samples repeat"
                hint = (f" ({d[bad]:g} mm again: {counted} the one before, as a logger's displacement "
                        "resolution gives; average the forces of equal displacements into one row)")
            elif back:
                counted = "1 sample goes" if back == 1 else f"{back} samples go"
                hint = (f" (it goes back from {d[bad - 1]:g} to {d[bad]:g} mm; {counted} back in all: "
                        "give the loading branch only, in the order it was recorded)")
            raise InputError(f"{where}: displacement_mm does not increase at row {t['row'] + bad}{hint}")
        if d.max() < 0.05:
            raise InputError(f"{where}: displacements end at {d.max():g}; the column is in millimetres "
                             "(values look like metres: multiply by 1000)")
        if d.max() > 200:
            raise InputError(f"{where}: displacements reach {d.max():g} mm; is the column in micrometres?")
        if d[0] >= 1.0 and d[0] > 0.5 * d[-1]:
            raise InputError(f"{where}: displacements run from {d[0]:g} to {d[-1]:g} mm; they are counted from "
                             f"the plate's first contact: are they the crosshead's position? Subtract its position "
                             f"at contact (at most {d[0]:g} mm)")
        if np.sum(f[f < 0]) < -np.sum(f[f > 0]):
            raise InputError(f"{where}: force_N is mostly negative (median {np.median(f):g} N); the plate force "
                             "is counted positive in compression: flip its sign")
        if long_form:
            v, speed = t["plate_velocity_m_s"], SETTINGS["plate_velocity"]
            if not speed.within(v):
                raise InputError(f"{where}: plate_velocity_m_s = {v} is not a plate speed in m/s "
                                 f"({speed.bounds_text()}; 200 mm/min = 0.00333)")
            h, layer = t["layer_thickness_m"], SETTINGS["layer_thickness"]
            if not layer.within(h):
                raise InputError(f"{where}: layer_thickness_m = {h} is not a thickness in metres "
                                 f"({layer.bounds_text()})")
            if d[-1] > 0.5 * h * 1e3:
                raise InputError(f"{where}: displacements reach {d[-1]:g} mm, more than half the "
                                 f"{h * 1e3:g} mm layer; a bed of gravel is pressed by a few per cent of "
                                 "its thickness: check the units of displacement_mm and layer_thickness_m")
        if "porosity" in t and not 0 < t["porosity"] < 1:
            hint = " (a percentage? give it as a fraction, e.g. 0.373)" if 1 < t["porosity"] < 100 else ""
            raise InputError(f"{where}: porosity = {t['porosity']:g} is not a fraction between 0 and 1{hint}")
        if "base_force_N" in t:
            b = np.asarray(t["base_force_N"])
            if np.sum(b[b < 0]) < -np.sum(b[b > 0]):
                raise InputError(f"{where}: base_force_N is mostly negative (median {np.median(b):g} N); the box "
                                 "floor's load is counted positive in compression: flip its sign")
            # a unit slip is a factor of 1000; a fast press of a soft bed lets the floor lag far behind
            # the plate (the engine's soft Hertz beds at 0.5 m/s: 0.04 of it)
            ratio = float(np.sum(np.abs(b)) / max(np.sum(np.abs(f)), 1e-300))
            if not 0.01 <= ratio <= 10.0:
                raise InputError(f"{where}: base_force_N is {ratio:.3g} times force_N over the test; the floor "
                                 "carries the plate's force less what the side walls take (plus the bed's weight), "
                                 "so the two are of one order: are they in the same unit (N)?")
            t["base_force_N"] = b
        t.pop("_base_given", None)
        t["displacement_mm"], t["force_N"] = d, f
        t.pop("row")
    return tests


def curve_rmse(record_d, record_f, meas_d, meas_f) -> float:
    """RMSE [N] of a simulated curve against measured points, over the measured displacements the
    simulation reached."""
    record_d, record_f = np.asarray(record_d), np.asarray(record_f)
    ok = meas_d <= record_d[-1] + 1e-9
    if not ok.any():
        return float("inf")
    sim = np.interp(meas_d[ok], record_d, record_f)
    return float(np.sqrt(np.mean((sim - meas_f[ok]) ** 2)))


def calibrate(cfg: CompressionConfig, measured: dict, param: str, lo: float, hi: float, out,
              log=print, xatol: float | None = None, max_evals: int = 12, grid_points: int = 5) -> dict:
    """Fit one pressing parameter to a measured curve: a grid of grid_points values over [lo, hi],
    then a bounded scalar optimiser (Brent) around the best of them; max_evals presses in all."""
    from scipy.optimize import minimize_scalar
    out = Path(out)
    name, meas = next(iter(measured.items()))
    depth_m = float(meas["displacement_mm"][-1]) * 1e-3
    base = replace(cfg, press_depth=max(cfg.press_depth, depth_m)).check()
    bed = ensure_bed(bed_config(base), out / "bed.npz")
    evals = []

    def objective(x):
        c = apply_overrides(base, [f"{param}={x}"], source="--param").check()
        record, summary = press_from_bed(c, bed)
        err = curve_rmse(record["displacement_mm"], record["force_N"], meas["displacement_mm"], meas["force_N"])
        evals.append({"value": float(x), "rmse_N": err, "record": record})
        log(f"  {param} = {x:.5g}: RMSE {err:.4g} N")
        return err

    # a coarse grid first: a small bed's error is not unimodal in the parameter, and Brent alone can
    # settle in a side minimum; then bounded Brent between the best grid point's neighbours
    grid = np.linspace(lo, hi, max(3, min(grid_points, max_evals - 3)))
    for x in grid:
        objective(float(x))
    k = int(np.argmin([e["rmse_N"] for e in evals]))
    a, b = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, len(grid) - 1)])
    res = minimize_scalar(objective, bounds=(a, b), method="bounded",
                          options={"xatol": xatol or (hi - lo) * 0.01, "maxiter": max(max_evals - len(grid), 1)})
    best = min(evals, key=lambda e: e["rmse_N"])
    scale = float(np.sqrt(np.mean(meas["force_N"] ** 2)))
    report = {"param": param, "value": best["value"], "rmse_N": best["rmse_N"],
              "relative_rmse": best["rmse_N"] / scale if scale else None,
              "range": [lo, hi], "evaluations": [{k: e[k] for k in ("value", "rmse_N")} for e in evals],
              "optimizer": f"grid of {len(grid)}, then scipy.optimize.minimize_scalar(method='bounded')", "converged": bool(res.success),
              "measured": name}
    atomic_write(out / "best_force_displacement.csv", record_csv(best["record"]))
    atomic_write(out / "config.toml", apply_overrides(base, [f"{param}={best['value']}"]).to_toml())
    curves = [(f"{param} = {e['value']:.3g}", e["record"]["displacement_mm"], e["record"]["force_N"])
              for e in sorted(evals, key=lambda e: e["value"])]
    plot_curves(out / "calibration.png", curves, f"calibration of {param}: best {best['value']:.4g}",
                measured={name: (meas["displacement_mm"], meas["force_N"])})
    atomic_write(out / "calibration.json", json.dumps(report, indent=1))
    return report
