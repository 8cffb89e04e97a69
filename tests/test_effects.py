"""The optional physical effects (dem/effects.py) against analytic results; each asserts numbers."""
import numpy as np
import pytest

from dem import Material, Simulation, box_walls
from dem_helpers import single, sphere_template

G = 9.81


def restitution(beta):
    return np.exp(-np.pi * beta / np.sqrt(1.0 - beta * beta))


# ----- viscous_damping -----------------------------------------------------------------------
@pytest.mark.parametrize("beta", [0.1, 0.3])
def test_viscous_damping_sphere_sphere_restitution(beta):
    tpl = sphere_template(0.005)
    sim = Simulation([tpl], [0, 0], [[0, 0, 0], [0.0105, 0, 0]], [[1, 0, 0, 0]] * 2, [],
                     velocities=[[0.5, 0, 0], [-0.2, 0, 0]], gravity=(0, 0, 0), damping=0.0,
                     dt_safety=0.03)
    sim.set_effects(viscous_damping=beta)
    sim.run(40000)
    assert sim.n_contacts == 0
    e = -(sim.c_vel[1, 0] - sim.c_vel[0, 0]) / (-0.2 - 0.5)
    assert e == pytest.approx(restitution(beta), rel=0.01)
    # momentum is untouched by the dashpot
    assert sim.c_vel[:, 0].sum() == pytest.approx(0.3, rel=1e-12)


def test_viscous_damping_sphere_wall_restitution():
    beta = 0.2
    tpl = sphere_template(0.005)
    sim = single(tpl, (0.1, 0.1, 0.0055), box_walls([0.2, 0.2, 0.1])[:1], gravity=(0, 0, 0),
                 damping=0.0, dt_safety=0.03, velocities=[[0, 0, -0.5]])
    sim.set_effects(viscous_damping=beta)
    sim.run(20000)
    assert sim.n_contacts == 0 and sim.c_vel[0, 2] > 0
    assert sim.c_vel[0, 2] / 0.5 == pytest.approx(restitution(beta), rel=0.01)


def _sandwiched_square(beta, dt_over_limit=None):
    """A flat clump of four spheres pressed between the floor and the plate: eight contacts in
    parallel on one body, no gravity, no local damping. dt_over_limit: the time step over the
    analytic leapfrog limit of its vertical mode (None: the engine's critical step).
    Returns (largest speed over the last 2,000 steps [m/s] or inf when it blew up, limit [s], sim)."""
    from dem import SimulationError, plate_wall
    from shapes import ClumpTemplate
    r, a, k = 0.004, 0.006, 1e5  # radius, half spacing [m], series contact stiffness [N/m]
    centres = np.array([[a, a, 0], [-a, a, 0], [-a, -a, 0], [a, -a, 0]], float)
    tpl = ClumpTemplate.from_spheres(centres, [r] * 4, 2777.0, name="square", cells_on_short_side=60)
    walls = box_walls([0.1, 0.1, 0.05])[:1] + [plate_wall((0.05, 0.05, 2 * r - 2e-5), (0.05, 0.05))]
    sim = single(tpl, (0.05, 0.05, r - 1e-5), walls, materials=[Material(2 * k, k, 0.5)], gravity=(0, 0, 0),
                 damping=0.0, velocities=[[0, 0, -0.01]])
    sim.set_effects(viscous_damping=beta)
    # n parallel contacts: omega = sqrt(n k / m), ratio sqrt(n) beta
    n = 8
    omega, b = np.sqrt(n * k / tpl.mass), np.sqrt(n) * beta
    limit = 2.0 / omega * (np.sqrt(1.0 + b * b) - b)
    sim.dt = sim.dt_critical if dt_over_limit is None else dt_over_limit * limit
    speeds = []
    try:
        for _ in range(100):
            sim.run(100)
            speeds.append(float(np.abs(sim.c_vel).max()))
    except SimulationError:
        return np.inf, limit, sim
    return max(speeds[-20:]), limit, sim


