"""Overlap-aware mass properties against analytic volumes and inertias."""
import numpy as np
import pytest

from shapes import ClumpTemplate, mass_properties

RHO = 2777.0


def test_two_overlapping_spheres_volume_is_union_not_sum():
    r, d = 0.004, 0.005
    mp = mass_properties([[0, 0, 0], [d, 0, 0]], [r, r], RHO, cells_on_short_side=80)
    lens = np.pi * (4 * r + d) * (2 * r - d) ** 2 / 12
    union = 2 * 4 / 3 * np.pi * r ** 3 - lens
    assert mp.volume == pytest.approx(union, rel=2e-3)
    assert mp.mass == pytest.approx(union * RHO, rel=2e-3)
    assert mp.com == pytest.approx([d / 2, 0, 0], abs=1e-6)
    summed = mass_properties([[0, 0, 0], [d, 0, 0]], [r, r], RHO, overlap=False)
    assert summed.volume == pytest.approx(2 * 4 / 3 * np.pi * r ** 3, rel=1e-12)
    assert summed.volume - mp.volume == pytest.approx(lens, rel=0.02)


def test_separated_spheres_inertia_matches_parallel_axis():
    r, d = 0.003, 0.01
    mp = mass_properties([[0, 0, 0], [d, 0, 0]], [r, r], RHO, cells_on_short_side=60)
    m1 = RHO * 4 / 3 * np.pi * r ** 3
    about_axis = 2 * 0.4 * m1 * r * r
    across = about_axis + 2 * m1 * (d / 2) ** 2
    assert mp.inertia == pytest.approx([about_axis, across, across], rel=5e-3)
    # the principal axis of least inertia is the line through both centres
    assert abs(mp.axes[:, 0] @ [1, 0, 0]) == pytest.approx(1.0, abs=1e-6)


def test_chain_of_twelve_spheres_overcounts_when_summed():
    x = np.linspace(0, 0.011, 12)
    c = np.column_stack([x, 0 * x, 0 * x])
    r = np.full(12, 0.002)
    union = mass_properties(c, r, RHO, cells_on_short_side=60).volume
    capsule_like = np.pi * 0.002 ** 2 * 0.011 + 4 / 3 * np.pi * 0.002 ** 3  # the chain's envelope
    assert union == pytest.approx(capsule_like, rel=0.03)
    summed = 12 * 4 / 3 * np.pi * 0.002 ** 3
    assert summed / union == pytest.approx(summed / capsule_like, rel=0.03)
    assert summed / union > 2.2


def test_template_is_stored_in_its_principal_frame():
    rng = np.random.default_rng(0)
    c = rng.normal(scale=0.003, size=(6, 3)) + 0.1
    t = ClumpTemplate.from_spheres(c, rng.uniform(0.002, 0.003, 6), RHO)
    again = mass_properties(t.centers, t.radii, RHO)
    assert again.com == pytest.approx([0, 0, 0], abs=1e-5)  # a 40-cell grid: ~1e-3 of the size
    assert np.abs(again.axes) == pytest.approx(np.eye(3), abs=1e-3)
    R, o = np.array(t.meta["frame_rotation"]), np.array(t.meta["frame_origin"])
    assert o + t.centers @ R.T == pytest.approx(c, abs=1e-12)
    d = t.to_dict()
    back = ClumpTemplate.from_dict(d)
    assert back.mass == t.mass and np.array_equal(back.centers, t.centers)
