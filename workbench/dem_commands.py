"""Engine-level commands: ``arrester simulate``, ``compress``, ``sweep``, ``calibrate``, ``reproduce``
and ``settings``."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numba
import numpy as np

from dem.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run a bench scene (.npz) for a simulated time",
                       description="Run a bench scene (.npz, docs/reference/files.md) in a box of five walls "
                                   "with the linear contact model and print one JSON line.")
    p.add_argument("scene", help="scene .npz (pos, radii, owner, box, density)")
    p.add_argument("--time", type=float, required=True, help="simulated time [s]")
    from dem.config import SETTINGS
    dt_safety = SETTINGS["dt_safety"].default
    p.add_argument("--dt", type=float, default=None, help=f"time step [s] (default {dt_safety:g} x critical)")
    for name in ("kn", "ks", "friction", "damping"):
        s = SETTINGS[name]
        p.add_argument(f"--{name}", type=float, default=s.default,
                       help=f"{s.help} ({s.bounds_text()}; default {s.default:g})")
    p.add_argument("--sum-mass", action="store_true",
                   help="clump mass as the sum of its spheres (YADE's appendClumped), not the union")
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    p.add_argument("--out", required=True, help="final scene .npz")
    p.set_defaults(handler=run_simulate)
    register_compression(sub)


def set_threads(k: int | None) -> int:
    if k is None:
        return numba.get_num_threads()
    if not 1 <= k <= numba.config.NUMBA_NUM_THREADS:
        raise InputError(f"--threads must be between 1 and {numba.config.NUMBA_NUM_THREADS} "
                         f"(the cores of this machine), got {k}")
    numba.set_num_threads(k)
    return k


def run_simulate(args) -> int:
    from dem import Material
    from dem.scene import load_scene, save_final_scene, scene_simulation

    if not (np.isfinite(args.time) and args.time > 0):
        raise InputError(f"--time must be a positive number of seconds, got {args.time}")
    from dem.config import SETTINGS
    for name in ("kn", "ks", "friction", "damping"):
        SETTINGS[name].check(getattr(args, name), source="--")
    out = Path(args.out)
    if out.suffix != ".npz":
        raise InputError(f"--out {out}: the final scene is written as .npz; name it FINAL.npz")
    threads = set_threads(args.threads)
    scene = load_scene(args.scene)
    mat = Material(kn=args.kn, ks=args.ks, friction=args.friction)
    sim = scene_simulation(scene, mat, damping=args.damping, dt=args.dt,
                           overlap_mass=not args.sum_mass)
    n_steps = int(np.ceil(args.time / sim.dt - 1e-9))
    chunk = max(1, min(1000, n_steps // 100 or 1))
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=n_steps, unit="step", file=sys.stderr)
    t0 = time.perf_counter()
    done = 0
    while done < n_steps:
        k = min(chunk, n_steps - done)
        sim.run(k)
        done += k
        if bar:
            bar.update(k)
    wall = time.perf_counter() - t0
    if bar:
        bar.close()
    save_final_scene(out, scene, sim)
    print(json.dumps({
        "spheres": sim.n_spheres, "clumps": sim.n_clumps, "steps": sim.steps, "dt": sim.dt,
        "wall_s": round(wall, 4), "sphere_steps_per_s": sim.n_spheres * sim.steps / wall,
        "contacts": sim.n_contacts, "kinetic_energy": sim.kinetic_energy(), "threads": threads,
    }))
    return 0


# ----- compression test commands ------------------------------------------------------------
def _add_config_args(p) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    from dem.config import PRESET_NAMES
    g.add_argument("--preset", choices=PRESET_NAMES,
                   help="built-in settings (tiny: the discovery workflow's test scene; tiny_poured: the same poured "
                        "with friction and little damping, effects on while laid; docs/discovery.md)")
    g.add_argument("--config", help="TOML settings file (may name preset = \"quick\" as its base)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting, e.g. --set friction=0.3 (repeatable)")


def _resolve(args):
    from dem.config import resolve
    return resolve(args.preset, args.config, args.set)


def _out_dir(path) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    return out


class _Progress:
    """A tqdm bar with ETA per phase on a terminal; silent otherwise."""

    def __init__(self):
        self.bar = None
        self.phase = None
        self.enabled = sys.stderr.isatty()

    def __call__(self, phase, fraction):
        if not self.enabled:
            return
        from tqdm import tqdm
        if phase != self.phase:
            self.close()
            self.phase = phase
            self.bar = tqdm(total=1000, desc=phase, file=sys.stderr, unit="‰",
                            bar_format="{desc:>9}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}]")
        self.bar.n = int(fraction * 1000)
        self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


def run_compress(args) -> int:
    from dem.procedure import CompressionTest
    from dem.studies import atomic_write, write_run

    cfg = _resolve(args)
    out = _out_dir(args.out)
    bed = Path(args.bed) if args.bed else out / "bed.npz"
    atomic_write(out / "config.toml", cfg.to_toml())
    progress = _Progress()
    t0 = time.perf_counter()
    try:
        if bed.exists():
            _log(f"reusing the settled bed {bed}")
            try:
                test = CompressionTest.from_bed(cfg, bed)
            except InputError as exc:
                how = "leave out --bed" if args.bed else f"remove {bed} or give another --out"
                raise InputError(f"{exc} ({how} to build one)") from None
            build_s = 0.0
        else:
            if args.bed:
                raise InputError(f"--bed {bed}: file not found")
            test = CompressionTest(cfg)
            test.build_bed(progress)
            test.save_bed(bed)
            build_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        record = test.press(progress)
        press_s = time.perf_counter() - t1
    finally:
        progress.close()
    summary = test.summary()
    summary.update(wall_s=time.perf_counter() - t0, build_s=build_s, press_s=press_s, bed=str(bed))
    write_run(out, cfg, record, summary, title=f"{args.preset or Path(args.config).stem}: friction "
                                               f"{cfg.friction}, {cfg.plate_velocity * 1e3:.3g} mm/s")
    print(json.dumps({k: summary[k] for k in ("porosity", "spheres", "clumps", "force_at_max_N", "wall_s")}))
    return 0


def run_sweep_cmd(args) -> int:
    from dem.studies import parse_vary, run_sweep

    cfg = _resolve(args)
    vary = parse_vary(args.vary)
    out = _out_dir(args.out)
    rows = run_sweep(cfg, vary, out, scheduler=args.scheduler, workers=args.workers, log=_log)
    _log(f"wrote {out / 'sweep.csv'} ({len(rows)} runs) and {out / 'sweep.png'}")
    return 0


CALIBRATABLE = ("friction", "damping", "kn", "ks", "wall_friction")


def run_calibrate(args) -> int:
    from dem.studies import calibrate, read_measured

    if args.param not in CALIBRATABLE:
        raise InputError(f"--param {args.param}: choose one of {', '.join(CALIBRATABLE)}")
    from dem.config import parse_range
    lo, hi = parse_range(args.range, "--range", setting=args.param)
    cfg = _resolve(args)
    measured = read_measured(args.measured)
    out = _out_dir(args.out)
    rep = calibrate(cfg, measured, args.param, lo, hi, out, log=_log, max_evals=args.max_evals)
    print(json.dumps({k: rep[k] for k in ("param", "value", "rmse_N", "relative_rmse")}))
    return 0


def run_reproduce(args) -> int:
    from dem.reproduce import reproduce

    from dem.config import apply_overrides, preset
    cfg = apply_overrides(preset(args.preset), args.set).check()
    out = _out_dir(args.out)
    seeds = None
    if args.seeds:
        try:
            seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
        except ValueError:
            raise InputError(f"--seeds {args.seeds!r}: expected packing seeds as integers, e.g. --seeds 1,2,3") from None
        if not seeds or min(seeds) < 0:
            raise InputError(f"--seeds {args.seeds!r}: expected non-negative integers, e.g. --seeds 1,2,3")
    reproduce(cfg, args.preset, out, log=_log, seeds=seeds)
    _log(f"wrote {out / 'report.md'}")
    return 0


def register_compression(sub) -> None:
    p = sub.add_parser("compress", help="the paper's compression test: rainfall, trim, press, record")
    _add_config_args(p)
    p.add_argument("--bed", help="reuse this settled bed checkpoint instead of building one: the press "
                   "settings apply to it (dt_safety too), a bed setting that differs from the bed's is refused")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(handler=run_compress)

    p = sub.add_parser("sweep", help="run every combination of --vary values (settle once, press many)")
    _add_config_args(p)
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2,...", required=True)
    p.add_argument("--scheduler", help="Dask distributed scheduler address, e.g. tcp://host:8786")
    p.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    p.add_argument("--out", required=True)
    p.set_defaults(handler=run_sweep_cmd)

    p = sub.add_parser("calibrate", help="fit one parameter to a measured force-displacement curve")
    p.add_argument("--measured", required=True, help="CSV with columns displacement_mm,force_N")
    _add_config_args(p)
    p.add_argument("--param", default="friction", help=f"one of {', '.join(CALIBRATABLE)}")
    p.add_argument("--range", required=True, help="LO:HI search interval")
    p.add_argument("--max-evals", type=int, default=12, help="most presses the optimiser may run")
    p.add_argument("--out", required=True)
    p.set_defaults(handler=run_calibrate)

    p = sub.add_parser("reproduce", help="the paper's three studies and a report beside its numbers")
    p.add_argument("--preset", choices=("quick", "paper"), required=True)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--seeds", default="", help="packing seeds, comma separated: every point on each packing, "
                   "reported as mean ± standard deviation (default: the config's seed)")
    p.add_argument("--out", required=True)
    p.set_defaults(handler=run_reproduce)

    p = sub.add_parser("settings", help="every setting with its default, unit, valid values and when it applies "
                       "(a Markdown table, docs/settings.md)")
    p.set_defaults(handler=run_settings)


def run_settings(args) -> int:
    """Print the settings reference (dem.config.settings_reference)."""
    from dem.config import settings_reference
    sys.stdout.write(settings_reference())
    return 0
