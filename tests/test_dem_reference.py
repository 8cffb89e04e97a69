"""The fast kernels against a slow O(N^2) reference; thread-count independence; checkpoints."""
import numba
import numpy as np
import pytest

from dem import Material, Simulation, box_walls, plate_wall
from shapes import ClumpTemplate


def random_scene(seed=3, n=40, box=(0.06, 0.05, 0.05)):
    rng = np.random.default_rng(seed)
    templates = []
    for k in range(5):
        m = rng.integers(1, 5)
        c = rng.normal(scale=0.003, size=(m, 3))
        templates.append(ClumpTemplate.from_spheres(c, rng.uniform(0.002, 0.004, m), 2777.0,
                                                    cells_on_short_side=20))
    tid = rng.integers(0, 5, n)
    pos = rng.uniform([0.0, 0.0, 0.0], box, size=(n, 3))
    q = rng.normal(size=(n, 4))
    vel = rng.normal(scale=0.3, size=(n, 3))
    angvel = rng.normal(scale=20.0, size=(n, 3))
    walls = box_walls(box) + [plate_wall((box[0] / 2, box[1] / 2, box[2] * 0.8), (0.03, 0.03))]
    mats = [Material(4.8e6, 2.4e6, 0.4), Material(9e6, 3e6, 0.3)]
    for w in walls[3:]:
        w.material = 1
    return templates, tid, pos, q, vel, angvel, walls, mats


