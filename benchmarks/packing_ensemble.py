"""The packing scatter of a scene: the same press on many packings (rainfall seeds), every
observable kept per packing, written as data that the noise model and the reports read.

    python benchmarks/packing_ensemble.py --preset tiny  [--seeds 5001:5020] [--runs DIR] [--out assets/noise/tiny.json]
    python benchmarks/packing_ensemble.py --preset quick [--seeds 5001:5020] [--runs DIR] [--out assets/noise/quick.json]

The conditions are the scene's own: on `tiny` the discovery scene's three tests (plate velocity,
layer thickness, press depth: dem.discovery.TINY_CONDITIONS), on `quick` the paper's test (200
mm/min, the preset's layer, 4.2 mm). Every packing of a condition is pressed at the preset's
friction. Runs are cached in --runs (one bed per seed and layer), so an interrupted ensemble
resumes. A packing whose bed or press fails (a laying that crosses the overlap bound stops with
its reason) is left out of every condition and listed under `failed`. The output JSON (format `arrester.packing_ensemble/1`) holds, per condition and packing:
the mean plate force in `bins` equal displacement bins [N], the force at the last point [N], the
bed's porosity and the floor's share of the plate force; and per condition the mean, standard
deviation and coefficient of variation over the packings.
"""
import argparse
import json
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from dem.config import preset
from dem.discovery import TINY_CONDITIONS, base_share, run_name
from dem.packing_noise import binned
from dem.studies import read_base_record, read_record, run_presses
from shapes.template import atomic_write

FORMAT = "arrester.packing_ensemble/1"
BINS = 10
DEFAULT_SEEDS = {"tiny": (5001, 5020), "quick": (5001, 5020)}


def conditions_for(name: str, cfg) -> list[tuple[float, float, float]]:
    """(plate_velocity [m/s], layer_thickness [m], press_depth [m]) of the scene's tests."""
    if name == "tiny":
        return [tuple(map(float, c)) for c in TINY_CONDITIONS]
    return [(cfg.plate_velocity, cfg.layer_thickness, cfg.press_depth)]


def spread(values) -> dict:
    a = np.asarray(values, float)
    mean, sd = np.nanmean(a, axis=0), np.nanstd(a, axis=0, ddof=1)
    return {"mean": np.round(mean, 6).tolist(), "std": np.round(sd, 6).tolist(),
            "cv": np.round(sd / np.where(np.abs(mean) > 0, np.abs(mean), np.nan), 4).tolist()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=("tiny", "quick"), default="tiny")
    ap.add_argument("--seeds", help="FIRST:LAST packing seeds (inclusive)")
    ap.add_argument("--runs", help="folder of the cached runs (default runs/ensemble_<preset>)")
    ap.add_argument("--out", help="output JSON (default assets/noise/<preset>.json)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--bins", type=int, default=BINS)
    a = ap.parse_args(argv)
    first, last = (map(int, a.seeds.split(":")) if a.seeds else DEFAULT_SEEDS[a.preset])
    seeds = list(range(first, last + 1))
    cfg = preset(a.preset)
    runs_dir = Path(a.runs or f"runs/ensemble_{a.preset}")
    out = Path(a.out or f"assets/noise/{a.preset}.json")
    conditions = conditions_for(a.preset, cfg)
    jobs = []
    for v, h, depth in conditions:
        for s in seeds:
            c = replace(cfg, plate_velocity=v, layer_thickness=h, press_depth=depth, seed=s).check()
            jobs.append((run_name(c), c))
    t0 = time.perf_counter()
    failures: dict = {}
    run_presses(jobs, runs_dir, cfg, workers=a.workers, plot=False, log=lambda m: print(m, flush=True),
                failures=failures,
                progress=lambda done, total: print(f"  pressed {done}/{total} ({time.perf_counter() - t0:.0f} s)",
                                                   flush=True))
    wall = time.perf_counter() - t0
    # a packing whose bed or press failed (a laying that crossed the overlap bound) is left out of
    # every condition, so that the conditions stay on the same packings
    failed = {}
    for name, c in jobs:
        if name in failures:
            failed.setdefault(c.seed, failures[name])
    seeds = [s for s in seeds if s not in failed]
    result = {"format": FORMAT, "preset": a.preset, "friction": cfg.friction, "bins": a.bins,
              "seeds": seeds, "conditions": [],
              "failed": [{"seed": s, "message": m} for s, m in sorted(failed.items())], "command": "python benchmarks/packing_ensemble.py "
              + " ".join(sys.argv[1:] if argv is None else argv),
              "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}", "wall_s": round(wall, 1)}
    for k, (v, h, depth) in enumerate(conditions):
        packings = []
        for s in seeds:
            c = replace(cfg, plate_velocity=v, layer_thickness=h, press_depth=depth, seed=s).check()
            folder = runs_dir / run_name(c)
            d, f = read_record(folder / "force_displacement.csv")
            base = read_base_record(folder / "force_displacement.csv")
            summary = json.loads((folder / "summary.json").read_text())
            packings.append({"seed": s, "porosity": summary["porosity"],
                             "force_N": np.round(binned(d, f, np.linspace(0.0, depth * 1e3, a.bins + 1)), 4).tolist(),
                             "last_force_N": round(float(f[-1]), 4),
                             "floor_share": None if base is None else round(base_share(f, base[1]), 5),
                             "max_overlap_ratio": summary.get("max_overlap_ratio")})
        shares = [p["floor_share"] for p in packings if p["floor_share"] is not None]
        result["conditions"].append({
            "plate_velocity_m_s": v, "layer_thickness_m": h, "press_depth_m": depth,
            "bin_edges_mm": np.round(np.linspace(0, depth * 1e3, a.bins + 1), 6).tolist(),
            "packings": packings,
            "force_N": spread([p["force_N"] for p in packings]),
            "last_force_N": spread([p["last_force_N"] for p in packings]),
            "porosity": spread([p["porosity"] for p in packings]),
            "floor_share": spread(shares) if len(shares) > 1 else None})
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, json.dumps(result, indent=1) + "\n")
    for c in result["conditions"]:
        print(f"v {c['plate_velocity_m_s']:g} m/s, layer {c['layer_thickness_m']:g} m: F(last) "
              f"{c['last_force_N']['mean']:.1f} +- {c['last_force_N']['std']:.1f} N (cv {c['last_force_N']['cv']:.3f}), "
              f"porosity {c['porosity']['mean']:.4f} +- {c['porosity']['std']:.4f}, "
              f"cv per bin {c['force_N']['cv']}")
    for s, m in sorted(failed.items()):
        print(f"seed {s} left out: {m}")
    print(f"{len(jobs)} presses, {len(seeds)} packings kept of {len(seeds) + len(failed)}, in {wall:.0f} s; wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
