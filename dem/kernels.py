"""Numba kernels of the DEM step. Pure, allocation-free, ``nogil``; each writes only its own rows.

Conventions: clump arrays are indexed by clump c, sphere arrays by sphere i; sphere-sphere candidate
pairs form a CSR list by the lower sphere index (``pp_start``, ``pp_j``); sphere-wall candidates form
a CSR list by sphere (``pw_start``, ``pw_w``); each clump's entries in both lists, signed, form a CSR
list by clump (``ce_start``, ``ce``, see neighbors.clump_entries). Forces stored per pair act on the lower sphere (on the sphere for walls).
Quaternions are (w, x, y, z), body to world.
"""
import numba as nb
import numpy as np
from numba import prange

JIT = dict(nogil=True, cache=True, fastmath=False)


@nb.njit(inline="always", **JIT)
def quat_rotate(q0, q1, q2, q3, vx, vy, vz):
    """Rotate (vx, vy, vz) by unit quaternion q (body to world)."""
    tx = 2.0 * (q2 * vz - q3 * vy)
    ty = 2.0 * (q3 * vx - q1 * vz)
    tz = 2.0 * (q1 * vy - q2 * vx)
    return (vx + q0 * tx + q2 * tz - q3 * ty,
            vy + q0 * ty + q3 * tx - q1 * tz,
            vz + q0 * tz + q1 * ty - q2 * tx)


@nb.njit(inline="always", **JIT)
def quat_rotate_inv(q0, q1, q2, q3, vx, vy, vz):
    """Rotate (vx, vy, vz) by the conjugate of q (world to body)."""
    return quat_rotate(q0, -q1, -q2, -q3, vx, vy, vz)


@nb.njit(inline="always", **JIT)
def quat_derivative(q0, q1, q2, q3, wx, wy, wz):
    """dq/dt = q (x) (0, w_body) / 2."""
    return (0.5 * (-q1 * wx - q2 * wy - q3 * wz),
            0.5 * (q0 * wx + q2 * wz - q3 * wy),
            0.5 * (q0 * wy + q3 * wx - q1 * wz),
            0.5 * (q0 * wz + q1 * wy - q2 * wx))


@nb.njit(inline="always", **JIT)
def _into_tangent_plane(x, y, z, nx, ny, nz):
    """A contact's history vector turned into the plane normal to n, its magnitude kept."""
    old2 = x * x + y * y + z * z
    dot = x * nx + y * ny + z * nz
    x -= dot * nx
    y -= dot * ny
    z -= dot * nz
    new2 = x * x + y * y + z * z
    if new2 > 0.0:
        scale = np.sqrt(old2 / new2)
        x *= scale
        y *= scale
        z *= scale
    return x, y, z


@nb.njit(inline="always", **JIT)
def _turned_about_normal(x, y, z, nx, ny, nz, angle):
    """A vector in the plane normal to n turned by angle [rad] about n (right-handed), exactly: the
    shear spring follows the pair's spin about the normal (YADE's ScGeom::rotate, PFC)."""
    if angle == 0.0:
        return x, y, z
    if abs(angle) < 0.05:
        # a step's twist is tiny: the series to 5th order is exact to rounding and cheaper
        a2 = angle * angle
        c = 1.0 - a2 * (0.5 - a2 / 24.0)
        s = angle * (1.0 - a2 * (1.0 / 6.0 - a2 / 120.0))
    else:
        c = np.cos(angle)
        s = np.sin(angle)
    cx = ny * z - nz * y
    cy = nz * x - nx * z
    cz = nx * y - ny * x
    return c * x + s * cx, c * y + s * cy, c * z + s * cz


@nb.njit(inline="always", **JIT)
def _twist(c_angvel, ci, cj, nx, ny, nz, dt):
    """A contact's rotation about its normal n in one step [rad]: dt (w_ci + w_cj) . n / 2, with
    cj = -1 for a wall (which does not spin)."""
    wx, wy, wz = c_angvel[ci, 0], c_angvel[ci, 1], c_angvel[ci, 2]
    if cj >= 0:
        wx += c_angvel[cj, 0]
        wy += c_angvel[cj, 1]
        wz += c_angvel[cj, 2]
    return 0.5 * dt * (wx * nx + wy * ny + wz * nz)


@nb.njit(inline="always", **JIT)
def _capped(x, y, z, cap):
    """(x, y, z) scaled down to magnitude cap when longer; returns (x, y, z, was_capped)."""
    mag2 = x * x + y * y + z * z
    if mag2 > cap * cap:
        scale = cap / np.sqrt(mag2)
        return x * scale, y * scale, z * scale, True
    return x, y, z, False


