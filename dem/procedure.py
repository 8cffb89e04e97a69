"""The paper's compression test as a resumable procedure: rainfall, trim, settle, press, record.

A CompressionTest is driven in chunks (``advance(max_steps)``) so that one thread can own it and
apply commands between chunks (the workbench does); ``build_bed()`` and ``press()`` run it to the end.

Numerics (documented in docs/compression.md): while raining and settling, the density is scaled by
``rain_density_scale`` (weight and inertia together: free fall is unchanged and overlaps stay far
below 1 % of a radius), which lengthens the critical step by its square root. While pressing, the
inertia is scaled by ``press_mass_scale`` with gravity divided by the same factor, so every weight
is the true one and only the (quasi-static) dynamics slow down.
"""
from __future__ import annotations

import functools
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from shapes.template import ClumpTemplate, load_library

from .config import SETTINGS, CompressionConfig, bed_mismatches
from .effects import strength
from .engine import Material, Simulation, matrix_from_quat
from .errors import InputError, LayingError
from .measure import bed_surface, solid_fraction
from .walls import box_walls, plate_wall

G = 9.81
# the laying keeps every contact's overlap at or below this fraction of its smaller sphere's radius
# (docs/engine.md, "Laying")
LAYING_OVERLAP_LIMIT = 0.10
# a pebble is placed this far [m] above its first touch: it lands at sqrt(2 g c), 0.063 m/s
LANDING_CLEARANCE = 2e-4
# a column's next pebble waits LANDING_TIME [s] (1.5 x the fall through the clearance) and until every
# clump in its cell is slower than LANDED_SPEED [m/s]; the rainfall may take ROW_TIME_LIMIT [s] a row
LANDING_TIME = 1.5 * math.sqrt(2.0 * LANDING_CLEARANCE / G)
LANDED_SPEED = 0.15
ROW_TIME_LIMIT = 0.15
# a column takes its next pebble only while its pile is within this many grid spacings of the lowest
# column's, so that the columns fill evenly
LEVEL_TOLERANCE = 0.5
PHASES = ("new", "rainfall", "settling", "trimming", "ready", "pressing", "done")
ASSUMED_POROSITY = 0.40
# rainfall rebuilds neighbours about every this many steps of its fastest pebble (Simulation.skin_steps)
RAIN_SKIN_STEPS = 16


def library_for(cfg: CompressionConfig) -> list[ClumpTemplate]:
    """Templates for a bed: cfg.library, else the bundled library when it matches n_main,
    else a library made with the same generator and cfg.n_main."""
    if cfg.library:
        templates = load_library(cfg.library)
    else:
        templates = load_library()
        if any(t.meta.get("n_main") != cfg.n_main for t in templates):
            templates = list(generated_library(cfg.n_templates, cfg.n_main))
    templates = templates[: cfg.n_templates]
    if cfg.density != templates[0].density:
        templates = [rescale_density(t, cfg.density) for t in templates]
    return templates


@functools.lru_cache(maxsize=8)
def generated_library(count: int, n_main: int) -> tuple[ClumpTemplate, ...]:
    """The bundled library's generator (seed 1) at another n_main: count templates, made once per
    process (about 20 s for 50 on one core: each goes through the photo pipeline)."""
    from shapes.library import make_library
    return tuple(t for t, _ in make_library(count=count, seed=1, n_main=n_main))


def press_steps_at_least(cfg: CompressionConfig, templates=None) -> tuple[int, float]:
    """(steps, dt) of cfg's press with the linear contact law: the press's time steps at the least
    and the largest time step it can have [s], from the lightest template's translational critical
    step sqrt(m / k) (the rotational one and the bed's contacts make the real step smaller: 1.5 x on
    the tiny scene). Soft Hertz contacts can take longer steps: this bounds the baseline's press."""
    templates = templates if templates is not None else library_for(cfg)
    m_min = min(t.mass for t in templates) * cfg.press_mass_scale
    dt = cfg.dt_safety * math.sqrt(m_min / max(cfg.kn, cfg.ks))
    return int(math.ceil(cfg.press_depth / cfg.plate_velocity / dt)), dt


def too_wide_for_rainfall(templates, grid_spacing: float) -> float | None:
    """The largest width [m] of templates when it is over grid_spacing [m] (one rainfall grid cell,
    which holds one falling pebble), else None."""
    across = 2.0 * max(t.bounding_radius for t in templates)
    return across if across > grid_spacing else None


def rescale_density(t: ClumpTemplate, density: float) -> ClumpTemplate:
    f = density / t.density
    return replace(t, mass=t.mass * f, inertia=t.inertia * f, density=density)


