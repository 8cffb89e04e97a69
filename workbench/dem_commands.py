"""Engine-level commands: ``arrester simulate``."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numba
import numpy as np

from dem.errors import InputError


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run a bench scene (.npz) for a simulated time",
                       description="Run a bench scene (shared/bench format) in a box of five walls "
                                   "with the linear contact model and print one JSON line.")
    p.add_argument("scene", help="scene .npz (pos, radii, owner, box, density)")
    p.add_argument("--time", type=float, required=True, help="simulated time [s]")
    p.add_argument("--dt", type=float, default=None, help="time step [s] (default 0.3 x critical)")
    p.add_argument("--kn", type=float, default=4.8e6, help="element normal stiffness [N/m]")
    p.add_argument("--ks", type=float, default=2.4e6, help="element shear stiffness [N/m]")
    p.add_argument("--friction", type=float, default=0.4, help="Coulomb friction coefficient")
    p.add_argument("--damping", type=float, default=0.7, help="Cundall local damping alpha")
    p.add_argument("--no-damp-gravity", action="store_true",
                   help="leave gravity out of the damped force (YADE dampGravity=False)")
    p.add_argument("--sum-mass", action="store_true",
                   help="clump mass as the sum of its spheres (YADE's appendClumped), not the union")
    p.add_argument("--threads", type=int, default=None, help="worker threads (default: all cores)")
    p.add_argument("--out", required=True, help="final scene .npz")
    p.set_defaults(handler=run_simulate)


def set_threads(k: int | None) -> int:
    if k is None:
        return numba.get_num_threads()
    if not 1 <= k <= numba.config.NUMBA_NUM_THREADS:
        raise InputError(f"--threads must be between 1 and {numba.config.NUMBA_NUM_THREADS} "
                         f"(the cores of this machine), got {k}")
    numba.set_num_threads(k)
    return k


def run_simulate(args) -> int:
    from dem import Material
    from dem.scene import load_scene, save_final_scene, scene_simulation

    if not (np.isfinite(args.time) and args.time > 0):
        raise InputError(f"--time must be a positive number of seconds, got {args.time}")
    if not 0.0 <= args.damping < 1.0:
        raise InputError(f"--damping must be in [0, 1), got {args.damping}")
    out = Path(args.out)
    if out.suffix != ".npz":
        raise InputError(f"--out {out}: the final scene is written as .npz; name it FINAL.npz")
    threads = set_threads(args.threads)
    scene = load_scene(args.scene)
    mat = Material(kn=args.kn, ks=args.ks, friction=args.friction)
    sim = scene_simulation(scene, mat, damping=args.damping, dt=args.dt,
                           damp_gravity=not args.no_damp_gravity, overlap_mass=not args.sum_mass)
    n_steps = int(np.ceil(args.time / sim.dt - 1e-9))
    chunk = max(1, min(1000, n_steps // 100 or 1))
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=n_steps, unit="step", file=sys.stderr)
    t0 = time.perf_counter()
    done = 0
    while done < n_steps:
        k = min(chunk, n_steps - done)
        sim.run(k)
        done += k
        if bar:
            bar.update(k)
    wall = time.perf_counter() - t0
    if bar:
        bar.close()
    save_final_scene(out, scene, sim)
    print(json.dumps({
        "spheres": sim.n_spheres, "clumps": sim.n_clumps, "steps": sim.steps, "dt": sim.dt,
        "wall_s": round(wall, 4), "sphere_steps_per_s": sim.n_spheres * sim.steps / wall,
        "contacts": sim.n_contacts, "kinetic_energy": sim.kinetic_energy(), "threads": threads,
    }))
    return 0