def reference_loads(sim):
    """Force and torque per clump from a plain double loop over every sphere pair and wall."""
    N = sim.n_clumps
    F, T = np.zeros((N, 3)), np.zeros((N, 3))

    def law(n, overlap, vrel, kn, ks, mu):
        # fresh contacts: no shear history to turn, so the twist has nothing to act on here
        vt = vrel - (vrel @ n) * n
        fs = ks * vt * sim.dt
        cap = mu * kn * overlap
        if np.linalg.norm(fs) > cap:
            fs *= cap / np.linalg.norm(fs)
        return fs - kn * overlap * n

    def point_vel(c, p):
        return sim.c_vel[c] + np.cross(sim.c_angvel[c], p - sim.c_pos[c])

    S = sim.n_spheres
    for i in range(S):
        ci = sim.s_owner[i]
        for j in range(i + 1, S):
            cj = sim.s_owner[j]
            if ci == cj:
                continue
            d = sim.s_pos[j] - sim.s_pos[i]
            dist = np.linalg.norm(d)
            ov = sim.s_rad[i] + sim.s_rad[j] - dist
            if ov <= 0:
                continue
            n = d / dist
            p = sim.s_pos[i] + (sim.s_rad[i] - ov / 2) * n
            mi, mj = sim.s_mat[i], sim.s_mat[j]
            f = law(n, ov, point_vel(cj, p) - point_vel(ci, p), sim.kn_tab[mi, mj], sim.ks_tab[mi, mj],
                    sim.mu_tab[mi, mj])
            F[ci] += f
            F[cj] -= f
            T[ci] += np.cross(p - sim.c_pos[ci], f)
            T[cj] -= np.cross(p - sim.c_pos[cj], f)
        for w in range(len(sim.w_center)):
            rel = sim.s_pos[i] - sim.w_center[w]
            a = rel @ sim.w_normal[w]
            su, sv = rel @ sim.w_u[w], rel @ sim.w_v[w]
            hu, hv, thick = sim.w_half[w]
            if abs(su) <= hu and abs(sv) <= hv:
                if thick > 0 and a < -thick / 2:   # over a slab's back face
                    dist, n = -thick - a, sim.w_normal[w]
                else:
                    dist, n = a, -sim.w_normal[w]
                if dist <= -sim.s_rad[i]:
                    continue
            else:
                if a <= 0 and thick == 0:
                    continue
                x3 = (sim.w_center[w] + np.clip(su, -hu, hu) * sim.w_u[w] + np.clip(sv, -hv, hv) * sim.w_v[w]
                      + np.clip(a, -thick, 0.0) * sim.w_normal[w])
                d = sim.s_pos[i] - x3
                dist = np.linalg.norm(d)
                n = -d / dist
            ov = sim.s_rad[i] - dist
            if ov <= 0:
                continue
            p = sim.s_pos[i] + (sim.s_rad[i] - ov / 2) * n
            mi, mw = sim.s_mat[i], sim.w_mat[w]
            f = law(n, ov, sim.w_vel[w] - point_vel(ci, p), sim.kn_tab[mi, mw], sim.ks_tab[mi, mw],
                    sim.mu_tab[mi, mw])
            F[ci] += f
            T[ci] += np.cross(p - sim.c_pos[ci], f)
    return F, T


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fast_contact_kernel_matches_slow_reference(seed):
    templates, tid, pos, q, vel, angvel, walls, mats = random_scene(seed)
    sim = Simulation(templates, tid, pos, q, walls, materials=mats, velocities=vel,
                     angular_velocities=angvel, clump_material=np.arange(len(tid)) % 2,
                     gravity=(0, 0, 0), speed_limit=1e9)
    walls_vel = np.array([0.0, 0.0, -0.05])
    sim.set_wall_velocity("plate", walls_vel)
    F_ref, T_ref = reference_loads(sim)
    assert np.count_nonzero(np.any(F_ref != 0, axis=1)) > len(tid) // 2  # a contact-rich scene
    sim.run(1)
    scale = np.abs(F_ref).max()
    np.testing.assert_allclose(sim.c_force, F_ref, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(sim.c_torque, T_ref, rtol=0, atol=1e-10 * scale * 0.01)


@pytest.mark.parametrize("seed", [1, 2])
def test_neighbour_lists_match_brute_force(seed):
    """The two-level search (clump bounding spheres, then spheres) finds exactly the sphere pairs
    of different clumps with a gap below the skin, each sphere's partners ascending."""
    templates, tid, pos, q, vel, angvel, walls, mats = random_scene(seed, n=80)
    # an elongated clump too: bounding spheres much larger than its spheres
    templates.append(ClumpTemplate.from_spheres(np.column_stack([np.linspace(-0.012, 0.012, 7),
                                                                 np.zeros(7), np.zeros(7)]),
                                                np.full(7, 0.002), 2777.0, cells_on_short_side=12))
    tid[::7] = len(templates) - 1
    for skin in (1e-4, 2e-3, 8e-3):
        sim = Simulation(templates, tid, pos, q, walls, materials=mats, skin=skin)
        d = np.linalg.norm(sim.s_pos[:, None, :] - sim.s_pos[None, :, :], axis=2)
        reach = sim.s_rad[:, None] + sim.s_rad[None, :] + skin
        close = (d < reach) & (sim.s_owner[:, None] != sim.s_owner[None, :])
        close &= np.arange(sim.n_spheres)[:, None] < np.arange(sim.n_spheres)[None, :]
        i, j = np.nonzero(close)  # row-major: by i, then ascending j
        assert len(i) > 50
        np.testing.assert_array_equal(np.diff(sim.pp_start), np.bincount(i, minlength=sim.n_spheres))
        np.testing.assert_array_equal(sim.pp_j, j)


def _settle_scene(threads, steps=100000):
    templates, tid, pos, q, vel, angvel, walls, mats = random_scene(7, n=60, box=(0.08, 0.06, 0.2))
    k = np.arange(len(tid))  # a loose lattice, 20 mm apart, that falls into a heap
    pos = np.column_stack([0.01 + 0.02 * (k % 4), 0.01 + 0.02 * ((k // 4) % 3), 0.012 + 0.022 * (k // 12)])
    numba.set_num_threads(threads)
    try:
        sim = Simulation(templates, tid, pos, q, walls[:5], materials=mats, damp_gravity=False)
        sim.run(steps)
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return sim


def test_one_and_two_threads_agree():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("this machine offers one thread only")
    a = _settle_scene(1)
    b = _settle_scene(2)
    assert a.n_contacts > 20
    # each output row is written by one iteration in a fixed order: bitwise equal
    np.testing.assert_array_equal(a.c_pos, b.c_pos)
    np.testing.assert_array_equal(a.c_angmom, b.c_angmom)
    np.testing.assert_array_equal(a.w_force, b.w_force)


def test_checkpoint_restart_matches_uninterrupted_run(tmp_path):
    full = _settle_scene(2, steps=120000)
    half = _settle_scene(2, steps=60000)
    path = tmp_path / "state.npz"
    half.save(path)
    again = Simulation.load(path)
    assert again.time == pytest.approx(half.time) and again.steps == 60000
    # a loaded state knows its contacts before it is stepped (counts, forces for force chains)
    assert again.n_contacts == half.n_contacts > 5
    for name in ("active_contacts", "active_wall_contacts"):
        a, b = getattr(again, name)(), getattr(half, name)()
        order_a, order_b = np.lexsort((a[1], a[0])), np.lexsort((b[1], b[0]))
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x[order_a], y[order_b])
    again.run(60000)
    np.testing.assert_array_equal(again.c_pos, full.c_pos)
    np.testing.assert_array_equal(again.c_vel, full.c_vel)
    np.testing.assert_array_equal(again.c_quat, full.c_quat)
    np.testing.assert_array_equal(again.w_force, full.w_force)
    assert again.n_contacts == full.n_contacts > 20


def test_shear_history_survives_rebuilds_and_removal():
    sim = _settle_scene(2)
    i, j, f, _ = sim.active_contacts()
    shear_before = {(a, b): s for a, b, s in zip(i, j, sim.pp_shear[np.any(sim.pp_force != 0, axis=1)])}
    assert any(np.linalg.norm(s) > 0 for s in shear_before.values())
    sim.rebuild()
    sim.skin *= 2
    sim.rebuild()
    kept = {}
    for a in range(sim.n_spheres):
        for k in range(sim.pp_start[a], sim.pp_start[a + 1]):
            kept[(a, sim.pp_j[k])] = sim.pp_shear[k]
    for key, s in shear_before.items():
        np.testing.assert_array_equal(kept[key], s)
    # removing the top clump renumbers spheres but keeps everyone else's history
    top = np.argmax(sim.c_pos[:, 2])
    mask = np.zeros(sim.n_clumps, bool)
    mask[top] = True
    old_owner = sim.s_owner.copy()
    sim.remove_clumps(mask)
    new_index = np.cumsum(old_owner != top) - 1
    for (a, b), s in shear_before.items():
        if old_owner[a] != top and old_owner[b] != top:
            na, nb = new_index[a], new_index[b]
            seg = range(sim.pp_start[na], sim.pp_start[na + 1])
            k = [k for k in seg if sim.pp_j[k] == nb][0]
            np.testing.assert_array_equal(sim.pp_shear[k], s)


def test_the_on_flags_mark_exactly_the_pairs_in_contact_as_contacts_come_and_go():
    """The contact kernels read no row of a pair flagged off: after every chunk of steps (rebuilds
    between), the pairs flagged on are the last step's contacts (a rebuild zeroes their forces and
    keeps their shear), and an off pair's rows are zero."""
    templates, tid, pos, q, vel, angvel, walls, mats = random_scene(4, n=60)
    sim = Simulation(templates, tid, pos, q, walls, materials=mats, velocities=vel,
                     angular_velocities=angvel, speed_limit=1e9)
    sim.set_effects(rolling_friction=0.2)
    seen_on = seen_off = 0
    rebuilds = sim.n_rebuilds
    for _ in range(10):
        sim.run(40)
        for on, rows in ((sim.pp_on, (sim.pp_shear, sim.pp_force, sim.pp_roll)),
                         (sim.pw_on, (sim.pw_shear, sim.pw_force, sim.pw_roll))):
            np.testing.assert_array_equal(on.astype(bool), np.any(np.hstack(rows) != 0, axis=1))
            for r in rows:
                assert not r[on == 0].any()
        assert int(sim.pp_on.sum() + sim.pw_on.sum()) == sim.n_contacts
        seen_on += int(sim.pp_on.sum())
        seen_off += int((sim.pp_on == 0).sum())
    assert seen_on > 50 and seen_off > 50 and sim.n_rebuilds > rebuilds
