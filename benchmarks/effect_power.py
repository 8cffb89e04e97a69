"""Which hidden effects the tiny scene's tests can show, and with how many tests: each candidate
effect at two strengths pressed on the first packings of the scene's packing ensemble, its mean shift
of every observable (paired with the same packings' baseline, so that the packing scatter cancels
out of the shift), and the power of the scene's tests to see that shift against the ensemble's
leave-one-packing-out null (dem/packing_noise.py).

    python benchmarks/effect_power.py [--ensemble assets/noise/tiny.json] [--packings 6] [--measured 1]
                                      [--design 3] [--runs runs/ensemble_tiny] [--out docs/effect_power_tiny.json]

The presses reuse the ensemble's beds and runs (`benchmarks/packing_ensemble.py --preset tiny`);
`--measured` is the number of measured tests per condition (each on its own packing), `--design` the
packings a model's prediction is the mean of. Prints per effect, strength and observable the
noncentrality, the power, whether it is testable (power >= 0.8) and the measured tests per condition
that would make it so; writes the table as JSON.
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
from dem.discovery import base_share, run_name
from dem.packing_noise import binned, leave_one_out, power, read_ensemble
from dem.studies import read_base_record, read_record, run_presses
from shapes.template import atomic_write

STRENGTHS = {"rig_compliance": (1.3e5, 5.7e4), "hertz_contact": (1e8, 2.5e7), "rolling_resistance": (0.3, 0.8),
             "viscous_damping": (0.3, 0.9), "wall_friction": (0.02, 2.0)}


def observables(folder: Path, edges) -> dict:
    d, f = read_record(folder / "force_displacement.csv")
    base = read_base_record(folder / "force_displacement.csv")
    summary = json.loads((folder / "summary.json").read_text())
    return {"force": binned(d, f, edges), "porosity": np.array([summary["porosity"]]),
            "floor_share": None if base is None else np.array([base_share(f, base[1])])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ensemble", default="assets/noise/tiny.json")
    ap.add_argument("--packings", type=int, default=6, help="ensemble packings each effect is pressed on")
    ap.add_argument("--measured", type=int, default=1, help="measured tests per condition")
    ap.add_argument("--design", type=int, default=3, help="packings a model's prediction is the mean of")
    ap.add_argument("--runs", default="runs/ensemble_tiny")
    ap.add_argument("--out", default="docs/effect_power_tiny.json")
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args(argv)
    ens = read_ensemble(a.ensemble)
    cfg = preset(ens.preset)
    seeds = list(ens.seeds[:a.packings])
    runs_dir = Path(a.runs)
    jobs = []
    for effect, levels in STRENGTHS.items():
        for level in levels:
            for c in ens.conditions:
                for s in seeds:
                    cc = replace(cfg, plate_velocity=c["plate_velocity_m_s"], layer_thickness=c["layer_thickness_m"],
                                 press_depth=c["press_depth_m"], seed=s, effects={effect: level}).check()
                    jobs.append((run_name(cc), cc))
    t0 = time.perf_counter()
    run_presses(jobs, runs_dir, cfg, workers=a.workers, plot=False, log=lambda m: print(m, flush=True),
                progress=lambda done, total: print(f"  pressed {done}/{total} ({time.perf_counter() - t0:.0f} s)",
                                                   flush=True))
    scatters = ens.scatters()
    null = leave_one_out(scatters)
    by_obs = {o: [s for s in scatters if s.observable == o] for o in ("force", "porosity", "floor_share")}
    rows = []
    for effect, levels in STRENGTHS.items():
        for level in levels:
            shifts = {o: [] for o in by_obs}
            layers = set()
            for c in ens.conditions:
                edges = np.asarray(c["bin_edges_mm"], float)
                paired = {o: [] for o in by_obs}
                for s in seeds:
                    common = dict(plate_velocity=c["plate_velocity_m_s"], layer_thickness=c["layer_thickness_m"],
                                  press_depth=c["press_depth_m"], seed=s)
                    on = observables(runs_dir / run_name(replace(cfg, **common, effects={effect: level})), edges)
                    off = observables(runs_dir / run_name(replace(cfg, **common)), edges)
                    for o in by_obs:
                        if on[o] is not None and off[o] is not None:
                            paired[o].append(on[o] - off[o])
                shifts["force"].append(np.nanmean(paired["force"], axis=0))
                if by_obs["floor_share"] and paired["floor_share"]:
                    shifts["floor_share"].append(np.mean(paired["floor_share"], axis=0))
                if c["layer_thickness_m"] not in layers:
                    layers.add(c["layer_thickness_m"])
                    shifts["porosity"].append(np.mean(paired["porosity"], axis=0))
            row = {"effect": effect, "strength": level}
            for o, sc in by_obs.items():
                if not sc or len(shifts[o]) != len(sc):
                    continue
                means = [s.values.mean(axis=0) + d for s, d in zip(sc, shifts[o])] if sc[0].relative else None
                pw = power(o, shifts[o], sc, null, a.measured, a.design, model_means=means)
                row[o] = {"noncentrality": round(pw.noncentrality, 3), "needed": round(pw.needed, 3),
                          "power": round(pw.power, 3), "testable": pw.testable, "tests_needed": pw.tests_needed,
                          "design_needed": pw.design_needed,
                          "mean_shift": [np.round(x, 5).tolist() for x in shifts[o]]}
                print(f"{effect:>18} {level:<9g} {o:>11}: {pw.statement()}", flush=True)
            rows.append(row)
    out = {"ensemble": str(a.ensemble), "seeds_pressed": seeds, "measured": a.measured, "design": a.design,
           "null_p95": {o: round(null.p95(o), 3) for o in list(null.per_observable) + ["joint"]},
           "dof": null.dof, "rows": rows, "wall_s": round(time.perf_counter() - t0, 1),
           "command": "python benchmarks/effect_power.py " + " ".join(sys.argv[1:] if argv is None else argv),
           "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}"}
    atomic_write(Path(a.out), json.dumps(out, indent=1) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
