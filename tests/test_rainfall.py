"""Laying: clumps added mid-run, pebbles placed where they first touch the pile, the overlap bound,
and the speed-adaptive skin. Every test asserts numbers."""
import numpy as np
import pytest

from dem import Material, Simulation, box_walls
from dem.config import apply_overrides, preset
from dem.discovery import TINY_SCENE
from dem.errors import InputError, LayingError
from dem.procedure import (LANDING_CLEARANCE, LAYING_OVERLAP_LIMIT, CompressionTest, generated_library,
                           library_for)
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


def test_a_pebble_is_placed_where_it_would_first_touch_when_lowered_straight_down():
    # one-ball pebbles of radius 4 mm over a resting ball of 5 mm at (0.05, 0.05, 0.005): offset by
    # rho horizontally, the first touch is sqrt((4 + 5)^2 - rho^2) mm above the resting ball's centre;
    # beyond 9 mm the floor stops it at its radius
    tpl, low = sphere_template(0.004), sphere_template(0.005)
    test = CompressionTest.__new__(CompressionTest)
    test.templates = [tpl, low]
    test.sim = Simulation([tpl, low], [1], [[0.05, 0.05, 0.005]], [[1, 0, 0, 0]], box_walls([0.1, 0.1, 0.1]))
    # a 3 x 3 rainfall grid of 1/30 m cells: the resting ball lies over the middle one, column 4
    test._grid = (3, 3, 0.1 / 3, 0.1 / 3)
    test._spheres_by_column()
    for rho in (0.0, 0.003, 0.0089):
        z = test._drop_height(0, np.array([0.05 + rho, 0.05]), np.array([1.0, 0, 0, 0]), 4)
        assert z == pytest.approx(0.005 + np.sqrt(0.009 ** 2 - rho ** 2), rel=1e-12)
    assert test._drop_height(0, np.array([0.05 + 0.0091, 0.05]), np.array([1.0, 0, 0, 0]), 4) == pytest.approx(0.004)
    # the corner column 0 neighbours the middle cell: its drop test finds the ball there too
    assert test._drop_height(0, np.array([0.05, 0.05]), np.array([1.0, 0, 0, 0]), 0) == pytest.approx(0.014)


def test_rainfall_places_every_pebble_clear_of_the_pile_and_lands_it_slowly():
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["seed=3"]).check()
    test = CompressionTest(cfg)
    test.start_build()
    planned = test.sim.n_clumps + test.pending_clumps
    assert test.pending_clumps > planned // 2  # most of the pebbles wait
    release = test._release_pending
    gaps = []

    def checked():
        n0, s0 = test.sim.n_clumps, test.sim.n_spheres
        release()
        sim = test.sim
        if sim.n_clumps > n0 and s0:
            new, old = np.arange(s0, sim.n_spheres), np.arange(s0)
            d = np.linalg.norm(sim.s_pos[new, None, :] - sim.s_pos[None, old, :], axis=2)
            gaps.append(float((d - sim.s_rad[new, None] - sim.s_rad[None, old]).min()))
            assert np.all(sim.c_vel[n0:] == 0)  # placed at rest
    test._release_pending = checked
    while test.phase == "rainfall":
        test.advance(2000)
    assert test.pending_clumps == 0
    # no pebble joins touching another; the gap is at most the clearance (straight down it is exact)
    assert gaps and min(gaps) > 0.0 and max(gaps) <= LANDING_CLEARANCE * (1 + 1e-9)
    assert test.sim.skin_steps == 0 and test.sim.skin == test.sim.skin_base
    test._release_pending = release
    test.build_bed()
    assert test.phase == "ready"
    assert test.sim.n_clumps < planned  # trimmed
    assert 0.35 < test.porosity < 0.47


@pytest.mark.parametrize("scene", ["tiny", "quick"])
def test_laying_keeps_every_overlap_within_a_tenth_of_the_smaller_radius(scene, tmp_path):
    """The issue's bound for stiff linear contacts (docs/engine.md, "Laying"), watched at every step
    of the rainfall, trim and settling; summary.json and the saved bed carry the figure."""
    test = CompressionTest(preset(scene).check())
    test.build_bed()
    assert test.phase == "ready"
    assert 0.0 < test.laying_overlap_ratio <= LAYING_OVERLAP_LIMIT == 0.10
    assert test.summary()["max_overlap_ratio"] == {"laying": test.laying_overlap_ratio, "press": None}
    test.save_bed(tmp_path / "bed.npz")
    again = CompressionTest.from_bed(test.cfg, tmp_path / "bed.npz")
    assert again.laying_overlap_ratio == test.laying_overlap_ratio