@pytest.mark.parametrize("beta", [0.3, 0.9])
def test_dashpots_on_many_contacts_obey_the_damped_leapfrog_limit_and_the_critical_step_holds(beta):
    """Eight dashpots on one clump: stable below the analytic limit 2/omega (sqrt(1 + b^2) - b) with
    omega and b = sqrt(8) beta of the eight in parallel, unstable above it; the engine's critical
    step (dashpot_step_factor with DASHPOT_COORDINATION = 8) is below that limit. (With the single
    contact's factor sqrt(1 + beta^2) - beta it was not: at beta 0.9 the step was 2.2 times the
    limit, and a bed rained with little local damping blew up.)"""
    from dem.engine import dashpot_step_factor
    calm, limit, _ = _sandwiched_square(beta, 0.9)
    assert calm < 0.01  # the oscillation decays from its initial 0.01 m/s
    wild, _, _ = _sandwiched_square(beta, 1.15)
    assert wild > 0.05  # grows
    at_critical, _, sim = _sandwiched_square(beta)
    assert sim.dt < limit and at_critical < 0.01
    assert dashpot_step_factor(0.0) == 1.0
    assert dashpot_step_factor(beta, 1) == pytest.approx(np.sqrt(1 + beta ** 2) - beta)


def test_effects_kernel_with_zero_strengths_is_the_plain_law_bit_for_bit():
    from dem import kernels as K
    from test_dem_reference import random_scene
    templates, tid, pos, q, vel, angvel, walls, mats = random_scene()
    sim = Simulation(templates, tid, pos, q, walls, materials=mats, velocities=vel,
                     angular_velocities=angvel, clump_material=np.arange(len(tid)) % 2)
    out = []
    for fx in (False, True):
        shear, wshear = sim.pp_shear.copy(), sim.pw_shear.copy()
        f, wf = np.zeros_like(shear), np.zeros_like(wshear)
        pt, wpt = np.zeros_like(shear), np.zeros_like(wshear)
        args = (sim.s_pos, sim.s_rad, sim.s_owner, sim.s_mat, sim.c_pos, sim.c_vel, sim.c_angvel,
                sim.pp_i, sim.pp_j, shear, f, pt, np.ones(len(shear), np.uint8), sim.pw_i, sim.pw_w,
                wshear, wf, wpt, np.ones(len(wshear), np.uint8),
                sim.w_center, sim.w_normal, sim.w_u, sim.w_v, sim.w_half, sim.w_vel, sim.w_mat,
                sim.kn_tab, sim.ks_tab, sim.mu_tab, sim.dt)
        if fx:
            n, _ = K.contact_forces_fx(*args, sim.c_mass, np.zeros_like(shear), np.zeros_like(wshear),
                                       0.0, 0.0, 0.0, 0.0)
        else:
            n, _ = K.contact_forces(*args)
        out.append((n, shear, wshear, f, wf))
    assert out[0][0] == out[1][0] > 0
    for a, b in zip(out[0][1:], out[1][1:]):
        np.testing.assert_array_equal(a, b)


# ----- wall_friction -------------------------------------------------------------------------
def _against_side_wall(mu_wall, theta_deg=30.0, steps=20000):
    """A flat three-sphere clump lying against the x_min wall, gravity pressing it into the wall by
    g cos(theta) and pulling it down along the wall by g sin(theta)."""
    from dem_helpers import triangle_template
    th = np.radians(theta_deg)
    tpl = triangle_template()
    kn = 4.8e6
    wall = box_walls([1.0, 1.0, 10.0])[1]  # x_min, normal +x
    assert wall.name == "x_min"
    wall.material = 1
    rest = tpl.mass * G * np.cos(th) / (3 * kn / 2)
    q = (np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0)  # body z (the clump's normal) to world x
    sim = single(tpl, (0.004 - rest, 0.5, 5.0), [wall], quat=q,
                 materials=[Material(kn, kn / 2, 0.4), Material(kn, kn / 2, 0.4)],
                 gravity=(-G * np.cos(th), 0.0, -G * np.sin(th)), damping=0.7)
    sim.set_contact_friction(0, 1, mu_wall)
    sim.run(5000)
    sim.damping = 0.0
    z0, v0, t0 = sim.c_pos[0, 2], sim.c_vel[0, 2], sim.time
    sim.run(steps)
    assert sim.n_contacts == 3
    return sim, z0, v0, sim.time - t0


def test_wall_friction_clump_slides_down_a_side_wall():
    mu_w, th = 0.25, 30.0
    sim, z0, v0, t = _against_side_wall(mu_w, th)
    a = -G * (np.sin(np.radians(th)) - mu_w * np.cos(np.radians(th)))
    assert (sim.c_vel[0, 2] - v0) / t == pytest.approx(a, rel=2e-3)


def test_wall_friction_above_the_pebbles_holds_the_clump():
    # tan 30 deg = 0.577: the pebbles' 0.4 would let it slide, a wall friction of 0.7 holds it
    sim, z0, v0, t = _against_side_wall(0.7, 30.0)
    assert abs(sim.c_pos[0, 2] - z0) < 2e-6
    assert abs(sim.c_vel[0, 2]) < 1e-3


