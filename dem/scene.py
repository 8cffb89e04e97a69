"""The bench scene format, which the YADE peer scripts of docs/validation.md read and write too
(docs/reference/files.md, "Bench scene").

``.npz`` with pos (S, 3) world sphere centres [m], radii (S,) [m], owner (S,) sorted clump ids,
box (3,) [m], density [kg/m3]; all clumps at rest in a box of five walls.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from shapes.template import atomic_write

from .engine import Material, Simulation
from .errors import InputError
from .walls import box_walls

SCENE_KEYS = ("pos", "radii", "owner", "box", "density")
# YADE's walls are infinite planes; ours are rectangles this large around the box
OPEN_WALL_HEIGHT = 20.0


def load_scene(path) -> dict:
    """Read and check a bench scene; returns its arrays."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in SCENE_KEYS if k not in z.files]
            if missing:
                raise InputError(f"{path}: scene lacks {', '.join(missing)}; a scene holds "
                                 f"{', '.join(SCENE_KEYS)} (the format: docs/reference/files.md, \"Bench scene\")")
            d = {k: np.array(z[k]) for k in SCENE_KEYS}
    except FileNotFoundError:
        raise InputError(f"{path}: scene file not found") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npz scene ({exc})") from None
    pos, radii, owner, box = d["pos"], d["radii"], d["owner"], d["box"]
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise InputError(f"{path}: pos must have shape (S, 3), got {pos.shape}")
    if radii.shape != (len(pos),) or owner.shape != (len(pos),):
        raise InputError(f"{path}: radii and owner must have shape ({len(pos)},)")
    if box.shape != (3,) or not np.all(np.isfinite(box)) or np.any(box <= 0):
        raise InputError(f"{path}: box must be three positive sizes in metres, got {box}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(radii)) and np.all(radii > 0)):
        raise InputError(f"{path}: positions must be finite and radii positive")
    if np.any(np.diff(owner) < 0):
        raise InputError(f"{path}: owner (clump ids) must be sorted")
    density = float(d["density"])
    if not (np.isfinite(density) and density > 0):
        raise InputError(f"{path}: density must be positive, got {density}")
    d["density"] = density
    return d


def scene_simulation(scene: dict, material: Material, damping: float = 0.7, dt: float | None = None,
                     damp_gravity: bool = True, overlap_mass: bool = True) -> Simulation:
    """A Simulation of a bench scene: its clumps at rest in an open box of five walls."""
    walls = box_walls(scene["box"], height=OPEN_WALL_HEIGHT, margin=OPEN_WALL_HEIGHT)
    return Simulation.from_spheres(scene["pos"], scene["radii"], scene["owner"], walls,
                                   density=scene["density"], overlap_mass=overlap_mass,
                                   materials=[material], damping=damping, dt=dt,
                                   damp_gravity=damp_gravity)


def save_final_scene(path, scene: dict, sim: Simulation) -> None:
    """Write the scene with final sphere positions plus clump_pos, clump_vel, clump_angvel (atomic)."""
    buf = io.BytesIO()
    np.savez(buf, pos=sim.s_pos, radii=sim.s_rad, owner=scene["owner"], box=scene["box"],
             density=scene["density"], clump_pos=sim.c_pos, clump_vel=sim.c_vel,
             clump_angvel=sim.c_angvel, clump_quat=sim.c_quat)
    atomic_write(path, buf.getvalue(), "wb")
