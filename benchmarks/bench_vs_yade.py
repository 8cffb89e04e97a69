"""Throughput of arrester's engine and YADE, side by side, on the same settled clump bed.

Both engines: the same scene (shared/bench/dense2000_settled.npz: 2,000 clumps, 26,940 spheres), the
same fixed time step, the linear model (kn 4.8e6, ks 2.4e6 N/m per material in series, friction 0.4),
local damping 0.7, 2 threads, STEPS steps after a 10-step warm-up. Prints sphere-steps/s of each and
the ratio.

    python benchmarks/bench_vs_yade.py [--steps 2000] [--dt 2e-6] [--threads 2]
"""
import argparse
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numba

BENCH = Path(__file__).resolve().parents[2] / "shared" / "bench"
if not BENCH.is_dir():
    BENCH = Path(__file__).resolve().parents[1] / ".." / "shared" / "bench"


def run_arrester(scene, steps, dt, threads):
    from dem import Material
    from dem.scene import load_scene, scene_simulation
    numba.set_num_threads(threads)
    sim = scene_simulation(load_scene(scene), Material(4.8e6, 2.4e6, 0.4), damping=0.7, dt=dt,
                           overlap_mass=False)
    sim.run(10)
    t0 = time.perf_counter()
    sim.run(steps)
    wall = time.perf_counter() - t0
    return sim.n_spheres * steps / wall, wall, sim.n_contacts, sim.n_rebuilds


def run_yade(scene, steps, dt, threads):
    if shutil.which("yade") is None:
        return None
    env = dict(os.environ, BENCH_DIR=str(BENCH))
    out = subprocess.run(["yade", f"-j{threads}", "-n", "-x", str(BENCH / "yade_drop.py"), str(scene),
                          str(steps), str(dt)], capture_output=True, text=True, env=env, timeout=3600)
    m = re.search(r"sphere_steps_per_s=([0-9.e+]+).*contacts=(\d+)", out.stdout)
    if not m:
        raise RuntimeError("YADE run failed:\n" + out.stdout[-2000:] + out.stderr[-2000:])
    w = re.search(r"wall=([0-9.]+)s", out.stdout)
    return float(m.group(1)), float(w.group(1)), int(m.group(2))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(BENCH / "dense2000_settled.npz"))
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--dt", type=float, default=2e-6)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    ours = run_arrester(a.scene, a.steps, a.dt, a.threads)
    print(f"arrester: {ours[0]:.3e} sphere-steps/s ({a.steps} steps in {ours[1]:.2f} s, "
          f"{ours[2]} contacts, {ours[3]} neighbour rebuilds, {a.threads} threads)")
    yade = run_yade(a.scene, a.steps, a.dt, a.threads)
    if yade is None:
        print("yade: not installed (apt-get install yade); no ratio")
        return 0
    print(f"yade:     {yade[0]:.3e} sphere-steps/s ({a.steps} steps in {yade[1]:.2f} s, "
          f"{yade[2]} contacts, {a.threads} threads)")
    print(f"ratio arrester/yade: {ours[0] / yade[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