# ----- wiring: --set effects.<name>=x reaches the engine ---------------------------------------
from pathlib import Path  # noqa: E402

TINY_BED = Path(__file__).resolve().parents[1] / "workbench" / "beds" / "tiny.npz"
TINY = ["box_size=0.06,0.06,0.05", "plate_size=0.03,0.03", "layer_thickness=0.02", "max_clumps=16",
        "press_depth=0.0005", "plate_velocity=0.02"]


def _tiny(extra=()):
    from dem.config import CompressionConfig, apply_overrides
    from dem.procedure import CompressionTest
    cfg = apply_overrides(CompressionConfig(), TINY + list(extra)).check()
    return CompressionTest.from_bed(cfg, TINY_BED)


def test_every_effect_reaches_the_engine_from_set():
    from dem.effects import EFFECTS
    sets = {"viscous_damping": "0.2", "rolling_resistance": "0.1", "hertz_contact": "3e10",
            "wall_friction": "0.6", "rig_compliance": "2e5"}
    assert set(sets) == set(EFFECTS)
    plain = _tiny()
    plain.start_press()
    test = _tiny([f"effects.{k}={v}" for k, v in sets.items()])
    test.start_press()
    sim = test.sim
    assert (sim.viscous_damping, sim.rolling_friction, sim.hertz_shear_modulus) == (0.2, 0.1, 3e10)
    assert test.rig_stiffness == 2e5
    side = [sim.wall_names.index(w) for w in ("x_min", "x_max", "y_min", "y_max")]
    assert list(sim.w_mat[side]) == [2] * 4
    assert sim.w_mat[sim.wall_names.index("bottom")] == sim.w_mat[sim.wall_names.index("plate")] == 1
    assert sim.mu_tab[0, 2] == 0.6 and sim.mu_tab[0, 1] == 0.4
    # the time step follows the stiffer, damped contacts
    assert sim.dt == pytest.approx(test.cfg.dt_safety * sim.dt_critical, rel=1e-15)
    assert sim.dt < plain.sim.dt
    # without effects nothing changes: the plain engine path, two materials
    assert not plain.sim.effects_on and len(plain.sim.materials) == 2
    with pytest.raises(Exception, match="effects.nonsense"):
        _tiny(["effects.nonsense=1"])
    with pytest.raises(Exception, match="viscous_damping"):
        _tiny(["effects.viscous_damping=1.5"])


# ----- rig_compliance ------------------------------------------------------------------------
def test_rig_compliance_adds_f_over_k_and_stops_at_the_measured_depth():
    k_rig = 1e6
    test = _tiny([f"effects.rig_compliance={k_rig}", "press_depth=0.0025"])
    rec = test.press()
    d, f, p = (np.asarray(rec[k]) for k in ("displacement_mm", "force_N", "plate_displacement_mm"))
    assert len(d) == len(p) == len(f) > 5
    np.testing.assert_allclose(d, p + f / k_rig * 1e3, rtol=1e-12, atol=1e-15)
    assert f[-1] > 100 and (d - p)[-1] > 0.1  # the rig's deflection is a visible part [mm]
    depth_mm = test.cfg.press_depth * 1e3
    assert d[-1] >= depth_mm - 1e-9 and d[-2] < depth_mm
    assert p[-1] < depth_mm  # the plate itself travelled less than the measured depth
    assert test.phase == "done"


# ----- rolling_resistance --------------------------------------------------------------------
def _rolling_sphere(mu_r, g=(0.0, 0.0, -G), v=0.0, mu=0.9, damping=0.0):
    r = 0.005
    tpl = sphere_template(r)
    kn = 4.8e6
    floor = box_walls([10.0, 1.0, 0.1])[:1]
    rest = tpl.mass * -g[2] / (kn / 2)
    sim = single(tpl, (1.0, 0.5, r - rest), floor, materials=[Material(kn, kn / 2, mu)], gravity=g,
                 damping=damping, velocities=[[v, 0, 0]], angular_velocities=[[0, v / r, 0]])
    sim.set_effects(rolling_friction=mu_r)
    sim.set_time_step(0.3 * sim.dt_critical)
    return sim, tpl, r


