"""Engine checks against analytic results and hand-computed cases; every test asserts numbers."""
import numba
import numpy as np
import pytest

from dem import InputError, Material, Simulation, SimulationError, box_walls, plate_wall
from dem import kernels as K
from dem_helpers import asymmetric_template, single, sphere_template, triangle_template

G = 9.81


def test_free_fall_matches_half_g_t_squared():
    sim = single(sphere_template(), (0.0, 0.0, 1.0), damping=0.0)
    n = 2000
    sim.run(n)
    t = n * sim.dt
    # leapfrog from v(-dt/2) = 0: z = z0 - g t^2/2 - g t dt/2 exactly
    assert sim.c_pos[0, 2] == pytest.approx(1.0 - 0.5 * G * t * t - 0.5 * G * t * sim.dt, rel=1e-12)
    assert sim.c_vel[0, 2] == pytest.approx(-G * t, rel=1e-12)
    assert sim.time == pytest.approx(t)


def test_resting_sphere_overlap_is_mg_over_series_k():
    kn = 4.8e6
    tpl = sphere_template(0.005)
    sim = single(tpl, (0.1, 0.1, 0.005), box_walls([0.2, 0.2, 0.1]),
                 materials=[Material(kn=kn, ks=kn / 2, friction=0.4)], damping=0.7)
    sim.run(20000)
    k_series = kn / 2  # ball and wall of the same material
    overlap = 0.005 - sim.c_pos[0, 2]
    assert overlap == pytest.approx(tpl.mass * G / k_series, rel=1e-4)
    assert sim.wall_force("bottom")[2] == pytest.approx(-tpl.mass * G, rel=1e-4)
    assert abs(sim.c_vel[0, 2]) < 1e-8


def test_head_on_collision_conserves_momentum_and_energy():
    tpl = sphere_template(0.005)
    sim = Simulation([tpl], [0, 0], [[0, 0, 0], [0.0105, 0, 0]], [[1, 0, 0, 0]] * 2, [],
                     velocities=[[0.5, 0, 0], [-0.2, 0, 0]], gravity=(0, 0, 0), damping=0.0,
                     dt_safety=0.03)  # ~70 steps per contact: leapfrog's onset error below 1e-6
    m = tpl.mass
    p0 = m * (0.5 - 0.2)
    e0 = 0.5 * m * (0.5 ** 2 + 0.2 ** 2)
    sim.run(40000)
    assert sim.n_contacts == 0  # separated again
    assert m * sim.c_vel[:, 0].sum() == pytest.approx(p0, rel=1e-12)
    assert sim.kinetic_energy() == pytest.approx(e0, rel=1e-5)
    # equal masses exchange velocities in an elastic collision
    assert sim.c_vel[0, 0] == pytest.approx(-0.2, abs=1e-5)
    assert sim.c_vel[1, 0] == pytest.approx(0.5, abs=1e-5)


def _incline(theta_deg, mu=0.4, steps=20000):
    th = np.radians(theta_deg)
    tpl = triangle_template()
    g = (G * np.sin(th), 0.0, -G * np.cos(th))  # the floor tilted by theta, as tilted gravity
    floor = box_walls([10.0, 1.0, 0.1])[:1]
    kn = 4.8e6
    rest = tpl.mass * G * np.cos(th) / (3 * kn / 2)  # static overlap of each of the 3 spheres
    sim = single(tpl, (5.0, 0.5, 0.004 - rest), floor, materials=[Material(kn, kn / 2, mu)],
                 gravity=g, damping=0.7)
    sim.run(5000)  # settle the contact with damping, then measure without
    sim.damping = 0.0
    x0, v0, t0 = sim.c_pos[0, 0], sim.c_vel[0, 0], sim.time
    sim.run(steps)
    assert sim.n_contacts == 3
    return sim, x0, v0, sim.time - t0


def test_clump_on_incline_sticks_below_friction_angle():
    sim, x0, v0, t = _incline(18.0)  # tan 18 deg = 0.325 < 0.4
    assert abs(sim.c_pos[0, 0] - x0) < 2e-6  # only elastic creep of the shear springs
    assert abs(sim.c_vel[0, 0]) < 1e-3