def test_a_laying_that_crosses_the_overlap_bound_stops_with_the_phase_step_and_a_setting_that_works():
    # the soft tiny scene at a density scale of 3 (its own is 0.125): a first landing stays within the
    # bound, but pebbles that tip over press their contacts past a tenth of a radius in the rainfall
    cfg = apply_overrides(preset("tiny"), ["rain_density_scale=3"]).check()
    test = CompressionTest(cfg)
    with pytest.raises(LayingError, match=r"in phase rainfall, by step \d+, a contact overlapped by 0\.\d+ of its "
                                          r"smaller sphere's radius \(limit 0\.1\)\. Lower rain_density_scale "
                                          r"\(now 3; try [\d.]+\)") as exc:
        test.build_bed()
    assert isinstance(exc.value, InputError)  # the command line's exit code 2
    # a scale that would pass the bound on the very first landing is refused before anything runs
    with pytest.raises(InputError, match=r"setting rain_density_scale = 1e\+06 with kn = 100000 N/m would lay "
                                         r"the bed unphysically.*Use rain_density_scale = [\d.]+ or less"):
        CompressionTest(apply_overrides(preset("tiny"), ["rain_density_scale=1e6"]).check()).start_build()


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


def test_pebbles_are_placed_at_random_points_of_their_cells():
    """Placed gently, a pebble keeps its x, y: each is placed at a random point of its cell (the
    box divided into cells of at least grid_spacing) as far as its size lets it, so that the pebbles
    reach the whole floor and every wall."""
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["n_main=1"]).check()
    test = CompressionTest(cfg)
    test.start_build()
    s = cfg.grid_spacing
    x = test._pending["pos"][:, 0]  # the 0.06 m box is two cells of 0.03 m wide
    reach = np.array([test.templates[t].bounding_radius for t in test._pending["tid"]])
    assert np.ptp(x) > s and np.all(np.abs((x % s) - s / 2) <= s / 2 - reach + 1e-12)  # inside its cell
    assert len(np.unique(np.round(x, 9))) > 100
    # the next bed of one-ball pebbles in this process reuses their library (it takes ~20 s to make)
    hits = generated_library.cache_info().hits
    assert [t.n_spheres for t in library_for(cfg)] == [1] * len(test.templates)
    assert generated_library.cache_info().hits == hits + 1
    # the bundled pebbles in the quick box (4 x 3 cells of 0.03 x 0.0333 m): spread over their cells
    quick = CompressionTest(preset("quick").check())
    quick.start_build()
    xy = quick._pending["pos"][:, :2]
    reach = np.array([quick.templates[t].bounding_radius for t in quick._pending["tid"]])
    cell = np.array([0.03, 0.1 / 3])
    offset = xy - (np.floor(xy / cell) + 0.5) * cell
    assert np.all(np.abs(offset) <= cell / 2 - reach[:, None] + 1e-12)
    assert np.std(offset[:, 1]) > 0.002  # not the cells' centres


@pytest.mark.slow
def test_one_ball_pebbles_fill_a_bed_of_ordinary_porosity():
    """One-ball pebbles, which no orientation spreads, fill a bed of ordinary porosity (between a
    dense random packing of spheres, 0.36, and a loose one with the box's wall band). About two
    minutes on 2 cores: benchmarks/slow_tests.sh."""
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["n_main=1"]).check()
    test = CompressionTest(cfg)
    test.build_bed()
    assert test.sim.n_clumps > 300 and 0.35 < test.porosity < 0.47


def test_a_bed_that_cannot_come_to_rest_is_refused_with_the_cause():
    """No damping and a frictionless laying: nothing takes the pebbles' energy, they keep bouncing
    and hit each other ever harder, and the laying is refused with the setting to change, not handed
    to the press."""
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["damping=0", "rain_friction=0"]).check()
    test = CompressionTest(cfg)
    # either the bouncing pebbles pass the overlap bound, or the pile never calms enough to take
    # the next pebble: both name the damping
    with pytest.raises(InputError, match=r"in phase rainfall|did not place every pebble") as exc:
        test.build_bed()
    assert "Raise the damping while the bed is laid (rain_damping, now 0)" in str(exc.value)
    assert "rain_density_scale" not in str(exc.value)  # the energy is not the density's: no use lowering it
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


@pytest.mark.slow
def test_the_paper_bed_is_laid_within_the_overlap_bound():
    """The paper preset's bed (6,425 pebbles placed): the same bound as the CI beds. Tens of minutes
    on 2 cores: benchmarks/slow_tests.sh runs it."""
    test = CompressionTest(preset("paper").check())
    test.build_bed()
    assert test.phase == "ready"
    assert 0.0 < test.laying_overlap_ratio <= LAYING_OVERLAP_LIMIT