def test_rolling_resistance_decelerates_a_rolling_sphere():
    # plastic rolling moment M = mu_r R Fn against the spin; rolling without slip:
    # a = -M R / (I + m R^2)  (= -(5/7) mu_r g for a solid sphere)
    mu_r = 0.1
    sim, tpl, r = _rolling_sphere(mu_r, v=0.2)
    sim.run(200)
    v0, t0 = sim.c_vel[0, 0], sim.time
    sim.run(4000)
    a = (sim.c_vel[0, 0] - v0) / (sim.time - t0)
    m, I = tpl.mass, tpl.inertia[1]
    expected = -mu_r * r * m * G * r / (I + m * r * r)
    assert expected == pytest.approx(-5 / 7 * mu_r * G, rel=0.01)  # the voxel sphere is near solid
    assert a == pytest.approx(expected, rel=0.01)
    assert sim.c_vel[0, 0] > 0.05  # still rolling
    # the moment sits at its limit mu_r R Fn
    assert np.linalg.norm(sim.pw_roll.sum(axis=0)) == pytest.approx(mu_r * r * m * G, rel=1e-3)


def _slope(theta_deg, mu_r):
    th = np.radians(theta_deg)
    g = (G * np.sin(th), 0.0, -G * np.cos(th))
    sim, tpl, r = _rolling_sphere(mu_r, g=g, damping=0.7)
    sim.run(5000)
    sim.damping = 0.0
    x0, v0, t0 = sim.c_pos[0, 0], sim.c_vel[0, 0], sim.time
    sim.run(20000)
    return sim, tpl, r, x0, v0, sim.time - t0


def test_rolling_resistance_holds_a_sphere_below_its_angle():
    # at rest needs R m g sin(theta) <= mu_r R m g cos(theta): tan(theta) <= mu_r
    sim, tpl, r, x0, v0, t = _slope(8.0, 0.2)  # tan 8 deg = 0.14 < 0.2
    assert abs(sim.c_pos[0, 0] - x0) < 1e-6
    assert abs(sim.c_vel[0, 0]) < 1e-3


def test_rolling_resistance_sphere_rolls_above_its_angle():
    th, mu_r = 20.0, 0.2  # tan 20 deg = 0.36 > 0.2
    sim, tpl, r, x0, v0, t = _slope(th, mu_r)
    m, I = tpl.mass, tpl.inertia[1]
    s, c = np.sin(np.radians(th)), np.cos(np.radians(th))
    expected = G * (s - mu_r * c) * m * r * r / (I + m * r * r)
    assert (sim.c_vel[0, 0] - v0) / t == pytest.approx(expected, rel=0.01)
    # rolling, not sliding: contact point at rest
    assert sim.c_angvel[0, 1] * r == pytest.approx(sim.c_vel[0, 0], rel=1e-3)


def test_rolling_history_survives_rebuilds_and_checkpoints(tmp_path):
    a, _, _ = _rolling_sphere(0.1, v=0.2)
    b, _, _ = _rolling_sphere(0.1, v=0.2)
    a.run(6000)
    b.run(3000)
    assert b.n_rebuilds > 1
    b.save(tmp_path / "roll.npz")
    b = Simulation.load(tmp_path / "roll.npz")
    assert b.rolling_friction == 0.1 and np.any(b.pw_roll != 0)
    b.run(3000)
    np.testing.assert_array_equal(a.c_pos, b.c_pos)
    np.testing.assert_array_equal(a.c_angmom, b.c_angmom)


# ----- hertz_contact -------------------------------------------------------------------------
def _hertz_E(Gm, nu=0.25):
    return 2 * Gm * (1 + nu) / (2 * (1 - nu * nu))


def test_hertz_sphere_resting_on_the_floor():
    Gm, r = 1e8, 0.005
    tpl = sphere_template(r)
    E = _hertz_E(Gm)
    delta = (3 * tpl.mass * G / (4 * E * np.sqrt(r))) ** (2 / 3)
    sim = single(tpl, (0.1, 0.1, r - 0.9 * delta), box_walls([0.2, 0.2, 0.1])[:1], damping=0.7)
    sim.set_effects(hertz_shear_modulus=Gm)
    sim.set_time_step(0.3 * sim.dt_critical)
    sim.run(20000)
    assert r - sim.c_pos[0, 2] == pytest.approx(delta, rel=0.02)
    assert sim.wall_force("bottom")[2] == pytest.approx(-tpl.mass * G, rel=1e-3)