@nb.njit(inline="always", **JIT)
def _contact_law(nx, ny, nz, overlap, vrx, vry, vrz, twist, s, shear, out, kn, ks, mu, dt):
    """Linear spring + incremental shear spring with Coulomb cap, for one contact.

    n: unit normal from the sphere to the other element; overlap > 0 [m]; vr: velocity of the other
    element relative to the sphere at the contact point [m/s]; twist: the pair's rotation about n in
    this step, dt (w_sphere + w_other) . n / 2 [rad]; shear[s]: shear force on the sphere, updated in
    place [N]; out[s]: total force on the sphere [N].
    """
    fx, fy, fz = _into_tangent_plane(shear[s, 0], shear[s, 1], shear[s, 2], nx, ny, nz)
    fx, fy, fz = _turned_about_normal(fx, fy, fz, nx, ny, nz, twist)
    vn = vrx * nx + vry * ny + vrz * nz
    fx += ks * (vrx - vn * nx) * dt
    fy += ks * (vry - vn * ny) * dt
    fz += ks * (vrz - vn * nz) * dt
    fn = kn * overlap
    cap = mu * fn
    fx, fy, fz, _ = _capped(fx, fy, fz, cap)
    shear[s, 0] = fx
    shear[s, 1] = fy
    shear[s, 2] = fz
    out[s, 0] = fx - fn * nx
    out[s, 1] = fy - fn * ny
    out[s, 2] = fz - fn * nz


@nb.njit(inline="always", **JIT)
def _contact_law_fx(nx, ny, nz, overlap, vrx, vry, vrz, twist, wrx, wry, wrz, s, shear, roll, out,
                    kn, ks, mu, dt, m_eff, r_eff, beta, mu_r, h_E, h_G):
    """The contact law with the optional effects (docs/engine.md, "Optional effects").

    As _contact_law (twist included), plus: wr = omega_sphere - omega_other [rad/s]; m_eff reduced mass [kg]; r_eff
    R* [m]; beta: viscous damping ratio (0: off); mu_r: rolling friction coefficient (0: off);
    h_E, h_G: Hertz-Mindlin E*, G* [Pa] (0: the linear springs kn, ks). roll[s]: rolling spring
    moment on the sphere [N m], updated in place. The Coulomb cap (and the rolling cap) use the
    elastic normal force; the dashpots act on top of the springs, the shear dashpot only while the
    spring sticks, and the total shear force is capped at mu Fn_elastic too.
    """
    if h_E > 0.0:
        a = np.sqrt(r_eff * overlap)
        kn = (4.0 / 3.0) * h_E * a      # secant: Fn = kn overlap = 4/3 E* sqrt(R*) overlap^1.5
        ks = 8.0 * h_G * a              # Mindlin tangent stiffness
        kn_tan = 2.0 * h_E * a          # dFn/d overlap
    else:
        kn_tan = kn
    fx, fy, fz = _into_tangent_plane(shear[s, 0], shear[s, 1], shear[s, 2], nx, ny, nz)
    fx, fy, fz = _turned_about_normal(fx, fy, fz, nx, ny, nz, twist)
    vn = vrx * nx + vry * ny + vrz * nz
    vtx, vty, vtz = vrx - vn * nx, vry - vn * ny, vrz - vn * nz
    fx += ks * vtx * dt
    fy += ks * vty * dt
    fz += ks * vtz * dt
    fn_el = kn * overlap
    cap = mu * fn_el
    fx, fy, fz, sliding = _capped(fx, fy, fz, cap)
    shear[s, 0] = fx
    shear[s, 1] = fy
    shear[s, 2] = fz
    fn = fn_el
    if beta > 0.0:
        # linear dashpots c = 2 beta sqrt(m_eff k); the normal one may pull while separating
        fn -= 2.0 * beta * np.sqrt(m_eff * kn_tan) * vn
        if not sliding:
            ct = 2.0 * beta * np.sqrt(m_eff * ks)
            fx += ct * vtx
            fy += ct * vty
            fz += ct * vtz
            fx, fy, fz, _ = _capped(fx, fy, fz, cap)
    if mu_r > 0.0:
        # elastic-plastic rolling spring (Ai et al. 2011, type C, no viscous part)
        mx, my, mz = _into_tangent_plane(roll[s, 0], roll[s, 1], roll[s, 2], nx, ny, nz)
        mx, my, mz = _turned_about_normal(mx, my, mz, nx, ny, nz, twist)
        wn = wrx * nx + wry * ny + wrz * nz
        kr = 2.25 * kn_tan * mu_r * mu_r * r_eff * r_eff
        mx -= kr * (wrx - wn * nx) * dt
        my -= kr * (wry - wn * ny) * dt
        mz -= kr * (wrz - wn * nz) * dt
        cap_r = mu_r * r_eff * fn_el
        mx, my, mz, _ = _capped(mx, my, mz, cap_r)
        roll[s, 0] = mx
        roll[s, 1] = my
        roll[s, 2] = mz
    out[s, 0] = fx - fn * nx
    out[s, 1] = fy - fn * ny
    out[s, 2] = fz - fn * nz


