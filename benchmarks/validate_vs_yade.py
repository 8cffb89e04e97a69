"""Agreement with YADE: settle the same clump scene in both engines for the same simulated time and
compare bed height (mean clump z), contacts per clump and the normal force on each wall.

The observables are computed from the saved sphere positions by one function for both engines (the
linear model's normal force is kn * overlap, so wall forces follow from the geometry). Both engines
use the same model: kn 4.8e6, ks 2.4e6 N/m per material in series, friction 0.4, local damping 0.7
without gravity in the damped force, clump mass as the sum of its spheres (YADE's appendClumped).

    python benchmarks/validate_vs_yade.py [--clumps 300] [--time 0.2] [--dt 2e-6] [--out DIR]
"""
import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

HERE = Path(__file__).resolve().parent
BENCH = HERE.parents[1] / "shared" / "bench"
KN_SERIES = 4.8e6 / 2


def observables(path):
    d = np.load(path)
    pos, rad, owner, box = d["pos"], d["radii"], d["owner"], d["box"]
    n = owner.max() + 1
    cz = np.bincount(owner, pos[:, 2]) / np.bincount(owner)
    tree = cKDTree(pos)
    pairs = tree.query_pairs(2 * rad.max(), output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    gap = np.linalg.norm(pos[i] - pos[j], axis=1) - rad[i] - rad[j]
    ok = (gap < 0) & (owner[i] != owner[j])
    per_clump = np.bincount(owner[i[ok]], minlength=n) + np.bincount(owner[j[ok]], minlength=n)
    walls = {"bottom": pos[:, 2], "x_min": pos[:, 0], "x_max": box[0] - pos[:, 0],
             "y_min": pos[:, 1], "y_max": box[1] - pos[:, 1]}
    forces = {}
    for name, dist in walls.items():
        ov = np.clip(rad - dist, 0, None)
        per_clump += np.bincount(owner[ov > 0], minlength=n)
        forces[name] = float(KN_SERIES * ov.sum())
    return {"mean_clump_z_mm": float(cz.mean() * 1e3), "contacts_per_clump": float(per_clump.mean()),
            "wall_normal_force_N": forces}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clumps", type=int, default=300)
    ap.add_argument("--time", type=float, default=0.2)
    ap.add_argument("--dt", type=float, default=2e-6)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--out", default="out/validate")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = out / "scene.npz"
    subprocess.run([sys.executable, str(BENCH / "make_scene.py"), "--clumps", str(a.clumps), "--layout",
                    "dense", "--seed", str(a.seed), "--out", str(scene)], check=True)
    ours, yade = out / "arrester_final.npz", out / "yade_final.npz"
    subprocess.run(["arrester", "simulate", str(scene), "--time", str(a.time), "--dt", str(a.dt),
                    "--no-damp-gravity", "--sum-mass", "--threads", "2", "--out", str(ours)], check=True)
    env = dict(os.environ, BENCH_DIR=str(BENCH))
    subprocess.run(["yade", "-j2", "-n", "-x", str(HERE / "yade_settle_fixed.py"), str(scene), str(a.time),
                    str(a.dt), str(yade)], check=True, env=env, capture_output=True)
    d = np.load(scene)
    weight = float(np.sum(4 / 3 * np.pi * d["radii"] ** 3) * d["density"] * 9.81)
    res = {"scene": f"make_scene.py --clumps {a.clumps} --layout dense --seed {a.seed}",
           "sim_time_s": a.time, "dt_s": a.dt, "weight_N": weight,
           "arrester": observables(ours), "yade": observables(yade)}
    (out / "validation.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
