"""The discovery workflow on the paper's own velocity study (assets/paper_results.json): plate force
at 4 mm for plate velocities 3-7 mm/s at the laying thickness 0.0885 m.

The paper prints one force per velocity and says the curves are linear ("the contacting forces of
the pressing plate are linearly shaped"), so each test is rebuilt as the straight line from 0 to
its printed F(4 mm), 10 points; forces are scaled by the plate-area ratio of the bed used here (1
on the default bed: the paper's 0.1 m plate in a 0.2 x 0.2 m box, twice the plate each way, at the
paper's 0.0885 m layer, with 2-ball pebbles to keep it near 16,000 spheres). The question is the
velocity trend, which a rate-independent contact model cannot show unless inertia makes it.

    python benchmarks/paper_velocity_discovery.py [--work DIR] [--effects viscous_damping,rig_compliance]
        [--set key=value ...] [--workers N]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dem.config import apply_overrides, preset  # noqa: E402
from dem.discovery import DiscoverySettings, discover  # noqa: E402
from dem.reproduce import paper_results  # noqa: E402
from shapes.template import atomic_write  # noqa: E402

BED = ("box_size=0.2,0.2,0.12", "plate_size=0.1,0.1", "n_main=2", "seating_force=5")


def paper_velocity_csv(path, plate_area_ratio: float, depth_mm: float = 4.0) -> Path:
    """The paper's velocity tests as straight lines through its F(4 mm), 10 points up to depth_mm."""
    ref = paper_results()["velocity_sweep"]
    rows = ["test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N"]
    for k, (v, f4) in enumerate(zip(ref["plate_velocity_m_s"], ref["force_at_4mm_N"])):
        for d in np.linspace(depth_mm / 10, depth_mm, 10):
            rows.append(f"v{v * 1e3:g}mm_s,{v},{ref['layer_thickness_m']},{d:.3f},{f4 * d / 4.0 * plate_area_ratio:.3f}")
    return atomic_write(path, "\n".join(rows) + "\n") or Path(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default="paper_velocity_discovery")
    ap.add_argument("--effects", default="viscous_damping,rig_compliance")
    ap.add_argument("--friction-levels", type=int, default=3)
    ap.add_argument("--friction-range", default="0.3:0.5")
    ap.add_argument("--viscous-levels", default="0.6", help="strengths of viscous_damping's design")
    ap.add_argument("--force-scale", type=float, default=None,
                    help="factor on the paper's forces (default: the plate-area ratio). The default bed is "
                         "weaker than the paper's (2-ball pebbles); a factor that puts the 3 mm/s point at the "
                         "bed's own force keeps the question to the velocity trend")
    ap.add_argument("--depth-mm", type=float, default=2.0,
                    help="the lines are sampled up to this displacement (they are straight: 2 mm holds the "
                         "same slope as 4 mm at half the pressing)")
    ap.add_argument("--noise-seeds", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], help="override of the bed, key=value")
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    work = Path(args.work)
    cfg = apply_overrides(preset("quick"), list(BED) + args.set).check()
    ratio = cfg.plate_size[0] * cfg.plate_size[1] / (0.1 * 0.1)
    scale = ratio if args.force_scale is None else args.force_scale
    csv = paper_velocity_csv(work / "paper_velocity.csv", scale, args.depth_mm)
    lo, hi = (float(x) for x in args.friction_range.split(":"))
    settings = DiscoverySettings(friction_range=(lo, hi), friction_levels=args.friction_levels,
                                 effects=tuple(args.effects.split(",")), noise_seeds=args.noise_seeds,
                                 levels={"viscous_damping": tuple(float(x) for x in args.viscous_levels.split(","))})
    t0 = time.perf_counter()
    rep = discover(cfg, csv, work / "report", settings, workers=args.workers, log=lambda m: print(m, file=sys.stderr, flush=True))
    print(json.dumps({k: rep[k] for k in ("missing_effect", "strength", "gap_before", "gap_after", "confidence",
                                          "runs")}, indent=1))
    print(f"plate-area ratio {ratio:.3g}, force scale {scale:.3g}; {time.perf_counter() - t0:.0f} s; "
          f"report in {work / 'report'}")


if __name__ == "__main__":
    main()