@nb.njit(inline="always", **JIT)
def wall_gap(px, py, pz, w, w_center, w_normal, w_u, w_v, w_half):
    """Nearest point of wall w to point p.

    w_half[w] = (half size along u, half size along v, thickness) [m]. A wall of thickness 0 is a
    one-sided rectangle: it pushes only from the side its normal points to, and a point behind its
    plane outside its face is out of its reach. A wall of thickness t > 0 is a slab (a box body, the
    plate) whose face is the rectangle and which reaches t behind it: its side faces and back push too.
    Returns (dist, nx, ny, nz, valid): dist from p to the wall [m] (signed on the face, may be < 0 when
    the centre is behind the face), n the unit normal from p towards the wall; valid is False where
    the wall cannot push p.
    """
    rx = px - w_center[w, 0]
    ry = py - w_center[w, 1]
    rz = pz - w_center[w, 2]
    a = rx * w_normal[w, 0] + ry * w_normal[w, 1] + rz * w_normal[w, 2]
    su = rx * w_u[w, 0] + ry * w_u[w, 1] + rz * w_u[w, 2]
    sv = rx * w_v[w, 0] + ry * w_v[w, 1] + rz * w_v[w, 2]
    cu = min(max(su, -w_half[w, 0]), w_half[w, 0])
    cv = min(max(sv, -w_half[w, 1]), w_half[w, 1])
    thick = w_half[w, 2]
    if cu == su and cv == sv:
        if thick > 0.0 and a < -0.5 * thick:
            # over the slab's back face
            return -thick - a, w_normal[w, 0], w_normal[w, 1], w_normal[w, 2], True
        return a, -w_normal[w, 0], -w_normal[w, 1], -w_normal[w, 2], True
    if thick > 0.0:
        ca = min(max(a, -thick), 0.0)
    elif a <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, False
    else:
        ca = 0.0
    dx = rx - cu * w_u[w, 0] - cv * w_v[w, 0] - ca * w_normal[w, 0]
    dy = ry - cu * w_u[w, 1] - cv * w_v[w, 1] - ca * w_normal[w, 1]
    dz = rz - cu * w_u[w, 2] - cv * w_v[w, 2] - ca * w_normal[w, 2]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    return d, -dx / d, -dy / d, -dz / d, True


@nb.njit(inline="always", **JIT)
def _clearly_apart(s_pos, s_rad, i, j):
    """True when spheres i and j are apart by more than rounding, from squared distances alone (most
    candidate pairs of a Verlet list): _sphere_pair would find no overlap for them."""
    dx = s_pos[j, 0] - s_pos[i, 0]
    dy = s_pos[j, 1] - s_pos[i, 1]
    dz = s_pos[j, 2] - s_pos[i, 2]
    reach = s_rad[i] + s_rad[j]
    return dx * dx + dy * dy + dz * dz > reach * reach * (1.0 + 1e-9)


@nb.njit(inline="always", **JIT)
def _sphere_pair(s_pos, s_rad, c_pos, c_vel, c_angvel, i, j, ci, cj):
    """Spheres i < j of clumps ci, cj: (overlap [m], unit normal from i to j, contact point [m],
    velocity of j's contact point relative to i's [m/s]). overlap <= 0: no contact."""
    xi, yi, zi, ri = s_pos[i, 0], s_pos[i, 1], s_pos[i, 2], s_rad[i]
    dx = s_pos[j, 0] - xi
    dy = s_pos[j, 1] - yi
    dz = s_pos[j, 2] - zi
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    overlap = ri + s_rad[j] - d
    if overlap <= 0.0 or d == 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    nx, ny, nz = dx / d, dy / d, dz / d
    arm = ri - 0.5 * overlap
    px, py, pz = xi + arm * nx, yi + arm * ny, zi + arm * nz
    # contact-point velocities of both clumps: v + w x (p - X)
    ax, ay, az = px - c_pos[ci, 0], py - c_pos[ci, 1], pz - c_pos[ci, 2]
    bx, by, bz = px - c_pos[cj, 0], py - c_pos[cj, 1], pz - c_pos[cj, 2]
    wi0, wi1, wi2 = c_angvel[ci, 0], c_angvel[ci, 1], c_angvel[ci, 2]
    wj0, wj1, wj2 = c_angvel[cj, 0], c_angvel[cj, 1], c_angvel[cj, 2]
    vrx = (c_vel[cj, 0] + wj1 * bz - wj2 * by) - (c_vel[ci, 0] + wi1 * az - wi2 * ay)
    vry = (c_vel[cj, 1] + wj2 * bx - wj0 * bz) - (c_vel[ci, 1] + wi2 * ax - wi0 * az)
    vrz = (c_vel[cj, 2] + wj0 * by - wj1 * bx) - (c_vel[ci, 2] + wi0 * ay - wi1 * ax)
    return overlap, nx, ny, nz, px, py, pz, vrx, vry, vrz


