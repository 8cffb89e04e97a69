"""Wall time of the compression test: each phase (rainfall, trim + settle, press) of a preset,
printed as they finish, with the largest contact overlap over the smaller sphere's radius of the
laying and of the press (the laying holds it at or below 0.10, docs/engine.md "Laying").

    python benchmarks/bench_compress.py [--preset quick|paper|tiny|both] [--threads 2] [--set key=value ...]
                                        [--save-bed DIR] [--every 60]

--save-bed writes each preset's settled bed to DIR/bed_<preset>.npz (before the press) for later
presses and for benchmarks/porosity_causes.py; --every prints the rainfall's progress (pebbles placed,
simulated time) every that many seconds of wall time.
"""
import argparse
import json
import sys
import time

import numba

from pathlib import Path

from dem.config import apply_overrides, preset
from dem.procedure import CompressionTest


def run(name, overrides=(), save_bed=None, every=60.0):
    cfg = apply_overrides(preset(name), list(overrides)).check()
    t0 = time.perf_counter()
    test = CompressionTest(cfg)
    test.start_build()
    phases, last, t_last = {}, test.phase, t0
    print(f"{name}: {test.sim.n_clumps + test.pending_clumps} clumps to place ({test.sim.n_clumps} placed), "
          f"density x{cfg.rain_density_scale:g} while laid, dt {test.sim.dt:.3g} s", flush=True)
    t_report = t0
    while test.advance(5000):
        if every and time.perf_counter() - t_report > every:
            t_report = time.perf_counter()
            print(f"    {t_report - t0:.0f} s: {test.phase}, {test.sim.n_clumps} clumps in, {test.pending_clumps} "
                  f"waiting, {test.sim.time:.3f} s simulated, {test.sim.steps} steps", flush=True)
        if test.phase != last:
            now = time.perf_counter()
            phases[last] = now - t_last
            print(f"  {last}: {now - t_last:.1f} s", flush=True)
            last, t_last = test.phase, now
    now = time.perf_counter()
    phases[last] = now - t_last
    print(f"  {last}: {now - t_last:.1f} s (bed: {test.sim.n_clumps} clumps, {test.sim.n_spheres} spheres, "
          f"porosity {test.porosity:.3f}); laying's largest overlap ratio {test.laying_overlap_ratio:.3f}",
          flush=True)
    if save_bed:
        Path(save_bed).mkdir(parents=True, exist_ok=True)
        test.save_bed(Path(save_bed) / f"bed_{name}.npz")
    t1 = time.perf_counter()
    test.press()
    phases["pressing"] = time.perf_counter() - t1
    steps = test.sim.steps
    total = time.perf_counter() - t0
    press_ratio = test.sim.max_overlap_ratio
    print(f"  pressing: {phases['pressing']:.1f} s (dt {test.sim.dt:.3g} s); largest overlap ratio {press_ratio:.3f}")
    print(f"  total: {total:.1f} s, {steps} steps, force at {test.record['displacement_mm'][-1]:.2f} mm: "
          f"{test.record['force_N'][-1]:.1f} N")
    return {"preset": name, "settings": list(overrides), "phases_s": phases, "total_s": total, "steps": steps,
            "spheres": test.sim.n_spheres, "clumps": test.sim.n_clumps, "porosity": test.porosity,
            "max_overlap_ratio": {"laying": test.laying_overlap_ratio, "press": press_ratio}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick", choices=("quick", "paper", "tiny", "both"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="key=value", help="a setting, as for arrester")
    ap.add_argument("--save-bed", metavar="DIR", help="write each settled bed to DIR/bed_<preset>.npz")
    ap.add_argument("--every", type=float, default=60.0, help="seconds between rainfall progress lines (0: none)")
    a = ap.parse_args()
    numba.set_num_threads(min(a.threads, numba.config.NUMBA_NUM_THREADS))
    names = ("quick", "paper") if a.preset == "both" else (a.preset,)
    print(json.dumps([run(n, a.set, a.save_bed, a.every) for n in names], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
