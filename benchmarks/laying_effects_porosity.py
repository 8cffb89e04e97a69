"""Porosity of the tiny discovery scene's beds when an effect acts while they are laid (rainfall and
settling), not only while they are pressed; prints the porosity and bed height per packing and each
effect's change of the mean porosity against the packing scatter.

    python benchmarks/laying_effects_porosity.py [--seeds 1,1001,2001] [--set key=value ...]
        [--models rolling_resistance=1.0,wall_friction=2.0,...] [--workers 2]

By default the product lays its beds without effects (dem/effects.py); this script sets
``laying_effects = true``, so that they act from the start of the rainfall. Results are in
docs/discovery_findings.md ("The laid bed's porosity").
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from workbench.discover_commands import parse_strengths  # noqa: E402

DEFAULT_MODELS = ("rolling_resistance=1.0,wall_friction=0.02,wall_friction=2.0,viscous_damping=0.9,"
                  "hertz_contact=2e7")


def lay(job) -> tuple:
    """(porosity, bed height [m]) of one bed laid with effects on."""
    overrides, seed, effects = job
    import numba
    numba.set_num_threads(1)
    from dem.config import apply_overrides, preset
    from dem.discovery import TINY_SCENE
    from dem.procedure import CompressionTest
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["laying_effects=true"] + overrides)
    test = CompressionTest(replace(cfg, seed=seed, effects=effects).check())
    test.build_bed()
    return test.porosity, test.bed_height


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,1001,2001")
    ap.add_argument("--set", action="append", default=[], help="override of the tiny scene, key=value")
    ap.add_argument("--models", default=DEFAULT_MODELS, help="effect=strength,... (each alone, against none)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    models = {"none": {}}
    for name, value in parse_strengths(args.models):
        models[f"{name} {value:g}"] = {name: value}
    jobs = [(args.set, sd, fx) for (_, fx), sd in itertools.product(models.items(), seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(lay, jobs))
    print(f"{len(jobs)} beds in {time.perf_counter() - t0:.0f} s ({args.workers} workers)\n")
    print("| effect while laying | porosity per packing | mean | change | bed height [mm] |")
    print("|---|---|---|---|---|")
    base = None
    for k, label in enumerate(models):
        rows = results[k * len(seeds):(k + 1) * len(seeds)]
        phi = np.array([r[0] for r in rows])
        base = phi.mean() if base is None else base
        heights = ", ".join(f"{r[1] * 1e3:.1f}" for r in rows)
        sd = f" (sd {phi.std(ddof=1):.4f})" if len(phi) > 1 else ""
        print(f"| {label} | {', '.join(f'{p:.4f}' for p in phi)} | {phi.mean():.4f}{sd} | "
              f"{phi.mean() - base:+.4f} | {heights} |")


if __name__ == "__main__":
    main()