@nb.njit(inline="always", **JIT)
def _sphere_wall(s_pos, s_rad, c_pos, c_vel, c_angvel, i, ci, w, w_center, w_normal, w_u, w_v,
                 w_half, w_vel):
    """Sphere i of clump ci against wall w: (overlap [m], unit normal from the sphere to the wall,
    contact point [m], wall velocity relative to the sphere's contact point [m/s]).
    overlap <= 0: no contact."""
    xi, yi, zi, ri = s_pos[i, 0], s_pos[i, 1], s_pos[i, 2], s_rad[i]
    d, nx, ny, nz, valid = wall_gap(xi, yi, zi, w, w_center, w_normal, w_u, w_v, w_half)
    overlap = ri - d
    if not valid or overlap <= 0.0 or d <= -ri:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    arm = ri - 0.5 * overlap
    px, py, pz = xi + arm * nx, yi + arm * ny, zi + arm * nz
    ax, ay, az = px - c_pos[ci, 0], py - c_pos[ci, 1], pz - c_pos[ci, 2]
    wi0, wi1, wi2 = c_angvel[ci, 0], c_angvel[ci, 1], c_angvel[ci, 2]
    vrx = w_vel[w, 0] - (c_vel[ci, 0] + wi1 * az - wi2 * ay)
    vry = w_vel[w, 1] - (c_vel[ci, 1] + wi2 * ax - wi0 * az)
    vrz = w_vel[w, 2] - (c_vel[ci, 2] + wi0 * ay - wi1 * ax)
    return overlap, nx, ny, nz, px, py, pz, vrx, vry, vrz


@nb.njit(inline="always", **JIT)
def _store_point(point, k, px, py, pz):
    point[k, 0] = px
    point[k, 1] = py
    point[k, 2] = pz


@nb.njit(inline="always", **JIT)
def _clear(k, a, b, c):
    for m in range(3):
        a[k, m] = 0.0
        b[k, m] = 0.0
        c[k, m] = 0.0


@nb.njit(inline="always", **JIT)
def _clear_if_on(k, on, a, b, c):
    """A pair out of contact: zero row k of a, b and c unless on[k] says they are zero already
    (most candidates: their rows are not read)."""
    if on[k]:
        _clear(k, a, b, c)
        on[k] = 0


@nb.njit(parallel=True, **JIT)
def contact_forces(s_pos, s_rad, s_owner, s_mat, c_pos, c_vel, c_angvel,
                   pp_i, pp_j, pp_shear, pp_force, pp_point, pp_on,
                   pw_i, pw_w, pw_shear, pw_force, pw_point, pw_on,
                   w_center, w_normal, w_u, w_v, w_half, w_vel, w_mat,
                   kn_tab, ks_tab, mu_tab, dt):
    """Forces of every candidate contact: sphere pairs k = (pp_i[k], pp_j[k]) and sphere-wall
    pairs k = (pw_i[k], pw_w[k]). pp_on, pw_on (uint8): 1 where a pair's rows may be non-zero,
    0 where they are zero; kept so, and 1 after this call exactly for the pairs in contact.
    Returns (active count, largest overlap over the smaller radius of the pair: a sphere's own for
    walls)."""
    n_active = 0
    worst = 0.0
    for k in prange(pp_j.shape[0]):
        i = pp_i[k]
        j = pp_j[k]
        if _clearly_apart(s_pos, s_rad, i, j):
            _clear_if_on(k, pp_on, pp_shear, pp_force, pp_force)
            continue
        ov, nx, ny, nz, px, py, pz, vrx, vry, vrz = _sphere_pair(s_pos, s_rad, c_pos, c_vel, c_angvel,
                                                               i, j, s_owner[i], s_owner[j])
        if ov <= 0.0:
            _clear_if_on(k, pp_on, pp_shear, pp_force, pp_force)
            continue
        n_active += 1
        worst = max(worst, ov / min(s_rad[i], s_rad[j]))
        pp_on[k] = 1
        _store_point(pp_point, k, px, py, pz)
        mi, mj = s_mat[i], s_mat[j]
        ci, cj = s_owner[i], s_owner[j]
        twist = _twist(c_angvel, ci, cj, nx, ny, nz, dt)
        _contact_law(nx, ny, nz, ov, vrx, vry, vrz, twist, k, pp_shear, pp_force,
                     kn_tab[mi, mj], ks_tab[mi, mj], mu_tab[mi, mj], dt)
    for k in prange(pw_w.shape[0]):
        i = pw_i[k]
        w = pw_w[k]
        ov, nx, ny, nz, px, py, pz, vrx, vry, vrz = _sphere_wall(
            s_pos, s_rad, c_pos, c_vel, c_angvel, i, s_owner[i], w, w_center, w_normal, w_u, w_v, w_half, w_vel)
        if ov <= 0.0:
            _clear_if_on(k, pw_on, pw_shear, pw_force, pw_force)
            continue
        n_active += 1
        worst = max(worst, ov / s_rad[i])
        pw_on[k] = 1
        _store_point(pw_point, k, px, py, pz)
        mi, mw = s_mat[i], w_mat[w]
        ci = s_owner[i]
        twist = _twist(c_angvel, ci, -1, nx, ny, nz, dt)
        _contact_law(nx, ny, nz, ov, vrx, vry, vrz, twist, k, pw_shear, pw_force,
                     kn_tab[mi, mw], ks_tab[mi, mw], mu_tab[mi, mw], dt)
    return n_active, worst