class CompressionTest:
    """One bed and its pressing. Phases: new -> rainfall -> settling -> trimming -> ready ->
    pressing -> done. ``record`` holds the force-displacement samples."""

    def __init__(self, cfg: CompressionConfig, templates: list[ClumpTemplate] | None = None):
        self.cfg = cfg.check()
        self.templates = list(templates) if templates is not None else library_for(cfg)
        if not self.templates:
            raise InputError("the template library is empty")
        self.phase = "new"
        self.progress = 0.0
        self.sim: Simulation | None = None
        self.porosity: float | None = None
        self.bed_height: float | None = None
        self.record = {"displacement_mm": [], "force_N": [], "contacts": [], "time_s": []}
        self.effects_applied = False
        self.laying_overlap_ratio = 0.0
        self._settle_start = 0.0
        self._settle_steps = 0
        self._settle_stage = ""
        self._pending = None
        self.mass_scale = 1.0  # masses and inertias over the true ones (_scale_mass)
        self.settle_reached = ()  # settle_state() when the last settling stage ended
        self.rng = np.random.default_rng(cfg.seed)

    # ----- building the bed -------------------------------------------------------------------
    def _materials(self, building: bool = False):
        c = self.cfg
        mu = c.rain_friction if building and c.rain_friction >= 0 else c.friction
        wall_mu = c.friction if c.wall_friction < 0 else c.wall_friction
        if building and c.rain_friction >= 0:
            wall_mu = c.rain_friction
        return [Material(c.kn, c.ks, mu), Material(c.kn, c.ks, wall_mu)]

    @property
    def laying_damping(self) -> float:
        """Local damping while the bed is rained and settled (rain_damping, or damping)."""
        c = self.cfg
        return c.rain_damping if c.rain_damping >= 0 else c.damping

    def start_build(self) -> None:
        """Place the pebbles on the rainfall grid and let them fall."""
        c = self.cfg
        lx, ly, lz = c.box_size
        s = c.grid_spacing
        across = too_wide_for_rainfall(self.templates, s)
        if across is not None:
            raise InputError(f"setting grid_spacing = {s} m is smaller than the largest pebble "
                             f"({across:.4f} m across); raise it")
        nx, ny = int(lx // s), int(ly // s)
        if nx < 1 or ny < 1:
            raise InputError(f"setting box_size {list(c.box_size)} is smaller than one rainfall grid cell")
        self._check_landing_overlap()
        mean_volume = float(np.mean([t.volume for t in self.templates]))
        n = int(math.ceil(1.15 * lx * ly * c.layer_thickness * (1 - ASSUMED_POROSITY) / mean_volume))
        if c.max_clumps:
            n = min(n, c.max_clumps)
        k = np.arange(n)
        # the box is divided into nx x ny cells of at least grid_spacing; each pebble is placed at a
        # random point of its cell as far as its size lets it, so that the pebbles reach the whole
        # floor and the walls, as a scattering rainfall does (a pebble placed gently keeps its x, y)
        wx, wy = lx / nx, ly / ny
        self._cell_half = 0.5 * max(wx, wy)
        self._grid = (nx, ny, wx, wy)
        pos = np.column_stack([(k % nx + 0.5) * wx, ((k // nx) % ny + 0.5) * wy, (k // (nx * ny) + 0.5) * s])
        tid = self.rng.integers(0, len(self.templates), n)
        quat = self.rng.normal(size=(n, 4))
        reach = np.array([t.bounding_radius for t in self.templates])[tid]
        margin = np.column_stack([wx / 2 - reach, wy / 2 - reach])
        pos[:, :2] += self.rng.uniform(-1.0, 1.0, (n, 2)) * margin
        # side walls reach above the highest placed pebble, as a guide
        walls = box_walls(c.box_size, height=max(lz, 2.0 * c.layer_thickness + s), material=1)
        # the whole unbalanced force is damped (Eq. 14-15), but only for clumps in contact, so that
        # pebbles fall at 1 g between collisions
        self.sim = Simulation(self.templates, tid, pos, quat, walls, materials=self._materials(True),
                              damping=self.laying_damping, damp_gravity=True, dt_safety=c.dt_safety)
        self.sim.damp_free_flight = False
        self.sim.skin_steps = RAIN_SKIN_STEPS
        self._scale_mass(c.rain_density_scale, keep_weight=False)
        if c.laying_effects:
            self._apply_effects()
        # Each grid cell is a column of pebbles that wait outside the simulation. A column's next
        # pebble is placed, at rest, LANDING_CLEARANCE above the first point where it would touch the
        # pile if dropped straight down, once the column's last pebble has landed and its cell is calm:
        # every pebble lands at sqrt(2 g clearance) whatever the bed's height (docs/engine.md, "Laying").
        cells = nx * ny
        self._pending = {"tid": tid, "pos": pos, "quat": quat, "column": k % cells, "next": 0}
        self._column_last = np.full(cells, -1, np.int64)
        self._column_placed_at = np.zeros(cells)
        self.sim.remove_clumps(np.ones(n, bool))
        self.sim.reset_overlap_watch()
        self.laying_overlap_ratio = 0.0
        rows = int(math.ceil(n / cells))
        self._release_pending()
        self._begin_settle("rainfall", rows * ROW_TIME_LIMIT + c.settle_max_time)

    def _spheres_by_column(self) -> None:
        """Index the simulated spheres by the rainfall cell their centre lies over: a column's
        neighbourhood (its cell and the eight around it) holds every sphere that its next pebble
        or its calm check can reach (a pebble is at most one cell across)."""
        sim = self.sim
        nx, ny, wx, wy = self._grid
        ix = np.clip((sim.s_pos[:, 0] // wx).astype(np.int64), 0, nx - 1)
        iy = np.clip((sim.s_pos[:, 1] // wy).astype(np.int64), 0, ny - 1)
        cell = (iy * nx + ix).astype(np.int16 if nx * ny < 2 ** 15 else np.int64)
        self._by_cell = np.argsort(cell, kind="stable")
        self._cell_start = np.searchsorted(cell[self._by_cell], np.arange(nx * ny + 1))

    def _near_column(self, column: int) -> np.ndarray:
        """Indices of the spheres over a column's cell and its eight neighbours (_spheres_by_column)."""
        nx, ny, _, _ = self._grid
        cx, cy = column % nx, column // nx
        parts = [self._by_cell[self._cell_start[q]:self._cell_start[q + 1]]
                 for y in range(max(cy - 1, 0), min(cy + 2, ny)) for x in range(max(cx - 1, 0), min(cx + 2, nx))
                 for q in (y * nx + x,)]
        return np.concatenate(parts)

    def _drop_height(self, template_id: int, xy, quat, column: int) -> float:
        """Height [m] of a pebble's centre where, lowered straight down at xy (2,) [m] (in its
        column's cell) with orientation quat (4,), it first touches a simulated sphere or the floor."""
        sim, tpl = self.sim, self.templates[template_id]
        local = tpl.centers @ matrix_from_quat(quat).T
        rad = tpl.radii
        lowest = float(np.max(rad - local[:, 2]))
        if sim.n_spheres:
            reach = tpl.bounding_radius + float(sim.s_rad.max())
            cand = self._near_column(column)
            near = cand[np.all(np.abs(sim.s_pos[cand, :2] - xy) < reach, axis=1)]
            if len(near):
                other, r_other = sim.s_pos[near], sim.s_rad[near]
                gap2 = np.sum((xy + local[:, None, :2] - other[None, :, :2]) ** 2, axis=2)
                touch2 = (rad[:, None] + r_other[None, :]) ** 2
                hit = gap2 < touch2
                if hit.any():
                    z = other[None, :, 2] + np.sqrt(np.where(hit, touch2 - gap2, 0.0)) - local[:, 2:3]
                    lowest = max(lowest, float(np.max(np.where(hit, z, -np.inf))))
        return lowest

    def _column_ready(self, column: int, xy) -> bool:
        """Whether a column's next pebble may be placed: its last one has had LANDING_TIME to land, and every
        clump reaching into the column's cell (centre xy (2,) [m]) moves slower than LANDED_SPEED, so
        that nothing can rise into the new pebble's clearance before it lands."""
        sim = self.sim
        if self._column_last[column] >= 0 and sim.time - self._column_placed_at[column] < LANDING_TIME:
            return False
        if not sim.n_spheres:
            return True
        reach = self._cell_half + float(sim.s_rad.max())
        cand = self._near_column(column)
        near = cand[np.all(np.abs(sim.s_pos[cand, :2] - xy) < reach, axis=1)]
        if not len(near):
            return True
        owners = np.unique(sim.s_owner[near])
        return float(np.sqrt(sim.c_speed2[owners].max())) < LANDED_SPEED

    def _waiting_heads(self) -> tuple[list[tuple[int, int]], list[float]]:
        """Each column's next waiting pebble, (column, queue index), and the height [m] its centre
        would be placed at (_drop_height), for the columns that still have one."""
        pend = self._pending
        heads, heights = [], []
        self._spheres_by_column()
        for col in range(len(self._column_last)):
            left = np.flatnonzero(pend["column"][pend["next"]:] == col)
            if len(left):
                k = pend["next"] + int(left[0])
                heads.append((col, k))
                heights.append(self._drop_height(int(pend["tid"][k]), pend["pos"][k, :2], pend["quat"][k], col))
        return heads, heights

    def _release_pending(self) -> None:
        """Place the next waiting pebble of every column that is ready (_column_ready) and within half a
        grid spacing of the lowest column."""
        pend = self._pending
        if pend is None or pend["next"] >= len(pend["tid"]):
            return
        # the columns fill evenly (a pebble is placed only where the pile is within half a grid
        # spacing of its lowest column), so no column grows into a tower against a wall
        heads, heights = self._waiting_heads()
        if not heads:
            return
        lowest = min(heights)
        take, drop_z = [], []
        for (col, k), z in zip(heads, heights):
            if z <= lowest + LEVEL_TOLERANCE * self.cfg.grid_spacing and self._column_ready(col, pend["pos"][k, :2]):
                take.append(k)
                drop_z.append(z)
        if not take:
            return
        order = np.argsort(take)
        take = np.array(take)[order]
        pos = pend["pos"][take].copy()
        pos[:, 2] = np.array(drop_z)[order] + LANDING_CLEARANCE
        first = self.sim.n_clumps
        self.sim.add_clumps(pend["tid"][take], pos, pend["quat"][take], np.zeros((len(take), 3)),
                            mass_scale=self.mass_scale)
        cols = pend["column"][take]
        self._column_last[cols] = first + np.arange(len(take))
        self._column_placed_at[cols] = self.sim.time
        # the columns are filled row by row: a taken pebble leaves the queue as a hole, marked by
        # its column -1, and the queue's head moves past the holes
        pend["column"] = pend["column"].copy()
        pend["column"][take] = -1
        while pend["next"] < len(pend["tid"]) and pend["column"][pend["next"]] < 0:
            pend["next"] += 1
        if pend["next"] >= len(pend["tid"]):
            # every pebble placed: the pile settles for settle_max_time at most from here
            self._settle_start = self.sim.time
            self._settle_max = self.cfg.settle_max_time

    @property
    def pending_clumps(self) -> int:
        """Pebbles of the rainfall still waiting to be placed."""
        if self._pending is None:
            return 0
        return int(np.count_nonzero(self._pending["column"][self._pending["next"]:] >= 0))

    def _scale_mass(self, factor: float, keep_weight: bool) -> None:
        """Multiply masses and inertias (relative to the true ones) by factor; with keep_weight the
        gravity is divided by it so that weights stay true."""
        sim = self.sim
        true_mass = np.array([self.templates[t].mass for t in sim.c_template])
        true_inertia = np.array([self.templates[t].inertia for t in sim.c_template]).reshape(-1, 3)
        old = sim.c_mass / true_mass
        sim.c_mass = true_mass * factor
        sim.c_inertia = true_inertia * factor
        sim.c_angmom = sim.c_angmom * (factor / old[:, None])
        sim.gravity = np.array([0.0, 0.0, -G / factor if keep_weight else -G])
        sim.dt_critical = sim.critical_time_step()
        sim.dt = self.cfg.dt_safety * sim.dt_critical
        self.mass_scale = factor

    def _begin_settle(self, phase: str, max_time: float) -> None:
        self.phase = phase
        self._settle_start = self.sim.time
        self._settle_steps = 0
        self._settle_max = max_time
        self.progress = 0.0

    def settle_state(self):
        """(ratio of mean unbalanced force to mean contact force, max clump speed [m/s])."""
        sim = self.sim
        weight = sim.c_mass[:, None] * sim.gravity[None, :]
        unbalanced = np.linalg.norm(sim.c_force + weight, axis=1).mean()
        _, _, f, _ = sim.active_contacts()
        _, _, fw, _ = sim.active_wall_contacts()
        forces = np.concatenate([np.linalg.norm(f, axis=1), np.linalg.norm(fw, axis=1)])
        ratio = float(unbalanced / forces.mean()) if len(forces) else math.inf
        vmax = float(np.sqrt(np.max(np.sum(sim.c_vel ** 2, axis=1)))) if sim.n_clumps else 0.0
        return ratio, vmax

    def _settled(self) -> bool:
        if self.phase == "rainfall" and self.pending_clumps:
            return False
        ratio, vmax = self.settle_state()
        return ratio < self.cfg.settle_ratio and vmax < self.cfg.settle_speed

    def _advance_settle(self, max_steps: int) -> bool:
        # The checks (pebble release, settle criterion) fall every `check` steps counted from the
        # phase's start, whatever the chunks: the same settings give the same bed from the command
        # line and from the workbench, whose chunks follow the wall clock.
        sim = self.sim
        check = max(1, int(2e-3 / sim.dt))
        done = 0
        while done < max_steps:
            into = self._settle_steps % check
            if into == 0 and self.phase == "rainfall":
                self._release_pending()
            k = min(check - into, max_steps - done)
            sim.run(k)
            done += k
            self._settle_steps += k
            self._check_laying_overlap()
            if self._settle_steps % check:
                break
            elapsed = sim.time - self._settle_start
            self.progress = min(elapsed / self._settle_max, 1.0)
            if self._settled() or elapsed >= self._settle_max:
                self.settle_reached = self.settle_state()
                self._after_settle()
                return self.phase not in ("ready", "done")
        return True

    def _after_settle(self) -> None:
        c = self.cfg
        if self.phase == "rainfall":
            if self.pending_clumps:
                raise InputError(f"the rainfall did not place every pebble within its time ({self._settle_max:.3g} s "
                                 f"simulated): {self.pending_clumps} still wait, the pile never coming to rest "
                                 f"enough to take the next one (pebbles in a cell faster than {LANDED_SPEED:g} m/s). "
                                 f"Raise the damping while the bed is laid (rain_damping, now "
                                 f"{self.laying_damping:g})")
            self._pending = None
            self.sim.skin_steps = 0
            self.phase = "trimming"
            remove = self.sim.c_pos[:, 2] > c.layer_thickness
            if remove.all():
                raise InputError(f"setting layer_thickness = {c.layer_thickness} m is below every pebble")
            self.sim.remove_clumps(remove)
            self._begin_settle("settling", c.settle_max_time)
        elif self.phase == "settling" and self._settle_stage != "true weight":
            # from the scaled density to the pressing scale (true weights, heavier inertia): the bed
            # unloads elastically, so let it relax before the plate is placed on it
            for k, m in enumerate(self._materials()):
                self.sim.set_material(k, m)
            self._scale_mass(c.press_mass_scale, keep_weight=True)
            self._begin_settle("settling", c.settle_max_time)
            self._settle_stage = "true weight"
        elif self.phase == "settling":
            self._measure_bed()
            # the trim keeps pebbles whose centre is below the layer: a surface a pebble's size
            # above that is a pebble in flight
            reach = max(t.bounding_radius for t in self.templates)
            if self.bed_height > c.layer_thickness + 2 * reach:
                _, vmax = self.settle_reached
                raise InputError(
                    f"the bed did not come to rest: its surface is at {self.bed_height:.3g} m for a layer of "
                    f"{c.layer_thickness:g} m, pebbles still moving at up to {vmax:.2g} m/s after settle_max_time "
                    f"= {c.settle_max_time:g} s; nothing takes their energy. Raise damping (now "
                    f"{self.laying_damping:g} while the bed is laid; rain_damping sets that alone) or "
                    "settle_max_time")
            self.phase = "ready"
            self.progress = 1.0

    def predicted_landing_overlap_ratio(self) -> float:
        """The overlap ratio of the heaviest pebble landing on the floor at sqrt(2 g clearance), on
        its smallest ball, with the laying's density scale: v sqrt(m / k) / r (a pebble's first
        impact; pebbles that slide or tip off later land faster, which the run itself watches)."""
        c = self.cfg
        k_wall = 0.5 * c.kn  # two equal elements in series
        speed = math.sqrt(2.0 * G * LANDING_CLEARANCE)
        return max(speed * math.sqrt(t.mass * c.rain_density_scale / k_wall) / float(t.radii.min())
                   for t in self.templates)

    def _check_landing_overlap(self) -> None:
        """Refuse, before anything runs, a laying whose first impacts would pass the overlap bound."""
        ratio = self.predicted_landing_overlap_ratio()
        if ratio > LAYING_OVERLAP_LIMIT:
            c = self.cfg
            works = float(f"{c.rain_density_scale * (0.5 * LAYING_OVERLAP_LIMIT / ratio) ** 2:.2g}")
            raise InputError(
                f"setting rain_density_scale = {c.rain_density_scale:g} with kn = {c.kn:g} N/m would lay the bed "
                f"unphysically: a pebble landing at {math.sqrt(2 * G * LANDING_CLEARANCE):.3f} m/s would overlap "
                f"by {ratio:.3g} of its smallest ball's radius (limit {LAYING_OVERLAP_LIMIT:g}). Use "
                f"rain_density_scale = {works:g} or less, or a stiffer kn")

    def _check_laying_overlap(self) -> None:
        """Stop the laying once a contact's overlap has passed LAYING_OVERLAP_LIMIT of its smaller
        sphere's radius, naming the phase, the step and a density scale that keeps it below."""
        ratio = self.sim.max_overlap_ratio
        self.laying_overlap_ratio = max(self.laying_overlap_ratio, ratio)
        if ratio <= LAYING_OVERLAP_LIMIT:
            return
        c = self.cfg
        advice = []
        if c.rain_density_scale > 1:
            # impact overlaps grow as sqrt(mass): the scale times (limit / ratio)^2, with room
            works = float(f"{c.rain_density_scale * (0.8 * LAYING_OVERLAP_LIMIT / ratio) ** 2:.2g}")
            advice.append(f"lower rain_density_scale (now {c.rain_density_scale:g}; try {works:g})")
        if self.laying_damping < 0.7:
            advice.append(f"raise the damping while the bed is laid (rain_damping, now {self.laying_damping:g})")
        advice.append(f"use a stiffer kn (now {c.kn:g} N/m)")
        raise LayingError(
            f"the bed is not laid physically: in phase {self.phase}, by step {self.sim.steps}, a contact "
            f"overlapped by {ratio:.3g} of its smaller sphere's radius (limit {LAYING_OVERLAP_LIMIT:g}). "
            + (lambda text: text[0].upper() + text[1:])("; or ".join(advice)))

    def _measure_bed(self) -> None:
        sim, c = self.sim, self.cfg
        self.bed_height = bed_surface(sim.s_pos, sim.s_rad)
        lx, ly, _ = c.box_size
        # below the surface by one mean pebble height, so the rough top layer is left out
        top = self.bed_height - float(np.mean([t.extent[2] for t in self.templates]))
        self.porosity = 1.0 - solid_fraction(sim.s_pos, sim.s_rad, (0, 0, 0), (lx, ly, max(top, 1e-3)),
                                             c.porosity_voxel)

    def build_bed(self, progress=None) -> None:
        """Rainfall, trim and settle to the end. progress(phase, fraction) is called per chunk."""
        if self.phase == "new":
            self.start_build()
        while self.advance(20000):
            if progress:
                progress(self.phase, self.progress)

    # ----- pressing ---------------------------------------------------------------------------
    def start_press(self) -> None:
        if self.phase != "ready":
            raise InputError(f"the bed is not ready to press (phase {self.phase}); build it first")
        c, sim = self.cfg, self.sim
        if self.mass_scale != c.press_mass_scale:
            self._scale_mass(c.press_mass_scale, keep_weight=True)
        sim.damping = c.damping
        self._apply_effects()
        lx, ly, _ = c.box_size
        cx, cy = lx / 2, ly / 2
        under = (np.abs(sim.s_pos[:, 0] - cx) < c.plate_size[0] / 2 + sim.s_rad) & \
                (np.abs(sim.s_pos[:, 1] - cy) < c.plate_size[1] / 2 + sim.s_rad)
        top = float(np.max(sim.s_pos[under, 2] + sim.s_rad[under])) if under.any() else self.bed_height
        if "plate" not in sim.wall_names:
            sim.add_wall(plate_wall((cx, cy, top), c.plate_size, material=1, thickness=c.plate_thickness))
        else:
            sim.move_wall("plate", (cx, cy, top))
        sim.set_wall_velocity("plate", (0.0, 0.0, -c.plate_velocity))
        self.plate_start = top
        # base_force_N: the box floor's load, the bed's weight included (an untared load cell under it)
        self.record = {"displacement_mm": [0.0], "force_N": [0.0], "contacts": [0], "time_s": [0.0],
                       "base_force_N": [0.0]}
        if self.rig_stiffness > 0:
            self.record["plate_displacement_mm"] = [0.0]
        self._measured = 0.0
        self._samples = 1
        self._seated = c.seating_force <= 0
        self._seat_at = 0.0
        self._seat_force = 0.0
        self._press_t0 = sim.time
        sim.reset_overlap_watch()
        sim.mean_wall_force("plate", reset=True)
        self.phase = "pressing"
        self.progress = 0.0

    SIDE_WALLS = ("x_min", "x_max", "y_min", "y_max")

    def _apply_effects(self) -> None:
        """Switch on the configured effects for pressing (none: nothing changes). Contact effects
        go to the engine, with the time step re-derived from the new critical step; wall_friction
        gives the four side walls their own material (index 2); rig_compliance acts on the record."""
        sim, fx = self.sim, self.cfg.effects
        beta, mu_r = strength(fx, "viscous_damping"), strength(fx, "rolling_resistance")
        shear_modulus = strength(fx, "hertz_contact")
        if beta > 0 or mu_r > 0 or shear_modulus > 0 or sim.effects_on:
            sim.set_effects(viscous_damping=beta, rolling_friction=mu_r,
                            hertz_shear_modulus=shear_modulus)
            sim.dt = self.cfg.dt_safety * sim.dt_critical
        self._apply_side_wall_material()
        self.effects_applied = True

    def _apply_side_wall_material(self) -> None:
        """Side walls on material 2 with effects.wall_friction when it is set (or was set before)."""
        sim, c = self.sim, self.cfg
        mu_side = strength(c.effects, "wall_friction")
        if mu_side <= 0:
            if len(sim.materials) > 2:  # switched off again: the side walls are walls like the rest
                for w in self.SIDE_WALLS:
                    if w in sim.wall_names:
                        sim.set_wall_material(w, 1)
            return
        side = Material(c.kn, c.ks, mu_side)
        if len(sim.materials) < 3:
            sim.add_material(side)
        else:
            sim.set_material(2, side)
        # the pebble-side wall coefficient is the effect's own, not min(pebbles', walls')
        sim.set_contact_friction(0, 2, side.friction)
        for w in self.SIDE_WALLS:
            if w in sim.wall_names:
                sim.set_wall_material(w, 2)

    @property
    def rig_stiffness(self) -> float:
        """k_rig [N/m] of effects.rig_compliance (0: a rigid machine)."""
        return strength(self.cfg.effects, "rig_compliance")

    def measured_displacement(self, plate_travel: float, force: float) -> float:
        """What the machine reports [m]: plate travel plus the rig's own deflection F / k_rig
        (both counted from the displacement origin: first touch, or the seating load)."""
        k = self.rig_stiffness
        return plate_travel + force / k if k > 0 else plate_travel

    @property
    def plate_displacement(self) -> float:
        """Plate travel since the press started [m]."""
        if self.sim is None or "plate" not in self.sim.wall_names:
            return 0.0
        return self.plate_start - float(self.sim.w_center[self.sim.wall_names.index("plate"), 2])

    def _advance_press(self, max_steps: int) -> bool:
        sim, c = self.sim, self.cfg
        v = c.plate_velocity
        done = 0
        while done < max_steps:
            # steps to the next sample point (the plate speed may change between chunks)
            next_d = self._samples * c.sample_interval
            k = max(1, int(math.ceil((next_d - self.plate_displacement) / (v * sim.dt) - 1e-9)))
            k = min(k, max_steps - done)
            sim.run(k)
            done += k
            d = self.plate_displacement
            rig = self.rig_stiffness > 0
            sample = d + 1e-12 >= next_d or (not rig and self._seated and d - self._seat_at >= c.press_depth)
            if sample:
                # the next sample point beyond the plate: a step that travels further than one
                # sample interval (soft contacts, a fast plate) would otherwise leave the points
                # behind the plate, and the seating origin with them
                self._samples = max(self._samples + 1, int(d / c.sample_interval) + 1)
                base = -float(sim.mean_wall_force("bottom", reset=False)[2])
                f = float(sim.mean_wall_force("plate", reset=True)[2])
                if not self._seated:
                    if f < c.seating_force:
                        if d > c.layer_thickness / 2:
                            raise InputError(f"setting seating_force = {c.seating_force} N was not reached "
                                             f"within half the layer ({d * 1e3:.1f} mm of plate travel)")
                        continue
                    # the displacement origin: the sample point where the plate first carries the
                    # seating load (its nominal position, so that the samples stay on their grid)
                    self._seated, self._seat_at, self._seat_force = True, next_d, f
                    self.record["force_N"][0] = f
                    self.record["base_force_N"][0] = base
                    self.record["time_s"][0] = sim.time - self._press_t0
                    continue
                # with rig_compliance the record is what the machine measures; press_depth then
                # refers to the measured displacement, checked at the samples
                dm = self.measured_displacement(d - self._seat_at, f - self._seat_force)
                self.record["displacement_mm"].append(dm * 1e3)
                self.record["force_N"].append(f)
                self.record["base_force_N"].append(base)
                self.record["contacts"].append(int(sim.n_contacts))
                self.record["time_s"].append(sim.time - self._press_t0)
                if rig:
                    self.record["plate_displacement_mm"].append((d - self._seat_at) * 1e3)
                self._measured = dm
            reached = self._measured if rig else d - self._seat_at
            self.progress = min(reached / c.press_depth, 1.0) if self._seated else 0.0
            if self._seated and reached >= c.press_depth - 1e-12:
                sim.set_wall_velocity("plate", (0.0, 0.0, 0.0))
                self.phase = "done"
                return False
        return True

    def press(self, progress=None) -> dict:
        """Press to press_depth; returns the record."""
        if self.phase == "ready":
            self.start_press()
        while self.advance(20000):
            if progress:
                progress(self.phase, self.progress)
        return self.record

    # ----- driving ----------------------------------------------------------------------------
    def advance(self, max_steps: int) -> bool:
        """Up to max_steps of the current job; False when it has finished (phase ready or done)."""
        if self.phase in ("rainfall", "settling"):
            return self._advance_settle(max_steps)
        if self.phase == "pressing":
            return self._advance_press(max_steps)
        return False

    def set_plate_velocity(self, v: float) -> None:
        SETTINGS["plate_velocity"].check(v)
        self.cfg = replace(self.cfg, plate_velocity=float(v))
        if self.phase == "pressing":
            self.sim.set_wall_velocity("plate", (0.0, 0.0, -v))

    def set_friction(self, mu: float) -> None:
        self.cfg = replace(self.cfg, friction=float(mu)).check()
        if self.sim is not None:
            mats = self._materials()
            for k, m in enumerate(mats):
                self.sim.set_material(k, m)
            if len(self.sim.materials) > 2:
                self._apply_side_wall_material()

    def set_damping(self, alpha: float) -> None:
        self.cfg = replace(self.cfg, damping=float(alpha)).check()
        if self.sim is not None:
            self.sim.damping = float(alpha)

    # ----- results and checkpoints ------------------------------------------------------------
    def force_at(self, displacement_mm: float) -> float:
        """Plate force [N] interpolated at a displacement [mm] of the record."""
        d = np.asarray(self.record["displacement_mm"])
        f = np.asarray(self.record["force_N"])
        if len(d) < 2 or displacement_mm > d[-1] + 1e-9:
            return float("nan")
        return float(np.interp(displacement_mm, d, f))

    def summary(self) -> dict:
        sim, c = self.sim, self.cfg
        f = self.record["force_N"]
        out = {
            "porosity": self.porosity, "bed_height_m": self.bed_height,
            "spheres": sim.n_spheres if sim else 0, "clumps": sim.n_clumps if sim else 0,
            "force_at_max_N": float(f[-1]) if len(f) > 1 else None,
            "max_displacement_mm": float(self.record["displacement_mm"][-1]) if len(f) > 1 else None,
            "plate_velocity_m_s": c.plate_velocity, "layer_thickness_m": c.layer_thickness,
            "friction": c.friction, "damping": c.damping, "seed": c.seed, "n_main": c.n_main,
            "kn": c.kn, "ks": c.ks, "effects": dict(c.effects),
            # the pressing's time step [s], dt_safety x the critical step (a loaded bed's too)
            "dt_safety": c.dt_safety, "time_step_s": sim.dt if sim else None,
            "contacts_at_max": int(self.record["contacts"][-1]) if len(f) > 1 else None,
            "phase": self.phase,
            # largest contact overlap over the smaller sphere's radius while the bed was laid
            # (rainfall, trim, settling) and while it was pressed
            "max_overlap_ratio": {"laying": self.laying_overlap_ratio,
                                  "press": sim.max_overlap_ratio if sim and self.phase in ("pressing", "done")
                                  else None},
        }
        for dmm in (0.9255, 3.5, 4.0, 4.2):
            if len(f) > 1 and dmm <= out["max_displacement_mm"] + 1e-9:
                out[f"force_at_{dmm:g}mm_N".replace(".", "p")] = self.force_at(dmm)
        return out

    def save_bed(self, path) -> None:
        """Checkpoint of the settled bed (phase ready), reusable for any number of presses."""
        if self.phase != "ready":
            raise InputError(f"only a settled bed can be saved (phase {self.phase})")
        self.sim.save(path, extra={"kind": "compression_bed", "config": self.cfg.to_dict(),
                                   "porosity": self.porosity, "bed_height": self.bed_height,
                                   "mass_scale": self.mass_scale,
                                   "max_overlap_ratio": {"laying": self.laying_overlap_ratio},
                                   "settle_reached": list(self.settle_reached)})

    @classmethod
    def from_bed(cls, cfg: CompressionConfig, path) -> "CompressionTest":
        """A test at phase ready on a saved bed, pressed with cfg; no setting of cfg is ignored.

        The PRESS and LIVE settings (dem.config.SETTINGS) apply to the loaded bed: friction, wall
        friction, kn and ks set its materials, damping its local damping, and the time step is
        derived afresh as dt_safety x the bed's critical step with those materials (the checkpoint
        holds the whole state, so any dt_safety in (0, 1] gives a stable step; the bed's own step
        when dt_safety and the stiffnesses are the bed's). A BED setting in which cfg differs from
        the bed's raises InputError naming the setting and the bed's value (dem.config.bed_mismatches):
        a loaded bed cannot be laid again."""
        sim = Simulation.load(path)
        extra = getattr(sim, "extra", {})
        if extra.get("kind") != "compression_bed":
            raise InputError(f"{path}: not a compression bed checkpoint")
        wrong = bed_mismatches(cfg, extra["config"])
        if wrong:
            raise InputError(f"{path}: the bed was " + "; ".join(wrong) + ". A loaded bed keeps what it was "
                             "laid with: build a new bed for these settings, or set them to the bed's")
        test = cls(cfg, templates=sim.templates)
        test.sim = sim
        test.phase = "ready"
        test.progress = 1.0
        test.porosity = extra["porosity"]
        test.bed_height = extra["bed_height"]
        test.mass_scale = extra["mass_scale"]
        # None: a bed file without the laying's overlap record
        test.laying_overlap_ratio = extra.get("max_overlap_ratio", {}).get("laying")
        test.settle_reached = tuple(extra.get("settle_reached", ()))
        # no step yet while the materials change: set_material refuses a step above the new critical one
        sim.dt = 0.0
        for k, m in enumerate(test._materials()):
            sim.set_material(k, m)
        sim.dt = test.cfg.dt_safety * sim.dt_critical
        sim.damping = test.cfg.damping
        return test