def test_clump_on_incline_slides_above_friction_angle():
    th = 30.0
    sim, x0, v0, t = _incline(th)
    a = G * (np.sin(np.radians(th)) - 0.4 * np.cos(np.radians(th)))
    measured = (sim.c_vel[0, 0] - v0) / t
    assert measured == pytest.approx(a, rel=2e-3)
    # the shear force never exceeds mu * Fn at any contact
    s, w, f, _ = sim.active_wall_contacts()
    n = sim.w_normal[w]
    fn = np.einsum("ij,ij->i", f, n)
    ft = np.linalg.norm(f - fn[:, None] * n, axis=1)
    assert len(fn) == 3
    assert np.all(ft <= 0.4 * fn * (1 + 1e-12))
    assert ft.sum() == pytest.approx(0.4 * fn.sum(), rel=1e-9)


def test_torque_free_asymmetric_clump_conserves_and_flips():
    tpl = asymmetric_template()
    I = tpl.inertia
    assert I[0] < I[1] < I[2]
    w_body = np.array([0.05, 20.0, 0.05])  # spin about the intermediate axis, slightly perturbed
    # no contacts here: a soft material only raises the critical step
    sim = single(tpl, (0, 0, 0), gravity=(0, 0, 0), damping=0.0, angular_velocities=[w_body],
                 materials=[Material(1.0, 1.0, 0.4)])
    sim.set_time_step(2e-5)
    L0 = sim.angular_momentum().copy()
    E0 = sim.kinetic_energy()
    signs = []
    for _ in range(200):
        sim.run(1000)
        R = K_matrix(sim.c_quat[0])
        wb = R.T @ sim.c_angvel[0]
        signs.append(np.sign(wb[1]))
    assert np.allclose(sim.angular_momentum(), L0, rtol=0, atol=1e-9 * np.linalg.norm(L0))
    assert sim.kinetic_energy() == pytest.approx(E0, rel=1e-9)
    flips = np.count_nonzero(np.diff(signs))
    assert flips >= 2  # the intermediate axis turns over and back (Dzhanibekov effect)


def K_matrix(q):
    from dem.engine import matrix_from_quat
    return matrix_from_quat(q)


def test_local_damping_matches_eq15_by_hand():
    assert K.local_damping(-2.0, 0.5, 0.7) == pytest.approx(-1.4)
    assert K.local_damping(-2.0, -0.5, 0.7) == pytest.approx(1.4)
    assert K.local_damping(3.0, 0.0, 0.7) == 0.0
    # one integration step with known forces and torques on a sphere (I isotropic)
    m, I, dt, a = 2.0, 0.1, 1e-3, 0.7
    c_pos, c_vel = np.zeros((1, 3)), np.array([[1.0, -1.0, 0.0]])
    c_quat = np.array([[1.0, 0, 0, 0]])
    c_angmom = np.array([[0.0, 0.0, 0.5 * I]])  # omega_z = 0.5 rad/s
    c_angvel = c_angmom / I
    force = np.array([[-4.0, -4.0, 6.0]])
    torque = np.array([[0.0, 0.0, -0.2]])
    K.integrate(c_pos, c_quat, c_vel, c_angmom, c_angvel, np.array([m]), np.full((1, 3), I), force,
                torque, np.zeros(1, np.bool_), np.zeros(3), a, True, dt, np.zeros(1))
    # x: moving +, force -4: damping -0.7*4*sign(+) = -2.8 -> total -6.8
    # y: moving -, force -4: damping +2.8 -> total -1.2 ; z: v(t) = 0.5*dt*3 > 0 -> total 6 - 4.2
    assert c_vel[0] == pytest.approx([1.0 - dt * 6.8 / m, -1.0 - dt * 1.2 / m, dt * 1.8 / m], rel=1e-12)
    assert c_angmom[0, 2] == pytest.approx(0.5 * I + dt * (-0.2 - 0.7 * 0.2), rel=1e-12)


