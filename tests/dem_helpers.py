"""Small scenes for the engine tests."""
import numpy as np

from dem import Material, Simulation, box_walls
from shapes import ClumpTemplate

RHO = 2777.0


def sphere_template(r=0.005, rho=RHO):
    return ClumpTemplate.from_spheres(np.zeros((1, 3)), [r], rho, name="sphere")


def triangle_template(r=0.004, spacing=0.006, rho=RHO):
    """Three equal spheres in a flat triangle (a clump that cannot roll when lying flat)."""
    ang = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    c = np.column_stack([spacing * np.cos(ang), spacing * np.sin(ang), np.zeros(3)])
    return ClumpTemplate.from_spheres(c, [r] * 3, rho, name="triangle", cells_on_short_side=60)


def asymmetric_template(rho=RHO):
    """Three distinct principal moments (a flat, elongated, lopsided clump)."""
    c = np.array([[-0.008, 0, 0], [0.0, 0.0, 0.0], [0.009, 0.002, 0.0], [0.001, 0.005, 0.0]])
    return ClumpTemplate.from_spheres(c, [0.004, 0.005, 0.0035, 0.003], rho, name="asym")


def single(template, pos, walls=(), quat=(1, 0, 0, 0), **kw):
    return Simulation([template], [0], [pos], [quat], list(walls), **kw)
