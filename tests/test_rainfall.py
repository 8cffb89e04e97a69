"""Rainfall bookkeeping: clumps added mid-run, pebbles waiting on their exact free-fall path, and the
speed-adaptive skin. None of them may change the physics; every test asserts numbers."""
import numpy as np
import pytest

from dem import Material, Simulation, box_walls
from dem.config import apply_overrides, preset
from dem.discovery import TINY_SCENE
from dem.errors import InputError
from dem.procedure import CompressionTest, generated_library, library_for
from dem_helpers import asymmetric_template, sphere_template


def _pair(extra_far: bool):
    """Two spheres pressed together on the floor and sliding (shear history), plus optionally a
    third clump far away that never touches them."""
    tpl = sphere_template(0.005)
    pos = [[0.05, 0.05, 0.00499], [0.05998, 0.05, 0.00499]]
    vel = [[0.02, 0.0, 0.0], [-0.01, 0.01, 0.0]]
    if extra_far:
        pos.append([0.15, 0.15, 0.05])
        vel.append([0.0, 0.0, 0.0])
    return Simulation([tpl], [0] * len(pos), pos, [[1, 0, 0, 0]] * len(pos), box_walls([0.2, 0.2, 0.1]),
                      materials=[Material(kn=1e5, ks=5e4, friction=0.4)], velocities=vel, damping=0.3, dt=2e-6)


def test_added_clump_keeps_the_contacts_and_shear_history_of_the_others():
    ref = _pair(extra_far=True)
    sim = _pair(extra_far=False)
    ref.run(50)
    sim.run(50)
    shear_before = (np.abs(sim.pp_shear).max(), np.abs(sim.pw_shear).max())
    assert min(shear_before) > 0
    sim.add_clumps([0], [ref.c_pos[2]], [ref.c_quat[2]], [ref.c_vel[2]])
    assert sim.n_clumps == 3 and sim.n_spheres == 3
    assert np.abs(sim.pp_shear).max() == pytest.approx(shear_before[0], rel=1e-12)
    assert np.abs(sim.pw_shear).max() == pytest.approx(shear_before[1], rel=1e-12)
    ref.run(600)
    sim.run(600)
    assert np.allclose(sim.c_pos, ref.c_pos, rtol=0, atol=1e-12)
    assert np.allclose(sim.c_vel, ref.c_vel, rtol=0, atol=1e-10)


def test_added_clump_mass_scale_and_velocity():
    tpl = asymmetric_template()
    sim = Simulation([tpl], [0], [[0.05, 0.05, 0.05]], [[1, 0, 0, 0]], box_walls([0.2, 0.2, 0.2]))
    sim.add_clumps([0], [[0.12, 0.12, 0.12]], [[0.5, 0.5, 0.5, 0.5]], [[0.0, 0.0, -1.5]], mass_scale=25.0)
    assert sim.c_mass[1] == pytest.approx(25.0 * tpl.mass)
    assert np.allclose(sim.c_inertia[1], 25.0 * np.asarray(tpl.inertia))
    assert sim.c_speed2[1] == pytest.approx(2.25)
    assert sim.s_owner[-1] == 1 and len(sim.s_rad) == 2 * tpl.n_spheres


def test_waiting_pebbles_follow_the_integrators_free_fall_exactly():
    tpl = sphere_template(0.004)
    sim = Simulation([tpl], [0], [[0.1, 0.1, 2.0]], [[1, 0, 0, 0]], [], damping=0.7, dt=1e-5)
    sim.damp_free_flight = False
    n = 30000
    sim.run(n)
    test = CompressionTest.__new__(CompressionTest)
    test.sim = sim
    drop, speed = test._free_fall(n)
    assert sim.c_pos[0, 2] == pytest.approx(2.0 - drop, abs=1e-12)
    assert -sim.c_vel[0, 2] == pytest.approx(speed, rel=1e-12)


def test_rainfall_releases_every_pebble_before_anything_can_touch_it():
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["seed=3"]).check()
    test = CompressionTest(cfg)
    test.start_build()
    planned = test.sim.n_clumps + test.pending_clumps
    assert test.pending_clumps > planned // 2  # most of the column waits
    release = test._release_pending
    gaps = []

    def checked(horizon):
        n0, s0 = test.sim.n_clumps, test.sim.n_spheres
        release(horizon)
        sim = test.sim
        if sim.n_clumps > n0 and s0:
            new, old = np.arange(s0, sim.n_spheres), np.arange(s0)
            d = np.linalg.norm(sim.s_pos[new, None, :] - sim.s_pos[None, old, :], axis=2)
            gaps.append(float((d - sim.s_rad[new, None] - sim.s_rad[None, old]).min()))
    test._release_pending = checked
    while test.phase == "rainfall":
        test.advance(2000)
    assert test.pending_clumps == 0
    assert gaps and min(gaps) > 0.0  # no pebble joins touching another one
    assert test.sim.skin_steps == 0 and test.sim.skin == test.sim.skin_base
    test._release_pending = release
    test.build_bed()
    assert test.phase == "ready"
    assert test.sim.n_clumps < planned  # trimmed
    assert 0.35 < test.porosity < 0.47