def test_damping_of_gravity_is_a_switch():
    for damp_g, factor in ((True, 0.3), (False, 1.0)):
        sim = single(sphere_template(), (0, 0, 1.0), damping=0.7, damp_gravity=damp_g)
        sim.run(1000)
        assert sim.c_vel[0, 2] == pytest.approx(-G * factor * sim.time, rel=1e-9)


def test_plate_edge_pushes_along_the_edge_normal():
    plate = plate_wall((0.0, 0.0, 0.0), (0.1, 0.1))  # faces down, edges at x, y = +-0.05
    r = 0.005
    # sphere below and outside the x = +0.05 edge, 45 degrees off it
    c = np.array([0.05 + 0.003, 0.0, -0.003])
    sim = single(sphere_template(r), c, [plate], gravity=(0, 0, 0), damping=0.0)
    sim.run(1)
    f = sim.c_force[0]
    d = np.linalg.norm([0.003, 0.003])
    assert np.linalg.norm(f) == pytest.approx(sim.kn_tab[0, 0] * (r - d), rel=1e-12)
    assert f / np.linalg.norm(f) == pytest.approx([np.sqrt(0.5), 0, -np.sqrt(0.5)], abs=1e-12)
    assert sim.wall_force("plate") == pytest.approx(-f, rel=1e-12)
    # a sphere beyond the plate's reach gets no force
    sim2 = single(sphere_template(r), (0.06, 0, -0.001), [plate], gravity=(0, 0, 0), damping=0.0)
    sim2.run(1)
    assert np.all(sim2.c_force == 0)


def test_unstable_time_step_is_refused():
    sim = single(sphere_template(), (0, 0, 0.1), box_walls([0.2, 0.2, 0.1]))
    with pytest.raises(InputError, match="critical"):
        sim.set_time_step(1.01 * sim.dt_critical)


def test_blow_up_stops_with_a_named_cause():
    tpl = sphere_template(0.005)
    # deep initial overlap with a stiff wall: the sphere is shot out far above the speed limit
    sim = single(tpl, (0.1, 0.1, 0.0005), box_walls([0.2, 0.2, 0.1]), damping=0.0, speed_limit=5.0)
    with pytest.raises(SimulationError, match="overlap"):
        sim.run(1000)


def _spinning_pair(spin_i, spin_j):
    """Two spheres (r 5 mm) overlapping by 0.1 mm along x, held in place (fixed clumps keep their
    prescribed spins), with a shear spring of 10 N along y set on their contact."""
    r = 0.005
    sim = Simulation([sphere_template(r)], [0, 0], [[0.0, 0.0, 0.0], [2 * r - 1e-4, 0.0, 0.0]],
                     [[1, 0, 0, 0]] * 2, [], gravity=(0, 0, 0), damping=0.0,
                     materials=[Material(kn=4.8e6, ks=2.4e6, friction=0.5)])
    sim.run(1)
    k = int(np.flatnonzero(sim.pp_on)[0])
    sim.pp_shear[k] = (0.0, 10.0, 0.0)
    sim.c_fixed[:] = True
    sim.c_angvel[0] = spin_i
    sim.c_angvel[1] = spin_j
    return sim, k


def test_shear_spring_turns_with_a_pair_spinning_together_about_the_normal():
    # both spin at 200 rad/s about the normal (x): no slip at the contact point, so in the frame that
    # turns with them the shear force stays fixed; in the world it turns by 200 t about x, exactly
    spin = 200.0
    sim, k = _spinning_pair((spin, 0, 0), (spin, 0, 0))
    n = 2000
    sim.run(n)
    angle = spin * n * sim.dt
    assert 0.5 < angle < 3.0  # far enough to tell a turned spring from a fixed one
    np.testing.assert_allclose(sim.pp_shear[k], [0.0, 10.0 * np.cos(angle), 10.0 * np.sin(angle)],
                               rtol=0, atol=1e-9)
    # the normal force is kn_series x overlap throughout (the held spheres do not move)
    overlap = 2 * sim.s_rad[0] - np.linalg.norm(sim.s_pos[1] - sim.s_pos[0])
    assert -sim.pp_force[k, 0] == pytest.approx(2.4e6 * overlap, rel=1e-9)


