"""Cost of one DEM step and one neighbour rebuild on a large settled bed, kernel by kernel.

The bed is a settled quick-preset bed (built here, or --bed BED.npz) tiled n x n side by side in one
box, so the scene has the paper preset's size without its hour of rainfall.

    python benchmarks/bench_step.py [--bed BED.npz] [--tiles 4] [--threads 2] [--steps 200]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dem import kernels as K  # noqa: E402
from dem.config import preset  # noqa: E402
from dem.engine import Simulation  # noqa: E402
from dem.procedure import CompressionTest  # noqa: E402
from dem.walls import box_walls  # noqa: E402


def tiled(bed: Simulation, n: int) -> Simulation:
    """n x n copies of a bed's clumps side by side in one open box, at the bed's time step."""
    lo = bed.s_pos.min(axis=0) - 1e-3
    span = bed.s_pos.max(axis=0) + 1e-3 - lo
    tids, pos, quat = [], [], []
    for a in range(n):
        for b in range(n):
            tids.append(bed.c_template)
            pos.append(bed.c_pos + np.array([a * span[0] - lo[0], b * span[1] - lo[1], 0.0]))
            quat.append(bed.c_quat)
    box = (n * span[0], n * span[1], 2 * span[2])
    sim = Simulation(bed.templates, np.concatenate(tids), np.concatenate(pos), np.concatenate(quat),
                     box_walls(box), materials=bed.materials[:1])
    # the bed's (scaled) masses, gravity and step
    sim.c_mass, sim.c_inertia = np.tile(bed.c_mass, n * n), np.tile(bed.c_inertia, (n * n, 1))
    sim.gravity = bed.gravity.copy()
    sim.dt_critical = sim.critical_time_step()
    sim.set_time_step(bed.dt)
    return sim


def per_call(f, n: int) -> float:
    """Mean wall time of f() over n calls after one warm-up call [s]."""
    f()
    t = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t) / n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bed", help="a bed checkpoint (default: build a quick bed, seed 1)")
    ap.add_argument("--tiles", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=200)
    a = ap.parse_args()
    numba.set_num_threads(min(a.threads, numba.config.NUMBA_NUM_THREADS))
    if a.bed:
        bed = Simulation.load(a.bed)
    else:
        test = CompressionTest(preset("quick"))
        t0 = time.perf_counter()
        test.build_bed()
        print(f"quick bed built in {time.perf_counter() - t0:.1f} s")
        with tempfile.TemporaryDirectory() as tmp:
            test.save_bed(Path(tmp) / "bed.npz")
            bed = Simulation.load(Path(tmp) / "bed.npz")
    s = tiled(bed, a.tiles)
    s.run(20)
    print(f"{a.tiles}x{a.tiles} tiled bed: {s.n_clumps} clumps, {s.n_spheres} spheres, {len(s.pp_j)} sphere "
          f"pairs and {len(s.pw_w)} wall pairs listed, {s.n_contacts} in contact; {a.threads} threads")
    r0 = s.n_rebuilds
    step = per_call(lambda: s.run(1), a.steps)
    print(f"step: {step * 1e3:.2f} ms ({step / s.n_spheres * 1e9:.0f} ns per sphere; "
          f"{s.n_rebuilds - r0} rebuilds during)")
    rebuild = per_call(s.rebuild, 5)
    print(f"rebuild: {rebuild * 1e3:.1f} ms = {rebuild / step:.1f} steps")
    kernels = {
        "contact_forces": lambda: K.contact_forces(
            s.s_pos, s.s_rad, s.s_owner, s.s_mat, s.c_pos, s.c_vel, s.c_angvel, s.pp_i, s.pp_j, s.pp_shear,
            s.pp_force, s.pp_point, s.pp_on, s.pw_i, s.pw_w, s.pw_shear, s.pw_force, s.pw_point, s.pw_on,
            s.w_center, s.w_normal, s.w_u, s.w_v, s.w_half, s.w_vel, s.w_mat, s.kn_tab, s.ks_tab, s.mu_tab, s.dt),
        "gather_clump_loads": lambda: K.gather_clump_loads(
            s.c_pos, s.ce_start, s.ce, s.pp_force, s.pp_point, s.pw_force, s.pw_point, s.pp_on, s.pw_on, s.c_force,
            s.c_torque),
        "gather_wall_loads": lambda: K.gather_wall_loads(
            s.pw_w, s.pw_force, s.pw_point, s.w_center, s.w_force, s.w_torque),
        "integrate (dt = 0)": lambda: K.integrate(
            s.c_pos, s.c_quat, s.c_vel, s.c_angmom, s.c_angvel, s.c_mass, s.c_inertia, s.c_force, s.c_torque,
            s.c_fixed, s.gravity, s.damping, s.damp_gravity, 0.0, s.c_speed2, True),
        "update_spheres": lambda: K.update_spheres(
            s.c_pos, s.c_quat, s.c_sph_start, s.s_local, s.s_pos, s.s_ref, s.c_disp2),
    }
    for name, f in kernels.items():
        print(f"  {name}: {per_call(f, 50) * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
