"""Time of a discovery's analysis: the fits, scores and report of `discover` with every run cached.

    python benchmarks/discovery_analysis.py [--runs DIR] [--repeat 3]

Lays and presses the tiny press-only design of the CI control once (about 2 minutes on 2 cores;
kept in --runs for later calls), then runs `discover` on the control's file --repeat times with
everything cached and prints each wall time: what is left is the analysis (surrogate, fits,
held-out conditions, strength ranges, detection limits, report and plot).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dem.config import apply_overrides, preset  # noqa: E402
from dem.discovery import TINY_CONDITIONS, TINY_MEASURED_SEEDS, TINY_SCENE, discover, synthesize, tiny_settings  # noqa: E402
from dem.effects import EFFECTS  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=str(Path(tempfile.gettempdir()) / "arrester_discovery_analysis"),
                    help="folder of the design's runs and beds (kept between calls)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    root = Path(args.runs)
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE)).check()
    settings = tiny_settings(use_porosity=False, effects=tuple(e for e in EFFECTS if e != "viscous_damping"))
    quiet = lambda m: None  # noqa: E731
    t = time.perf_counter()
    csv = synthesize(cfg, TINY_CONDITIONS, root / "measured_none.csv", effects={}, seed=TINY_MEASURED_SEEDS,
                     noise=0.02, runs_dir=root / "runs", beds_dir=root / "beds", log=quiet)
    print(f"measured file (synthesize): {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    rep = discover(cfg, csv, root / "out_0", settings, runs_dir=root / "runs", beds_dir=root / "beds", log=quiet)
    print(f"first discover (the design's runs where missing): {time.perf_counter() - t:.1f} s; "
          f"answer {rep['missing_effect']}")
    for k in range(args.repeat):
        t = time.perf_counter()
        discover(cfg, csv, root / f"out_{k + 1}", settings, runs_dir=root / "runs", beds_dir=root / "beds", log=quiet)
        print(f"cached discover {k + 1}: {time.perf_counter() - t:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
