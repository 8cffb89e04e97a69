"""The simulation: state arrays, one step order, neighbour rebuilds, checkpoints.

Orchestration only; the numerical work is in kernels.py and neighbors.py. One thread owns a
Simulation; other threads talk to it through the workbench's command queue.
"""
from __future__ import annotations

import io
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from shapes.template import ClumpTemplate, atomic_write

from . import kernels as K
from . import neighbors as NB
from .config import SETTINGS
from .errors import InputError, SimulationError
from .walls import Wall

CHECKPOINT_FORMAT = "arrester.checkpoint/1"
# Hertz-Mindlin contact (optional effect): Poisson ratio of pebbles and walls (one material), and the
# overlap, as a fraction of the sphere radius, at which its stiffness enters the critical time step
HERTZ_POISSON = 0.25
HERTZ_REF_OVERLAP = 0.01


@dataclass(frozen=True)
class Material:
    """Contact material of an element (ball or wall).

    kn, ks: element normal and shear stiffness [N/m], combined in series per contact
    (1/k = 1/k1 + 1/k2); friction: Coulomb coefficient, the smaller of the two is used. Defaults and
    bounds: the settings of the same names (dem.config.SETTINGS).
    """

    kn: float = SETTINGS["kn"].default
    ks: float = SETTINGS["ks"].default
    friction: float = SETTINGS["friction"].default

    def check(self, what: str = "material") -> None:
        for name in ("kn", "ks", "friction"):
            SETTINGS[name].check(getattr(self, name), source=f"{what}:")


def mixing_tables(materials: list[Material]):
    """Dense (M, M) tables of series kn, series ks and minimum friction."""
    kn = np.array([m.kn for m in materials], dtype=np.float64)
    ks = np.array([m.ks for m in materials], dtype=np.float64)
    mu = np.array([m.friction for m in materials], dtype=np.float64)
    series = lambda k: 1.0 / (1.0 / k[:, None] + 1.0 / k[None, :])
    return series(kn), series(ks), np.minimum(mu[:, None], mu[None, :])