@nb.njit(parallel=True, **JIT)
def contact_forces_fx(s_pos, s_rad, s_owner, s_mat, c_pos, c_vel, c_angvel,
                      pp_i, pp_j, pp_shear, pp_force, pp_point, pp_on,
                      pw_i, pw_w, pw_shear, pw_force, pw_point, pw_on,
                      w_center, w_normal, w_u, w_v, w_half, w_vel, w_mat,
                      kn_tab, ks_tab, mu_tab, dt, c_mass, pp_roll, pw_roll, beta, mu_r, h_E, h_G):
    """contact_forces with the optional effects (see _contact_law_fx); pp_roll, pw_roll: rolling
    moments on the (lower) sphere [N m], history and output at once. Returns (active count, largest
    overlap ratio) as contact_forces."""
    n_active = 0
    worst = 0.0
    for k in prange(pp_j.shape[0]):
        i = pp_i[k]
        j = pp_j[k]
        if _clearly_apart(s_pos, s_rad, i, j):
            _clear_if_on(k, pp_on, pp_shear, pp_force, pp_roll)
            continue
        ci, cj = s_owner[i], s_owner[j]
        ov, nx, ny, nz, px, py, pz, vrx, vry, vrz = _sphere_pair(s_pos, s_rad, c_pos, c_vel, c_angvel,
                                                               i, j, ci, cj)
        if ov <= 0.0:
            _clear_if_on(k, pp_on, pp_shear, pp_force, pp_roll)
            continue
        n_active += 1
        worst = max(worst, ov / min(s_rad[i], s_rad[j]))
        pp_on[k] = 1
        _store_point(pp_point, k, px, py, pz)
        mi, mj = s_mat[i], s_mat[j]
        ri = s_rad[i]
        m_eff = c_mass[ci] * c_mass[cj] / (c_mass[ci] + c_mass[cj])
        r_eff = ri * s_rad[j] / (ri + s_rad[j])
        twist = _twist(c_angvel, ci, cj, nx, ny, nz, dt)
        _contact_law_fx(nx, ny, nz, ov, vrx, vry, vrz, twist, c_angvel[ci, 0] - c_angvel[cj, 0],
                        c_angvel[ci, 1] - c_angvel[cj, 1], c_angvel[ci, 2] - c_angvel[cj, 2], k,
                        pp_shear, pp_roll, pp_force, kn_tab[mi, mj], ks_tab[mi, mj],
                        mu_tab[mi, mj], dt, m_eff, r_eff, beta, mu_r, h_E, h_G)
    for k in prange(pw_w.shape[0]):
        i = pw_i[k]
        w = pw_w[k]
        ci = s_owner[i]
        ov, nx, ny, nz, px, py, pz, vrx, vry, vrz = _sphere_wall(
            s_pos, s_rad, c_pos, c_vel, c_angvel, i, ci, w, w_center, w_normal, w_u, w_v, w_half, w_vel)
        if ov <= 0.0:
            _clear_if_on(k, pw_on, pw_shear, pw_force, pw_roll)
            continue
        n_active += 1
        worst = max(worst, ov / s_rad[i])
        pw_on[k] = 1
        _store_point(pw_point, k, px, py, pz)
        mi, mw = s_mat[i], w_mat[w]
        twist = _twist(c_angvel, ci, -1, nx, ny, nz, dt)
        _contact_law_fx(nx, ny, nz, ov, vrx, vry, vrz, twist, c_angvel[ci, 0], c_angvel[ci, 1],
                        c_angvel[ci, 2], k, pw_shear, pw_roll, pw_force, kn_tab[mi, mw],
                        ks_tab[mi, mw], mu_tab[mi, mw], dt, c_mass[ci], s_rad[i], beta, mu_r, h_E, h_G)
    return n_active, worst


@nb.njit(parallel=True, **JIT)
def gather_rolling_moments(ce_start, ce, pp_roll, pw_roll, c_torque):
    """Add the rolling moments [N m] (pure couples: +M on the lower sphere, -M on the other) to
    c_torque, per clump in the fixed order of gather_clump_loads."""
    P = pp_roll.shape[0]
    for c in prange(c_torque.shape[0]):
        tx, ty, tz = c_torque[c, 0], c_torque[c, 1], c_torque[c, 2]
        for m in range(ce_start[c], ce_start[c + 1]):
            e = ce[m]
            if e >= P:
                k = e - P
                tx += pw_roll[k, 0]
                ty += pw_roll[k, 1]
                tz += pw_roll[k, 2]
            elif e >= 0:
                tx += pp_roll[e, 0]
                ty += pp_roll[e, 1]
                tz += pp_roll[e, 2]
            else:
                k = -e - 1
                tx -= pp_roll[k, 0]
                ty -= pp_roll[k, 1]
                tz -= pp_roll[k, 2]
        c_torque[c, 0] = tx
        c_torque[c, 1] = ty
        c_torque[c, 2] = tz


