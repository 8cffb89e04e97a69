"""The numba voxel kernels (shapes.voxels) against plain numpy / scipy formulations."""
import numpy as np
from scipy import ndimage

from shapes import voxels


def _d2(shape, lo, h, c):
    """Squared distance [mm2] of every cell centre from c, the kernels' arithmetic."""
    g = [lo[a] + (np.arange(shape[a]) + 0.5) * h - c[a] for a in range(3)]
    return g[0][:, None, None] ** 2 + g[1][None, :, None] ** 2 + g[2][None, None, :] ** 2


def _dist(shape, lo, h, c):
    return np.sqrt(_d2(shape, lo, h, c))


def test_edt_is_scipy_edt():
    rng = np.random.default_rng(4)
    for _ in range(60):
        shape = rng.integers(3, 22, 3)
        solid = rng.random(shape) < rng.uniform(0.3, 0.99)
        solid[:, :, 0] = False  # every z-row holds an empty cell, as in the reconstruction grid
        np.testing.assert_array_equal(voxels.edt(solid), ndimage.distance_transform_edt(solid))


def test_paint_union_and_radial_gain_match_numpy():
    rng = np.random.default_rng(5)
    shape, lo, h = np.array([17, 13, 11]), np.array([-1.7, -1.3, -1.1]), 0.2
    solid = rng.random(shape) < 0.6
    count = np.zeros(shape, np.int16)
    centres, radii = rng.uniform(-1.2, 1.2, (6, 3)), rng.uniform(0.1, 0.9, 6)
    for c, r in zip(centres, radii):
        voxels.paint(count, lo, h, c, r, 1)
    want = sum((_dist(shape, lo, h, c) <= r).astype(int) for c, r in zip(centres, radii))
    np.testing.assert_array_equal(count, want)
    np.testing.assert_array_equal(voxels.union_mask(shape, lo, h, centres, radii), want > 0)
    c, r_own, r_hi, step = centres[0], radii[0], radii[0] + 0.4, 0.05
    d = _dist(shape, lo, h, c)
    free = (count - (d <= r_own)) == 0
    near = d <= r_hi
    val = np.where(solid, 1.0, -1.0) * free
    want = np.cumsum(np.bincount((d[near] / step).astype(int), weights=val[near], minlength=int(r_hi / step) + 2))
    np.testing.assert_array_equal(voxels.radial_gain(solid, count, lo, h, c, r_hi, r_own, r_hi, step), want)
    # the cover's count of uncovered solid cells in a ball (squared-distance test)
    n = voxels.add_cover_ball(solid, np.zeros(shape, np.int16), lo, h, c, 0.7)
    assert n == np.count_nonzero(solid & (_d2(shape, lo, h, c) <= 0.7 * 0.7))
