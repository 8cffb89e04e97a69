"""The box floor's share of the plate force on laid tiny beds, with and without the effects that
loosen them alike (docs/discovery_findings.md, "The box floor's load"): rough side walls and rolling resistance.

    python benchmarks/floor_share.py [--seeds 1,1001,2001,3001,4001] [--set key=value ...]

Prints, per case, the beds' porosity and the floor's load over the plate force at the press's last
sample (mean ± sd over the packings). Beds are cached in --work.
"""
import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from dem.config import TINY_SCENE, apply_overrides, preset  # noqa: E402
from dem.studies import bed_config, bed_key, ensure_bed, press_from_bed  # noqa: E402

CASES = {"none": {}, "rolling_resistance 0.6": {"rolling_resistance": 0.6}, "wall_friction 1.0": {"wall_friction": 1.0}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,1001,2001,3001,4001", help="packing seeds")
    ap.add_argument("--set", action="append", default=[], help="override of the laid tiny scene, key=value")
    ap.add_argument("--work", default="floor_share", help="folder of the beds")
    args = ap.parse_args()
    base = apply_overrides(preset("quick"), list(TINY_SCENE) + ["laying_effects=true", "friction=0.4"]
                           + args.set).check()
    root = Path(args.work)
    root.mkdir(parents=True, exist_ok=True)
    print("| case | porosity | floor share at the last sample |\n|---|---|---|")
    for name, effects in CASES.items():
        rows = []
        for seed in (int(x) for x in args.seeds.split(",")):
            c = replace(apply_overrides(base, [f"seed={seed}"]), effects=dict(effects)).check()
            bc = bed_config(c, settle_with=base)
            bed = ensure_bed(bc, root / f"bed_{bed_key(bc)}.npz")
            record, summary = press_from_bed(c, bed)
            rows.append((summary["porosity"], record["base_force_N"][-1] / record["force_N"][-1]))
        a = np.array(rows)
        print(f"| {name} | {a[:, 0].mean():.3f} ± {a[:, 0].std(ddof=1):.3f} | "
              f"{a[:, 1].mean():.3f} ± {a[:, 1].std(ddof=1):.3f} |", flush=True)


if __name__ == "__main__":
    main()
