"""How representative the discovery design's packings are: the tiny scene's baseline pressed on many
packings; prints, per condition, the force at the end of the press on each packing, its scatter, and
how far the mean of the design's first k packings (the config's seed, then +1000, +2000, ...) lies
from the mean of all the others, for each k asked.

A measured file is pressed on packings the design never saw, so a design whose few packings press
stiffer than the population leaves every file softer than the baseline can reach: a softening
candidate (a compliant machine, soft contacts) then takes up the difference.

    python benchmarks/design_packing_draw.py [--preset tiny] [--set key=value ...]
        [--conditions 0.2:0.06:0.002,0.5:0.06:0.002,0.2:0.07:0.002] [--extra-seeds 11,12,13,...]
        [--design 3,6] [--friction 0.4] [--work DIR] [--workers N]

Results are in docs/discovery_findings.md ("How representative the design's packings are").
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dem.config import apply_overrides, preset  # noqa: E402
from dem.discovery import TINY_CONDITIONS, run_name  # noqa: E402
from dem.studies import run_presses  # noqa: E402

EXTRA_SEEDS = "11,12,13,31,32,33,77,78,79,80,81,82,83,84,85,6001"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--set", action="append", default=[], help="override of the preset, key=value")
    ap.add_argument("--conditions", default=",".join(":".join(f"{x:g}" for x in c) for c in TINY_CONDITIONS),
                    help="plate velocity [m/s]:layer thickness [m]:press depth [m], comma separated")
    ap.add_argument("--design", default="3,6", help="design packing counts k to compare with the rest")
    ap.add_argument("--extra-seeds", default=EXTRA_SEEDS, help="packings beside the design's, comma separated")
    ap.add_argument("--friction", type=float, default=None, help="the pebbles' friction (default: the preset's)")
    ap.add_argument("--work", default="design_packing_draw")
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    cfg = apply_overrides(preset(args.preset), args.set).check()
    if args.friction is not None:
        cfg = replace(cfg, friction=args.friction).check()
    ks = sorted(int(k) for k in args.design.split(","))
    design = [cfg.seed + 1000 * j for j in range(max(ks))]
    seeds = design + [int(s) for s in args.extra_seeds.split(",") if int(s) not in design]
    conds = [tuple(float(x) for x in c.split(":")) for c in args.conditions.split(",")]
    jobs = []
    for v, h, depth in conds:
        for sd in seeds:
            c = replace(cfg, plate_velocity=v, layer_thickness=h, press_depth=depth, seed=sd).check()
            jobs.append((run_name(c), c))
    work = Path(args.work)
    t0 = time.perf_counter()
    run_presses(jobs, work / "runs", cfg, beds_dir=work / "beds", workers=args.workers, log=lambda m: None, plot=False)
    print(f"{len(jobs)} presses on {len(seeds)} packings in {time.perf_counter() - t0:.0f} s (beds included); "
          f"friction {cfg.friction:g}")
    for k, (v, h, depth) in enumerate(conds):
        names = [n for n, _ in jobs[k * len(seeds):(k + 1) * len(seeds)]]
        force = np.array([json.loads((work / "runs" / n / "summary.json").read_text())["force_at_max_N"]
                          for n in names])
        print(f"\n{v * 1e3:g} mm/s, {h * 1e3:g} mm, pressed {depth * 1e3:g} mm: force at the end "
              f"{force.mean():.0f} N over {len(seeds)} packings, scatter {force.std(ddof=1) / force.mean():.0%} "
              f"(from {force.min():.0f} to {force.max():.0f} N)")
        print("  per packing: " + ", ".join(f"{sd}: {f:.0f}" for sd, f in zip(seeds, force)))
        for n in ks:
            mine, rest = force[:n].mean(), force[n:].mean()
            print(f"  the design's first {n} packings ({', '.join(map(str, design[:n]))}): {mine:.0f} N, "
                  f"{mine / rest - 1:+.0%} against the other {len(seeds) - n} ({rest:.0f} N)")


if __name__ == "__main__":
    main()
