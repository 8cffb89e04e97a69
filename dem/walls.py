"""Rectangular walls: the box (bottom and four one-sided sides) and the pressing plate, a slab."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Wall:
    """A finite rectangle that pushes spheres on the side its normal points to, or a slab behind it.

    center: (3,) centre of the face [m]; normal: (3,) unit, into the granular domain; u, v: (3,) unit
    in-plane axes; half: (2,) half sizes along u and v [m]; velocity: (3,) prescribed [m/s];
    material: index; thickness [m]: 0 for a one-sided rectangle, > 0 for a slab (a box body) that
    reaches this far behind the face, whose side faces and back push spheres too.
    """

    name: str
    center: np.ndarray
    normal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    half: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    material: int = 0
    thickness: float = 0.0


def _wall(name, center, normal, u, v, half, material=0, thickness=0.0):
    f = lambda a: np.asarray(a, dtype=np.float64)
    return Wall(name, f(center), f(normal), f(u), f(v), f(half), np.zeros(3), material, float(thickness))


def box_walls(box, height: float | None = None, margin: float = 0.0, material: int = 0) -> list[Wall]:
    """Bottom and four side walls of an open box [0, Lx] x [0, Ly] x [0, height].

    box: (3,) inner size [m]; height: side-wall height [m] (default box[2]; pass a large value for the
    infinite walls YADE uses); margin [m] extends each rectangle past the corners.
    """
    lx, ly, lz = (float(b) for b in box)
    h = float(height) if height is not None else lz
    m = margin
    return [
        _wall("bottom", (lx / 2, ly / 2, 0.0), (0, 0, 1), (1, 0, 0), (0, 1, 0), (lx / 2 + m, ly / 2 + m), material),
        _wall("x_min", (0.0, ly / 2, h / 2), (1, 0, 0), (0, 1, 0), (0, 0, 1), (ly / 2 + m, h / 2 + m), material),
        _wall("x_max", (lx, ly / 2, h / 2), (-1, 0, 0), (0, 1, 0), (0, 0, 1), (ly / 2 + m, h / 2 + m), material),
        _wall("y_min", (lx / 2, 0.0, h / 2), (0, 1, 0), (1, 0, 0), (0, 0, 1), (lx / 2 + m, h / 2 + m), material),
        _wall("y_max", (lx / 2, ly, h / 2), (0, -1, 0), (1, 0, 0), (0, 0, 1), (lx / 2 + m, h / 2 + m), material),
    ]


def plate_wall(center, size=(0.1, 0.1), material: int = 0, thickness: float = 0.01) -> Wall:
    """The pressing plate: a slab of the given thickness [m] whose lower face faces down (-z).

    center: (3,) centre of the lower face [m]; size: (2,) [m]. A sphere beside the plate's edge is
    pushed aside by its side faces, never released; thickness 0 gives the lower face alone.
    """
    return _wall("plate", center, (0, 0, -1), (1, 0, 0), (0, 1, 0), (size[0] / 2, size[1] / 2), material,
                 thickness)
