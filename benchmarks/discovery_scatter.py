"""Packing scatter against effect signatures: the tiny discovery scene (or a variant) pressed at
friction 0.4 on several packings, every effect pressed on the same beds; prints, per condition, the
scatter of the mean force and of the bed's porosity across packings, how far the porosity predicts
the force (their correlation), and each effect's change on the same packing seed (mean and standard
deviation over the packings) and its own beds' scatter. With ``--set laying_effects=true``
the effects act while the beds are laid too.

    python benchmarks/discovery_scatter.py [--set key=value ...] [--conditions 0.005:0.03,0.05:0.03]
        [--seeds 1,1001,2001,77,78,79] [--work DIR]

Results are in docs/discovery_findings.md ("Packing scatter: what a press can see").
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dem.config import apply_overrides, preset  # noqa: E402
from dem.discovery import TINY_SCENE, run_name  # noqa: E402
from dem.studies import read_record, run_presses  # noqa: E402
from workbench.discover_commands import parse_strengths  # noqa: E402

MODELS = {"base": {}, "viscous 0.9": {"viscous_damping": 0.9}, "rolling 0.6": {"rolling_resistance": 0.6},
          "walls 0.02": {"wall_friction": 0.02}, "walls 1.5": {"wall_friction": 1.5},
          "hertz 6e7": {"hertz_contact": 6e7}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[], help="override of the tiny scene, key=value")
    ap.add_argument("--conditions", default="0.005:0.03,0.05:0.03,0.005:0.05",
                    help="plate velocity [m/s]:layer thickness [m], comma separated")
    ap.add_argument("--seeds", default="1,1001,2001,77,78,79")
    ap.add_argument("--work", default="discovery_scatter")
    ap.add_argument("--models", default="",
                    help="effect levels instead of the default set, e.g. wall_friction=2.0,hertz_contact=2e7")
    args = ap.parse_args()
    models = dict(MODELS)
    if args.models:
        models = {"base": {}}
        for name, value in parse_strengths(args.models):
            models[f"{name.split('_')[0]} {value:g}"] = {name: value}
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + args.set).check()
    conds = [tuple(float(x) for x in c.split(":")) for c in args.conditions.split(",")]
    seeds = [int(x) for x in args.seeds.split(",")]
    work = Path(args.work)
    jobs, keys = [], []
    for (v, h), (name, fx), sd in itertools.product(conds, models.items(), seeds):
        c = replace(cfg, plate_velocity=v, layer_thickness=h, seed=sd, friction=0.4, effects=fx).check()
        jobs.append((run_name(c), c))
        keys.append((v, h, name, sd))
    t0 = time.perf_counter()
    run_presses(jobs, work / "runs", cfg, beds_dir=work / "beds", log=lambda m: None, plot=False)
    print(f"{len(jobs)} presses in {time.perf_counter() - t0:.0f} s (beds included)")
    grid = np.linspace(0, cfg.press_depth * 1e3 * 0.98, 40)
    force, porosity = {}, {}
    for (n, _), k in zip(jobs, keys):
        d, f = read_record(work / "runs" / n / "force_displacement.csv")
        force[k] = np.interp(grid, d, f)
        porosity[k] = json.loads((work / "runs" / n / "summary.json").read_text())["porosity"]
    for v, h in conds:
        base = np.array([force[(v, h, "base", s)] for s in seeds])
        bm = base.mean(axis=1)
        print(f"\n{v * 1e3:g} mm/s, {h * 1e3:g} mm: mean force per packing {np.round(bm, 1).tolist()} N, "
              f"scatter {bm.std(ddof=1) / bm.mean():.1%}")
        half = len(grid) // 2
        bshape = base[:, half:].mean(1) / base[:, :half].mean(1)
        print(f"  baseline shape (late/early half) {bshape.mean():.3f}, scatter {bshape.std(ddof=1) / bshape.mean():.1%}")
        bphi = np.array([porosity[(v, h, "base", s)] for s in seeds])
        print(f"  baseline porosity {bphi.mean():.4f} (sd {bphi.std(ddof=1):.4f}); {_density(bm, bphi)}")
        for name in models:
            if name == "base":
                continue
            e = np.array([force[(v, h, name, s)] for s in seeds])
            level = e.mean(axis=1) / bm - 1
            half = len(grid) // 2
            shape = (e[:, half:].mean(1) / e[:, :half].mean(1)) / (base[:, half:].mean(1) / base[:, :half].mean(1)) - 1
            dphi = np.array([porosity[(v, h, name, s)] for s in seeds]) - bphi
            print(f"  {name:12s} same packing: level {level.mean():+.1%} ± {level.std(ddof=1):.1%}, "
                  f"shape (late/early half) {shape.mean():+.1%} ± {shape.std(ddof=1):.1%}, "
                  f"porosity {dphi.mean():+.4f} ± {dphi.std(ddof=1):.4f}")
            em = e.mean(axis=1)
            ephi = dphi + bphi
            print(f"  {'':12s} its own beds: force {em.mean():.1f} N, scatter {em.std(ddof=1) / em.mean():.1%}, "
                  f"porosity {ephi.mean():.4f} (sd {ephi.std(ddof=1):.4f}); {_density(em, ephi)}")


def _density(force, phi) -> str:
    """How much of the packings' force scatter their porosity explains: the correlation of the mean
    force (n,) [N] with the bed's porosity (n,), and the force's sd about the fitted line."""
    if len(force) < 4 or np.std(phi) == 0:
        return "porosity does not vary"
    fit = np.polyval(np.polyfit(phi, force, 1), phi)
    return (f"force-porosity correlation {np.corrcoef(force, phi)[0, 1]:+.2f}, force sd "
            f"{force.std(ddof=1):.1f} N, about the porosity's line {np.std(force - fit, ddof=2):.1f} N")


if __name__ == "__main__":
    main()