def test_hertz_head_on_collision_duration():
    Gm, r, v = 1e8, 0.005, 0.5
    tpl = sphere_template(r)
    sim = Simulation([tpl], [0, 0], [[0, 0, 0], [2 * r + 1e-4, 0, 0]], [[1, 0, 0, 0]] * 2, [],
                     velocities=[[v / 2, 0, 0], [-v / 2, 0, 0]], gravity=(0, 0, 0), damping=0.0)
    sim.set_effects(hertz_shear_modulus=Gm)
    sim.set_time_step(5e-7)
    steps_in_contact = 0
    for _ in range(3000):
        sim.run(1)
        steps_in_contact += sim.n_contacts > 0
    E, m_eff, r_eff = _hertz_E(Gm), tpl.mass / 2, r / 2
    expected = 2.87 * (m_eff ** 2 / (r_eff * E ** 2 * v)) ** 0.2
    assert steps_in_contact * sim.dt == pytest.approx(expected, rel=0.02)
    # elastic: the spheres leave with their speeds exchanged
    assert sim.c_vel[0, 0] == pytest.approx(-v / 2, rel=1e-3)


# ----- effects while the bed is laid --------------------------------------------------------------
def test_laying_effects_act_while_the_bed_is_laid_and_key_its_bed():
    """laying_effects: rolling resistance acts during rainfall and settling and loosens the bed;
    without the switch the bed is laid as without the effect. Bed keys follow."""
    from dataclasses import replace

    from dem.config import apply_overrides, preset
    from dem.discovery import TINY_SCENE
    from dem.procedure import CompressionTest
    from dem.studies import bed_key
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["layer_thickness=0.03"]).check()
    rolling = {"rolling_resistance": 1.0}

    def porosity(c):
        t = CompressionTest(c)
        t.build_bed()
        return t.porosity

    plain = porosity(cfg)
    assert porosity(replace(cfg, effects=rolling)) == plain  # laid without the effect: the same bed
    laid = replace(cfg, effects=rolling, laying_effects=True).check()
    assert porosity(laid) > plain + 0.04  # 0.418 -> 0.498 on this bed
    assert bed_key(replace(cfg, effects=rolling)) == bed_key(cfg)
    assert bed_key(laid) != bed_key(cfg)
    # the machine's stiffness only changes the record, never the bed
    machine = replace(laid, effects={**rolling, "rig_compliance": 1e5})
    assert bed_key(machine) == bed_key(laid)
    assert bed_key(replace(cfg, laying_effects=True)) == bed_key(cfg)  # nothing to lay with: the same bed


def _poured_tiny_configs():
    from dataclasses import replace

    from dem.config import apply_overrides, preset
    from dem.discovery import TINY_SCENE
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + ["layer_thickness=0.03", "rain_friction=0.2",
                                                              "laying_effects=true"]).check()
    return cfg, replace(cfg, rain_damping=0.05).check()


def _laid(c):
    from dem.procedure import CompressionTest
    t = CompressionTest(c)
    t.start_build()
    assert t.sim.damping == (0.05 if c.rain_damping >= 0 else 0.7)
    t.build_bed()
    return t


def test_rain_damping_is_the_laying_damping_and_the_press_is_damped_as_any_other():
    """rain_damping: the local damping while the bed is laid, the press back on damping; it keys
    the bed and the run."""
    from dataclasses import replace

    from dem.discovery import run_name
    from dem.errors import InputError
    from dem.studies import bed_key
    cfg, low = _poured_tiny_configs()
    plain = _laid(low)
    plain.start_press()
    assert plain.sim.damping == 0.7
    assert bed_key(low) != bed_key(cfg) and bed_key(replace(cfg, rain_damping=-1.0)) == bed_key(cfg)
    assert run_name(low) != run_name(cfg)
    with pytest.raises(InputError, match="rain_damping"):
        replace(cfg, rain_damping=1.0).check()


@pytest.mark.slow  # two laid beds, about 90 s on 2 cores: benchmarks/slow_tests.sh
@pytest.mark.xfail(strict=False, reason=(
    "placed pebbles land at 0.063 m/s, so dashpots laid with the bed have little impact energy to take: "
    "on this packing 0.449 without them against 0.464 with beta 0.9, short of the 0.02 the free-fall "
    "rainfall's beds gave, and a difference not yet judged against the packing noise"))
def test_dashpots_laid_with_a_lightly_damped_bed_loosen_it():
    from dataclasses import replace
    _, low = _poured_tiny_configs()
    plain = _laid(low)
    dashpots = _laid(replace(low, effects={"viscous_damping": 0.9}))
    assert dashpots.porosity > plain.porosity + 0.02, (plain.porosity, dashpots.porosity)