@nb.njit(inline="always", **JIT)
def _add_load(fx, fy, fz, tx, ty, tz, f0, f1, f2, p0, p1, p2):
    """Running force and torque sums plus force f [N] acting at lever arm p [m] (zero f: unchanged)."""
    if f0 == 0.0 and f1 == 0.0 and f2 == 0.0:
        return fx, fy, fz, tx, ty, tz
    return (fx + f0, fy + f1, fz + f2,
            tx + (p1 * f2 - p2 * f1), ty + (p2 * f0 - p0 * f2), tz + (p0 * f1 - p1 * f0))


@nb.njit(parallel=True, **JIT)
def gather_clump_loads(c_pos, ce_start, ce, pp_force, pp_point, pw_force, pw_point, pp_on, pw_on,
                       c_force, c_torque):
    """Sum contact forces and torques (about the centre of mass) per clump, in the fixed order of
    its entries ce (see neighbors.clump_entries); entries whose on flag is 0 carry no force."""
    P = pp_force.shape[0]
    for c in prange(c_pos.shape[0]):
        fx = fy = fz = 0.0
        tx = ty = tz = 0.0
        X0, X1, X2 = c_pos[c, 0], c_pos[c, 1], c_pos[c, 2]
        for m in range(ce_start[c], ce_start[c + 1]):
            e = ce[m]
            # most entries are candidates out of contact (zero force): their rows are not read
            if e >= P:
                k = e - P
                if pw_on[k] == 0:
                    continue
                fx, fy, fz, tx, ty, tz = _add_load(
                    fx, fy, fz, tx, ty, tz, pw_force[k, 0], pw_force[k, 1], pw_force[k, 2],
                    pw_point[k, 0] - X0, pw_point[k, 1] - X1, pw_point[k, 2] - X2)
            elif e >= 0:
                if pp_on[e] == 0:
                    continue
                fx, fy, fz, tx, ty, tz = _add_load(
                    fx, fy, fz, tx, ty, tz, pp_force[e, 0], pp_force[e, 1], pp_force[e, 2],
                    pp_point[e, 0] - X0, pp_point[e, 1] - X1, pp_point[e, 2] - X2)
            else:
                k = -e - 1
                if pp_on[k] == 0:
                    continue
                fx, fy, fz, tx, ty, tz = _add_load(
                    fx, fy, fz, tx, ty, tz, -pp_force[k, 0], -pp_force[k, 1], -pp_force[k, 2],
                    pp_point[k, 0] - X0, pp_point[k, 1] - X1, pp_point[k, 2] - X2)
        c_force[c, 0] = fx
        c_force[c, 1] = fy
        c_force[c, 2] = fz
        c_torque[c, 0] = tx
        c_torque[c, 1] = ty
        c_torque[c, 2] = tz


@nb.njit(**JIT)
def gather_wall_loads(pw_w, pw_force, pw_point, w_center, w_force, w_torque):
    """Force [N] and torque about the wall centre [N m] that the spheres exert on each wall (serial)."""
    w_force[:] = 0.0
    w_torque[:] = 0.0
    for k in range(pw_w.shape[0]):
        w = pw_w[k]
        f0, f1, f2 = -pw_force[k, 0], -pw_force[k, 1], -pw_force[k, 2]
        a0 = pw_point[k, 0] - w_center[w, 0]
        a1 = pw_point[k, 1] - w_center[w, 1]
        a2 = pw_point[k, 2] - w_center[w, 2]
        w_force[w, 0] += f0
        w_force[w, 1] += f1
        w_force[w, 2] += f2
        w_torque[w, 0] += a1 * f2 - a2 * f1
        w_torque[w, 1] += a2 * f0 - a0 * f2
        w_torque[w, 2] += a0 * f1 - a1 * f0


@nb.njit(inline="always", **JIT)
def _sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@nb.njit(inline="always", **JIT)
def local_damping(f, v, alpha):
    """Cundall local damping force of one degree of freedom: -alpha |f| sign(v) (Eq. 15)."""
    return -alpha * abs(f) * _sign(v)


