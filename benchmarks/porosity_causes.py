"""What sets a bed's porosity: the same settled bed measured five ways, so that a porosity from
another tool or paper can be compared with the one arrester reports.

    python benchmarks/porosity_causes.py BED.npz [BED.npz ...]

For each bed (a `bed.npz` written by `arrester compress` or `workbench.make_beds`) it prints:
- `reported`: what summary.json gives: the union of the spheres on a voxel grid (overlaps counted
  once) over the full box section, from the floor to one mean pebble height below the surface;
- `interior`: the same region less a band of one mean pebble size along each side wall, where the
  flat walls leave a looser layer;
- `lab`: 1 - (volume of the clumps whose centre lies below the layer thickness) / (box section x
  layer thickness), a laboratory's weighing of a box filled to its laying thickness;
- `sum of balls`: 1 - (summed ball volumes, overlaps counted as often as they occur) over the
  region of `reported`, with each ball counted where its centre lies: what a count of element
  volumes gives, as a DEM code's porosity from its element list does;
- `balls per clump`, and the number of balls of the trimmed bed (the paper gives 81,307 elements).
"""
import argparse
import json
import math
import sys

import numpy as np

from dem.engine import Simulation
from dem.measure import bed_surface, solid_fraction


def causes(path: str) -> dict:
    sim = Simulation.load(path)
    extra = sim.extra
    cfg = extra["config"]
    lx, ly, _ = cfg["box_size"]
    layer = float(cfg["layer_thickness"])
    voxel = float(cfg.get("porosity_voxel", 0.0005))
    templates = sim.templates
    pebble_height = float(np.mean([t.extent[2] for t in templates]))
    pebble_size = float(np.mean([np.mean(t.extent) for t in templates]))
    surface = bed_surface(sim.s_pos, sim.s_rad)
    top = surface - pebble_height
    reported = 1.0 - solid_fraction(sim.s_pos, sim.s_rad, (0, 0, 0), (lx, ly, top), voxel)
    band = pebble_size
    interior = 1.0 - solid_fraction(sim.s_pos, sim.s_rad, (band, band, 0), (lx - band, ly - band, top), voxel)
    clump_volume = np.array([templates[t].volume for t in sim.c_template])
    below = sim.c_pos[:, 2] < layer
    lab = 1.0 - clump_volume[below].sum() / (lx * ly * layer)
    inside = sim.s_pos[:, 2] < top
    ball_volume = 4.0 / 3.0 * math.pi * sim.s_rad[inside] ** 3
    sum_of_balls = 1.0 - ball_volume.sum() / (lx * ly * top)
    overlap_share = 1.0 - float(np.mean([t.volume / (4.0 / 3.0 * math.pi * np.sum(t.radii ** 3))
                                         for t in templates]))
    return {"bed": path, "clumps": int(sim.n_clumps), "balls": int(sim.n_spheres),
            "balls_per_clump": sim.n_spheres / max(sim.n_clumps, 1),
            "surface_m": surface, "layer_m": layer, "wall_band_m": band,
            "reported": reported, "interior": interior, "lab": lab, "sum_of_balls": sum_of_balls,
            "ball_volume_overlap_share": overlap_share}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("beds", nargs="+")
    a = ap.parse_args(argv)
    rows = [causes(p) for p in a.beds]
    print("| bed | clumps | balls | reported | interior | lab | sum of balls | summed ball volume over clump volume |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['bed']} | {r['clumps']} | {r['balls']} | {r['reported']:.4f} | {r['interior']:.4f} | "
              f"{r['lab']:.4f} | {r['sum_of_balls']:.4f} | {1 / (1 - r['ball_volume_overlap_share']):.3f} |")
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