def quat_from_matrix(R) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 4) quaternions (w, x, y, z)."""
    q = Rotation.from_matrix(R).as_quat()  # x, y, z, w
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def matrix_from_quat(q) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) to (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1)).as_matrix()


# Contacts a clump is assumed to carry in parallel when dashpots shorten the critical step. n contacts
# of stiffness k and dashpot ratio beta on one body act as one of n k and ratio sqrt(n) beta, and the
# leapfrog limit 2 / omega shrinks by sqrt(1 + n beta^2) - sqrt(n) beta; the time step's safety factor
# covers the sqrt(n) of omega, not this. 8: a clump resting on several spheres of its neighbours
# (tests/test_effects.py: eight contacts on one clump, stable at the critical step, unstable just above
# the analytic limit).
DASHPOT_COORDINATION = 8


def dashpot_step_factor(beta: float, contacts: int = DASHPOT_COORDINATION) -> float:
    """Factor on the undamped critical step for dashpots of critical damping ratio beta carried by
    `contacts` parallel contacts: sqrt(1 + n beta^2) - sqrt(n) beta (1 without dashpots)."""
    n = float(contacts)
    return float(np.sqrt(1.0 + n * beta * beta) - np.sqrt(n) * beta)


class Simulation:
    """Rigid multi-sphere clumps in rectangular walls with the linear contact model.

    Clump arrays (N clumps): c_pos (N, 3) [m] centre of mass, c_quat (N, 4) body->world,
    c_vel (N, 3) [m/s], c_angmom (N, 3) [kg m2/s] world frame, c_angvel (N, 3) [rad/s],
    c_mass (N,) [kg], c_inertia (N, 3) principal [kg m2], c_template (N,), c_material (N,).
    Sphere arrays (S spheres, grouped by clump): s_local (S, 3) [m] body frame, s_rad (S,) [m],
    s_owner (S,), s_pos (S, 3) [m] world. Walls: w_center, w_normal, w_u, w_v (W, 3), w_half (W, 3) (half sizes along u and v, thickness) [m],
    w_vel (W, 3), w_force (W, 3) [N] exerted by the spheres on the wall in the last step.

    gravity (3,) [m/s2]; damping: Cundall local damping coefficient alpha; damp_gravity: whether
    gravity is part of the damped unbalanced force (True as in PFC and the paper, Eq. 14-15).
    dt: time step [s] (default dt_safety x the critical step); skin: Verlet skin [m] (default 0.4 mean
    sphere radii).
    """

    def __init__(self, templates: list[ClumpTemplate], template_ids, positions, quaternions,
                 walls: list[Wall], materials: list[Material] | None = None, clump_material=None,
                 gravity=(0.0, 0.0, -9.81), damping: float = 0.7, damp_gravity: bool = True,
                 dt: float | None = None, dt_safety: float = 0.3, skin: float | None = None,
                 speed_limit: float = 20.0, velocities=None, angular_velocities=None):
        self.templates = list(templates)
        self.materials = list(materials) if materials else [Material()]
        for k, m in enumerate(self.materials):
            m.check(f"material {k}")
        tid = np.asarray(template_ids, dtype=np.int64).reshape(-1)
        n = len(tid)
        if n and (tid.min() < 0 or tid.max() >= len(self.templates)):
            raise InputError("template id out of range")
        self.c_template = tid
        self.c_pos = np.array(positions, dtype=np.float64).reshape(n, 3)
        q = np.array(quaternions, dtype=np.float64).reshape(n, 4)
        self.c_quat = q / np.linalg.norm(q, axis=1, keepdims=True)
        self.c_vel = np.zeros((n, 3)) if velocities is None else np.array(velocities, float).reshape(n, 3)
        self.c_mass = np.array([self.templates[t].mass for t in tid], dtype=np.float64)
        self.c_inertia = np.array([self.templates[t].inertia for t in tid], dtype=np.float64).reshape(n, 3)
        self.c_material = (np.zeros(n, np.int64) if clump_material is None
                           else np.asarray(clump_material, np.int64).reshape(n))
        self.c_fixed = np.zeros(n, dtype=np.bool_)
        self.c_angmom = np.zeros((n, 3))
        self.c_angvel = np.zeros((n, 3))
        if angular_velocities is not None:
            self.set_angular_velocities(np.asarray(angular_velocities, float).reshape(n, 3))
        counts = np.array([self.templates[t].n_spheres for t in tid], dtype=np.int64)
        self.c_sph_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        S = int(self.c_sph_start[-1])
        self.s_local = (np.concatenate([self.templates[t].centers for t in tid]) if n else np.zeros((0, 3)))
        self.s_rad = (np.concatenate([self.templates[t].radii for t in tid]) if n else np.zeros(0))
        self.s_owner = np.repeat(np.arange(n, dtype=np.int64), counts)
        self.s_mat = self.c_material[self.s_owner].copy()
        self.s_pos = np.zeros((S, 3))
        self.s_ref = np.zeros((S, 3))
        self._set_walls(walls)
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3)
        self.damping = float(damping)
        if not (0.0 <= self.damping < 1.0):
            raise InputError(f"damping must be in [0, 1), got {damping}")
        self.damp_gravity = bool(damp_gravity)
        # False: clumps without any contact fly undamped (contact damping needs a contact)
        self.damp_free_flight = True
        self.speed_limit = float(speed_limit)
        # optional effects (0: off; see set_effects and docs/engine.md, "Optional effects")
        self.viscous_damping = 0.0
        self.rolling_friction = 0.0
        self.hertz_shear_modulus = 0.0
        self.friction_pairs = {}  # (material a, material b) -> contact friction instead of the min
        self._update_tables()
        self.dt_critical = self.critical_time_step()
        if dt is None:
            if not (0 < dt_safety <= 1):
                raise InputError(f"dt_safety must be in (0, 1], got {dt_safety}")
            self.dt = dt_safety * self.dt_critical
        else:
            self.set_time_step(dt)
        # a skin of 0.4 mean radii: few rebuilds while pebbles fall, few extra candidate pairs
        self.skin = float(skin) if skin is not None else 0.4 * (float(self.s_rad.mean()) if S else 1e-3)
        self.skin_base = self.skin
        # > 0: at each rebuild the skin grows so that the fastest clump needs about this many steps
        # to use half of it (at most 6 skin_base); fast rain rebuilds less, the contacts are the same
        self.skin_steps = 0
        self.time = 0.0
        self.steps = 0
        self.n_contacts = 0
        self.n_rebuilds = 0
        self._pair_room = np.zeros(0, np.int64)
        self._counters = np.zeros(2, dtype=np.int64)
        self._overlap_watch = np.zeros(1)
        self.c_force = np.zeros((n, 3))
        self.c_torque = np.zeros((n, 3))
        self.c_disp2 = np.zeros(n)
        self.c_speed2 = np.zeros(n)
        self._empty_lists()
        self._refresh_spheres()
        self.rebuild()

    # ----- construction helpers -------------------------------------------------------------
    @classmethod
    def from_spheres(cls, pos, radii, owner, walls, density: float = 2777.0, overlap_mass: bool = True,
                     **kw) -> "Simulation":
        """Clumps given as world sphere centres pos (S, 3) [m], radii (S,) [m] and sorted clump ids
        owner (S,); each clump's body frame is its principal frame. overlap_mass=False sums the
        spheres' masses as if disjoint (YADE's plain appendClumped)."""
        pos = np.asarray(pos, dtype=np.float64)
        radii = np.asarray(radii, dtype=np.float64)
        owner = np.asarray(owner)
        if pos.ndim != 2 or pos.shape[1] != 3 or len(radii) != len(pos) or len(owner) != len(pos):
            raise InputError("scene: pos must be (S, 3) with radii (S,) and owner (S,) of the same S")
        if len(pos) == 0:
            raise InputError("scene holds no spheres")
        if np.any(np.diff(owner) < 0):
            raise InputError("scene: owner (clump ids) must be sorted")
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(radii)) and np.all(radii > 0)):
            raise InputError("scene: positions must be finite and radii positive")
        starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        ends = np.r_[starts[1:], len(owner)]
        templates, cpos, cquat = [], [], []
        for k, (a, b) in enumerate(zip(starts, ends)):
            t = ClumpTemplate.from_spheres(pos[a:b], radii[a:b], density, name=f"clump_{k}",
                                           overlap=overlap_mass, cells_on_short_side=24)
            templates.append(t)
            cpos.append(t.meta["frame_origin"])
            cquat.append(quat_from_matrix(np.asarray(t.meta["frame_rotation"])))
        return cls(templates, np.arange(len(templates)), np.array(cpos), np.array(cquat), walls, **kw)

    def _set_walls(self, walls: list[Wall]):
        self.walls = list(walls)
        W = len(walls)
        self.wall_names = [w.name for w in walls]
        self.w_center = np.array([w.center for w in walls], dtype=np.float64).reshape(W, 3)
        self.w_normal = np.array([w.normal for w in walls], dtype=np.float64).reshape(W, 3)
        self.w_u = np.array([w.u for w in walls], dtype=np.float64).reshape(W, 3)
        self.w_v = np.array([w.v for w in walls], dtype=np.float64).reshape(W, 3)
        # (half along u, half along v, thickness) [m]
        self.w_half = np.array([[*np.asarray(w.half, float)[:2], w.thickness] for w in walls],
                               dtype=np.float64).reshape(W, 3)
        self.w_vel = np.array([w.velocity for w in walls], dtype=np.float64).reshape(W, 3)
        self.w_mat = np.array([w.material for w in walls], dtype=np.int64).reshape(W)
        self.w_force = np.zeros((W, 3))
        self.w_torque = np.zeros((W, 3))
        self.w_force_sum = np.zeros((W, 3))
        self.w_force_steps = 0
        self.w_disp = np.zeros(W)
        for a in (self.w_normal, self.w_u, self.w_v):
            if W and not np.allclose(np.linalg.norm(a, axis=1), 1.0):
                raise InputError("wall normal and in-plane axes must be unit vectors")

    def _update_tables(self):
        M = len(self.materials)
        if self.c_material.size and self.c_material.max() >= M or (self.w_mat.size and self.w_mat.max() >= M):
            raise InputError(f"material index out of range (there are {M} materials)")
        self.kn_tab, self.ks_tab, self.mu_tab = mixing_tables(self.materials)
        for (a, b), mu in getattr(self, "friction_pairs", {}).items():
            if a < M and b < M:
                self.mu_tab[a, b] = self.mu_tab[b, a] = mu

    def set_contact_friction(self, a: int, b: int, mu: float) -> None:
        """Friction of contacts between materials a and b (e.g. pebble and side wall) set to mu
        itself instead of the smaller of the two materials' coefficients."""
        if not (np.isfinite(mu) and mu >= 0):
            raise InputError(f"contact friction must be >= 0, got {mu}")
        self.friction_pairs[(int(min(a, b)), int(max(a, b)))] = float(mu)
        self._update_tables()

    def _empty_lists(self):
        S = len(self.s_rad)
        self.pp_start = np.zeros(S + 1, np.int64)
        self.pp_j = np.zeros(0, np.int64)
        self.pp_shear = np.zeros((0, 3))
        self.pw_start = np.zeros(S + 1, np.int64)
        self.pw_w = np.zeros(0, np.int64)
        self.pw_shear = np.zeros((0, 3))
        self.pp_roll = np.zeros((0, 3))
        self.pw_roll = np.zeros((0, 3))

    # ----- settings -------------------------------------------------------------------------
    def critical_time_step(self) -> float:
        """min over clumps of sqrt(m / k) and, per principal axis a, sqrt(I_a / (k r_a^2)) [s]: k is
        the stiffest series contact stiffness the clump can meet, r_a the largest lever arm about
        axis a (sphere centre distance from the axis plus radius)."""
        if len(self.c_mass) == 0:
            return np.inf
        kmax = np.maximum(self.kn_tab, self.ks_tab).max(axis=1)[self.c_material]
        sq = self.s_local ** 2
        arm = np.zeros((len(self.c_mass), 3))
        for a in range(3):
            off_axis = np.sqrt(sq.sum(axis=1) - sq[:, a]) + self.s_rad
            np.maximum.at(arm[:, a], self.s_owner, off_axis)
        if not (self.hertz_shear_modulus > 0 or self.rolling_friction > 0 or self.viscous_damping > 0):
            dt_t = np.sqrt(self.c_mass / kmax)
            dt_r = np.sqrt(self.c_inertia / (kmax[:, None] * arm ** 2))
            return float(min(dt_t.min(), dt_r.min()))
        rmax = np.zeros(len(self.c_mass))
        np.maximum.at(rmax, self.s_owner, self.s_rad)
        if self.hertz_shear_modulus > 0:
            # tangent stiffnesses at an overlap of HERTZ_REF_OVERLAP radii with R* = R (a wall)
            e_star, g_star = self.hertz_moduli()
            a = np.sqrt(HERTZ_REF_OVERLAP) * rmax
            kmax = np.maximum(2.0 * e_star * a, 8.0 * g_star * a)
        # the rolling spring adds k_r = 2.25 k mu_r^2 R^2 to the rotational stiffness
        rot = kmax[:, None] * (arm ** 2 + 2.25 * self.rolling_friction ** 2 * rmax[:, None] ** 2)
        dt_t = np.sqrt(self.c_mass / kmax)
        dt_r = np.sqrt(self.c_inertia / rot)
        return float(min(dt_t.min(), dt_r.min()) * dashpot_step_factor(self.viscous_damping))

    def hertz_moduli(self):
        """(E*, G*) [Pa] of two bodies of shear modulus hertz_shear_modulus and Poisson ratio
        HERTZ_POISSON: E* = E / (2 (1 - nu^2)) with E = 2 G (1 + nu), G* = G / (2 (2 - nu))."""
        shear, nu = self.hertz_shear_modulus, HERTZ_POISSON
        return 2.0 * shear * (1.0 + nu) / (2.0 * (1.0 - nu * nu)), shear / (2.0 * (2.0 - nu))

    def _mark_rows(self) -> None:
        """pp_on, pw_on (uint8, per candidate pair): 1 where the pair's shear, force or rolling
        rows are non-zero. The contact kernels keep them so and read no other row of a pair off."""
        self.pp_on = np.empty(len(self.pp_j), np.uint8)
        self.pw_on = np.empty(len(self.pw_w), np.uint8)
        NB.mark_rows(self.pp_shear, self.pp_force, self.pp_roll, self.pp_on)
        NB.mark_rows(self.pw_shear, self.pw_force, self.pw_roll, self.pw_on)

    def set_effects(self, viscous_damping: float = 0.0, rolling_friction: float = 0.0,
                    hertz_shear_modulus: float = 0.0) -> None:
        """Switch the optional contact effects (0: off): viscous_damping = critical damping ratio
        beta of normal and shear dashpots; rolling_friction = mu_r of the rolling spring;
        hertz_shear_modulus = G [Pa] of Hertz-Mindlin springs instead of kn, ks. The critical time
        step is recomputed; the time step itself is not changed (set_time_step)."""
        for name, v, hi in (("viscous_damping", viscous_damping, 1.0),
                            ("rolling_friction", rolling_friction, np.inf),
                            ("hertz_shear_modulus", hertz_shear_modulus, np.inf)):
            if not (np.isfinite(v) and 0 <= v <= hi):
                raise InputError(f"effect {name} = {v} must be >= 0" + (" and <= 1" if hi == 1 else ""))
        if viscous_damping >= 1.0:
            raise InputError("viscous_damping must be below 1 (critical damping)")
        had_roll = self.rolling_friction > 0
        self.viscous_damping = float(viscous_damping)
        self.rolling_friction = float(rolling_friction)
        self.hertz_shear_modulus = float(hertz_shear_modulus)
        if had_roll and not self.rolling_friction > 0:
            self.pp_roll[:] = 0.0
            self.pw_roll[:] = 0.0
        self.dt_critical = self.critical_time_step()

    @property
    def effects_on(self) -> bool:
        return self.viscous_damping > 0 or self.rolling_friction > 0 or self.hertz_shear_modulus > 0

    def add_material(self, material: Material) -> int:
        """Append a material; returns its index."""
        material.check(f"material {len(self.materials)}")
        self.materials.append(material)
        self._update_tables()
        return len(self.materials) - 1

    def set_wall_material(self, wall, index: int) -> None:
        w = self._wall_index(wall)
        if not 0 <= index < len(self.materials):
            raise InputError(f"material index {index} out of range (there are {len(self.materials)})")
        self.w_mat[w] = int(index)
        self.dt_critical = self.critical_time_step()

    def set_time_step(self, dt: float) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"time step must be positive, got {dt}")
        if dt > self.dt_critical:
            raise InputError(f"time step {dt:.3g} s is above the critical step {self.dt_critical:.3g} s "
                             "for these masses and stiffnesses and would be unstable; use a smaller --dt "
                             "or leave it out for the automatic step")
        self.dt = float(dt)

    def set_material(self, index: int, material: Material) -> None:
        material.check(f"material {index}")
        self.materials[index] = material
        self._update_tables()
        self.dt_critical = self.critical_time_step()
        if self.dt > self.dt_critical:
            raise InputError(f"the new stiffness makes the time step {self.dt:.3g} s unstable "
                             f"(critical {self.dt_critical:.3g} s)")

    def set_angular_velocities(self, angvel) -> None:
        """Set world angular velocities (N, 3) [rad/s]; angular momentum follows."""
        R = matrix_from_quat(self.c_quat)
        body = np.einsum("nji,nj->ni", R, angvel)
        self.c_angmom = np.einsum("nij,nj->ni", R, body * self.c_inertia)
        self.c_angvel = np.array(angvel, dtype=np.float64)

    def set_wall_velocity(self, wall, velocity) -> None:
        self.w_vel[self._wall_index(wall)] = np.asarray(velocity, dtype=np.float64)

    def move_wall(self, wall, center) -> None:
        w = self._wall_index(wall)
        self.w_center[w] = np.asarray(center, dtype=np.float64)
        self.rebuild()

    def _wall_index(self, wall) -> int:
        return self.wall_names.index(wall) if isinstance(wall, str) else int(wall)

    def add_wall(self, wall: Wall) -> None:
        self._set_walls(self.walls_now() + [wall])
        self._update_tables()
        self._empty_wall_history_keep()

    def walls_now(self) -> list[Wall]:
        """The walls with their current positions and velocities."""
        return [Wall(nm, self.w_center[k].copy(), self.w_normal[k].copy(), self.w_u[k].copy(),
                     self.w_v[k].copy(), self.w_half[k, :2].copy(), self.w_vel[k].copy(), int(self.w_mat[k]),
                     float(self.w_half[k, 2]))
                for k, nm in enumerate(self.wall_names)]

    def _empty_wall_history_keep(self):
        # wall indices of existing walls are unchanged when a wall is appended, so history stays valid
        self.rebuild()

    # ----- stepping -------------------------------------------------------------------------
    def _refresh_spheres(self):
        K.update_spheres(self.c_pos, self.c_quat, self.c_sph_start, self.s_local, self.s_pos,
                         self.s_ref, self.c_disp2)

    def rebuild(self) -> None:
        """New candidate lists (sphere pairs and sphere-wall) with the shear history carried over."""
        S = len(self.s_rad)
        if self.skin_steps > 0:
            vmax = math.sqrt(float(self.c_speed2.max())) if len(self.c_speed2) else 0.0
            self.skin = min(max(self.skin_base, 2.0 * vmax * self.dt * self.skin_steps), 6.0 * self.skin_base)
        elif self.skin != self.skin_base:
            self.skin = self.skin_base
        skin = self.skin
        old = (self.pp_start, self.pp_j, self.pp_shear, self.pw_start, self.pw_w, self.pw_shear,
               self.pp_roll, self.pw_roll)
        rolling = self.rolling_friction > 0
        if S == 0:
            self._empty_lists()
        else:
            pp_start, pp_j = self._sphere_pairs(skin)
            pp_shear = np.zeros((len(pp_j), 3))
            if len(old[0]) == S + 1:
                NB.carry_shear(pp_start, pp_j, pp_shear, old[0], old[1], old[2])
            W = len(self.w_center)
            counts = np.empty(S, np.int64)
            dummy_start = np.zeros(S + 1, np.int64)
            NB.wall_counts(self.s_pos, self.s_rad, skin, self.w_center, self.w_normal, self.w_u, self.w_v,
                           self.w_half, counts, np.zeros(0, np.int64), dummy_start, False)
            pw_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
            pw_w = np.empty(int(pw_start[-1]), np.int64)
            if W:
                NB.wall_counts(self.s_pos, self.s_rad, skin, self.w_center, self.w_normal, self.w_u,
                               self.w_v, self.w_half, counts, pw_w, pw_start, True)
            pw_shear = np.zeros((len(pw_w), 3))
            if len(old[3]) == S + 1:
                NB.carry_shear(pw_start, pw_w, pw_shear, old[3], old[4], old[5])
            pp_roll = np.zeros((len(pp_j), 3))
            pw_roll = np.zeros((len(pw_w), 3))
            if rolling and len(old[0]) == S + 1:
                NB.carry_shear(pp_start, pp_j, pp_roll, old[0], old[1], old[6])
                NB.carry_shear(pw_start, pw_w, pw_roll, old[3], old[4], old[7])
            self.pp_start, self.pp_j, self.pp_shear = pp_start, pp_j, pp_shear
            self.pw_start, self.pw_w, self.pw_shear = pw_start, pw_w, pw_shear
            self.pp_roll, self.pw_roll = pp_roll, pw_roll
        self.pp_force = np.zeros((len(self.pp_j), 3))
        self.pp_point = np.zeros((len(self.pp_j), 3))
        self.pw_force = np.zeros((len(self.pw_w), 3))
        self.pw_point = np.zeros((len(self.pw_w), 3))
        self._mark_rows()
        # the pairs where each sphere is the higher one, only to order each clump's entries
        rv_start = np.zeros(S + 1, np.int64)
        rv_pair = np.zeros(len(self.pp_j), np.int64)
        NB.reverse_index(self.pp_start, self.pp_j, rv_start, rv_pair, np.zeros(S, np.int64))
        self.pp_i = np.repeat(np.arange(S, dtype=np.int64), np.diff(self.pp_start))
        self.pw_i = np.repeat(np.arange(S, dtype=np.int64), np.diff(self.pw_start))
        per_sphere = np.diff(self.pp_start) + np.diff(rv_start) + np.diff(self.pw_start)
        per_clump = np.add.reduceat(per_sphere, self.c_sph_start[:-1]) if S else np.zeros(self.n_clumps, np.int64)
        self.ce_start = np.concatenate([[0], np.cumsum(per_clump)]).astype(np.int64)
        self.ce = np.empty(int(self.ce_start[-1]), np.int64)
        NB.clump_entries(self.c_sph_start, self.pp_start, rv_start, rv_pair, self.pw_start,
                         self.ce_start, self.ce)
        self.s_ref[:] = self.s_pos
        self.w_disp[:] = 0.0
        self.n_rebuilds += 1

    def _sphere_pairs(self, skin: float):
        """Candidate sphere pairs (CSR: pp_start (S + 1,), pp_j) with a gap below skin [m]: clump
        pairs from a cell grid on the clumps' bounding spheres, then their spheres."""
        C, S = self.n_clumps, len(self.s_rad)
        c_bound = np.empty(C)
        NB.clump_bounds(self.c_pos, self.c_sph_start, self.s_pos, self.s_rad, c_bound)
        cell = 2.0 * float(c_bound.max()) + skin
        lo = self.c_pos.min(axis=0) - 1e-9
        hi = self.c_pos.max(axis=0) + 1e-9
        dims = np.maximum(np.ceil((hi - lo) / cell).astype(np.int64), 1)
        while np.prod(dims) > max(4 * C, 4096):
            cell *= 1.5
            dims = np.maximum(np.ceil((hi - lo) / cell).astype(np.int64), 1)
        cell_of = np.empty(C, np.int64)
        cell_start = np.empty(int(np.prod(dims)) + 1, np.int64)
        cell_items = np.empty(C, np.int64)
        NB.bin_points(self.c_pos, lo, cell, dims, cell_of, cell_start, cell_items)
        counts = np.empty(C, np.int64)
        no_start = np.zeros(C + 1, np.int64)
        NB.clump_pair_counts(self.c_pos, c_bound, skin, dims, cell_of, cell_start, cell_items, counts,
                             np.zeros(0, np.int64), no_start, False)
        cp_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        cp_b = np.empty(int(cp_start[-1]), np.int64)
        NB.clump_pair_counts(self.c_pos, c_bound, skin, dims, cell_of, cell_start, cell_items, counts,
                             cp_b, cp_start, True)
        # one narrow-phase pass: each sphere writes into room for every sphere of its paired clumps
        per_clump = np.diff(self.c_sph_start)
        reach = np.concatenate([[0], np.cumsum(per_clump[cp_b])]).astype(np.int64)
        room = (reach[cp_start[1:]] - reach[cp_start[:-1]])[self.s_owner]
        room_start = np.concatenate([[0], np.cumsum(room)]).astype(np.int64)
        if len(self._pair_room) < room_start[-1]:
            # kept between rebuilds: a fresh buffer of this size costs its page faults every time
            self._pair_room = np.empty(int(1.25 * room_start[-1]), np.int64)
        scratch = self._pair_room
        counts = np.empty(S, np.int64)
        NB.pair_counts(self.s_pos, self.s_rad, self.s_owner, self.c_pos, c_bound, self.c_sph_start,
                       cp_start, cp_b, skin, counts, scratch, room_start)
        pp_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        pp_j = np.empty(int(pp_start[-1]), np.int64)
        NB.compact_segments(scratch, room_start, pp_start, pp_j)
        return pp_start, pp_j

    def run(self, n_steps: int) -> None:
        """Advance n_steps time steps (rebuilding neighbours as needed)."""
        left = int(n_steps)
        while left > 0:
            status = K.advance(
                left, self.dt, self.gravity, self.damping, self.damp_gravity, self.damp_free_flight,
                0.5 * self.skin,
                self.speed_limit,
                self.c_pos, self.c_quat, self.c_vel, self.c_angmom, self.c_angvel, self.c_mass,
                self.c_inertia, self.c_force, self.c_torque, self.c_fixed, self.c_sph_start,
                self.c_disp2, self.c_speed2,
                self.s_local, self.s_pos, self.s_ref, self.s_rad, self.s_owner, self.s_mat,
                self.pp_i, self.pp_j, self.pp_shear, self.pp_force, self.pp_point, self.pp_on,
                self.ce_start, self.ce,
                self.pw_i, self.pw_w, self.pw_shear, self.pw_force, self.pw_point, self.pw_on,
                self.w_center, self.w_normal, self.w_u, self.w_v, self.w_half, self.w_vel, self.w_mat,
                self.w_force, self.w_torque, self.w_force_sum, self.w_disp,
                self.kn_tab, self.ks_tab, self.mu_tab, self._counters, self._overlap_watch,
                self.pp_roll, self.pw_roll,
                *self._effect_args())
            done = int(self._counters[0])
            self.steps += done
            self.time += done * self.dt
            self.w_force_steps += done
            self.n_contacts = int(self._counters[1])
            left -= done
            if status == K.STATUS_UNSTABLE:
                raise SimulationError(self._instability_message())
            if status == K.STATUS_REBUILD:
                self.rebuild()

    def _effect_args(self):
        if not self.effects_on:
            return (False, 0.0, 0.0, 0.0, 0.0)
        e_star, g_star = self.hertz_moduli() if self.hertz_shear_modulus > 0 else (0.0, 0.0)
        return (True, self.viscous_damping, self.rolling_friction, e_star, g_star)

    def run_time(self, duration: float) -> None:
        self.run(int(np.ceil(duration / self.dt - 1e-9)))

    def _instability_message(self) -> str:
        finite = bool(np.all(np.isfinite(self.c_vel)) and np.all(np.isfinite(self.c_pos)))
        vmax = float(np.sqrt(np.nanmax(self.c_speed2))) if len(self.c_speed2) else 0.0
        what = "non-finite velocities or positions" if not finite else f"a clump speed of {vmax:.3g} m/s"
        return (f"simulation unstable at t={self.time:.6g} s (step {self.steps}): {what} "
                f"(limit {self.speed_limit} m/s). Likely cause: time step {self.dt:.3g} s too large for the "
                f"stiffness (critical {self.dt_critical:.3g} s), or large initial overlaps between clumps "
                "or with a wall. Reduce dt or stiffness, or start from a looser packing.")

    # ----- observables ----------------------------------------------------------------------
    @property
    def max_overlap_ratio(self) -> float:
        """Largest overlap of any contact over the smaller radius of its two spheres (a sphere's own
        against a wall), over every step since the last reset_overlap_watch()."""
        return float(self._overlap_watch[0])

    def reset_overlap_watch(self) -> None:
        self._overlap_watch[0] = 0.0

    @property
    def n_clumps(self) -> int:
        return len(self.c_mass)

    @property
    def n_spheres(self) -> int:
        return len(self.s_rad)

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy [J]."""
        et = 0.5 * float(np.sum(self.c_mass * np.sum(self.c_vel ** 2, axis=1)))
        er = 0.5 * float(np.sum(self.c_angmom * self.c_angvel))
        return et + er

    def angular_momentum(self) -> np.ndarray:
        """Total angular momentum about the origin (3,) [kg m2/s]."""
        return self.c_angmom.sum(axis=0) + np.cross(self.c_pos, self.c_mass[:, None] * self.c_vel).sum(axis=0)

    def wall_force(self, wall) -> np.ndarray:
        """Force (3,) [N] the spheres exerted on a wall in the last step."""
        return self.w_force[self._wall_index(wall)].copy()

    def mean_wall_force(self, wall, reset: bool = True) -> np.ndarray:
        """Mean force (3,) [N] on a wall over the steps since the last reset."""
        w = self._wall_index(wall)
        f = self.w_force_sum[w] / max(self.w_force_steps, 1)
        if reset:
            self.w_force_sum[:] = 0.0
            self.w_force_steps = 0
        return f

    def active_contacts(self):
        """Active sphere-sphere contacts of the last step: (i (C,), j (C,), force on i (C, 3) [N],
        point (C, 3) [m])."""
        f = self.pp_force
        act = np.flatnonzero(np.any(f != 0.0, axis=1))
        i = np.searchsorted(self.pp_start, act, side="right") - 1
        return i, self.pp_j[act], f[act].copy(), self.pp_point[act].copy()

    def active_wall_contacts(self):
        """Active sphere-wall contacts: (sphere (C,), wall (C,), force on sphere (C, 3), point (C, 3))."""
        f = self.pw_force
        act = np.flatnonzero(np.any(f != 0.0, axis=1))
        i = np.searchsorted(self.pw_start, act, side="right") - 1
        return i, self.pw_w[act], f[act].copy(), self.pw_point[act].copy()

    def contacts_per_clump(self) -> np.ndarray:
        """Number of active contacts (with other clumps and walls) of each clump (N,)."""
        n = np.zeros(self.n_clumps, np.int64)
        i, j, _, _ = self.active_contacts()
        np.add.at(n, self.s_owner[i], 1)
        np.add.at(n, self.s_owner[j], 1)
        si, _, _, _ = self.active_wall_contacts()
        np.add.at(n, self.s_owner[si], 1)
        return n

    # ----- editing --------------------------------------------------------------------------
    def remove_clumps(self, remove) -> None:
        """Delete the clumps where the boolean mask remove (N,) is True; shear history of the
        remaining contacts is kept."""
        remove = np.asarray(remove, dtype=bool).reshape(self.n_clumps)
        keep_c = ~remove
        keep_s = keep_c[self.s_owner]
        new_c = np.cumsum(keep_c) - 1
        new_s = np.cumsum(keep_s) - 1
        # old pair lists in the new numbering (order is preserved, so they stay sorted)
        pi = np.repeat(np.arange(self.n_spheres), np.diff(self.pp_start))
        keep_p = keep_s[pi] & keep_s[self.pp_j]
        wi = np.repeat(np.arange(self.n_spheres), np.diff(self.pw_start))
        keep_w = keep_s[wi]
        S2 = int(keep_s.sum())
        pp_start = np.zeros(S2 + 1, np.int64)
        np.add.at(pp_start, new_s[pi[keep_p]] + 1, 1)
        pw_start = np.zeros(S2 + 1, np.int64)
        np.add.at(pw_start, new_s[wi[keep_w]] + 1, 1)
        self.pp_start, self.pp_j = np.cumsum(pp_start), new_s[self.pp_j[keep_p]]
        self.pp_shear = self.pp_shear[keep_p]
        self.pw_start, self.pw_w, self.pw_shear = np.cumsum(pw_start), self.pw_w[keep_w], self.pw_shear[keep_w]
        self.pp_roll, self.pw_roll = self.pp_roll[keep_p], self.pw_roll[keep_w]
        for name in ("c_pos", "c_quat", "c_vel", "c_angmom", "c_angvel", "c_mass", "c_inertia",
                     "c_template", "c_material", "c_fixed", "c_force", "c_torque", "c_disp2", "c_speed2"):
            setattr(self, name, getattr(self, name)[keep_c].copy())
        counts = np.diff(self.c_sph_start)[keep_c]
        self.c_sph_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        for name in ("s_local", "s_rad", "s_mat", "s_pos", "s_ref"):
            setattr(self, name, getattr(self, name)[keep_s].copy())
        self.s_owner = new_c[self.s_owner[keep_s]]
        self.rebuild()

    def add_clumps(self, template_ids, positions, quaternions, velocities=None, mass_scale: float = 1.0,
                   material: int = 0) -> None:
        """Append clumps: template_ids (n,), positions (n, 3) [m], quaternions (n, 4), velocities
        (n, 3) [m/s] (default at rest), no spin; masses and inertias x mass_scale. The time step is
        kept; existing contacts and their shear history are kept."""
        tid = np.asarray(template_ids, dtype=np.int64).reshape(-1)
        n = len(tid)
        if n == 0:
            return
        if tid.min() < 0 or tid.max() >= len(self.templates):
            raise InputError("template id out of range")
        q = np.array(quaternions, dtype=np.float64).reshape(n, 4)
        vel = np.zeros((n, 3)) if velocities is None else np.array(velocities, float).reshape(n, 3)
        new = {
            "c_pos": np.array(positions, dtype=np.float64).reshape(n, 3),
            "c_quat": q / np.linalg.norm(q, axis=1, keepdims=True),
            "c_vel": vel,
            "c_angmom": np.zeros((n, 3)), "c_angvel": np.zeros((n, 3)),
            "c_mass": mass_scale * np.array([self.templates[t].mass for t in tid], dtype=np.float64),
            "c_inertia": mass_scale * np.array([self.templates[t].inertia for t in tid],
                                               dtype=np.float64).reshape(n, 3),
            "c_template": tid, "c_material": np.full(n, int(material), np.int64),
            "c_fixed": np.zeros(n, np.bool_), "c_force": np.zeros((n, 3)), "c_torque": np.zeros((n, 3)),
            "c_disp2": np.zeros(n), "c_speed2": np.sum(vel ** 2, axis=1),
        }
        first = self.n_clumps
        for name, arr in new.items():
            setattr(self, name, np.concatenate([getattr(self, name), arr.astype(getattr(self, name).dtype)]))
        counts = np.array([self.templates[t].n_spheres for t in tid], dtype=np.int64)
        S0 = self.n_spheres
        self.c_sph_start = np.concatenate([self.c_sph_start, self.c_sph_start[-1] + np.cumsum(counts)])
        self.s_local = np.concatenate([self.s_local] + [self.templates[t].centers for t in tid])
        self.s_rad = np.concatenate([self.s_rad] + [self.templates[t].radii for t in tid])
        self.s_owner = np.concatenate([self.s_owner, np.repeat(np.arange(first, first + n, dtype=np.int64), counts)])
        self.s_mat = np.concatenate([self.s_mat, np.full(int(counts.sum()), int(material), np.int64)])
        S = len(self.s_rad)
        self.s_pos = np.concatenate([self.s_pos, np.zeros((S - S0, 3))])
        self.s_ref = np.concatenate([self.s_ref, np.zeros((S - S0, 3))])
        # the new spheres have no candidates yet: extend the lists so the history carries over
        self.pp_start = np.concatenate([self.pp_start, np.full(S - S0, self.pp_start[-1], np.int64)])
        self.pw_start = np.concatenate([self.pw_start, np.full(S - S0, self.pw_start[-1], np.int64)])
        self._refresh_spheres()
        self.rebuild()

    # ----- checkpoints ----------------------------------------------------------------------
    _STATE = ("c_pos", "c_quat", "c_vel", "c_angmom", "c_angvel", "c_mass", "c_inertia", "c_template",
              "c_material", "c_fixed", "c_sph_start", "s_local", "s_rad", "s_owner", "s_mat",
              "w_center", "w_normal", "w_u", "w_v", "w_half", "w_vel", "w_mat", "w_force",
              "pp_start", "pp_j", "pp_shear", "pw_start", "pw_w", "pw_shear")
    # written since the optional effects; older checkpoints load with zeros
    _STATE_OPTIONAL = ("pp_roll", "pw_roll", "pp_force", "pp_point", "pw_force", "pw_point")

    def save(self, path, extra: dict | None = None) -> None:
        """Write the whole state to an .npz checkpoint (atomically; no pickle)."""
        meta = {
            "format": CHECKPOINT_FORMAT, "time": self.time, "steps": self.steps, "dt": self.dt,
            "skin": self.skin, "skin_base": self.skin_base, "skin_steps": self.skin_steps, "damping": self.damping, "damp_gravity": self.damp_gravity,
            "gravity": self.gravity.tolist(), "speed_limit": self.speed_limit,
            "damp_free_flight": self.damp_free_flight,
            "effects": {"viscous_damping": self.viscous_damping, "rolling_friction": self.rolling_friction,
                        "hertz_shear_modulus": self.hertz_shear_modulus},
            "materials": [asdict(m) for m in self.materials], "wall_names": self.wall_names,
            "friction_pairs": [[a, b, mu] for (a, b), mu in sorted(self.friction_pairs.items())],
            "templates": [t.to_dict() for t in self.templates], "extra": extra or {},
        }
        arrays = {k: getattr(self, k) for k in self._STATE + self._STATE_OPTIONAL}
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(json.dumps(meta)), **arrays)
        atomic_write(path, buf.getvalue(), "wb")

    @classmethod
    def load(cls, path) -> "Simulation":
        """Restore a checkpoint written by save(); the run continues exactly as uninterrupted."""
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in cls._STATE}
                for k in cls._STATE_OPTIONAL:
                    arrays[k] = z[k] if k in z.files else np.zeros((len(arrays[k[:2] + "_shear"]), 3))
        except FileNotFoundError:
            raise InputError(f"{path}: checkpoint not found") from None
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"{path}: not an arrester checkpoint ({exc})") from None
        if meta.get("format") != CHECKPOINT_FORMAT:
            raise InputError(f"{path}: not an arrester checkpoint (format {meta.get('format')!r})")
        sim = cls.__new__(cls)
        sim.templates = [ClumpTemplate.from_dict(t) for t in meta["templates"]]
        sim.materials = [Material(**m) for m in meta["materials"]]
        sim.friction_pairs = {(int(a), int(b)): float(mu) for a, b, mu in meta.get("friction_pairs", [])}
        for k, v in arrays.items():
            setattr(sim, k, np.array(v))
        half = arrays["w_half"].reshape(len(meta["wall_names"]), -1)
        walls = [Wall(nm, arrays["w_center"][k], arrays["w_normal"][k], arrays["w_u"][k], arrays["w_v"][k],
                      half[k, :2], arrays["w_vel"][k], int(arrays["w_mat"][k]),
                      float(half[k, 2]) if half.shape[1] > 2 else 0.0)
                 for k, nm in enumerate(meta["wall_names"])]
        sim._set_walls(walls)
        sim.w_force = np.array(arrays["w_force"])
        sim.gravity = np.asarray(meta["gravity"], float)
        sim.damping, sim.damp_gravity = float(meta["damping"]), bool(meta["damp_gravity"])
        sim.damp_free_flight = bool(meta.get("damp_free_flight", True))
        sim.speed_limit, sim.skin = float(meta["speed_limit"]), float(meta["skin"])
        sim.skin_base = float(meta.get("skin_base", sim.skin))
        sim.skin_steps = int(meta.get("skin_steps", 0))
        fx = meta.get("effects", {})
        sim.viscous_damping = float(fx.get("viscous_damping", 0.0))
        sim.rolling_friction = float(fx.get("rolling_friction", 0.0))
        sim.hertz_shear_modulus = float(fx.get("hertz_shear_modulus", 0.0))
        sim._update_tables()
        sim.dt_critical = sim.critical_time_step()
        sim.dt = float(meta["dt"])
        sim.time, sim.steps = float(meta["time"]), int(meta["steps"])
        sim.n_contacts, sim.n_rebuilds = 0, 0
        sim.extra = meta.get("extra", {})
        n, S = len(sim.c_mass), len(sim.s_rad)
        sim._counters = np.zeros(2, np.int64)
        sim._overlap_watch = np.zeros(1)
        sim._pair_room = np.zeros(0, np.int64)
        sim.c_force, sim.c_torque = np.zeros((n, 3)), np.zeros((n, 3))
        sim.c_disp2, sim.c_speed2 = np.zeros(n), np.zeros(n)
        sim.s_pos, sim.s_ref = np.zeros((S, 3)), np.zeros((S, 3))
        sim._refresh_spheres()
        # the last step's contact forces (for contact counts, force chains) onto the new lists
        last = {k: np.array(arrays[k]) for k in ("pp_force", "pp_point", "pw_force", "pw_point")}
        old_lists = (np.array(sim.pp_start), np.array(sim.pp_j), np.array(sim.pw_start), np.array(sim.pw_w))
        sim.rebuild()
        if len(last["pp_force"]) == len(old_lists[1]) and len(last["pw_force"]) == len(old_lists[3]):
            for a, (start, j) in (("pp", old_lists[:2]), ("pw", old_lists[2:])):
                for b in ("force", "point"):
                    NB.carry_shear(getattr(sim, f"{a}_start"), getattr(sim, f"{a}_w" if a == "pw" else "pp_j"),
                                   getattr(sim, f"{a}_{b}"), start, j, last[f"{a}_{b}"])
            sim._mark_rows()
        sim.n_contacts = int(np.any(sim.pp_force != 0, axis=1).sum() + np.any(sim.pw_force != 0, axis=1).sum())
        return sim