def test_bed_does_not_depend_on_how_the_run_is_chunked():
    """The workbench drives the build in wall-clock-sized chunks, the command line in 20,000-step
    ones: the checks fall on the same steps, so the beds are identical."""
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["seed=4", "layer_thickness=0.02",
                                                               "settle_max_time=0.05"]).check()
    beds = []
    for chunks in ((20000,), (137, 1, 4096, 333)):
        test = CompressionTest(cfg)
        test.start_build()
        k = 0
        while test.advance(chunks[k % len(chunks)]):
            k += 1
        assert test.phase == "ready"
        beds.append(test)
    a, b = beds
    assert a.sim.steps == b.sim.steps and a.sim.n_clumps == b.sim.n_clumps
    np.testing.assert_array_equal(a.sim.c_pos, b.sim.c_pos)
    assert a.porosity == b.porosity


def test_one_ball_pebbles_are_shifted_in_their_cells_and_fill_the_bed():
    """Balls dropped exactly on top of each other stack into columns (before the shift, a bed of
    one-ball pebbles kept 33 of 513 and had a porosity of 0.96); each is shifted within its rainfall
    cell, and pebbles of several balls, whose random orientation breaks the symmetry, stay on the
    grid's centres."""
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["n_main=1"]).check()
    test = CompressionTest(cfg)
    test.start_build()
    s = cfg.grid_spacing
    x, reach = test._pending["pos"][:, 0], test._pending["reach"]  # the box is two cells wide
    assert np.ptp(x) > s and np.all(np.abs((x % s) - s / 2) <= s / 2 - reach + 1e-12)  # inside its cell
    assert len(np.unique(np.round(x, 9))) > 100  # not the grid's two columns
    test.build_bed()
    assert test.sim.n_clumps > 300 and 0.35 < test.porosity < 0.47
    # the next bed of one-ball pebbles in this process reuses their library (it takes ~20 s to make)
    hits = generated_library.cache_info().hits
    assert [t.n_spheres for t in library_for(cfg)] == [1] * len(test.templates)
    assert generated_library.cache_info().hits == hits + 1
    grid = CompressionTest(apply_overrides(preset("quick"), list(TINY_SCENE)).check())  # the bundled 4-ball pebbles
    grid.start_build()
    xs = np.concatenate([grid._pending["pos"][:, 0], grid.sim.c_pos[:, 0]])
    np.testing.assert_allclose(np.sort(np.unique(np.round(xs, 12))), [s / 2, 3 * s / 2], atol=1e-12)


def test_a_bed_that_cannot_come_to_rest_is_refused_with_the_cause():
    """No damping and a frictionless rainfall: nothing takes the pebbles' energy, they keep
    bouncing, and the bed is refused with the setting to change, not handed to the press (whose
    seating load it could never reach)."""
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["damping=0"]).check()
    test = CompressionTest(cfg)
    with pytest.raises(InputError, match=r"did not come to rest: its surface is at 0\.\d+ m for a layer of 0\.06 m") as exc:
        test.build_bed()
    assert "Raise damping (now 0 while the bed is laid" in str(exc.value)
    assert test.phase != "ready"


def test_a_pebble_wider_than_a_rainfall_cell_is_refused_before_it_falls():
    """One rainfall cell holds one falling pebble: a grid finer than the widest pebble is refused by
    the rainfall, through the same rule the workbench's import tab uses."""
    from dem.procedure import too_wide_for_rainfall

    cfg = apply_overrides(preset("quick"), list(TINY_SCENE)).check()
    test = CompressionTest(cfg)
    widest = 2 * max(t.bounding_radius for t in test.templates)
    assert too_wide_for_rainfall(test.templates, widest * 1.01) is None
    assert too_wide_for_rainfall(test.templates, widest * 0.99) == pytest.approx(widest)
    narrow = CompressionTest(apply_overrides(cfg, [f"grid_spacing={widest * 0.9}"]).check())
    with pytest.raises(InputError, match=r"grid_spacing = .* m is smaller than the largest pebble \(0\.\d+ m across\)"):
        narrow.start_build()