@nb.njit(parallel=True, **JIT)
def integrate(c_pos, c_quat, c_vel, c_angmom, c_angvel, c_mass, c_inertia, c_force, c_torque,
              c_fixed, gravity, alpha, damp_gravity, dt, c_speed2, damp_free_flight=True):
    """Leapfrog step of every clump with Cundall local damping on its six degrees of freedom.

    Translation: v(t+dt/2) = v(t-dt/2) + dt (F + F_d) / m with F the unbalanced force (contacts plus,
    when ``damp_gravity``, gravity) and F_d = -alpha |F| sign(v(t)), v(t) estimated as
    v(t-dt/2) + dt/2 F/m (as YADE does). Rotation: angular momentum L in the world frame, principal
    inertia in the body frame and the quaternion integrated with a half-step predictor
    (YADE's exactAsphericalRot scheme). c_speed2 receives |v|^2 per clump. With
    damp_free_flight False, a clump without any contact (zero contact force and torque) is not damped.
    """
    for c in prange(c_pos.shape[0]):
        if c_fixed[c]:
            c_speed2[c] = 0.0
            continue
        m = c_mass[c]
        a_damp = alpha
        if not damp_free_flight and c_force[c, 0] == 0.0 and c_force[c, 1] == 0.0 and \
                c_force[c, 2] == 0.0 and c_torque[c, 0] == 0.0 and c_torque[c, 1] == 0.0 and \
                c_torque[c, 2] == 0.0:
            a_damp = 0.0
        for a in range(3):
            fc = c_force[c, a]
            fg = m * gravity[a]
            fu = fc + fg if damp_gravity else fc
            v_now = c_vel[c, a] + 0.5 * dt * (fc + fg) / m
            f_tot = fc + fg + local_damping(fu, v_now, a_damp)
            c_vel[c, a] += dt * f_tot / m
            c_pos[c, a] += dt * c_vel[c, a]
        c_speed2[c] = c_vel[c, 0] ** 2 + c_vel[c, 1] ** 2 + c_vel[c, 2] ** 2
        q0, q1, q2, q3 = c_quat[c, 0], c_quat[c, 1], c_quat[c, 2], c_quat[c, 3]
        I0, I1, I2 = c_inertia[c, 0], c_inertia[c, 1], c_inertia[c, 2]
        T0, T1, T2 = c_torque[c, 0], c_torque[c, 1], c_torque[c, 2]
        # angular velocity at t (world) from L(t) estimated without damping, for the damping sign
        Le0 = c_angmom[c, 0] + 0.5 * dt * T0
        Le1 = c_angmom[c, 1] + 0.5 * dt * T1
        Le2 = c_angmom[c, 2] + 0.5 * dt * T2
        b0, b1, b2 = quat_rotate_inv(q0, q1, q2, q3, Le0, Le1, Le2)
        we0, we1, we2 = quat_rotate(q0, q1, q2, q3, b0 / I0, b1 / I1, b2 / I2)
        T0 += local_damping(T0, we0, a_damp)
        T1 += local_damping(T1, we1, a_damp)
        T2 += local_damping(T2, we2, a_damp)
        Lm0 = c_angmom[c, 0] + 0.5 * dt * T0
        Lm1 = c_angmom[c, 1] + 0.5 * dt * T1
        Lm2 = c_angmom[c, 2] + 0.5 * dt * T2
        L0 = c_angmom[c, 0] + dt * T0
        L1 = c_angmom[c, 1] + dt * T1
        L2 = c_angmom[c, 2] + dt * T2
        c_angmom[c, 0] = L0
        c_angmom[c, 1] = L1
        c_angmom[c, 2] = L2
        # half-step predictor of the orientation with w(t), then the full step with w(t + dt/2)
        b0, b1, b2 = quat_rotate_inv(q0, q1, q2, q3, Lm0, Lm1, Lm2)
        d0, d1, d2, d3 = quat_derivative(q0, q1, q2, q3, b0 / I0, b1 / I1, b2 / I2)
        h0, h1, h2, h3 = q0 + 0.5 * dt * d0, q1 + 0.5 * dt * d1, q2 + 0.5 * dt * d2, q3 + 0.5 * dt * d3
        nrm = np.sqrt(h0 * h0 + h1 * h1 + h2 * h2 + h3 * h3)
        h0, h1, h2, h3 = h0 / nrm, h1 / nrm, h2 / nrm, h3 / nrm
        b0, b1, b2 = quat_rotate_inv(h0, h1, h2, h3, L0, L1, L2)
        w0, w1, w2 = b0 / I0, b1 / I1, b2 / I2
        d0, d1, d2, d3 = quat_derivative(h0, h1, h2, h3, w0, w1, w2)
        q0, q1, q2, q3 = q0 + dt * d0, q1 + dt * d1, q2 + dt * d2, q3 + dt * d3
        nrm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        q0, q1, q2, q3 = q0 / nrm, q1 / nrm, q2 / nrm, q3 / nrm
        c_quat[c, 0] = q0
        c_quat[c, 1] = q1
        c_quat[c, 2] = q2
        c_quat[c, 3] = q3
        b0, b1, b2 = quat_rotate_inv(q0, q1, q2, q3, L0, L1, L2)
        wx, wy, wz = quat_rotate(q0, q1, q2, q3, b0 / I0, b1 / I1, b2 / I2)
        c_angvel[c, 0] = wx
        c_angvel[c, 1] = wy
        c_angvel[c, 2] = wz


@nb.njit(parallel=True, **JIT)
def update_spheres(c_pos, c_quat, c_sph_start, s_local, s_pos, s_ref, c_disp2):
    """World sphere centres from clump poses; c_disp2 gets each clump's largest squared sphere
    displacement since the last neighbour rebuild (positions in s_ref)."""
    for c in prange(c_pos.shape[0]):
        q0, q1, q2, q3 = c_quat[c, 0], c_quat[c, 1], c_quat[c, 2], c_quat[c, 3]
        worst = 0.0
        for i in range(c_sph_start[c], c_sph_start[c + 1]):
            x, y, z = quat_rotate(q0, q1, q2, q3, s_local[i, 0], s_local[i, 1], s_local[i, 2])
            x += c_pos[c, 0]
            y += c_pos[c, 1]
            z += c_pos[c, 2]
            s_pos[i, 0] = x
            s_pos[i, 1] = y
            s_pos[i, 2] = z
            d2 = (x - s_ref[i, 0]) ** 2 + (y - s_ref[i, 1]) ** 2 + (z - s_ref[i, 2]) ** 2
            if d2 > worst:
                worst = d2
        c_disp2[c] = worst


