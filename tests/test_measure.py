"""The bed's porosity on its voxel grid, against analytic volumes and a brute-force count."""
import numpy as np
import pytest

from dem.measure import SLAB, solid_fraction


def brute_force_fraction(s_pos, s_rad, lo, hi, voxel):
    """Every voxel centre against every sphere (the grid as solid_fraction lays it)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dims = np.maximum(np.round((hi - lo) / voxel).astype(np.int64), 1)
    h = float(np.min((hi - lo) / dims))
    dims = np.maximum(np.floor((hi - lo) / h).astype(np.int64), 1)
    axes = [lo[a] + (np.arange(dims[a]) + 0.5) * h for a in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    solid = np.zeros(X.shape, bool)
    for p, r in zip(s_pos, s_rad):
        solid |= (p[0] - X) * (p[0] - X) + (p[1] - Y) * (p[1] - Y) + (p[2] - Z) * (p[2] - Z) <= r * r
    return solid.sum() / solid.size


def test_one_sphere_and_two_overlapping_spheres_have_their_analytic_volumes():
    r, box = 0.01, 0.03
    centre = np.array([[0.015, 0.015, 0.015]])
    f = solid_fraction(centre, np.array([r]), (0, 0, 0), (box,) * 3, 2.5e-4)
    assert f == pytest.approx(4 / 3 * np.pi * r ** 3 / box ** 3, rel=5e-3)
    # two spheres a distance d apart: their lens is counted once
    d = 0.01
    two = np.array([[0.01, 0.015, 0.015], [0.01 + d, 0.015, 0.015]])
    lens = np.pi * (4 * r + d) * (2 * r - d) ** 2 / 12
    union = 2 * 4 / 3 * np.pi * r ** 3 - lens
    f2 = solid_fraction(two, np.array([r, r]), (0, 0, 0), (box,) * 3, 2.5e-4)
    assert f2 == pytest.approx(union / box ** 3, rel=5e-3)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_voxel_count_equals_a_brute_force_count(seed):
    """Spheres across the box's faces and the slabs' borders (more voxel columns than a slab)."""
    rng = np.random.default_rng(seed)
    n = 300
    pos = rng.uniform(-0.004, 0.034, (n, 3))
    rad = rng.uniform(5e-4, 4e-3, n)
    lo, hi, voxel = (0.0, 0.001, -0.002), (0.03, 0.025, 0.02), 4e-4
    assert (hi[0] - lo[0]) / voxel > 2 * SLAB
    f = solid_fraction(pos, rad, lo, hi, voxel)
    assert 0.2 < f < 0.9
    assert f == brute_force_fraction(pos, rad, lo, hi, voxel)
