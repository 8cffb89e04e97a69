"""Agreement with YADE: settle the same clump scene in both engines, gravity damped in both, and
compare the floor load, the bed height and the contacts per clump side by side.

Both engines use the paper's model: kn 4.8e6, ks 2.4e6 N/m per material combined in series (ball-ball
and ball-wall alike), Coulomb friction 0.4, no viscous damping, Cundall local damping 0.7 on the whole
unbalanced force, gravity included (ours: the default; YADE: dampGravity=True, the default of
shared/bench/yade_settle.py), clump mass as the sum of its spheres (YADE's appendClumped; ours
`--sum-mass`). YADE runs first and stops once at rest (largest clump speed below 0.01 m/s, checked
every 5,000 steps after 0.05 s; --time caps it); ours then runs for the same simulated time.

All observables come from the saved sphere positions through one function for both engines: the
linear model's normal force is kn_series * overlap, so the wall loads follow from the geometry.

    python benchmarks/validate_vs_yade.py [--clumps 300] [--seed 2] [--time 0.5] [--dt 2e-6]
                                          [--threads 1] [--out DIR]
    python benchmarks/validate_vs_yade.py --show DIR/validation.json    # the report of a saved run
"""
import argparse
import json
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

HERE = Path(__file__).resolve().parent
BENCH = HERE.parents[1] / "shared" / "bench"
KN_SERIES = 4.8e6 / 2
G = 9.81


def observables(path):
    """Floor and side-wall normal loads [N], mean clump height [m], 90th percentile of the sphere
    tops [m] and contacts per clump, from the sphere positions of a scene file."""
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
    walls = {"floor": pos[:, 2], "x_min": pos[:, 0], "x_max": box[0] - pos[:, 0],
             "y_min": pos[:, 1], "y_max": box[1] - pos[:, 1]}
    forces = {}
    for name, dist in walls.items():
        ov = np.clip(rad - dist, 0, None)
        per_clump += np.bincount(owner[ov > 0], minlength=n)
        forces[name] = float(KN_SERIES * ov.sum())
        if name == "floor":
            on_floor = int(np.count_nonzero(np.bincount(owner[ov > 0], minlength=n)))
    out = {"clumps_on_floor": on_floor, "mean_clump_z_m": float(cz.mean()), "top_p90_m": float(np.percentile(pos[:, 2] + rad, 90)),
           "contacts_per_clump": float(per_clump.mean()), "wall_normal_force_N": forces}
    if "clump_vel" in d.files:
        out["max_clump_speed_m_s"] = float(np.linalg.norm(d["clump_vel"], axis=1).max())
    return out


def machine():
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu": model, "python": platform.python_version()}


def run(cmd, env=None, log=None):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if log is not None:
        Path(log).write_text(p.stdout + p.stderr)
    if p.returncode != 0:
        sys.stderr.write(p.stdout[-3000:] + p.stderr[-3000:])
        raise SystemExit(f"failed ({p.returncode}): {shlex.join(cmd)}")
    return p.stdout, wall


ROWS = (  # label, key, decimals
    ("floor load / bed weight", "floor_over_weight", 4),
    ("side-wall normal load / bed weight", "side_walls_over_weight", 4),
    ("mean clump height (centroid of sphere centres) [m]", "mean_clump_z_m", 6),
    ("bed top: 90th percentile of sphere tops z + r [m]", "top_p90_m", 6),
    ("contacts per clump (sphere-sphere between clumps, sphere-wall)", "contacts_per_clump", 3),
    ("clumps touching the floor", "clumps_on_floor", 0),
    ("largest clump speed at the end [m/s]", "max_clump_speed_m_s", 4),
)