STATUS_OK = 0
STATUS_REBUILD = 1
STATUS_UNSTABLE = 2


@nb.njit(**JIT)
def advance(n_steps, dt, gravity, alpha, damp_gravity, damp_free_flight, half_skin, speed_limit,
            c_pos, c_quat, c_vel, c_angmom, c_angvel, c_mass, c_inertia, c_force, c_torque, c_fixed,
            c_sph_start, c_disp2, c_speed2,
            s_local, s_pos, s_ref, s_rad, s_owner, s_mat,
            pp_i, pp_j, pp_shear, pp_force, pp_point, pp_on, ce_start, ce,
            pw_i, pw_w, pw_shear, pw_force, pw_point, pw_on,
            w_center, w_normal, w_u, w_v, w_half, w_vel, w_mat, w_force, w_torque, w_force_sum,
            w_disp, kn_tab, ks_tab, mu_tab, counters, overlap_watch,
            pp_roll, pw_roll, use_fx=False, beta=0.0, mu_r=0.0, h_E=0.0, h_G=0.0):
    """Run up to n_steps steps in the fixed order: contact forces, clump and wall loads, integration,
    wall motion, sphere positions. Stops early when the neighbour list needs a rebuild or the state
    goes unstable. counters: int64 (2,) = [steps done, active contacts of the last step];
    overlap_watch: float64 (1,), raised to the largest contact overlap ratio (overlap over the smaller
    sphere radius) of any step.
    use_fx: use contact_forces_fx with the optional effects beta, mu_r, h_E, h_G (see there);
    False runs the plain linear law exactly as without effects.
    Returns a STATUS_* code."""
    counters[0] = 0
    for step in range(n_steps):
        if use_fx:
            n_active, worst = contact_forces_fx(s_pos, s_rad, s_owner, s_mat, c_pos, c_vel, c_angvel,
                                            pp_i, pp_j, pp_shear, pp_force, pp_point, pp_on,
                                            pw_i, pw_w, pw_shear, pw_force, pw_point, pw_on,
                                            w_center, w_normal, w_u, w_v, w_half, w_vel, w_mat,
                                            kn_tab, ks_tab, mu_tab, dt, c_mass, pp_roll, pw_roll,
                                            beta, mu_r, h_E, h_G)
        else:
            n_active, worst = contact_forces(s_pos, s_rad, s_owner, s_mat, c_pos, c_vel, c_angvel,
                                         pp_i, pp_j, pp_shear, pp_force, pp_point, pp_on,
                                         pw_i, pw_w, pw_shear, pw_force, pw_point, pw_on,
                                         w_center, w_normal, w_u, w_v, w_half, w_vel, w_mat,
                                         kn_tab, ks_tab, mu_tab, dt)
        counters[1] = n_active
        if worst > overlap_watch[0]:
            overlap_watch[0] = worst
        gather_clump_loads(c_pos, ce_start, ce, pp_force, pp_point, pw_force, pw_point, pp_on, pw_on,
                           c_force, c_torque)
        if use_fx and mu_r > 0.0:
            gather_rolling_moments(ce_start, ce, pp_roll, pw_roll, c_torque)
        gather_wall_loads(pw_w, pw_force, pw_point, w_center, w_force, w_torque)
        for w in range(w_force.shape[0]):
            for a in range(3):
                w_force_sum[w, a] += w_force[w, a]
        integrate(c_pos, c_quat, c_vel, c_angmom, c_angvel, c_mass, c_inertia, c_force, c_torque,
                  c_fixed, gravity, alpha, damp_gravity, dt, c_speed2, damp_free_flight)
        worst_wall = 0.0
        for w in range(w_center.shape[0]):
            for a in range(3):
                w_center[w, a] += dt * w_vel[w, a]
            w_disp[w] += dt * np.sqrt(w_vel[w, 0] ** 2 + w_vel[w, 1] ** 2 + w_vel[w, 2] ** 2)
            if w_disp[w] > worst_wall:
                worst_wall = w_disp[w]
        update_spheres(c_pos, c_quat, c_sph_start, s_local, s_pos, s_ref, c_disp2)
        counters[0] = step + 1
        worst2 = 0.0
        vmax2 = 0.0
        finite = True
        for c in range(c_disp2.shape[0]):
            if c_disp2[c] > worst2:
                worst2 = c_disp2[c]
            s2 = c_speed2[c]
            if s2 != s2:
                finite = False
            elif s2 > vmax2:
                vmax2 = s2
        if not finite or vmax2 > speed_limit * speed_limit:
            return STATUS_UNSTABLE
        if np.sqrt(worst2) + worst_wall > half_skin:
            return STATUS_REBUILD
    return STATUS_OK