def test_opposite_spins_about_the_normal_leave_the_shear_spring_where_it_is():
    # half the summed spin is zero: a point contact carries no twisting moment, nothing turns
    sim, k = _spinning_pair((30.0, 0, 0), (-30.0, 0, 0))
    sim.run(2000)
    np.testing.assert_allclose(sim.pp_shear[k], [0.0, 10.0, 0.0], rtol=0, atol=1e-12)


def test_plate_side_face_pushes_a_sphere_beside_it_outwards():
    # the plate is a 10 mm slab: lower face at z = 0, reaching up to z = 0.01, edges at x, y = +-0.05
    r, gap = 0.005, 0.004
    for thickness, expect in ((0.01, True), (0.0, False)):
        plate = plate_wall((0.0, 0.0, 0.0), (0.1, 0.1), thickness=thickness)
        sim = single(sphere_template(r), (0.05 + gap, 0.0, 0.005), [plate], gravity=(0, 0, 0), damping=0.0)
        sim.run(1)
        f = sim.c_force[0]
        if expect:
            assert f == pytest.approx([sim.kn_tab[0, 0] * (r - gap), 0.0, 0.0], rel=1e-12, abs=1e-12)
            assert sim.wall_force("plate") == pytest.approx(-f, rel=1e-12)
        else:  # the lower face alone cannot reach a sphere above its plane
            assert np.all(f == 0)
    # over the slab's back face the sphere is pushed up
    plate = plate_wall((0.0, 0.0, 0.0), (0.1, 0.1), thickness=0.01)
    sim = single(sphere_template(r), (0.0, 0.0, 0.01 + gap), [plate], gravity=(0, 0, 0), damping=0.0)
    sim.run(1)
    assert sim.c_force[0] == pytest.approx([0.0, 0.0, sim.kn_tab[0, 0] * (r - gap)], rel=1e-12, abs=1e-12)


def test_a_sphere_jammed_at_the_plate_edge_slips_round_it_without_a_jump_and_stays_outside():
    # A frictionless sphere on the floor, under the plate's edge, next to a side wall closer than its
    # diameter: the descending plate pushes it into the wall and slides down its side. From its peak
    # on, the plate's vertical force must fall smoothly as the contact turns round the edge (no
    # step-to-step drop above 2 % of the peak: the normal turns by well under a degree per step), and the
    # side face must hold the sphere outside the plate with the wall's force (a released sphere
    # would be pushed into the plate by the wall, as the lower face alone lets happen).
    r = 0.005
    edge, wall_x = 0.05, 0.05 + 2 * r - 2e-4
    walls = box_walls([wall_x, 0.2, 0.1])
    for w in walls:
        w.center[1] -= 0.1
    walls = [w for w in walls if w.name in ("bottom", "x_max")]
    plate = plate_wall((0.0, 0.0, 2 * r - 1e-4), (2 * edge, 0.1), thickness=0.01)
    sim = single(sphere_template(r), (edge + 0.3 * r, 0.0, r), walls + [plate],
                 materials=[Material(kn=4.8e6, ks=2.4e6, friction=0.0)], damping=0.3)
    sim.set_wall_velocity("plate", (0.0, 0.0, -0.05))
    fz = []
    while sim.w_center[2, 2] > 0.5 * r:
        sim.run(1)
        fz.append(sim.wall_force("plate")[2])
    fz = np.abs(np.array(fz))
    assert fz.max() > 1.0  # the edge did press the sphere
    after_peak = fz[int(fz.argmax()):]
    assert np.abs(np.diff(after_peak)).max() < 0.02 * fz.max()
    assert fz[-1] < 1e-3 * fz.max()  # beside the plate, the plate's force is horizontal
    assert edge < sim.c_pos[0, 0] < wall_x
    side = sim.wall_force("plate")[0]
    assert side < -10.0  # the sphere pushes the plate's side towards -x
    assert side == pytest.approx(-sim.wall_force("x_max")[0], rel=1e-6)