def print_report(res):
    """The run's scene, machine, commands, wall times and the side-by-side markdown table."""
    A, Y, m, c = res["arrester"], res["yade"], res["machine"], res["commands"]
    print(f"scene: {res['clumps']} clumps, {res['spheres']} spheres, bed weight {res['weight_N']:.4f} N; "
          f"{res['sim_time_s']:g} s at dt = {res['dt_s']:g} s ({res['steps']} steps) in both engines")
    print(f"machine: nproc {m['nproc']}, {m['cpu']}")
    print("commands:")
    for k in ("scene", "yade", "arrester"):
        print(f"  {c[k]}")
    w = res["wall_s"]
    print(f"wall time: YADE {w['yade']:.0f} s, arrester {w['arrester']:.0f} s, total {w['total']:.0f} s\n")
    print("| observable | arrester | YADE | arrester - YADE | relative |")
    print("|---|---|---|---|---|")
    for label, key, nd in ROWS:
        x, y = A[key], Y[key]
        rel = f"{100 * (x - y) / y:+.2f} %" if y else "-"
        print(f"| {label} | {x:.{nd}f} | {y:.{nd}f} | {x - y:+.{nd}f} | {rel} |")
    p = res["sphere_offset_m"]
    print(f"\nsphere centres, arrester against YADE at the end [m]: median {p['median']:.2e}, "
          f"90th percentile {p['p90']:.2e}, largest {p['max']:.2e}; spheres more than 0.1 mm apart: "
          f"{p['over_0.1mm']} of {res['spheres']}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clumps", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--time", type=float, default=0.5, help="longest simulated time [s]")
    ap.add_argument("--dt", type=float, default=2e-6)
    ap.add_argument("--threads", type=int, default=1, help="threads of each engine (they run one after the other)")
    ap.add_argument("--out", default="out/validate")
    ap.add_argument("--show", metavar="JSON", help="print the report of a saved run (its validation.json) and exit")
    a = ap.parse_args()
    if a.show:
        print_report(json.loads(Path(a.show).read_text()))
        return 0
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = out / "scene.npz"
    ours, yade = out / "arrester_final.npz", out / "yade_final.npz"
    t_start = time.perf_counter()

    make_cmd = [sys.executable, str(BENCH / "make_scene.py"), "--clumps", str(a.clumps), "--layout", "dense",
                "--seed", str(a.seed), "--out", str(scene)]
    run(make_cmd)

    yade_cmd = ["yade", f"-j{a.threads}", "-n", "-x", str(BENCH / "yade_settle.py"), str(scene), str(a.time),
                str(a.dt), str(yade)]
    env = dict(os.environ, BENCH_DIR=str(BENCH))
    env.pop("DAMP_GRAVITY", None)               # yade_settle.py's default: gravity damped
    log, yade_wall = run(yade_cmd, env=env, log=out / "yade.log")
    steps = re.findall(r"^t=([0-9.]+) wall=\S+ vmax=([0-9.eE+-]+)", log, flags=re.M)
    if not steps:
        raise SystemExit(f"no progress lines in {out / 'yade.log'}")
    t_yade, vmax_yade = float(steps[-1][0]), float(steps[-1][1])

    ours_cmd = ["arrester", "simulate", str(scene), "--time", f"{t_yade:g}", "--dt", str(a.dt), "--sum-mass",
                "--threads", str(a.threads), "--out", str(ours)]
    text, ours_wall = run(ours_cmd, log=out / "arrester.log")
    ours_run = json.loads(text.strip().splitlines()[-1])

    d = np.load(scene)
    weight = float(np.sum(4 / 3 * np.pi * d["radii"] ** 3) * d["density"] * G)
    obs = {"arrester": observables(ours), "yade": observables(yade)}
    obs["yade"]["max_clump_speed_m_s"] = vmax_yade
    for o in obs.values():
        f = o["wall_normal_force_N"]
        o["floor_over_weight"] = f["floor"] / weight
        o["side_walls_over_weight"] = (f["x_min"] + f["x_max"] + f["y_min"] + f["y_max"]) / weight
    gap = np.linalg.norm(np.load(ours)["pos"] - np.load(yade)["pos"], axis=1)
    offset = {"median": float(np.median(gap)), "p90": float(np.percentile(gap, 90)), "max": float(gap.max()),
              "over_0.1mm": int(np.count_nonzero(gap > 1e-4))}
    commands = {"scene": shlex.join(make_cmd), "yade": f"BENCH_DIR={BENCH} " + shlex.join(yade_cmd),
                "arrester": shlex.join(ours_cmd)}
    res = {"clumps": a.clumps, "spheres": int(len(d["radii"])), "sim_time_s": t_yade, "dt_s": a.dt,
           "steps": int(round(t_yade / a.dt)), "weight_N": weight, "machine": machine(),
           "wall_s": {"yade": round(yade_wall, 1), "arrester": round(ours_wall, 1),
                      "total": round(time.perf_counter() - t_start, 1)},
           "commands": commands, "arrester_run": ours_run, "sphere_offset_m": offset, **obs}
    (out / "validation.json").write_text(json.dumps(res, indent=1))

    print_report(res)
    print(f"\nfull results: {out / 'validation.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
