"""Wall time of the compression test: each phase (rainfall, trim + settle, press) of a preset,
printed as they finish, with the largest contact overlap over the smaller sphere's radius of the
laying and of the press (the laying holds it at or below 0.10, docs/engine.md "Laying").

    python benchmarks/bench_compress.py [--preset quick|paper|tiny|both] [--threads 2]
"""
import argparse
import json
import sys
import time

import numba

from dem.config import preset
from dem.procedure import CompressionTest


def run(name):
    cfg = preset(name)
    t0 = time.perf_counter()
    test = CompressionTest(cfg)
    test.start_build()
    phases, last, t_last = {}, test.phase, t0
    print(f"{name}: {test.sim.n_clumps + test.pending_clumps} clumps to place ({test.sim.n_clumps} placed), "
          f"density x{cfg.rain_density_scale:g} while laid, dt {test.sim.dt:.3g} s", flush=True)
    while test.advance(5000):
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
    t1 = time.perf_counter()
    test.press()
    phases["pressing"] = time.perf_counter() - t1
    steps = test.sim.steps
    total = time.perf_counter() - t0
    press_ratio = test.sim.max_overlap_ratio
    print(f"  pressing: {phases['pressing']:.1f} s (dt {test.sim.dt:.3g} s); largest overlap ratio {press_ratio:.3f}")
    print(f"  total: {total:.1f} s, {steps} steps, force at {test.record['displacement_mm'][-1]:.2f} mm: "
          f"{test.record['force_N'][-1]:.1f} N")
    return {"preset": name, "phases_s": phases, "total_s": total, "steps": steps,
            "spheres": test.sim.n_spheres, "clumps": test.sim.n_clumps, "porosity": test.porosity,
            "max_overlap_ratio": {"laying": test.laying_overlap_ratio, "press": press_ratio}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick", choices=("quick", "paper", "tiny", "both"))
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    numba.set_num_threads(min(a.threads, numba.config.NUMBA_NUM_THREADS))
    names = ("quick", "paper") if a.preset == "both" else (a.preset,)
    print(json.dumps([run(n) for n in names], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
