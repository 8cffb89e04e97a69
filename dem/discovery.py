"""Discovery: find where simulated and measured compression curves disagree, name the missing
physical effect, add it and show the gap shrink.

The workflow (``discover``), for a long-form measured file of several tests (plate velocities,
layer thicknesses):

1. A simulation design, fixed before the data are looked at: every test's condition pressed at a
   friction lattice (``friction_levels`` values over ``friction_range``) with the baseline model and
   with every candidate effect at its strength levels. Runs are cached by their full settings, so
   several discoveries on one runs folder share them.
2. A surrogate per model: the design's curves interpolated over (friction, strength), in an
   asinh-transformed force. rig_compliance needs no runs of its own: it maps a rigid curve exactly
   (measured displacement = plate travel + F / k_rig).
3. The baseline friction is fitted to all tests; the residuals are binned over displacement and
   weighed, all tests together, against a noise made of the simulation's scatter across packing
   seeds (baseline pressed on ``noise_seeds`` more beds), the prediction's own error (shared by the
   tests the design presses on the same beds) and the measurement's own scatter (second
   differences, repeated conditions).
4. Every candidate is fitted jointly with friction; its chi-square, AIC, Akaike weight and
   leave-one-condition-out error are compared. ``none`` when no candidate beats the baseline by
   ``aic_margin`` and on held-out conditions (the baseline's chi-square p-value against ``alpha``
   is reported beside it); otherwise the best candidate is added, verified by real runs at its
   fitted strength (or, when they reject it, the candidates a tie declares indistinguishable from
   it), and the gap before and after is reported.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
from bisect import bisect_left
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from shapes.template import atomic_write

from .config import TINY_SCENE, CompressionConfig  # noqa: F401 (TINY_SCENE: the tiny scene's overrides, re-exported)
from .effects import EFFECTS
from .errors import InputError, SimulationError, Stopped
from .studies import (bed_config, bed_key, forget_runs_without_base, read_base_record, read_measured, read_record,
                      run_presses)

# Strength levels of each candidate's design (its "off" point is added where it has one).
DEFAULT_LEVELS: dict[str, tuple[float, ...]] = {
    "viscous_damping": (0.15, 0.4, 0.8),
    "rolling_resistance": (0.05, 0.15, 0.4),
    "wall_friction": (0.05, 0.8, 1.5),
    "hertz_contact": (1e9, 5e9, 2.5e10),
}
RIG = "rig_compliance"
# The most time steps one press of a design may take (a baseline press of the tiny scene runs about
# 4,000 steps/s on one core, so this is about 40 minutes; the design has a hundred presses and more).
MAX_PRESS_STEPS = 1e7
# Effects whose strength is interpolated and fitted on a log scale: Hertz's shear modulus spans
# decades, and the side walls' friction coefficient (0.02-2) acts through slip at the wall, which
# saturates once the walls hold the pebbles beside them (the laid porosity and the floor's share
# at walls of 1.0 lie halfway between those at 0.5 and 2.0 in log, a third of the way linearly;
# docs/discovery_findings.md, "Side walls on a log scale").
LOG_STRENGTH = frozenset({"hertz_contact", "wall_friction"})

# The hidden-effect test scene (CI and benchmarks/discovery_confusion.py), on the quick preset: a
# column of pebbles about as deep as it is wide (a 0.06 x 0.06 m box, 0.06-0.07 m layers) pressed by a
# plate that covers it, so that the plate force is carried by the whole bed rather than a few high
# pebbles; contacts 48x softer than the paper's (presses take about a second), frictionless rainfall
# (porosity ~0.42), a 40 N seating load (the displacement origin) and true inertia at 0.2-0.5 m/s
# (press_mass_scale 1: the same inertial number as 20-50 mm/s at the presets' mass scale of 100).
# Its packing scatter is 6-14 % of the force (a 0.08 x 0.07 m box with a smaller plate scatters by
# 50 %: docs/discovery_findings.md, "Packing scatter"). It tests the method, not the paper's material. Its settings are TINY_SCENE
# (dem/config.py: the ``tiny`` preset, the quick preset with these overrides).
TINY_CONDITIONS = ((0.2, 0.06, 0.002), (0.5, 0.06, 0.002), (0.2, 0.07, 0.002))
TINY_LEVELS = {"viscous_damping": (0.3, 0.9), "rolling_resistance": (0.3, 1.0), "wall_friction": (0.02, 2.0),
               "hertz_contact": (1e7, 3e7, 1e8, 3e8)}
# The design levels when the beds are laid with the effects (measured porosities): wall friction has
# no off point then (walls of the pebbles' friction during the rainfall are not the baseline's bed)
# and the laid bed's porosity saturates with it (docs/discovery.md), hence a middle level, and one at
# 0.1 for walls smoother than the pebbles (between 0.02 and 0.5 the porosity does not follow log
# friction: walls of 0.2 are fitted at 0.07-0.10 without it, 0.17-0.18 with it; docs/discovery_findings.md); rolling
# resistance loosens the bed from about 0.2 on, steadily above (hence three levels).
TINY_LAID_LEVELS = {**TINY_LEVELS, "wall_friction": (0.02, 0.1, 0.5, 2.0), "rolling_resistance": (0.2, 0.5, 1.0)}
# The laid hidden-effect scene (CI): one layer thickness, so that every effect level costs one bed per
# packing (beds do not depend on the friction: the rainfall is frictionless), and two plate speeds.
TINY_LAID_CONDITIONS = ((0.2, 0.06, 0.002), (0.5, 0.06, 0.002))
# Packing seeds of the synthetic measurements: one repeat of every condition on each (the workflow's
# own packings are 1, 1001, 2001).
TINY_MEASURED_SEEDS = (77, 78, 79)
ANALYTIC = (RIG,)
# Packing deviations (packings less one, summed over the noise's sets) from which each test's own level of
# scatter and the correlation between tests are estimated; with fewer, every test has the pooled level
# and the tests' shared design error is taken as uncorrelated (beyond the repeats of a condition).
MIN_LEVEL_SAMPLES = 4
# Least noise of a test's floor share (base force over plate force): two load cells of about 1 %.
BASE_SHARE_FLOOR = 0.01
# How many levels the design may grow beyond the ends of its levels, where the named effect's fit
# (or a close contender's) sits on one (a strength the design does not reach; design_steps), before
# the answer stands as it is.
MAX_DESIGN_EXTENSIONS = 2
# A `none` whose measured forces are more than this factor from the fitted baseline's (either way)
# says that no candidate within its design levels reaches them.
LEVEL_NOTE_FACTOR = 2.0
# The largest factor between a log-scaled effect's end level and the one added beyond it.
EXTENSION_FACTOR = 3.0
# How far (AIC) behind the named effect a qualifying contender whose fit sits on an end of its levels
# still grows the design: a fit pinned at a bound can lie far behind its own optimum.
GROWTH_AIC_MARGIN = 25.0
# A fit this close to an end level, as a fraction of the spacing to the next level (in log for
# LOG_STRENGTH effects), sits on that end: a bounded fit stops just short of its bound.
EDGE_FRACTION = 0.02


def tie_hint(tied, has_floor_loads: bool) -> str:
    """What would tell a tie apart, for its reason ("" where nothing is known): a compliant machine
    and soft Hertz contacts soften the curve alike, but only the bed's contacts change how much of
    the plate's force reaches the box floor (docs/discovery_findings.md, "The box floor's load")."""
    if {RIG, "hertz_contact"} <= set(tied) and not has_floor_loads:
        return ("; the machine's compliance and soft contacts both soften the curve as the force grows, but "
                "the machine leaves the floor's share of the force as it is: a load cell under the box "
                "(the base_force_N column) can tell them apart")
    return ""


def tiny_settings(**kw) -> "DiscoverySettings":
    """The discovery settings of the tiny scene: 4 frictions, the baseline and every effect level on
    3 packings."""
    return DiscoverySettings(**{"friction_levels": 4, "levels": dict(TINY_LEVELS), "design_seeds": 3,
                                "effect_seeds": 3, "noise_seeds": 2, **kw})


def tiny_laid_settings(**kw) -> "DiscoverySettings":
    """tiny_settings for beds laid with the effects (measured porosities): the laid design levels and a
    wider friction range (5 frictions over 0.1-0.6): a bed laid with an effect can press softer than any
    plain bed at friction 0.2."""
    return tiny_settings(**{"levels": dict(TINY_LAID_LEVELS), "friction_range": (0.1, 0.6), "friction_levels": 5,
                            **kw})


# the presets whose scene the tiny design was made for
TINY_DESIGN_PRESETS = ("tiny", "tiny_poured")


def design_for_preset(name) -> str:
    """The design a scene built on preset ``name`` gets unless told: "tiny" on the tiny presets, else
    "default" (the command line's --design auto and the workbench's scene choice)."""
    return "tiny" if name in TINY_DESIGN_PRESETS else "default"


def design_settings(design: str = "default", scored_porosity: bool = False) -> "DiscoverySettings":
    """The settings of a named simulation design: "default" (DiscoverySettings' own) or "tiny" (the
    tiny scene's: tiny_settings, or tiny_laid_settings when measured porosities are scored)."""
    if design == "tiny":
        return tiny_laid_settings() if scored_porosity else tiny_settings()
    if design == "default":
        return DiscoverySettings()
    raise InputError(f"design {design!r}: unknown; choose default or tiny")


@dataclass(frozen=True)
class DiscoverySettings:
    """How hard the workflow looks. friction_range: (lo, hi) of the baseline friction (lo == hi: a
    friction measured on its own, kept fixed: the baseline is then not calibrated and each candidate
    fits its strength alone); levels:
    effect -> strengths of its design (rig_compliance needs none); noise_seeds: extra packing seeds
    for the simulation's scatter; bins: residual bins per test over displacement."""

    friction_range: tuple = (0.2, 0.6)
    friction_levels: int = 5
    effects: tuple = tuple(EFFECTS)
    levels: dict = field(default_factory=lambda: dict(DEFAULT_LEVELS))
    noise_seeds: int = 2
    design_seeds: int = 1        # packings averaged in the baseline's design (1: the config's seed)
    effect_seeds: int = 1        # of those, the packings each effect level is pressed on (its change is averaged)
    bins: int = 6
    alpha: float = 0.01          # chi-square p-value above which the baseline fits within the noise
    aic_margin: float = 10.0     # AIC drop a candidate needs over the baseline
    verify_ratio: float = 0.7    # the named effect's real runs must bring the gap below this x before
    porosity_verify_ratio: float = 0.5  # or (porosities) the porosity gap below this x before, and the chi-square down
    tie_aic: float = 2.0         # qualifying candidates this close to the best AIC are reported as a tie
    grid_points: int = 160       # displacement points per test of the surrogate
    use_porosity: bool = True    # score the measured porosity (when the file has it), beds laid with the effects
    porosity_floor: float = 0.003  # least porosity noise (absolute): measurement and voxel error

    def check(self) -> "DiscoverySettings":
        lo, hi = self.friction_range
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
            raise InputError(f"friction range {lo}:{hi}: need 0 <= LO <= HI (LO = HI: a friction measured "
                             "on its own, kept fixed)")
        if not self.fixed_friction and self.friction_levels < 2:
            raise InputError("friction levels: need at least 2")
        for name in self.effects:
            if name not in EFFECTS:
                raise InputError(f"effect {name!r}: unknown; known effects: {', '.join(EFFECTS)}")
            if name not in ANALYTIC:
                lv = self.levels.get(name)
                if not lv:
                    raise InputError(f"effect {name}: no strength levels; give --levels {name}=v1,v2,...")
                lo_e, hi_e = EFFECTS[name][2]
                bad = [v for v in lv if not (lo_e < v <= hi_e)]
                if bad:
                    raise InputError(f"effect {name}: level {bad[0]} outside ({lo_e}, {hi_e}]")
        if self.noise_seeds < 1:
            raise InputError("noise seeds: need at least 1 extra packing seed to estimate the scatter")
        if not 1 <= self.design_seeds <= self.noise_seeds + 1:
            raise InputError(f"design seeds = {self.design_seeds}: need 1 to noise seeds + 1 "
                             f"({self.noise_seeds + 1})")
        if not 1 <= self.effect_seeds <= self.design_seeds:
            raise InputError(f"effect seeds = {self.effect_seeds}: need 1 to design seeds ({self.design_seeds})")
        if self.bins < 1:
            raise InputError("bins: need at least 1")
        for name in ("verify_ratio", "porosity_verify_ratio"):
            if not 0 < getattr(self, name) <= 1:
                raise InputError(f"{name.replace('_', ' ')} = {getattr(self, name)}: need a ratio in (0, 1]")
        if not (math.isfinite(self.porosity_floor) and 0 < self.porosity_floor < 0.5):
            raise InputError(f"porosity floor = {self.porosity_floor}: need an absolute porosity in (0, 0.5)")
        return self

    @property
    def fixed_friction(self) -> bool:
        """Whether the friction is given (measured on its own) rather than calibrated."""
        return self.friction_range[0] == self.friction_range[1]

    @property
    def frictions(self) -> np.ndarray:
        """The design's baseline frictions: one when the friction is fixed."""
        if self.fixed_friction:
            return np.round(np.array([float(self.friction_range[0])]), 6)
        return np.round(np.linspace(*self.friction_range, self.friction_levels), 6)


# ----- measured tests -------------------------------------------------------------------------
@dataclass
class MeasuredTest:
    """One measured test: its condition and its curve (displacement_mm, force_N)."""

    name: str
    plate_velocity: float
    layer_thickness: float
    d: np.ndarray
    f: np.ndarray
    porosity: float | None = None
    base: np.ndarray | None = None  # the box floor's load [N] at each sample, where measured

    @property
    def condition(self) -> tuple:
        return (round(self.plate_velocity, 9), round(self.layer_thickness, 9))

    @property
    def base_share(self) -> float | None:
        """The floor's share of the plate force over the test: sum(base) / sum(force); None without base."""
        return None if self.base is None else base_share(self.f, self.base)


def base_share(force, base) -> float:
    """sum(base) / sum(force) over a test's samples: the share of the plate force the box floor carries
    (the side walls' friction takes the rest, the bed's weight adds to it)."""
    return float(np.sum(base) / max(float(np.sum(force)), 1e-300))


def load_tests(path) -> list[MeasuredTest]:
    """The tests of a long-form measured CSV (see studies.read_measured)."""
    raw = read_measured(path, long_form=True)
    return [MeasuredTest(n, t["plate_velocity_m_s"], t["layer_thickness_m"], t["displacement_mm"], t["force_N"],
                         t.get("porosity"), t.get("base_force_N")) for n, t in raw.items()]


# Press depths of the design are rounded up to this grid [m], so that tests of one condition whose last
# points differ a little (repeats, a compliant machine) share their runs.
DEPTH_GRID = 1e-4


def condition_config(cfg: CompressionConfig, test: MeasuredTest, seed: int | None = None, friction=None,
                     effects: dict | None = None, last_mm: float | None = None) -> CompressionConfig:
    """The pressing settings of a test: its velocity, thickness and depth: past its last point (or
    last_mm [mm]) by one sample interval, rounded up to DEPTH_GRID."""
    last = float(test.d[-1]) if last_mm is None else float(last_mm)
    grid = max(DEPTH_GRID, cfg.sample_interval)
    depth = math.ceil((last * 1e-3 + cfg.sample_interval) / grid - 1e-9) * grid
    c = replace(cfg, plate_velocity=float(test.plate_velocity), layer_thickness=float(test.layer_thickness),
                press_depth=round(depth, 9), seed=cfg.seed if seed is None else int(seed),
                friction=cfg.friction if friction is None else float(friction),
                effects={**cfg.effects, **(effects or {})})
    try:
        return c.check()
    except InputError as exc:
        raise InputError(f"measured test {test.name!r}: {exc}") from None


def run_name(c: CompressionConfig) -> str:
    """A run folder name from every setting (cache key); laying_effects counts only when an effect
    it lays is on (otherwise the run is the same)."""
    d = c.to_dict()
    if not any(v for k, v in c.effects.items() if k != RIG):
        d["laying_effects"] = False
    if d["rain_damping"] < 0:  # the default stays out of the name, so cached runs keep their names
        del d["rain_damping"]
    return "run_" + hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:14]


# ----- noise and residuals --------------------------------------------------------------------
def bin_index(test: MeasuredTest, bins: int) -> np.ndarray:
    """Bin of every measured point: equal displacement intervals over (0, last point]."""
    edges = np.linspace(0.0, float(test.d[-1]), bins + 1)
    return np.clip(np.searchsorted(edges, test.d, side="left") - 1, 0, bins - 1)


def bin_means(values: np.ndarray, idx: np.ndarray, bins: int) -> np.ndarray:
    s = np.bincount(idx, weights=values, minlength=bins)
    n = np.bincount(idx, minlength=bins)
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def point_noise(test: MeasuredTest) -> float:
    """Measurement noise [N] of one sample: robust scatter of the curve's second differences."""
    if len(test.f) < 4:
        return 0.0
    dd = np.diff(test.f, 2)
    return float(1.4826 * np.median(np.abs(dd - np.median(dd))) / math.sqrt(6.0))


# ----- surrogate ------------------------------------------------------------------------------
class Surrogate:
    """Predicted curves and bed porosities of every model at any (friction, strength), from the
    design's runs.

    rows[model]: list over friction of sorted [(strength, Y, phi)], Y: per test (grid_points,)
    asinh(F / scale), phi: (n_tests,) porosity of each test's bed (nan where not known), share:
    (n_tests,) the floor's share of the plate force (nan where not known). The baseline is model None
    with one point per friction row."""

    def __init__(self, tests: list[MeasuredTest], frictions: np.ndarray, grid_points: int, force_scale: float):
        self.tests = tests
        self.frictions = np.asarray(frictions, float)
        self._friction_list = [float(x) for x in self.frictions]
        self.grids = [np.linspace(0.0, float(t.d[-1]), grid_points) for t in tests]
        self.scale = force_scale
        self.rows: dict = {}
        self._strengths: dict = {}  # (model, row) -> (strengths, their logs or None) as lists
        self._log: dict = {}  # model -> log_scale(model)
        # predictions already made, (model, friction, strength) -> (forces, porosities, shares): the
        # fits ask for the same grid points over and over (one fit per held-out condition); kept
        # to about 64 MB, the oldest dropped first
        self._predicted: OrderedDict = OrderedDict()
        points = sum(len(t.d) for t in tests) + 2 * len(tests)
        self._predicted_max = max(256, int(64e6 / (8 * max(points, 1))))

    def transform(self, curves) -> list[np.ndarray]:
        """asinh(F / scale) on each test's grid; curves: per test (d_mm, F_N)."""
        return [np.arcsinh(np.interp(g, d, f) / self.scale) for g, (d, f) in zip(self.grids, curves)]

    def add(self, model, row: int, strength: float, curves, porosity=None, share=None) -> None:
        """curves: per test (d_mm, F_N) of one run each; porosity: per test, of its bed; share: per
        test, the floor's share of the plate force."""
        self.add_transformed(model, row, strength, self.transform(curves), porosity, share)

    def add_transformed(self, model, row: int, strength: float, y, porosity=None, share=None) -> None:
        nan = np.full(len(self.tests), np.nan)
        phi = nan if porosity is None else np.asarray(porosity, float)
        sh = nan if share is None else np.asarray(share, float)
        self.rows.setdefault(model, [[] for _ in self.frictions])[row].append((float(strength), list(y), phi, sh))
        self.rows[model][row].sort(key=lambda e: e[0])
        self._strengths.pop((model, row), None)
        self._log.pop(model, None)
        self._predicted.clear()

    def bounds(self, model) -> tuple[float, float]:
        pts = [e[0] for row in self.rows[model] for e in row]
        return min(pts), max(pts)

    def log_scale(self, model) -> bool:
        """Whether the model's strength is interpolated and fitted in log: a LOG_STRENGTH effect whose
        design points are all above zero (frictionless walls, 0, keep a linear scale)."""
        got = self._log.get(model)
        if got is None:
            got = self._log[model] = model in LOG_STRENGTH and model in self.rows and self.bounds(model)[0] > 0
        return got

    def _row_weight(self, model, row: int, strength: float, log: bool) -> tuple[int, float]:
        """(k, w): a strength between a friction row's design points k and k + 1, w of the way (in
        log strength for log), clamped to the row's ends."""
        got = self._strengths.get((model, row))
        if got is None or (log and got[1] is None):
            xs = [e[0] for e in self.rows[model][row]]
            got = self._strengths[(model, row)] = (xs, [float(v) for v in np.log(np.array(xs))] if log else None)
        u = got[1] if log else got[0]
        x = (math.log(strength) if strength > 0 else -math.inf) if log else strength
        x = min(max(x, u[0]), u[-1])
        k = min(max(bisect_left(u, x) - 1, 0), len(u) - 2)
        return k, ((x - u[k]) / (u[k + 1] - u[k]) if u[k + 1] > u[k] else 0.0)

    def _row_value(self, model, row: int, strength: float, log: bool, part: int):
        """Interpolated part (1: Y, 2: porosity, 3: floor share) of one friction row at a strength."""
        pts = self.rows[model][row]
        if len(pts) == 1:
            return pts[0][part]
        k, w = self._row_weight(model, row, strength, log)
        if part >= 2:
            return (1 - w) * pts[k][part] + w * pts[k + 1][part]
        return [(1 - w) * a + w * b for a, b in zip(pts[k][1], pts[k + 1][1])]

    def _friction_weight(self, friction: float) -> tuple[int, float]:
        fr = self._friction_list
        if len(fr) == 1:  # a fixed friction: one row
            return 0, 0.0
        x = min(max(friction, fr[0]), fr[-1])
        k = min(max(bisect_left(fr, x) - 1, 0), len(fr) - 2)
        return k, (x - fr[k]) / (fr[k + 1] - fr[k])

    def _predict_all(self, model, friction: float, strength: float) -> tuple:
        """(forces per test, porosities, floor shares) of predict, predict_porosity and predict_share,
        kept for the next call with the same arguments (read-only arrays)."""
        key = (model, float(friction), float(strength))
        got = self._predicted.get(key)
        if got is not None:
            self._predicted.move_to_end(key)
            return got
        rows = None if model == RIG else model
        k, w = self._friction_weight(friction)
        log = self.log_scale(rows)
        a = self._row_value(rows, k, strength, log, 1)
        k1 = min(k + 1, len(self.frictions) - 1)
        b = self._row_value(rows, k1, strength, log, 1)
        forces = []
        for t, g, ya, yb in zip(self.tests, self.grids, a, b):
            f = np.sinh((1 - w) * ya + w * yb) * self.scale
            if model == RIG and strength > 0:
                # compliance [m/N] -> mm; the machine is zeroed at the first sample (seating load)
                dm = np.maximum.accumulate(g + strength * (f - f[0]) * 1e3)
                forces.append(np.interp(t.d, dm, f))
            else:
                forces.append(np.interp(t.d, g, f))
        phi = ((1 - w) * self._row_value(rows, k, strength, log, 2)
               + w * self._row_value(rows, k1, strength, log, 2))
        share = ((1 - w) * self._row_value(rows, k, strength, log, 3)
                 + w * self._row_value(rows, k1, strength, log, 3))
        for arr in (*forces, phi, share):
            arr.setflags(write=False)
        got = self._predicted[key] = (forces, phi, share)
        if len(self._predicted) > self._predicted_max:
            self._predicted.popitem(last=False)
        return got

    def predict(self, model, friction: float, strength: float = 0.0) -> list[np.ndarray]:
        """Force [N] per test at its measured displacements (read-only arrays)."""
        return list(self._predict_all(model, friction, strength)[0])

    def predict_porosity(self, model, friction: float, strength: float = 0.0) -> np.ndarray:
        """Porosity of each test's laid bed, (n_tests,) (the machine's compliance does not lay beds)."""
        return self._predict_all(model, friction, strength)[1]

    def predict_share(self, model, friction: float, strength: float = 0.0) -> np.ndarray:
        """The floor's share of the plate force per test, (n_tests,): the machine's compliance leaves
        it as it is (it shifts the displacements of both forces alike)."""
        return self._predict_all(model, friction, strength)[2]


# ----- the workflow ---------------------------------------------------------------------------
class Discovery:
    """One discovery run: Discovery(cfg, tests, settings, out).run() -> report dict."""

    def __init__(self, cfg: CompressionConfig, tests: list[MeasuredTest], settings: DiscoverySettings, out,
                 runs_dir=None, beds_dir=None, workers=None, scheduler=None, log=print, progress=None, source=None,
                 should_stop=None, extensions=None):
        self.cfg, self.tests, self.s = cfg.check(), tests, settings.check()
        self.extensions = list(extensions or [])  # levels added beyond the design's ends by discover()
        self.source = str(source) if source else "the measured file"
        self.out = Path(out)
        self.runs_dir = Path(runs_dir) if runs_dir else self.out / "runs"
        self.beds_dir = Path(beds_dir) if beds_dir else self.out / "beds"
        self.workers, self.scheduler, self.log = workers, scheduler, log
        self.progress = progress  # (stage, done, total[, unit]): after each press; unit "bed" after each bed laid
        self.should_stop = should_stop  # () -> bool: stop the simulations at once (dem.errors.Stopped)
        self.used: set[str] = set()
        self.candidates = [e for e in self.s.effects if e not in cfg.effects or cfg.effects[e] == 0]
        self.levels = {e: list(self.s.levels[e]) for e in self.candidates if e in self.s.levels}
        self.dropped: list[dict] = []  # effect levels (and verifications) that could not be simulated
        self.idx = [bin_index(t, self.s.bins) for t in tests]
        self.meas_bins = [bin_means(t.f, i, self.s.bins) for t, i in zip(tests, self.idx)]
        fmax = max(float(np.max(np.abs(t.f))) for t in tests)
        self.force_scale = max(1e-3 * fmax, 1e-9)
        if fmax <= 0:
            raise InputError("measured forces are all zero")
        self.conditions = sorted({t.condition for t in tests})
        self.seeds = [cfg.seed] + [cfg.seed + 1000 * (k + 1) for k in range(self.s.noise_seeds)]
        # The measured porosity: an effect can change how the bed is laid, so the design's beds are
        # then laid with the effects on (laying_effects) and every bed's porosity is scored.
        self.phi_tests = [k for k, t in enumerate(tests) if t.porosity is not None] if self.s.use_porosity else []
        self.use_phi = bool(self.phi_tests)
        self.phi_meas = np.array([np.nan if t.porosity is None else float(t.porosity) for t in tests])
        # one bed per distinct (layer thickness, porosity): tests that report the same porosity at
        # the same thickness are taken as pressed on one bed (counted once; safe if by chance)
        beds: dict = {}
        for k in self.phi_tests:
            beds.setdefault((round(tests[k].layer_thickness, 9), round(float(tests[k].porosity), 9)), []).append(k)
        self.phi_beds = list(beds.values())  # per bed: its tests
        self.phi_thick = [key[0] for key in beds]
        self.sigma_phi, self.sigma_phi_design = max(0.01, self.s.porosity_floor), 0.0  # provisional
        self._phi_inv: dict = {}
        # The floor's load, where measured: its share of the plate force, one value per test (each
        # test its own bed), tells what the side walls carry from what the bed does.
        self.share_tests = [k for k, t in enumerate(tests) if t.base is not None]
        self.use_share = bool(self.share_tests)
        self.share_meas = np.array([np.nan if t.base is None else t.base_share for t in tests])
        self.sigma_share, self.sigma_share_design = BASE_SHARE_FLOOR, 0.0  # provisional (scalars or per test)
        self.share_bed_correlation = 0.0
        self._share_same_bed = np.zeros((len(tests), len(tests)), bool)  # test pairs the file presses on one bed
        self._share_inv: dict = {}
        if self.use_phi and not self.cfg.laying_effects:
            self.cfg = replace(self.cfg, laying_effects=True)
        self.press_steps = self._check_press_lengths()

    def _check_press_lengths(self) -> int:
        """The most time steps a baseline press of the design takes at the least; a test whose press
        would take more than MAX_PRESS_STEPS stops here with the test, its count and the way out."""
        from .procedure import library_for, press_steps_at_least
        templates = library_for(self.cfg)
        most = 0
        for cond in self.conditions:
            test = next(t for t in self.tests if t.condition == cond)
            steps, dt = press_steps_at_least(self._config(test), templates)
            most = max(most, steps)
            if steps > MAX_PRESS_STEPS:
                scale = self.cfg.press_mass_scale * (steps / (0.5 * MAX_PRESS_STEPS)) ** 2
                raise InputError(
                    f"{self.source}: test {test.name!r} is pressed at {test.plate_velocity:g} m/s to "
                    f"{test.d[-1]:g} mm: at least {steps:.2g} time steps of at most {dt:.2g} s per press, "
                    f"more than the {MAX_PRESS_STEPS:.0e} a design can afford (days of simulation). Is "
                    f"plate_velocity_m_s in m/s (200 mm/min = 0.00333)? A quasi-static test may be pressed with "
                    f"scaled inertia, as the presets do (press_mass_scale {self.cfg.press_mass_scale:g}): "
                    f"--set press_mass_scale={scale:.3g} takes {0.5 * MAX_PRESS_STEPS:.0e} steps (as if the true "
                    f"bed were pressed {math.sqrt(scale / self.cfg.press_mass_scale):.3g} times faster: "
                    "docs/compression.md)")
        return most

    # -- simulations
    def _config(self, test: MeasuredTest, **kw) -> CompressionConfig:
        """condition_config of a test, pressed as deep as the longest test of its condition."""
        last = max(float(t.d[-1]) for t in self.tests if t.condition == test.condition)
        return condition_config(self.cfg, test, last_mm=last, **kw)

    def _press(self, stage: str, configs: list[CompressionConfig], failures: dict | None = None
               ) -> tuple[list[tuple | None], np.ndarray, np.ndarray]:
        """Run (or reuse) configs, one per test in order, repeated (config i is of test i mod
        n_tests); returns their (d_mm, F_N) curves, their beds' porosities and (with measured floor
        loads) the floor's share of the plate force at the test's displacements. With failures (a
        dict), a run that becomes unstable is left out: failures[name] gets its message, its curve is
        None and its porosity and share nan."""
        self._check_stop()
        names = [run_name(c) for c in configs]
        unique = list(dict.fromkeys(names))
        if self.use_share:  # cached runs whose record has no floor load (base_force_N) are run again
            forget_runs_without_base(self.runs_dir, unique)
        byname = dict(zip(names, configs))

        def prog(done, total):
            if self.progress:
                self.progress(stage, done, total)

        def beds(done, total):
            if self.progress:
                self.progress(f"{stage}: beds", done, total, "bed")
        run_presses([(n, byname[n]) for n in unique], self.runs_dir, self.cfg, self.scheduler, self.workers,
                    log=lambda m: self.log(f"{stage}: {m}"), beds_dir=self.beds_dir, progress=prog, plot=False,
                    failures=failures, should_stop=self.should_stop, bed_progress=beds)
        ok = [n for n in unique if not failures or n not in failures]
        self.used.update(ok)
        curves = {n: read_record(self.runs_dir / n / "force_displacement.csv") for n in ok}
        phi = {n: json.loads((self.runs_dir / n / "summary.json").read_text()).get("porosity") for n in ok}
        out = [curves.get(n) for n in names]
        share = np.full(len(names), np.nan)
        if self.use_share:
            bases = {n: read_base_record(self.runs_dir / n / "force_displacement.csv") for n in ok}
            for i, n in enumerate(names):
                t = self.tests[i % len(self.tests)]
                if n in curves and bases[n] is not None:
                    share[i] = base_share(np.interp(t.d, *curves[n]), np.interp(t.d, *bases[n]))
        return out, np.array([np.nan if phi.get(n) is None else phi[n] for n in names], float), share

    def _check_stop(self) -> None:
        """Raise Stopped when should_stop says so: at every stage, cached or not, and before the
        report is written (a stopped discovery leaves no report)."""
        if self.should_stop is not None and self.should_stop():
            raise Stopped("stopped on request")

    def _design_configs(self) -> tuple[list, list, list]:
        """The design's runs: (baseline configs, friction row x seed x test; the effect points
        [(effect, row, level)]; [((effect, level), config)] of every point x effect seed x test)."""
        s, tests = self.s, self.tests
        seeds = self.seeds[:s.design_seeds]
        base = [self._config(t, seed=sd, friction=mu) for mu in s.frictions for sd in seeds for t in tests]
        plan = [(e, row, lv) for e in self.candidates if e not in ANALYTIC
                for row in range(len(s.frictions)) for lv in self.levels[e]]
        fx = [((e, lv), self._config(t, seed=sd, friction=s.frictions[row], effects={e: float(lv)}))
              for e, row, lv in plan for sd in seeds[:s.effect_seeds] for t in tests]
        return base, plan, fx

    def plan(self) -> dict:
        """What the design will simulate, before anything runs: its distinct presses, those the runs
        folder does not hold yet, and the beds they need that the beds folder does not hold. The
        noise packings (at a friction fitted on the design) and the real runs add later_presses at
        the least (more for every contender run)."""
        base, _, fx = self._design_configs()
        return self._plan_of(base + [c for _, c in fx])

    def _plan_of(self, design_configs: list) -> dict:
        """plan() of the given design configs."""
        configs = {run_name(c): c for c in design_configs}
        todo = [c for n, c in configs.items() if not (self.runs_dir / n / "summary.json").exists()]
        beds = {bed_key(bed_config(c)) for c in todo}
        return {"presses": len(configs), "presses_to_run": len(todo),
                "beds_to_lay": sum(not (self.beds_dir / f"bed_{k}.npz").exists() for k in beds),
                "later_presses": self._later_presses(), "press_steps_at_least": self.press_steps}

    def _later_presses(self) -> int:
        """Presses after the design, at the least: the noise packings at a fitted friction (when the
        design has fewer packings than the noise), the baseline's and the named effect's real runs."""
        noise = len(self.seeds) if self.s.design_seeds < len(self.seeds) else 0
        return (noise + 2 * self.s.design_seeds) * len(self.tests)

    def _design(self) -> Surrogate:
        """The design's runs and their surrogate. The baseline is pressed on design_seeds packings
        and averaged; every effect level is pressed on the first effect_seeds of them and enters
        as its change against the baseline on the same packing, averaged over those packings
        (common random numbers: a packing's own high or low level cancels).

        An effect level whose bed or press becomes unstable leaves the design (at every friction,
        so the design stays a grid), and an effect without a level left leaves the candidates; both
        are reported (self.dropped). A baseline run that fails stops the discovery."""
        s, tests = self.s, self.tests
        seeds = self.seeds[:s.design_seeds]
        n = len(tests)
        fx_seeds = seeds[:s.effect_seeds]
        while True:
            base_cfgs, plan, fx = self._design_configs()
            base_names = {run_name(c) for c in base_cfgs}
            fx_cfgs = [c for _, c in fx]
            todo = self._plan_of(base_cfgs + fx_cfgs)
            self.log(f"design: baseline {len(s.frictions)} friction{'s' if len(s.frictions) > 1 else ''} x {len(seeds)} packings x {n} tests, effects "
                     f"{len(plan)} points x {len(fx_seeds)} packings x {n} tests: {todo['presses']} distinct "
                     f"presses, {todo['presses_to_run']} still to run, {todo['beds_to_lay']} beds still to lay; "
                     f"at least {todo['later_presses']} presses after the design")
            failures: dict = {}
            curves, phis, shares = self._press("design", base_cfgs + fx_cfgs, failures)
            if not failures:
                break
            hit = [name for name in failures if name in base_names]
            if hit:
                raise SimulationError(f"the baseline cannot be simulated: {failures[hit[0]]}")
            for (e, lv), c in fx:
                if run_name(c) in failures and lv in self.levels[e]:
                    self.levels[e].remove(lv)
                    self.dropped.append({"effect": e, "strength": float(lv), "message": failures[run_name(c)]})
                    self.log(f"design: {e} at {lv:g} is left out, its runs are unstable")
            for e in [e for e in self.candidates if e in self.levels and not self.levels[e]]:
                self.candidates.remove(e)
                self.log(f"design: {e} leaves the candidates, none of its levels could be simulated")
        self._raw = {"curves": curves, "phis": phis, "shares": shares, "plan": plan, "seeds": len(seeds),
                     "fx_seeds": len(fx_seeds), "base": len(base_cfgs)}
        m = len(seeds) * n
        self._baseline_sets = []  # per row: [seed][test] curves, for the noise model
        self._baseline_phi_sets = []  # per row: (seeds, tests) porosity
        self._baseline_share_sets = []  # per row: (seeds, tests) floor share
        # per effect point: [seed][test] curves on the effect packings (with one friction, the
        # noise model's packing samples beside the baseline's)
        q = len(fx_seeds) * n
        fx_curves = curves[len(base_cfgs):]
        self._effect_sets = ([[fx_curves[k * q + j * n:k * q + (j + 1) * n] for j in range(len(fx_seeds))]
                              for k in range(len(plan))] if len(fx_seeds) >= 2 else [])
        for row in range(len(s.frictions)):
            chunk = curves[row * m:(row + 1) * m]
            self._baseline_sets.append([chunk[k * n:(k + 1) * n] for k in range(len(seeds))])
            self._baseline_phi_sets.append(phis[row * m:(row + 1) * m].reshape(len(seeds), n))
            self._baseline_share_sets.append(shares[row * m:(row + 1) * m].reshape(len(seeds), n))
        return self._surrogate()

    def _surrogate(self) -> Surrogate:
        """The surrogate of the design's runs (self._raw)."""
        s, tests, raw = self.s, self.tests, self._raw
        sur = Surrogate(tests, s.frictions, s.grid_points, self.force_scale)
        n, curves, phis, shares = len(tests), raw["curves"], raw["phis"], raw["shares"]
        m, n_fx = raw["seeds"] * n, raw["fx_seeds"]
        own = []  # per row, per effect packing: that packing's baseline, transformed, its porosities and shares
        for row in range(len(s.frictions)):
            chunk, pchunk = curves[row * m:(row + 1) * m], phis[row * m:(row + 1) * m].reshape(raw["seeds"], n)
            schunk = shares[row * m:(row + 1) * m].reshape(raw["seeds"], n)
            sur.add(None, row, 0.0, [self._mean_curve(t, chunk[j::n]) for j, t in enumerate(tests)], pchunk.mean(axis=0),
                    schunk.mean(axis=0))
            own.append([(sur.transform(chunk[k * n:(k + 1) * n]), pchunk[k], schunk[k]) for k in range(n_fx)])
        fx_curves, fx_phis, fx_shares = curves[raw["base"]:], phis[raw["base"]:], shares[raw["base"]:]
        q = n_fx * n
        for k, (e, row, lv) in enumerate(raw["plan"]):
            block = fx_curves[k * q:(k + 1) * q]
            pblock = fx_phis[k * q:(k + 1) * q].reshape(n_fx, n)
            sblock = fx_shares[k * q:(k + 1) * q].reshape(n_fx, n)
            changes = [[a - f for a, f in zip(sur.transform(block[j * n:(j + 1) * n]), own[row][j][0])]
                       for j in range(n_fx)]
            phi_change = np.mean([pblock[j] - own[row][j][1] for j in range(n_fx)], axis=0)
            share_change = np.mean([sblock[j] - own[row][j][2] for j in range(n_fx)], axis=0)
            _, mean, mean_phi, mean_share = sur.rows[None][row][0]
            sur.add_transformed(e, row, lv, [b + np.mean([c[t] for c in changes], axis=0)
                                             for t, b in enumerate(mean)], mean_phi + phi_change,
                                mean_share + share_change)
        for e in self.candidates:  # the off point of each effect: the baseline of that row
            if e in ANALYTIC or e == "hertz_contact":
                continue
            if e == "wall_friction" and self.cfg.laying_effects:
                continue  # walls of the pebbles' friction during the rainfall are not the baseline's bed
            for row, mu in enumerate(s.frictions):
                off = float(mu) if e == "wall_friction" else 0.0
                _, mean, mean_phi, mean_share = sur.rows[None][row][0]
                sur.add_transformed(e, row, off, mean, mean_phi, mean_share)
        return sur

    @staticmethod
    def _mean_curve(test: MeasuredTest, curves) -> tuple:
        """The mean of several runs' curves on the first one's displacements."""
        d0 = curves[0][0]
        return d0, np.mean([np.interp(d0, d, f) for d, f in curves], axis=0)

    # -- statistics
    def chi2(self, preds, which=None, reference=None) -> float:
        """Generalised chi-square of the binned residuals of the tests in which (all: None) against
        the measurements (or against the curves of reference, per test at the measured
        displacements), with the covariance of _set_weights."""
        key = None if which is None else tuple(sorted(which))
        ks = range(len(self.tests)) if key is None else key
        bins = self.s.bins
        if self._all_bins is None:  # every test's points, in order, and their bin over all tests
            self._all_f = np.concatenate([t.f for t in self.tests])
            self._all_bins = np.concatenate([k * bins + i for k, i in enumerate(self.idx)])
        select = self._bins_of.get(key)
        if select is None:
            select = self._bins_of[key] = np.concatenate([k * bins + np.flatnonzero(self.ok[k]) for k in ks])
        # the binned residuals of every test at once (each bin sums its points in the same order)
        diff = np.concatenate(preds) - (self._all_f if reference is None else np.concatenate(reference))
        r = bin_means(diff, self._all_bins, bins * len(self.tests))[select]
        inv = self._inv.get(key)
        if inv is None:
            sel = np.flatnonzero(np.isin(self._test_of, list(ks)))
            inv = self._inv[key] = np.linalg.inv(self._cov[np.ix_(sel, sel)])
        return float(r @ inv @ r)

    def chi2_porosity(self, phi, which=None, reference=None) -> float:
        """Chi-square of predicted bed porosities phi (n_tests,) against the measured ones (or
        reference), one term per measured bed (phi_beds; a bed counts when one of its tests is in
        which). Covariance: sigma_phi^2 per bed (its own packing and measurement) plus
        sigma_phi_design^2 shared by the beds of one layer thickness (their prediction is the mean
        of the same design beds). 0 without porosities."""
        if not self.use_phi:
            return 0.0
        ix = tuple(b for b, ks in enumerate(self.phi_beds) if which is None or any(k in which for k in ks))
        if not ix:
            return 0.0
        inv = self._phi_inv.get(ix)
        if inv is None:
            th = np.array([self.phi_thick[b] for b in ix])
            cov = self.sigma_phi ** 2 * np.eye(len(ix)) + self.sigma_phi_design ** 2 * (th[:, None] == th[None, :])
            inv = self._phi_inv[ix] = np.linalg.inv(cov)
        rep_k = [self.phi_beds[b][0] for b in ix]
        ref = self.phi_meas if reference is None else reference
        r = np.asarray(phi)[rep_k] - np.asarray(ref)[rep_k]
        return float(r @ inv @ r)

    def chi2_share(self, share, which=None, reference=None) -> float:
        """Chi-square of predicted floor shares (n_tests,) against the measured ones (or reference),
        one term per test that measured its floor's load (and is in which). Covariance: sigma_share^2
        per test, correlated by share_bed_correlation between tests the file presses on one bed
        (phi_beds), plus the design errors sigma_share_design, correlated fully between the tests of
        one layer thickness (their prediction is the mean of the same design beds). 0 without floor
        loads."""
        if not self.use_share:
            return 0.0
        ix = tuple(k for k in self.share_tests if which is None or k in which)
        if not ix:
            return 0.0
        inv = self._share_inv.get(ix)
        if inv is None:
            th = np.array([self.tests[k].layer_thickness for k in ix])
            sig = np.broadcast_to(np.asarray(self.sigma_share, float), (len(self.tests),))[list(ix)]
            des = np.broadcast_to(np.asarray(self.sigma_share_design, float), (len(self.tests),))[list(ix)]
            cov = (np.diag(sig ** 2) + np.outer(des, des) * (th[:, None] == th[None, :])
                   + self.share_bed_correlation * np.outer(sig, sig) * self._share_same_bed[np.ix_(ix, ix)])
            inv = self._share_inv[ix] = np.linalg.inv(cov)
        ref = self.share_meas if reference is None else reference
        r = np.asarray(share)[list(ix)] - np.asarray(ref)[list(ix)]
        return float(r @ inv @ r)

    def score(self, sur: "Surrogate", model, friction: float, strength: float, which=None, reference=None) -> float:
        """The chi-square of a model on the surrogate: force bins plus bed porosities plus floor
        shares, against the measurements or reference = (curves per test at the measured
        displacements, porosities, floor shares)."""
        ref_f, ref_phi, ref_share = reference if reference is not None else (None, None, None)
        return (self.chi2(sur.predict(model, friction, strength), which, ref_f)
                + self.chi2_porosity(sur.predict_porosity(model, friction, strength), which, ref_phi)
                + self.chi2_share(sur.predict_share(model, friction, strength), which, ref_share))

    def _set_weights(self, sigma_pack, sigma_free, design_fraction: float = 0.0, c_same: float = 0.0,
                     c_diff: float = 0.0) -> None:
        """The covariance of the force bins of all tests (self._cov; chi2 inverts it per subset of
        tests). sigma_pack[k] (bins,) [N]: the scatter of test k's bed, correlated rho between the
        bins of a curve, each measured test on a bed of its own (a lab lays a fresh bed per test;
        sharing it between the tests a file reports on one bed was tried: two speeds on one bed then
        looked more alike than they are, and controls were named dashpots, docs/discovery.md). The
        prediction, a mean over the design's packings, adds design_fraction x that
        variance, shared by all tests: wholly by the repeats of a condition (the same design runs),
        with c_same between other tests of one layer thickness (the design presses them on the same
        beds), c_diff between thicknesses (the same rainfall seeds).
        sigma_free[k] (bins,) [N]: independent (the measurement's sample noise)."""
        self.ok = [np.isfinite(b) for b in self.meas_bins]
        test_of = np.concatenate([np.full(int(ok.sum()), k) for k, ok in enumerate(self.ok)])
        rank = np.concatenate([np.flatnonzero(ok) for ok in self.ok])
        a = np.concatenate([np.asarray(sp)[ok] for sp, ok in zip(sigma_pack, self.ok)])
        b = np.concatenate([np.asarray(sf)[ok] for sf, ok in zip(sigma_free, self.ok)])
        one = test_of[:, None] == test_of[None, :]
        thick = np.array([t.layer_thickness for t in self.tests])[test_of]
        cond = np.array([self.conditions.index(t.condition) for t in self.tests])[test_of]
        # repeats of a condition share the very same design runs
        design = np.where(cond[:, None] == cond[None, :], 1.0,
                          np.where(thick[:, None] == thick[None, :], c_same, c_diff))
        bins = self.rho + (1.0 - self.rho) * (rank[:, None] == rank[None, :])
        self._cov = (one + design_fraction * design) * bins * np.outer(a, a) + np.diag(b ** 2)
        self._test_of = test_of
        self._inv: dict = {}
        self._bins_of: dict = {}  # chi2's kept bins per subset of tests
        self._all_bins = None
        self.sigma = []
        sd = np.sqrt(np.diag(self._cov))
        for k in range(len(self.tests)):
            sig = np.full(self.s.bins, np.nan)
            sig[self.ok[k]] = sd[test_of == k]
            self.sigma.append(sig)

    def rmse(self, preds) -> float:
        r = np.concatenate([p - t.f for t, p in zip(self.tests, preds)])
        return float(np.sqrt(np.mean(r ** 2)))

    def _scatter(self, seed_curves: list[list[tuple]]) -> dict:
        """One model's scatter over several packings, seed_curves[seed][test] = (d_mm, F_N): relative
        scatter ("total", pooled over tests and bins), per bin ("per_bin" (bins,): pooled over the
        tests' bins of the same rank), per test ("per_test" (n_tests,): pooled over its bins), the
        correlation between the bins of a curve ("rho") and between tests on the same packing seed,
        which share its bed at one layer thickness and its rainfall at others ("same_thickness",
        "other_thickness"; None without such pairs)."""
        s = self.s
        num, den = np.zeros(s.bins), np.zeros(s.bins)
        rel_dev, aligned, per_test = [], [], []
        for k, (t, i) in enumerate(zip(self.tests, self.idx)):
            m = np.array([bin_means(np.interp(t.d, *curves[k]), i, s.bins) for curves in seed_curves])
            mean = np.nanmean(m, axis=0)
            ok = np.all(np.isfinite(m), axis=0)
            var = np.var(m[:, ok], axis=0, ddof=1)
            num[ok] += var
            den[ok] += mean[ok] ** 2
            per_test.append(math.sqrt(var.sum() / (mean[ok] ** 2).sum()) if np.any(mean[ok] != 0) else np.nan)
            ok &= np.abs(mean) > 0
            dev = np.full(m.shape, np.nan)
            dev[:, ok] = (m[:, ok] - mean[ok]) / np.abs(mean[ok])
            aligned.append(dev)
            if ok.sum() >= 2:
                rel_dev.append(dev[:, ok])
        total = math.sqrt(num.sum() / den.sum()) if den.sum() > 0 else 0.0
        per_bin = np.where(den > 0, np.sqrt(num / np.maximum(den, 1e-300)), total)
        thick = [t.layer_thickness for t in self.tests]
        n = len(self.tests)
        same = [(k, l) for k in range(n) for l in range(k + 1, n) if thick[k] == thick[l]]
        other = [(k, l) for k in range(n) for l in range(k + 1, n) if thick[k] != thick[l]]
        return {"total": total, "per_bin": per_bin, "per_test": np.array(per_test), "rho": _pooled_correlation(rel_dev),
                "same_thickness": _cross_correlation(aligned, same), "other_thickness": _cross_correlation(aligned, other)}

    def _noise(self, sets: list[list[list[tuple]]]) -> dict:
        """The noise model. sets: the baseline on several packings, at one or more frictions
        (sets[j][seed][test] = (d_mm, F_N)); the packing scatter and its correlation between the
        bins of a curve are the medians over the sets (a friction where the bed collapses does not
        decide the noise everywhere). Added: the scatter between repeated conditions of the
        measurement and its own sample noise. Levels are the measured bin forces, so the noise does
        not depend on the model being scored; the measurement is one packing and the model the mean
        of design_seeds packings."""
        s = self.s
        scat = [self._scatter(sc) for sc in sets]
        rel_seed = float(np.median([x["total"] for x in scat]))
        rel_seed_bins = np.median([x["per_bin"] for x in scat], axis=0)
        # from fewer than MIN_LEVEL_SAMPLES packing deviations a test's own level and the correlation
        # between tests are noise: then the pooled level, and no correlation
        enough = sum(len(sc) - 1 for sc in sets) >= MIN_LEVEL_SAMPLES
        # a test's own level of scatter against the pooled one (tests of one bed scatter unequally, and
        # the variance of their difference grows with that inequality)
        per_test = np.nanmedian([x["per_test"] / x["total"] if x["total"] > 0 else np.ones(len(self.tests))
                                 for x in scat], axis=0)
        per_test = np.where(np.isfinite(per_test) & enough, per_test, 1.0)
        self.rho = float(np.median([x["rho"] for x in scat]))
        c_same = [x["same_thickness"] for x in scat if x["same_thickness"] is not None]
        c_diff = [x["other_thickness"] for x in scat if x["other_thickness"] is not None]
        # the medians over the sets (the same packings at several frictions: not independent samples,
        # so no confidence bound is claimed)
        c_same = float(np.median(c_same)) if c_same and enough else 0.0
        c_diff = min(float(np.median(c_diff)), c_same) if c_diff and enough else 0.0
        rn, rd = np.zeros(s.bins), np.zeros(s.bins)
        groups = {}
        for k, t in enumerate(self.tests):
            groups.setdefault(t.condition, []).append(k)
        for ks in groups.values():
            if len(ks) > 1:
                m = np.array([self.meas_bins[k] for k in ks])
                ok = np.all(np.isfinite(m), axis=0)
                rn[ok] += np.var(m[:, ok], axis=0, ddof=1)
                rd[ok] += np.mean(m[:, ok], axis=0) ** 2
        rel_rep = math.sqrt(rn.sum() / rd.sum()) if rd.sum() > 0 else None
        rel_rep_bins = np.where(rd > 0, np.sqrt(rn / np.maximum(rd, 1e-300)), 0.0)
        # per bin: the larger of the simulation's scatter and that between measured repeats
        rel_bins = np.maximum(rel_seed_bins, rel_rep_bins)
        rel = max(rel_seed, rel_rep or 0.0)
        pack, free, point = [], [], []
        for k, t in enumerate(self.tests):
            n_in = np.bincount(self.idx[k], minlength=s.bins)
            sp = point_noise(t)
            point.append(sp)
            pack.append(np.maximum(rel_seed_bins * per_test[k], rel_rep_bins) * np.abs(self.meas_bins[k]))
            free.append(np.sqrt(sp ** 2 / np.maximum(n_in, 1) + (1e-3 * self.force_scale) ** 2))
        self._set_weights(pack, free, 1.0 / s.design_seeds, c_same, c_diff)
        # the force gap a right model is expected to leave, per sample: each measured packing's draw
        # and the draw of the mean of the model's design_seeds packings, plus the sample noise
        floor = np.concatenate([pack[k][self.idx[k]] ** 2 * (1.0 + 1.0 / s.design_seeds) + point[k] ** 2
                                for k in range(len(self.tests))])
        self.gap_floor = float(np.sqrt(np.mean(floor)))
        return {"gap_floor_N": self.gap_floor,
                "seed_relative_scatter": rel_seed, "seed_relative_scatter_per_set": [x["total"] for x in scat],
                "seed_relative_scatter_per_test": {t.name: float(g * rel_seed) for t, g in zip(self.tests, per_test)},
                "seed_relative_scatter_per_bin": [float(x) for x in rel_seed_bins],
                "repeat_relative_scatter": rel_rep, "relative_scatter_used": rel,
                "relative_scatter_used_per_bin": [float(x) for x in rel_bins], "bin_correlation": self.rho,
                "test_correlation_same_thickness": c_same, "test_correlation_other_thickness": c_diff,
                "measurement_sigma_N": float(np.median(point)),
                "noise_rmse_N": float(np.sqrt(np.nanmean(np.concatenate(self.sigma) ** 2))),
                "packing_seeds": len(sets[0]), "design_seeds": s.design_seeds}

    def _porosity_noise(self, phi_sets: list[np.ndarray]) -> dict:
        """The noise of a bed's porosity (sets sigma_phi, sigma_phi_design): a measured bed scatters
        by the larger of the simulation's scatter across packings (phi_sets: per friction, (seeds,
        tests) porosities; tests of one layer thickness share a bed, identical groups count once)
        and the scatter between the measured beds of one thickness, at least porosity_floor; the
        prediction, a mean over design_seeds packings, adds the packing variance / design_seeds,
        shared by the beds of one thickness."""
        thick = {}
        for k, t in enumerate(self.tests):
            thick.setdefault(round(t.layer_thickness, 9), []).append(k)
        groups = {tuple(np.round(arr[:, ks[0]], 7)) for arr in phi_sets for ks in thick.values()}
        groups = [np.array(g) for g in groups if len(g) > 1 and np.all(np.isfinite(g))]
        sim = math.sqrt(np.mean([np.var(g, ddof=1) for g in groups])) if groups else 0.0
        reps = [self.phi_meas[[ks[0] for b, ks in enumerate(self.phi_beds) if self.phi_thick[b] == h]]
                for h in sorted(set(self.phi_thick))]
        reps = [r for r in reps if len(r) > 1]
        rep = math.sqrt(np.mean([np.var(r, ddof=1) for r in reps])) if reps else None
        self.sigma_phi = max(sim, rep or 0.0, self.s.porosity_floor)
        self.sigma_phi_design = sim / math.sqrt(self.s.design_seeds)
        self._phi_inv = {}
        return {"packing_sd": sim, "repeat_sd": rep, "sigma": self.sigma_phi, "design_sigma": self.sigma_phi_design,
                "gap_floor": math.hypot(self.sigma_phi, self.sigma_phi_design), "floor": self.s.porosity_floor,
                "tests": len(self.phi_tests), "beds": len(self.phi_beds)}

    def _share_noise(self, share_sets: list[np.ndarray]) -> dict:
        """The noise of each test's floor share (sets sigma_share, sigma_share_design, (n_tests,)):
        the larger of the simulation's scatter across packings at the test's condition (share_sets:
        per friction, (seeds, tests); a fast press scatters more, the floor lagging the plate), that
        between the measured repeats of the condition and BASE_SHARE_FLOOR; the prediction, a mean
        over design_seeds packings, adds the packing variance / design_seeds, shared by the tests
        of one thickness."""
        n = len(self.tests)
        sim, rep = np.zeros(n), np.full(n, np.nan)
        for cond in {self.tests[k].condition for k in self.share_tests}:
            ks = [k for k in self.share_tests if self.tests[k].condition == cond]
            var = [np.var(arr[:, k], ddof=1) for arr in share_sets for k in ks
                   if arr.shape[0] > 1 and np.all(np.isfinite(arr[:, k]))]
            sim[ks] = math.sqrt(float(np.mean(var))) if var else 0.0
            if len(ks) > 1:
                rep[ks] = float(np.std(self.share_meas[ks], ddof=1))
        self.sigma_share = np.maximum(np.maximum(sim, np.nan_to_num(rep)), BASE_SHARE_FLOOR)
        self.sigma_share_design = sim / math.sqrt(self.s.design_seeds)
        # tests pressed on one measured bed (phi_beds: the same porosity at one thickness) share its
        # packing: their shares move together, by the correlation of the design's tests on one bed
        pairs = [(k, l) for ks_ in self.phi_beds for k in ks_ for l in ks_ if k < l
                 and k in self.share_tests and l in self.share_tests]
        num = den_k = den_l = 0.0
        for arr in share_sets:
            if arr.shape[0] < 2:
                continue
            dev = arr - arr.mean(axis=0)
            for k, l in pairs:
                if np.all(np.isfinite(dev[:, [k, l]])):
                    num += float(dev[:, k] @ dev[:, l])
                    den_k += float(dev[:, k] @ dev[:, k])
                    den_l += float(dev[:, l] @ dev[:, l])
        self.share_bed_correlation = (float(np.clip(num / math.sqrt(den_k * den_l), 0.0, 0.95))
                                      if den_k > 0 and den_l > 0 else 0.0)
        self._share_same_bed = np.zeros((len(self.tests), len(self.tests)), bool)
        for k, l in pairs:
            self._share_same_bed[k, l] = self._share_same_bed[l, k] = True
        self._share_inv = {}
        ks = self.share_tests
        reps = rep[ks][np.isfinite(rep[ks])]
        return {"packing_sd": float(np.sqrt(np.mean(sim[ks] ** 2))),
                "repeat_sd": float(np.sqrt(np.mean(reps ** 2))) if len(reps) else None,
                "sigma": float(np.sqrt(np.mean(self.sigma_share[ks] ** 2))),
                "sigma_per_test": {self.tests[k].name: float(self.sigma_share[k]) for k in ks},
                "design_sigma": float(np.sqrt(np.mean(self.sigma_share_design[ks] ** 2))),
                "gap_floor": float(np.sqrt(np.mean(self.sigma_share[ks] ** 2 + self.sigma_share_design[ks] ** 2))),
                "same_bed_correlation": self.share_bed_correlation, "same_bed_pairs": len(pairs),
                "floor": BASE_SHARE_FLOOR, "tests": len(ks)}

    def _fit(self, sur: Surrogate, model, which=None, reference=None) -> tuple[float, float, float]:
        """Least chi-square (friction, strength, chi2) of a model on the tests in which (against the
        measurements, or a reference prediction: see score)."""
        from scipy.optimize import minimize, minimize_scalar
        lo, hi = self.s.friction_range
        if model is None and self.s.fixed_friction:
            return float(lo), 0.0, float(self.score(sur, None, lo, 0.0, which, reference))
        if model is None:
            grid = np.linspace(lo, hi, 81)
            vals = [self.score(sur, None, m, 0.0, which, reference) for m in grid]
            m0 = grid[int(np.argmin(vals))]
            step = grid[1] - grid[0]
            r = minimize_scalar(lambda m: self.score(sur, None, m, 0.0, which, reference), method="bounded",
                                bounds=(max(lo, m0 - step), min(hi, m0 + step)), options={"xatol": 1e-4})
            best = (float(r.x), 0.0, float(r.fun)) if r.fun <= min(vals) else (float(m0), 0.0, float(min(vals)))
            return best
        plo, phi, log = self._strength_bounds(sur, model)
        to_p = (lambda u: math.exp(u)) if log else (lambda u: u)
        ulo, uhi = (math.log(plo), math.log(phi)) if log else (plo, phi)
        if self.s.fixed_friction:  # the strength alone
            u, c2 = _grid_minimum(lambda u: self.score(sur, model, lo, to_p(u), which, reference),
                                  np.linspace(ulo, uhi, 41), 1e-6)
            return float(lo), float(to_p(u)), c2
        mus = np.linspace(lo, hi, 21)
        us = np.linspace(ulo, uhi, 21)
        vals = np.array([[self.score(sur, model, m, to_p(u), which, reference) for u in us] for m in mus])
        i, j = np.unravel_index(int(np.argmin(vals)), vals.shape)

        def obj(x):
            m = min(max(x[0], lo), hi)
            u = min(max(x[1], ulo), uhi)
            return self.score(sur, model, m, to_p(u), which, reference)
        x0 = np.array([mus[i], us[j]])
        r = minimize(obj, x0, method="Nelder-Mead",
                     options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 400,
                              "initial_simplex": [x0, x0 + [mus[1] - mus[0], 0], x0 + [0, us[1] - us[0]]]})
        if r.fun <= vals[i, j]:
            m, u = min(max(r.x[0], lo), hi), min(max(r.x[1], ulo), uhi)
            return float(m), float(to_p(u)), float(r.fun)
        return float(mus[i]), float(to_p(us[j])), float(vals[i, j])

    def _at_friction_end(self, friction: float) -> bool:
        lo, hi = self.s.friction_range
        return bool(min(friction - lo, hi - friction) < 1e-3 * (hi - lo))

    def _friction_interval(self, sur: Surrogate, best_friction: float, best_chi2: float, delta: float = 4.0) -> dict:
        """The baseline frictions whose chi-square is within delta of the best (about 95 %): the
        connected stretch of a fine grid around the fit, "undetermined" when it spans more than half
        of the friction range (the tests then hardly depend on friction, and the fitted value is no
        calibration)."""
        lo, hi = self.s.friction_range
        grid = np.union1d(np.linspace(lo, hi, 81), [best_friction])
        inside = np.array([self.score(sur, None, m, 0.0) <= best_chi2 + delta for m in grid])
        k = int(np.searchsorted(grid, best_friction))
        i0 = k
        while i0 > 0 and inside[i0 - 1]:
            i0 -= 1
        i1 = k
        while i1 < len(grid) - 1 and inside[i1 + 1]:
            i1 += 1
        low, high = float(grid[i0]), float(grid[i1])
        return {"low": low, "high": high, "delta_chi2": delta,
                "undetermined": bool(high - low > 0.5 * (hi - lo))}

    def _strength_bounds(self, sur: Surrogate, model) -> tuple[float, float, bool]:
        """(lowest, highest, fitted in log?) of a candidate's fitted parameter: the design's range of
        strengths, or for rig_compliance the compliance [m/N] from rigid to the largest plausible."""
        if model == RIG:
            return 0.0, self._fit_bounds_rig(), False
        return (*sur.bounds(model), sur.log_scale(model))

    def _on_design_edge(self, sur: Surrogate, model, param: float) -> bool:
        """Whether a fitted parameter sits on an end of its range: then the fit is a bound, not an
        optimum (the data ask for more than the design holds)."""
        lo, hi, _ = self._strength_bounds(sur, model)
        tol = 1e-6 * (hi - lo)
        return param <= lo + tol or param >= hi - tol

    def _loo(self, sur: Surrogate, model) -> float | None:
        """Sum over conditions of the chi-square of the condition's tests when it was left out of
        the fit."""
        if len(self.conditions) < 2:
            return None
        total = 0.0
        for cond in self.conditions:
            held = {k for k, t in enumerate(self.tests) if t.condition == cond}
            train = set(range(len(self.tests))) - held
            m, p, _ = self._fit(sur, model, train)
            total += self.score(sur, model, m, p, held)
        return total

    def _signature(self, sur: Surrogate, model, friction: float) -> dict:
        """Relative change of each test's mean force when the effect is at the middle of its range
        (strength: in the effect's unit, k_rig [N/m] for the machine, whose middle is that of its
        compliance)."""
        base = sur.predict(None, friction)
        if model == RIG:
            mid = 0.5 * self._fit_bounds_rig()
        elif model == "hertz_contact":  # the side walls' signature stays at their arithmetic middle (rough walls)
            lo, hi = sur.bounds(model)
            mid = math.sqrt(lo * hi)
        else:
            lo, hi = sur.bounds(model)
            mid = 0.5 * (lo + hi)
        eff = sur.predict(model, friction, mid)
        sig = {"strength": 1.0 / mid if model == RIG else mid, "relative_change": {t.name: float(np.mean(e - b) / max(np.mean(np.abs(b)), 1e-9))
                                                    for t, b, e in zip(self.tests, base, eff)}}
        if self.use_phi:
            dphi = sur.predict_porosity(model, friction, mid) - sur.predict_porosity(None, friction)
            sig["porosity_change"] = {self.tests[k].name: float(dphi[k]) for k in self.phi_tests}
        if self.use_share:
            dsh = sur.predict_share(model, friction, mid) - sur.predict_share(None, friction)
            sig["base_share_change"] = {self.tests[k].name: float(dsh[k]) for k in self.share_tests}
        return sig

    def _detection(self, sur: Surrogate, model, friction: float, points: int = 13) -> dict:
        """How strong the effect must be to be seen in these tests with this noise: if the truth were
        the effect at strength s (at the baseline's friction), the baseline's best friction would
        still leave a chi-square delta_chi2(s); the effect is detectable where that exceeds the AIC
        margin plus the penalty of its extra parameter. Strengths over the design's range."""
        lo, hi = self.s.friction_range
        mus = np.unique(np.linspace(lo, hi, 41))
        base = [(sur.predict(None, m), sur.predict_porosity(None, m), sur.predict_share(None, m)) for m in mus]
        grid = self._strength_grid(sur, model, points)
        threshold = self.s.aic_margin + 2.0
        delta = []
        for p in grid:
            truth, truth_phi = sur.predict(model, friction, float(p)), sur.predict_porosity(model, friction, float(p))
            truth_share = sur.predict_share(model, friction, float(p))
            delta.append(min(self.chi2(bc, reference=truth) + self.chi2_porosity(bp, reference=truth_phi)
                             + self.chi2_share(bs, reference=truth_share) for bc, bp, bs in base))
        strengths = [(1.0 / p if p > 0 else math.inf) if model == RIG else float(p) for p in grid]
        seen = [st for st, d in zip(strengths, delta) if d >= threshold]
        if model == RIG:
            summary = f"k_rig <= {max(seen):.3g}" if seen else "not within the design range"
        else:
            summary = detectable_ranges(strengths, [d >= threshold for d in delta])
        return {"threshold_chi2": threshold, "strengths": strengths, "delta_chi2": [float(d) for d in delta],
                "detectable": summary}

    def _strength_grid(self, sur: Surrogate, model, points: int) -> np.ndarray:
        """Strengths over the design's range: rig compliance [m/N] (three decades of compliance
        below the largest fitted) and the LOG_STRENGTH effects geometric, the others linear."""
        if model == RIG:
            return self._fit_bounds_rig() * np.geomspace(1e-3, 1.0, points)
        if sur.log_scale(model):
            return np.geomspace(*sur.bounds(model), points)
        return np.linspace(*sur.bounds(model), points)

    def _profile(self, sur: Surrogate, model, param: float, mus: np.ndarray) -> float:
        """The chi-square at strength param, minimised over friction: the best of the friction grid
        mus, refined by a bounded search between its neighbours."""
        return _grid_minimum(lambda m: self.score(sur, model, m, param), mus, 1e-4)[1]

    def _interval(self, sur: Surrogate, model, best_chi2: float, best_param: float, delta: float = 4.0,
                  points: int = 31) -> dict:
        """Profile range of the strength: the strengths whose chi-square, minimised over friction, is
        within delta (4: about 95 % for one parameter) of the best fit (best_param: its fitted
        parameter, compliance for the machine). A grid over the design's range holding the fit, its
        ends refined between grid points by root finding; edge: the range reaches an end of it."""
        from scipy.optimize import brentq
        lo, hi = self.s.friction_range
        mus = np.unique(np.linspace(lo, hi, points))
        grid = self._strength_grid(sur, model, points - 1 if model == RIG else points)
        if model == RIG:  # and a rigid machine
            grid = np.concatenate([[0.0], grid])
        grid = np.unique(np.concatenate([grid, [best_param]]))
        profile = np.array([self._profile(sur, model, float(p), mus) for p in grid])
        best = min(best_chi2, float(profile.min()))
        level = best + delta
        inside = np.flatnonzero(profile <= level)
        i0, i1 = int(inside[0]), int(inside[-1])

        def edge_root(a_idx, b_idx):  # the strength between two grid points where the profile crosses level
            f = lambda p: self._profile(sur, model, p, mus) - level  # noqa: E731
            return float(brentq(f, float(grid[a_idx]), float(grid[b_idx]), xtol=1e-6 * abs(grid[-1] - grid[0])))
        a = edge_root(i0 - 1, i0) if i0 > 0 else float(grid[0])
        b = edge_root(i1, i1 + 1) if i1 < len(grid) - 1 else float(grid[-1])
        edge = bool(i0 == 0 or i1 == len(grid) - 1)
        if model == RIG:  # compliance -> stiffness
            a, b = (1.0 / b if b > 0 else math.inf), (1.0 / a if a > 0 else math.inf)
        return {"low": a, "high": b, "delta_chi2": delta, "reaches_design_edge": edge}

    def _fit_bounds_rig(self) -> float:
        """Largest rig compliance [m/N] fitted: a machine that takes the whole last displacement over
        the largest force rise above a test's first sample (the machine is zeroed there, at the
        seating load: Surrogate.predict)."""
        dmax = max(float(t.d[-1]) for t in self.tests) * 1e-3
        return dmax / max(max(float(np.max(t.f) - t.f[0]) for t in self.tests), 1e-9)

    def _level_ratio(self, preds) -> float:
        """Sum of the measured |force| over that of a prediction (one list per test)."""
        return float(sum(np.sum(np.abs(t.f)) for t in self.tests)
                     / max(sum(float(np.sum(np.abs(p))) for p in preds), 1e-12))

    def _check_force_level(self, sur: Surrogate) -> None:
        """A measured force level that no baseline friction of the design comes within a factor of 10
        of is a wrong unit or a wrong scene, not a missing effect: InputError (the design's runs stay
        cached for the corrected file)."""
        lo, hi = self.s.friction_range
        weakest = self._level_ratio(sur.predict(None, lo))
        strongest = self._level_ratio(sur.predict(None, hi))
        if weakest < 0.1 or strongest > 10:
            factor = weakest if weakest < 0.1 else strongest
            end = f"friction {lo:g}, the weakest" if weakest < 0.1 else f"friction {hi:g}, the strongest"
            where = (f"the fixed friction {lo:g}" if self.s.fixed_friction else
                     f"{end} of --friction-range {lo:g}:{hi:g}")
            raise InputError(
                f"{self.source}: the measured forces are {factor:.3g} times the model's at {where}; no fit can "
                "bridge that. Check the force unit (kN instead of "
                "N? force_N is in newtons) and the scene (preset or config: box, plate, layer, stiffness). "
                f"The design's runs are kept in {self.runs_dir} for the corrected file.")

    @staticmethod
    def _aic(chi2: float, k: int, n: int) -> float:
        """AIC with the small-sample correction (AICc), Gaussian errors of known sigma."""
        corr = 2 * k * (k + 1) / (n - k - 1) if n - k - 1 > 0 else 0.0
        return chi2 + 2 * k + corr

    def origin_warnings(self) -> list[str]:
        """Tests whose first force does not match the scene's displacement origin: the simulation
        counts displacement from the plate's seating load (cfg.seating_force, or its first touch
        at 0), and a measured curve counted from elsewhere is compared shifted."""
        seat, out = self.cfg.seating_force, []
        for t in self.tests:
            first, peak = float(t.f[0]), float(np.max(t.f))
            if seat > 0 and first < 0.5 * seat:
                out.append(f"test {t.name!r} starts at {first:.3g} N, below half the scene's seating load of "
                           f"{seat:g} N, where the simulation counts displacement from: count the measured "
                           f"displacement from where the force reaches {seat:g} N, or --set seating_force=0")
            elif seat == 0 and first > 0.2 * peak:
                out.append(f"test {t.name!r} starts at {first:.3g} N ({100 * first / peak:.0f} % of its peak); the "
                           f"scene counts displacement from the first touch: if the file counts from a seating "
                           f"load, --set seating_force={first:.3g}")
        return out

    def run(self) -> dict:
        from scipy.stats import chi2 as chi2_dist
        s, tests, cfg = self.s, self.tests, self.cfg
        for w in self.origin_warnings():
            self.log(f"warning: {w}")
        sur = self._design()
        self._check_force_level(sur)
        # observations: the force bins and the measured porosities
        n_bins = (int(sum(np.isfinite(b).sum() for b in self.meas_bins)) + (len(self.phi_beds) if self.use_phi else 0)
                  + len(self.share_tests))
        n = len(tests)
        sets = list(self._baseline_sets) if s.design_seeds >= 2 else []
        phi_sets = list(self._baseline_phi_sets) if s.design_seeds >= 2 else []
        share_sets = list(self._baseline_share_sets) if s.design_seeds >= 2 else []
        if s.design_seeds < len(self.seeds):
            # more packings than the design's: the baseline at a provisional friction (weights 10 %
            # of the measured level, independent bins) on all of them
            self.rho = 0.0
            self._set_weights([0.1 * np.abs(b) for b in self.meas_bins],
                              [np.full(s.bins, point_noise(t) + 1e-3 * self.force_scale) for t in tests])
            mu0 = round(self._fit(sur, None)[0], 3)
            configs = [self._config(t, seed=sd, friction=mu0) for sd in self.seeds for t in tests]
            flat, flat_phi, flat_share = self._press("noise", configs)
            sets.append([flat[k * n:(k + 1) * n] for k in range(len(self.seeds))])
            phi_sets.append(flat_phi.reshape(len(self.seeds), n))
            share_sets.append(flat_share.reshape(len(self.seeds), n))
        if s.fixed_friction:
            # one friction row holds too few packing deviations for each test's own level of scatter
            # and the correlation between tests (MIN_LEVEL_SAMPLES): the effect points, pressed on
            # the same packings, add theirs, as the friction rows of a calibrated design do
            sets += self._effect_sets
        noise = self._noise(sets)
        porosity_noise = self._porosity_noise(phi_sets) if self.use_phi else None
        share_noise = self._share_noise(share_sets) if self.use_share else None
        if share_noise:
            self.log(f"floor share: noise {share_noise['sigma']:.4f} (packings {share_noise['packing_sd']:.4f}, "
                     f"measured repeats {_num4(share_noise['repeat_sd'])})")
        if porosity_noise:
            self.log(f"porosity: noise {self.sigma_phi:.4f} (packings {porosity_noise['packing_sd']:.4f}, "
                     f"measured repeats {_num4(porosity_noise['repeat_sd'])})")
        self.log(f"noise: seed scatter {noise['seed_relative_scatter']:.1%}, measurement "
                 f"{noise['measurement_sigma_N']:.3g} N per sample")
        # baseline
        mu_b, _, chi_b = self._fit(sur, None)
        k_b = 0 if s.fixed_friction else 1  # the baseline's fitted parameters: its friction, unless given
        dof_b = max(n_bins - k_b, 1)
        p_b = float(chi2_dist.sf(chi_b, dof_b))
        aic_b = self._aic(chi_b, k_b, n_bins)
        loo_b = self._loo(sur, None)
        lo, hi = s.friction_range
        at_bound = self._at_friction_end(mu_b)
        pred_b = sur.predict(None, mu_b)
        level_ratio = self._level_ratio(pred_b)
        interval = self._friction_interval(sur, mu_b, chi_b)
        if interval["undetermined"]:
            self.log(f"baseline friction {mu_b:.3f}: every friction from {interval['low']:.3f} to "
                     f"{interval['high']:.3f} fits within chi-square + 4; these tests hardly depend on friction")
        elif at_bound:
            side = _friction_end(mu_b, s.friction_range)
            self.log(f"baseline friction {mu_b:.3f} is at the {side} end of the range {lo}:{hi}; "
                     + ("widen --friction-range" if side == "high" else
                        "a softening effect may be taken up by friction: widen --friction-range only to "
                        "frictions the material can have"))
        if not 0.1 <= level_ratio <= 10:
            self.log(f"the measured forces are {level_ratio:.3g} times the fitted baseline's: check the force "
                     "unit (kN instead of N?) and the scene (preset, box, layer)")
        baseline = {"friction": mu_b, "friction_fixed": s.fixed_friction, "friction_at_range_end": at_bound,
                    "friction_interval": interval,
                    "measured_to_model_force_ratio": level_ratio,
                    "chi2": chi_b, "dof": dof_b, "p_value": p_b, "aic": aic_b,
                    "loo_chi2": loo_b, "rmse_surrogate_N": self.rmse(pred_b)}
        self.log(f"baseline: friction {mu_b:.3f}{' (fixed)' if s.fixed_friction else ''}, chi2 {chi_b:.1f} on "
                 f"{dof_b} dof (p = {p_b:.2g})")
        cands = []
        for e in self.candidates:
            m, p, c2 = self._fit(sur, e)
            aic = self._aic(c2, k_b + 1, n_bins)
            loo = self._loo(sur, e)
            strength = (1.0 / p if p > 0 else math.inf) if e == RIG else p
            cands.append({"effect": e, "strength": strength, "strength_unit": EFFECTS[e][1], "friction": m,
                          "chi2": c2, "dof": max(n_bins - k_b - 1, 1), "aic": aic, "delta_aic": aic_b - aic,
                          "loo_chi2": loo, "rmse_surrogate_N": self.rmse(sur.predict(e, m, p)),
                          "strength_range": self._interval(sur, e, c2, p),
                          "fit_on_design_edge": self._on_design_edge(sur, e, p),
                          "friction_at_range_end": self._at_friction_end(m),
                          "signature": self._signature(sur, e, mu_b), "detection": self._detection(sur, e, mu_b),
                          "_param": p})
            self.log(f"  {e}: strength {strength:.4g}, friction {m:.3f}, chi2 {c2:.1f}, "
                     f"dAIC {aic_b - aic:.1f}, LOO {loo if loo is None else round(loo, 1)}")
        aics = np.array([aic_b] + [c["aic"] for c in cands])
        w = np.exp(-(aics - aics.min()) / 2)
        w /= w.sum()
        baseline["akaike_weight"] = float(w[0])
        for c, wk in zip(cands, w[1:]):
            c["akaike_weight"] = float(wk)
        within_noise = p_b >= s.alpha
        qualified = [c for c in cands if c["delta_aic"] >= s.aic_margin
                     and (c["loo_chi2"] is None or loo_b is None or c["loo_chi2"] < loo_b)]
        # The goodness-of-fit p-value alone decides nothing: against one named alternative the
        # likelihood ratio (here the AIC drop, with the held-out check and the real runs below) is
        # the more powerful test, so an effect can be named although the baseline's overall
        # chi-square is within the noise.
        for c in cands:
            c["qualifies"] = c in qualified
        winner, tie = choose_effect(qualified, s.tie_aic)
        tie, alike_all, alike = self._declare_alike(sur, winner, tie, cands, qualified)
        if tie and tie.get("indistinguishable"):
            self.log(f"tie: {', '.join(tie['indistinguishable'])} reproduce(s) {winner['effect']}'s fitted "
                     f"prediction within a chi-square of {s.aic_margin:g}: indistinguishable with these tests")
        elif tie:
            self.log("tie within " + f"{s.tie_aic:g} AIC: " + ", ".join(c["effect"] for c in tie["contenders"]))
        # verification: real runs of the baseline and of the improved model
        baselines = {}  # verification seeds -> the baseline's real runs on them

        def baseline_on(seeds: tuple) -> dict:
            if seeds not in baselines:
                curves, phi, share = self._verify("baseline", round(mu_b, 4), {}, seeds=list(seeds))
                pred = [np.interp(t.d, d, f) for t, (d, f) in zip(tests, curves)]
                parts = self._chi2_parts(pred, phi, share)
                baselines[seeds] = {"curves": curves, "phi": phi, "share": share, "pred": pred, "gap": self.rmse(pred),
                                    "phi_gap": self.rmse_porosity(phi), "share_gap": self.rmse_share(share),
                                    "chi2": sum(parts.values()), "chi2_parts": parts}
            return baselines[seeds]

        fresh_seeds = tuple(self.verify_seeds)
        design_packings = list(self.seeds[:s.design_seeds])
        base = baseline_on(fresh_seeds)
        base_curves, base_phi, base_share, base_pred = base["curves"], base["phi"], base["share"], base["pred"]
        gap_before, phi_gap_before, share_gap_before = base["gap"], base["phi_gap"], base["share_gap"]
        real_chi2 = {"baseline": base["chi2"], "improved": None}
        imp_phi, imp_share, imp_curves, verification = None, None, None, []
        gap_after, phi_gap_after, share_gap_after = gap_before, phi_gap_before, share_gap_before
        seeds_used = list(fresh_seeds)
        # the surrogate's choice first; if its real runs do not bear it out, the contenders the tie
        # declares indistinguishable from it (the surrogate cannot choose between them) in AIC order
        order = ([winner] + [c for c in sorted(alike, key=lambda c: c["aic"])]) if winner else []
        first = winner
        winner = None
        for cand in order:
            e, p = cand["effect"], cand["_param"]
            fx_strength = (1.0 / p) if e == RIG else p
            seeds = self.verify_seeds_for(e)
            ref = baseline_on(seeds)
            try:
                curves, phi, share = self._verify("improved", round(cand["friction"], 4),
                                                  {e: float(f"{fx_strength:.6g}")}, seeds=list(seeds))
            except SimulationError as exc:  # not borne out: the fitted model cannot be run
                self.log(f"{e}: its real runs are unstable: {exc}")
                self.dropped.append({"effect": e, "strength": cand["strength"], "message": str(exc),
                                     "stage": "verification"})
                verification.append({"effect": e, "strength": cand["strength"], "friction": round(cand["friction"], 4),
                                     "seeds": list(seeds), "gap_before": ref["gap"], "gap_after": None,
                                     "porosity_gap_after": None, "base_share_gap_after": None,
                                     "real_runs_chi2": None, "borne_out": False, "unstable": str(exc)})
                continue
            pred = [np.interp(t.d, d, f) for t, (d, f) in zip(tests, curves)]
            gap, phi_gap, share_gap = self.rmse(pred), self.rmse_porosity(phi), self.rmse_share(share)
            parts = self._chi2_parts(pred, phi, share)
            chi = sum(parts.values())
            ok = self._bears_out(ref["gap"], gap, ref["chi2"], chi, ref["phi_gap"], phi_gap, ref["share_gap"], share_gap)
            verification.append({"effect": e, "strength": cand["strength"], "friction": round(cand["friction"], 4),
                                 "seeds": list(seeds), "gap_before": ref["gap"], "gap_after": gap,
                                 "porosity_gap_after": phi_gap, "base_share_gap_after": share_gap,
                                 "real_runs_chi2": chi, "real_runs_chi2_parts": parts,
                                 "baseline_chi2_parts": ref["chi2_parts"], "borne_out": ok})
            if ok:
                winner, imp_curves, imp_phi, imp_share = cand, curves, phi, share
                gap_after, phi_gap_after, share_gap_after = gap, phi_gap, share_gap
                real_chi2 = {"baseline": ref["chi2"], "improved": chi}
                # before and after on the same packings
                base_curves, base_phi, base_share, base_pred = ref["curves"], ref["phi"], ref["share"], ref["pred"]
                gap_before, phi_gap_before, share_gap_before = ref["gap"], ref["phi_gap"], ref["share_gap"]
                seeds_used = list(seeds)
                break
            # the surrogate chose it, the real runs do not bear it out
            self.log(f"{e} does not shrink the gap in real runs ({ref['gap']:.3g} -> {gap:.3g} N)")
        rejected = [v for v in verification if not v["borne_out"]]
        if winner is not None and winner is not first:
            tie["indistinguishable"] = [c["effect"] for c in [first] + alike_all if c is not winner]
            tie["verified"] = winner["effect"]
        for c in cands:
            c.pop("_param")
        if rejected and winner is None:
            gaps = ", ".join("unstable runs" if r["gap_after"] is None else
                             f"{r['gap_before']:.3g} -> {r['gap_after']:.3g} N" for r in rejected)
            if len(rejected) == 1 and rejected[0].get("unstable"):
                reason = (f"{rejected[0]['effect']} scored best on the surrogate, but its real runs became unstable "
                          "(see the runs left out below)")
            elif len(rejected) == 1:
                reason = (f"{rejected[0]['effect']} scored best on the surrogate but did not shrink the gap in "
                          f"real runs ({gaps})")
            else:
                others = ", ".join(r["effect"] for r in rejected[1:])
                reason = (f"{rejected[0]['effect']} scored best on the surrogate and {others} could not be told "
                          f"from it, but none of them shrank the gap in real runs ({gaps})")
        elif winner is None and within_noise:
            reason = (f"the baseline fits within the noise (p = {p_b:.2g}) and no candidate beats it by the AIC "
                      "margin and on held-out conditions")
            rep_sd, seed_sd = noise["repeat_relative_scatter"], noise["seed_relative_scatter"]
            if rep_sd is not None and rep_sd > 2.0 * seed_sd:
                reason += (f"; that noise is the measured repeats' scatter, {rep_sd:.0%} between them against "
                           f"{seed_sd:.0%} between the design's packings: tests that scatter so much hide an effect")
        elif winner is None:
            reason = "no candidate beats the baseline by the AIC margin and on held-out conditions"
        else:
            reason = f"{winner['effect']} has the lowest AIC of the candidates that beat the baseline" + (
                f" (the baseline's chi-square alone, p = {p_b:.2g}, is within the noise)" if within_noise else "")
            if tie and tie["decided_by_design_edge"]:
                reason = (f"{tie['edge_fit']} and {winner['effect']} are within {s.tie_aic:g} AIC, too close to "
                          f"tell apart by it; {tie['edge_fit']}'s fit sits on an end of its design range (a bound, "
                          f"not an optimum), so {winner['effect']}, whose optimum is inside its range, is named")
            elif tie and tie.get("verified"):
                gone = ", ".join(r["effect"] for r in rejected)
                reason = (f"{gone} scored best on the surrogate, but {winner['effect']} reproduces its fitted "
                          f"curves and porosities within a chi-square of {s.aic_margin:g}, so these tests cannot "
                          f"tell them apart; the real runs did not bear out {gone} and bore out "
                          f"{winner['effect']}")
            elif tie and tie.get("indistinguishable"):
                others = ", ".join(tie["indistinguishable"])
                reason += (f"; but {others} can reproduce its fitted curves and porosities within a chi-square of "
                           f"{s.aic_margin:g}, so these tests cannot tell them apart: either may be the missing "
                           "effect")
            elif tie:
                others = ", ".join(c["effect"] for c in tie["contenders"] if c["effect"] != winner["effect"])
                reason += (f"; {others} comes within {s.tie_aic:g} of its AIC, too close to tell apart with these "
                           "tests")
        if winner is not None and tie:
            tied = {winner["effect"], *(c["effect"] for c in tie["contenders"]), *(tie.get("indistinguishable") or ())}
            reason += tie_hint(tied, has_floor_loads=bool(self.share_tests))
        if winner is None and not 1.0 / LEVEL_NOTE_FACTOR <= level_ratio <= LEVEL_NOTE_FACTOR:
            reason += (f"; the measured forces are {level_ratio:.3g} times the fitted baseline's, which no candidate "
                       "reaches within its design levels: a missing effect may lie beyond them (give --levels past "
                       "them, or a wider --friction-range where the material allows)")
        if winner is None and gap_before <= self.gap_floor:
            reason += (f"; its force gap, {gap_before:.3g} N, is within the {self.gap_floor:.3g} N that the noise "
                       "alone leaves")
        report = {
            "warnings": self.origin_warnings(),
            "missing_effect": winner["effect"] if winner else "none",
            "strength": winner["strength"] if winner else None,
            "strength_unit": winner["strength_unit"] if winner else None,
            "strength_range": winner["strength_range"] if winner else None,
            "friction_baseline": mu_b, "friction_with_effect": winner["friction"] if winner else mu_b,
            "gap_before": gap_before, "gap_after": gap_after, "gap_floor": self.gap_floor,
            "gap_beyond_floor_before": _beyond(gap_before, self.gap_floor),
            "gap_beyond_floor_after": _beyond(gap_after, self.gap_floor),
            "porosity_gap_before": phi_gap_before, "porosity_gap_after": phi_gap_after,
            "base_share_gap_before": share_gap_before, "base_share_gap_after": share_gap_after,
            "real_runs_chi2": real_chi2,
            "verification": verification, "verification_seeds": seeds_used,
            "verification_baselines": [{"seeds": list(k), "design_packings": list(k) == design_packings,
                                        "gap": v["gap"], "porosity_gap": v["phi_gap"],
                                        "base_share_gap": v["share_gap"], "chi2": v["chi2"]}
                                       for k, v in baselines.items()],
            "confidence": self._confidence(winner, tie, cands, baseline, rejected),
            "reason": reason, "rejected_after_verification": rejected or None, "tie": tie, "noise": noise,
            "unstable": self.dropped or None, "design_extended": self.extensions or None,
            "porosity": ({**porosity_noise, "laying_effects": True,
                          "baseline_surrogate": float(np.mean(sur.predict_porosity(None, mu_b)[self.phi_tests])),
                          "measured_mean": float(np.mean(self.phi_meas[self.phi_tests]))}
                         if self.use_phi else None),
            "base_share": ({**share_noise,
                            "baseline_surrogate": float(np.mean(sur.predict_share(None, mu_b)[self.share_tests])),
                            "measured_mean": float(np.mean(self.share_meas[self.share_tests]))}
                           if self.use_share else None),
            "baseline": baseline,
            "candidates": sorted(cands, key=lambda c: c["aic"]),
            "residuals": self._residual_table(base_pred),
            "tests": [{"test": t.name, "plate_velocity_m_s": t.plate_velocity,
                       "layer_thickness_m": t.layer_thickness, "points": len(t.d),
                       "max_displacement_mm": float(t.d[-1]), "porosity_measured": t.porosity,
                       "porosity_baseline": _float(base_phi[k]),
                       "porosity_improved": None if imp_phi is None else _float(imp_phi[k]),
                       "base_share_measured": None if t.base is None else t.base_share,
                       "base_share_baseline": _float(base_share[k]),
                       "base_share_improved": None if imp_share is None else _float(imp_share[k])}
                      for k, t in enumerate(tests)],
            "runs": len(self.used),
            "settings": {"friction_range": list(s.friction_range), "friction_fixed": s.fixed_friction,
                         "friction_levels": len(s.frictions),
                         "effects": list(self.candidates), "levels": {k: list(v) for k, v in self.levels.items()
                                                                    if k in self.candidates},
                         "noise_seeds": s.noise_seeds, "design_seeds": s.design_seeds,
                         "effect_seeds": s.effect_seeds, "bins": s.bins,
                         "alpha": s.alpha, "aic_margin": s.aic_margin, "verify_ratio": s.verify_ratio,
                         "porosity_verify_ratio": s.porosity_verify_ratio,
                         "tie_aic": s.tie_aic, "use_porosity": s.use_porosity,
                         "porosity_floor": s.porosity_floor},
            "config": cfg.to_dict(),
        }
        self._check_stop()
        self._write(report, base_curves, imp_curves)
        return report

    @staticmethod
    def _confidence(winner, tie, cands, baseline, rejected) -> float | None:
        """The Akaike weight of the answer: of the named effect, or of every contender together when
        the tie declares them indistinguishable (the answer is then one of them); of the baseline
        for none (None when the surrogate's choice was rejected by the real runs)."""
        if winner is None:
            return None if rejected else baseline["akaike_weight"]
        if tie and tie.get("indistinguishable"):
            names = {c["effect"] for c in tie["contenders"]}
            return float(sum(c["akaike_weight"] for c in cands if c["effect"] in names))
        return winner["akaike_weight"]

    def _declare_alike(self, sur: Surrogate, winner: dict | None, tie: dict | None, cands: list[dict],
                       qualified: list[dict]) -> tuple[dict | None, list[dict], list[dict]]:
        """(tie, every candidate these tests cannot tell from the winner, the qualified ones of them).
        All of them are declared in the tie (contenders and indistinguishable), qualified or not: an
        effect whose own fit fell short of the AIC margin on this noise explains what was named as
        well, provided it fits the data better than the baseline (a lower AIC). Only the qualified
        ones are run for real when the winner is not borne out."""
        if winner is None:
            return tie, [], []
        alike_all = self._alike(sur, winner, [c for c in cands if c in qualified or c["delta_aic"] > 0])
        if alike_all:
            keys = ("effect", "aic", "strength", "fit_on_design_edge")
            tie = tie or {"contenders": [{k: winner[k] for k in keys}], "tie_aic": self.s.tie_aic,
                          "decided_by_design_edge": False}
            have = {c["effect"] for c in tie["contenders"]}
            tie["contenders"] += [{k: c[k] for k in keys} for c in alike_all if c["effect"] not in have]
            tie["contenders"].sort(key=lambda c: c["aic"])
            tie["indistinguishable"] = [c["effect"] for c in alike_all]
        return tie, alike_all, [c for c in alike_all if c in qualified]

    def _alike(self, sur: Surrogate, winner: dict, others: list[dict]) -> list[dict]:
        """The candidates (of those given) these tests cannot tell from the winner: fitted to the winner's
        own prediction (its fitted curves and porosities on the surrogate, no noise), they leave a
        chi-square below the AIC margin. Then the data's AIC difference between the two is the noise's
        and the design's scatter, not evidence. Each candidate gets its distance as
        delta_chi2_to_named."""
        mu, p = winner["friction"], winner["_param"]
        ref = (sur.predict(winner["effect"], mu, p), sur.predict_porosity(winner["effect"], mu, p),
               sur.predict_share(winner["effect"], mu, p))
        alike = []
        for c in others:
            if c is winner:
                continue
            c["delta_chi2_to_named"] = self._fit(sur, c["effect"], reference=ref)[2]
            if c["delta_chi2_to_named"] < self.s.aic_margin:
                alike.append(c)
        return alike

    @property
    def verify_seeds(self) -> list[int]:
        """The packings of the real runs: the design's own, or, when the beds are laid with the
        effects (porosities scored), as many packings the design never used. A bed laid with an
        effect is a new packing, so its porosity and force differ from the baseline's by the draw as
        well as by the effect; real runs on the design's seeds would replay the very draw the fit
        was chosen on (a control is named frictionless side walls so: docs/discovery_findings.md, "Real runs")."""
        k = self.s.design_seeds
        if not self.use_phi:
            return self.seeds[:k]
        first = len(self.seeds)
        return [self.cfg.seed + 1000 * (first + j) for j in range(k)]

    def verify_seeds_for(self, effect: str) -> tuple:
        """The packings the real runs of an effect are compared on, with the baseline's on the same:
        verify_seeds, but the design's own for an effect that lays no bed (the machine's compliance).
        Its beds are the baseline's, so its design runs are exact there and real runs on them replay
        no draw; on fresh packings their own scatter would be charged to it."""
        if effect in ANALYTIC:
            return tuple(self.seeds[:self.s.design_seeds])
        return tuple(self.verify_seeds)

    def _verify(self, stage: str, friction: float, effects: dict, seeds: list[int] | None = None
                ) -> tuple[list[tuple], np.ndarray, np.ndarray]:
        """Real runs of a model at its fitted settings: per test, the mean curve over seeds (default
        verify_seeds), the mean porosity of their beds and their mean floor share, (n_tests,) each."""
        seeds = self.verify_seeds if seeds is None else seeds
        n = len(self.tests)
        curves, phi, share = self._press(stage, [self._config(t, seed=sd, friction=friction, effects=effects)
                                                 for sd in seeds for t in self.tests])
        return ([self._mean_curve(t, curves[j::n]) for j, t in enumerate(self.tests)],
                phi.reshape(-1, n).mean(axis=0), share.reshape(-1, n).mean(axis=0))

    def _chi2_parts(self, pred, phi, share) -> dict:
        """The chi-square of real runs by observable: force bins, porosities, floor shares."""
        return {"force": self.chi2(pred), "porosity": self.chi2_porosity(phi), "base_share": self.chi2_share(share)}

    def _bears_out(self, gap_before, gap_after, chi2_before, chi2_after, phi_gap_before=None,
                   phi_gap_after=None, share_gap_before=None, share_gap_after=None) -> bool:
        """Whether the real runs bear out the named effect: the force gap falls below verify_ratio x
        before, or (with measured porosities, or floor loads) they close the porosity gap (or the
        floor share's) to porosity_verify_ratio x before and lower their chi-square, force,
        porosity and floor share with the same noise, by at least the AIC margin (the evidence the
        surrogate was asked for)."""
        if gap_after <= self.s.verify_ratio * gap_before:
            return True
        if chi2_before - chi2_after < self.s.aic_margin:
            return False
        closed = [(b, a) for use, b, a in ((self.use_phi, phi_gap_before, phi_gap_after),
                                           (self.use_share, share_gap_before, share_gap_after))
                  if use and b is not None and a is not None]
        return any(a <= self.s.porosity_verify_ratio * b for b, a in closed)

    def rmse_share(self, share) -> float | None:
        """RMSE of floor shares (n_tests,) against the measured ones; None without floor loads."""
        if not self.use_share:
            return None
        r = np.asarray(share)[self.share_tests] - self.share_meas[self.share_tests]
        return float(np.sqrt(np.mean(r ** 2)))

    def rmse_porosity(self, phi) -> float | None:
        """RMSE of bed porosities (n_tests,) against the measured ones; None without them."""
        if not self.use_phi:
            return None
        r = np.asarray(phi)[self.phi_tests] - self.phi_meas[self.phi_tests]
        return float(np.sqrt(np.mean(r ** 2)))

    def _residual_table(self, preds) -> list[dict]:
        rows = []
        for k, (t, p) in enumerate(zip(self.tests, preds)):
            r = bin_means(p - t.f, self.idx[k], self.s.bins)
            dc = bin_means(t.d, self.idx[k], self.s.bins)
            for b in range(self.s.bins):
                if np.isfinite(r[b]):
                    rows.append({"test": t.name, "displacement_mm": float(dc[b]), "residual_N": float(r[b]),
                                 "sigma_N": float(self.sigma[k][b]), "z": float(r[b] / self.sigma[k][b])})
        return rows

    def _write(self, report, base_curves, imp_curves) -> None:
        atomic_write(self.out / "report.json", json.dumps(report, indent=1, default=_json_default))
        plot_discovery(self.out / "discovery.png", self.tests, base_curves, imp_curves, report)
        atomic_write(self.out / "report.md", report_markdown(report))


def _beyond(gap: float, floor: float) -> float:
    """The part of an RMSE gap [N] beyond the noise's own floor [N], in quadrature (0 within it)."""
    return math.sqrt(max(gap ** 2 - floor ** 2, 0.0))


def _grid_minimum(f, grid, xatol: float) -> tuple[float, float]:
    """(x, f(x)): the least of f over a sorted grid, refined by a bounded search between the best
    point's neighbours (a grid of one point: that point)."""
    from scipy.optimize import minimize_scalar
    vals = [f(x) for x in grid]
    i = int(np.argmin(vals))
    if len(grid) == 1:
        return float(grid[0]), float(vals[0])
    r = minimize_scalar(f, method="bounded", bounds=(grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]),
                        options={"xatol": xatol})
    return (float(r.x), float(r.fun)) if r.fun <= vals[i] else (float(grid[i]), float(vals[i]))


def choose_effect(qualified: list[dict], tie_aic: float) -> tuple[dict | None, dict | None]:
    """The effect to name among the qualifying candidates (dicts with effect, aic, strength,
    fit_on_design_edge), and the tie report when others are within tie_aic of the lowest AIC.

    AIC differences below tie_aic do not tell models apart, so the answer stays the lowest AIC and
    the tie names the others (deciding such a tie by real runs at the surrogate's optima was tried:
    it favours the candidate with the more exact surrogate). One exception: a contender whose fit
    sits on an end of its design range only bounds its strength, so the best contender with an
    optimum inside its range is named instead."""
    if not qualified:
        return None, None
    winner = min(qualified, key=lambda c: c["aic"])
    contenders = sorted((c for c in qualified if c["aic"] <= winner["aic"] + tie_aic), key=lambda c: c["aic"])
    if len(contenders) < 2:
        return winner, None
    tie = {"contenders": [{k: c[k] for k in ("effect", "aic", "strength", "fit_on_design_edge")} for c in contenders],
           "tie_aic": tie_aic, "decided_by_design_edge": False}
    inside = [c for c in contenders if not c["fit_on_design_edge"]]
    if winner["fit_on_design_edge"] and inside:
        tie["edge_fit"] = winner["effect"]
        tie["decided_by_design_edge"] = True
        winner = inside[0]
    return winner, tie


def detectable_ranges(strengths, seen) -> str:
    """The strengths at which an effect is seen, as ranges of the grid (ascending): "<= a" from the
    grid's low end, ">= b" to its top end, "a-b" between, joined by "or" (soft Hertz contacts and very
    stiff ones, frictionless and rough side walls: an effect can show at both ends of its range)."""
    runs, k = [], 0
    while k < len(seen):
        if not seen[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(seen) and seen[j + 1]:
            j += 1
        runs.append((k, j))
        k = j + 1
    if not runs:
        return "not within the design range"
    last = len(seen) - 1
    parts = []
    for a, b in runs:
        if a == 0 and b == last:
            parts.append("all of the design range")
        elif a == 0:
            parts.append(f"<= {strengths[b]:.3g}")
        elif b == last:
            parts.append(f">= {strengths[a]:.3g}")
        else:
            parts.append(f"{strengths[a]:.3g}-{strengths[b]:.3g}")
    return " or ".join(parts)


def _pooled_correlation(rel_dev) -> float:
    """Mean correlation between the bins of one curve, from per-test (seeds, bins) relative
    deviations of equal variance: rho = (var of the bin sum - sum of bin variances) /
    ((bins - 1) x sum of bin variances), variances pooled over tests."""
    num = den = 0.0
    for dev in rel_dev:
        if dev.shape[0] < 2 or dev.shape[1] < 2:
            continue
        var = float(np.var(dev, axis=0, ddof=1).sum())
        num += float(np.var(dev.sum(axis=1), ddof=1)) - var
        den += (dev.shape[1] - 1) * var
    if den <= 0:
        return 0.0
    return float(np.clip(num / den, 0.0, 0.95))


def _cross_correlation(devs, pairs) -> float | None:
    """Pooled correlation between two tests' relative deviations on the same packings, bin by bin:
    devs[k] (seeds, bins) (nan where not known), pairs [(k, l)]; clipped to [0, 0.95] like the bins'
    (a correlation of 1 would let the model's differences between tests carry no noise). None
    without pairs."""
    num = den = 0.0
    for k, l in pairs:
        ok = np.all(np.isfinite(devs[k]), axis=0) & np.all(np.isfinite(devs[l]), axis=0)
        if devs[k].shape[0] < 2 or not ok.any():
            continue
        x, y = devs[k][:, ok], devs[l][:, ok]
        num += float(np.sum(x * y))
        den += math.sqrt(float(np.sum(x * x)) * float(np.sum(y * y)))
    if den <= 0:
        return None
    return float(np.clip(num / den, 0.0, 0.95))


def _float(x) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None


def _num3(x) -> str:
    return "-" if x is None else f"{x:.3f}"


def _num4(x) -> str:
    return "-" if x is None else f"{x:.4f}"


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def plot_discovery(path, tests, base_curves, imp_curves, report) -> None:
    """Measured, baseline and improved curves, one panel per test, and the binned residuals."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(tests)
    cols = min(n, 3)
    rows = int(math.ceil(n / cols)) + 1
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), dpi=100, squeeze=False)
    name = report["missing_effect"]
    for k, t in enumerate(tests):
        ax = axes[k // cols][k % cols]
        ax.plot(t.d, t.f, "k.", ms=3, label="measured")
        d, f = base_curves[k]
        ax.plot(d, f, "C0-", lw=1.3, label=f"baseline (friction {report['friction_baseline']:.3f})")
        if imp_curves is not None:
            d, f = imp_curves[k]
            ax.plot(d, f, "C3-", lw=1.3, label=f"+ {name}")
        title = f"{t.name}: {t.plate_velocity * 1e3:.3g} mm/s, {t.layer_thickness * 1e3:.3g} mm"
        row = report["tests"][k]
        if report.get("porosity") and row["porosity_measured"] is not None:
            title += f"\nporosity {row['porosity_measured']:.3f}, baseline {_num3(row['porosity_baseline'])}"
            if row.get("porosity_improved") is not None:
                title += f", + {name} {row['porosity_improved']:.3f}"
        if report.get("base_share") and row.get("base_share_measured") is not None:
            title += f"\nfloor share {row['base_share_measured']:.3f}, baseline {_num3(row['base_share_baseline'])}"
            if row.get("base_share_improved") is not None:
                title += f", + {name} {row['base_share_improved']:.3f}"
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("displacement [mm]")
        ax.set_ylabel("force [N]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for k in range(n, (rows - 1) * cols):
        axes[k // cols][k % cols].axis("off")
    gs = axes[-1][0].get_gridspec()
    for ax in axes[-1]:
        ax.remove()
    porosity = report.get("porosity")
    ax = fig.add_subplot(gs[-1, :-1] if porosity and cols > 1 else gs[-1, :])
    for k, t in enumerate(tests):
        rs = [r for r in report["residuals"] if r["test"] == t.name]
        ax.plot([r["displacement_mm"] for r in rs], [r["z"] for r in rs], "o-", ms=4, label=t.name)
    ax.axhspan(-2, 2, color="0.85", zorder=0, label="±2 sigma (noise)")
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("displacement [mm]")
    ax.set_ylabel("(baseline - measured) / noise")
    ax.legend(fontsize=7, ncol=min(n + 1, 6))
    ax.set_title(f"missing effect: {name} (gap {report['gap_before']:.3g} N -> {report['gap_after']:.3g} N)",
                 fontsize=10)
    if porosity and cols > 1:
        ax = fig.add_subplot(gs[-1, -1])
        rows_ = report["tests"]
        x = np.arange(n)
        ax.errorbar(x, [r["porosity_measured"] if r["porosity_measured"] is not None else np.nan for r in rows_],
                    yerr=porosity["sigma"], fmt="ko", ms=4, capsize=2, label="measured (± noise)")
        ax.plot(x, [np.nan if r["porosity_baseline"] is None else r["porosity_baseline"] for r in rows_], "C0s",
                ms=5, label="baseline")
        if any(r.get("porosity_improved") is not None for r in rows_):
            ax.plot(x, [np.nan if r["porosity_improved"] is None else r["porosity_improved"] for r in rows_], "C3^",
                    ms=5, label=f"+ {name}")
        ax.set_xticks(x, [t.name for t in tests], fontsize=7, rotation=90 if n > 6 else 0)
        ax.set_ylabel("porosity of the laid bed")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        ax.set_title(f"porosity gap {report['porosity_gap_before']:.3g} -> {report['porosity_gap_after']:.3g}",
                     fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write(path, buf.getvalue(), mode="wb")


def report_markdown(rep: dict) -> str:
    b = rep["baseline"]
    named = next((c for c in rep["candidates"] if c["effect"] == rep["missing_effect"]), None)
    lines = ["# Discovery report", "",
             f"**Missing effect: `{rep['missing_effect']}`**"
             + (f", strength {rep['strength']:.4g} ({rep['strength_unit']}; {_range(rep['strength_range'])})"
                if rep["strength"] is not None else "")
             + f". {_sentence(rep['reason'])}."
             + (f" **Its fit sits at the end of the friction range ({rep['friction_with_effect']:.3g}): the "
                "strength and its range hold for frictions within the range only; where friction and strength "
                "trade off (soft contacts with more friction), a wider `--friction-range` moves them.**"
                if named and named.get("friction_at_range_end") else "")
             + (" With one layer thickness the machine's compliance trades against the bed's stiffness (a "
                "softer machine under a stiffer bed): read its strength range rather than the value. The "
                "bed's share of the displacement grows with the layer and the machine's does not, so tests "
                "at a second, clearly different thickness separate the two."
                if rep["missing_effect"] == RIG and len({t["layer_thickness_m"] for t in rep["tests"]}) == 1
                else ""), "",
             *[f"- **Warning:** {w}." for w in rep.get("warnings", [])], *([""] if rep.get("warnings") else []),
             *[f"- Design extended: the fit of `{x['effect']}` ({x['answer_before']['fit']:.4g}) sat on the "
               f"{x['end']} end of its levels ({', '.join(f'{v:g}' for v in x['levels_before'])}), a bound rather "
               f"than an optimum, so a level at {x['level']:g} was pressed and the workflow run again (the "
               f"answer before: `{x['answer_before']['missing_effect']}`)."
               for x in rep.get("design_extended") or []],
             f"- Gap (RMSE over all tests, real runs): {rep['gap_before']:.4g} N before, "
             f"{rep['gap_after']:.4g} N after. Even the right model is expected to leave about "
             f"{rep['gap_floor']:.3g} N, the noise's own gap (each measured test's packing against the mean of "
             f"{rep['noise']['design_seeds']} simulated ones, and the sample noise); "
             + ("the gap before is within it: the force curves alone show nothing beyond the noise, and an "
                "effect is told by the porosity or the floor's share, if at all." if
                rep["gap_beyond_floor_before"] == 0 else
                f"beyond it, in quadrature: {rep['gap_beyond_floor_before']:.3g} N before, "
                f"{rep['gap_beyond_floor_after']:.3g} N after."),
             (f"- Baseline: friction {b['friction']:.3f}, fixed (given as measured on its own, not "
              f"calibrated to these tests; every candidate keeps it and fits its strength alone), chi-square "
              f"{b['chi2']:.1f} on {b['dof']} bins (p = {b['p_value']:.3g})." if b.get("friction_fixed") else
              f"- Baseline: friction {b['friction']:.3f}, chi-square {b['chi2']:.1f} on {b['dof']} bins "
              f"(p = {b['p_value']:.3g}); frictions within chi-square + 4: {_friction_interval(b)}.")
             + (" **These tests hardly depend on friction: the friction is not calibrated by them, and an "
                "effect that changes the force level is fitted against an uncertain baseline (press further, "
                "or a bed whose response depends on friction).**"
                if b.get("friction_interval", {}).get("undetermined") else
                _friction_end_warning(b["friction"], rep["settings"]["friction_range"])
                if b.get("friction_at_range_end") else "")
             + (f" **The measured forces are {b['measured_to_model_force_ratio']:.3g} times the fitted "
                "baseline's: check the force unit (kN instead of N?) and the scene (preset, box, layer "
                "thickness).**" if not 0.1 <= b.get("measured_to_model_force_ratio", 1) <= 10 else ""),
             f"- Noise: simulation scatter across {rep['noise']['packing_seeds']} packing seeds "
             f"{rep['noise']['seed_relative_scatter']:.1%} of the force (by displacement bin, with the "
             f"measured repeats: {', '.join(f'{x:.0%}' for x in rep['noise']['relative_scatter_used_per_bin'])}), "
             "measurement "
             f"{rep['noise']['measurement_sigma_N']:.3g} N per sample; RMS noise per bin "
             f"{rep['noise']['noise_rmse_N']:.3g} N; the prediction's own error (the mean of "
             f"{rep['noise']['design_seeds']} packings) is shared by the tests of one layer thickness "
             f"(correlation {rep['noise'].get('test_correlation_same_thickness', 0.0):.2f}) and of different "
             f"thicknesses ({rep['noise'].get('test_correlation_other_thickness', 0.0):.2f}).",
             *([] if not rep.get("porosity") else [
                 f"- Porosity of the laid beds (measured on {rep['porosity']['tests']} tests; the design's beds are "
                 f"laid with each effect on): measured mean {rep['porosity']['measured_mean']:.4f}, baseline "
                 f"{rep['porosity']['baseline_surrogate']:.4f}; noise {rep['porosity']['sigma']:.4f} per bed "
                 f"(packings {rep['porosity']['packing_sd']:.4f}, measured repeats "
                 f"{_num4(rep['porosity']['repeat_sd'])}, floor {rep['porosity']['floor']:g}). Porosity gap "
                 f"(RMSE, real runs): {rep['porosity_gap_before']:.4f} before, {rep['porosity_gap_after']:.4f} after; "
                 f"the noise's own about {rep['porosity']['gap_floor']:.4f}."]),
             *([] if not rep.get("base_share") else [
                 f"- Floor share (the box floor's load over the plate force, measured on {rep['base_share']['tests']} "
                 f"tests; the side walls' friction carries the rest): measured mean "
                 f"{rep['base_share']['measured_mean']:.4f}, baseline {rep['base_share']['baseline_surrogate']:.4f}; "
                 f"noise {rep['base_share']['sigma']:.4f} per test (packings {rep['base_share']['packing_sd']:.4f}, "
                 f"measured repeats {_num4(rep['base_share']['repeat_sd'])}, floor {rep['base_share']['floor']:g}). "
                 f"Floor share gap (RMSE, real runs): {rep['base_share_gap_before']:.4f} before, "
                 f"{rep['base_share_gap_after']:.4f} after; the noise's own about {rep['base_share']['gap_floor']:.4f}."]),
             f"- Confidence (Akaike weight of the answer; of all the contenders together when a tie "
             f"declares them indistinguishable): "
             f"{'-' if rep['confidence'] is None else format(rep['confidence'], '.2f')}. Simulations used: {rep['runs']}.",
             "", "## Candidates", "",
             "| effect | strength | strength range | friction | chi-square | ΔAIC vs baseline | Akaike weight | held-out chi-square | qualifies | detectable at |",
             "|---|---|---|---|---|---|---|---|---|---|",
             f"| baseline | - | - | {b['friction']:.3f} | {b['chi2']:.1f} | 0 | {b['akaike_weight']:.3f} | "
             f"{_num(b['loo_chi2'])} | - | - |"]
    for c in rep["candidates"]:
        r = c["strength_range"]
        end = " (range end)" if c.get("friction_at_range_end") else ""
        lines.append(f"| {c['effect']} | {c['strength']:.4g} | {r['low']:.3g}-{r['high']:.3g} | {c['friction']:.3f}{end} | {c['chi2']:.1f} | "
                     f"{c['delta_aic']:.1f} | {c['akaike_weight']:.3f} | {_num(c['loo_chi2'])} | "
                     f"{'yes' if c['qualifies'] else 'no'} | {c['detection']['detectable']} |")
    lines += ["", "*Detectable at*: the strengths at which the effect, were it the truth at the baseline's "
              "friction, would leave the best baseline a chi-square above the AIC margin plus its extra "
              "parameter, with this noise: weaker effects cannot be told from the scatter of these tests."]
    if b.get("loo_chi2") is None:
        lines += ["", "*Held-out chi-square*: with a single condition (velocity and thickness) none can be held "
                  "out, so the candidates qualify on the AIC alone; tests at a second velocity or thickness "
                  "would check that an effect predicts conditions it was not fitted to."]
    phi = bool(rep.get("porosity"))
    share = bool(rep.get("base_share"))
    refs = rep.get("verification_baselines") or [
        {"seeds": rep.get("verification_seeds") or [], "design_packings": not rep.get("porosity"),
         "gap": rep["gap_before"], "porosity_gap": rep["porosity_gap_before"], "chi2": rep["real_runs_chi2"]["baseline"]}]

    def packings(seeds, design) -> str:
        return ", ".join(map(str, seeds)) + (" (the design's)" if design else "")

    lines += ["", "## Verification (real runs)", ""]
    if phi:
        lines += ["Beds laid with an effect are new packings, so their real runs are made on packings the design did "
                  "not use; an effect that lays no bed (the machine's compliance) is run on the design's own, against "
                  "the baseline on the same packings.", ""]
    if rep.get("verification"):
        lines += ["| model | packings | strength | friction | gap [N] | porosity gap | "
                  + ("floor share gap | " if share else "") + "chi-square | borne out |",
                  "|---|---|---|---|---|---|---|---|" + ("---|" if share else "")]
        lines += [f"| baseline | {packings(r['seeds'], r['design_packings'])} | - | {b['friction']:.3f} | "
                  f"{r['gap']:.4g} | {_num4(r['porosity_gap'])} | "
                  + (f"{_num4(r.get('base_share_gap'))} | " if share else "") + f"{r['chi2']:.1f} | - |" for r in refs]
        design = {tuple(r["seeds"]): r["design_packings"] for r in refs}
        for v in rep["verification"]:
            seeds = v.get("seeds", refs[0]["seeds"])
            where = packings(seeds, design.get(tuple(seeds)))
            if v.get("unstable"):
                lines.append(f"| {v['effect']} | {where} | {v['strength']:.4g} | {v['friction']:.3f} | unstable | - | "
                             + ("- | " if share else "") + "- | no |")
                continue
            lines.append(f"| {v['effect']} | {where} | {v['strength']:.4g} | {v['friction']:.3f} | "
                         f"{v['gap_after']:.4g} | {_num4(v['porosity_gap_after'])} | "
                         + (f"{_num4(v.get('base_share_gap_after'))} | " if share else "") + f"{v['real_runs_chi2']:.1f} | "
                         f"{'yes' if v['borne_out'] else 'no'} |")
        st = rep["settings"]
        lines += ["", f"Borne out: the gap falls below {st['verify_ratio']:g} x the baseline's on the same packings, or (porosities "
                  f"scored) the porosity gap{' or the floor share gap' if share else ''} below "
                  f"{st.get('porosity_verify_ratio', 0.5):g} x and the chi-square by "
                  f"{st['aic_margin']:g}. Candidates after the first are those a tie declares indistinguishable "
                  "from it."]
    else:
        lines += ["No candidate qualified; only the baseline was run."]
    if rep.get("unstable"):
        lines += ["", "## Left out: runs that became unstable", "",
                  "These effect strengths could not be simulated with this scene's time step; the design went on "
                  "without them (a smaller `dt_safety` may make them run):", ""]
        lines += [f"- {u['effect']} at {u['strength']:.4g}" + (" (verification)" if u.get("stage") else "")
                  + f": {u['message']}" for u in rep["unstable"]]
    lines += _disagreement_lines(rep)
    lines += ["", "## Signatures", "",
              "Relative change of each test's mean force with the effect at mid-range, at the baseline friction"
              + ("; then the mean change of the laid bed's porosity" if phi else "")
              + ("; then the mean change of the floor's share of the plate force" if share else "") + ".", "",
              "| effect | " + " | ".join(t["test"] for t in rep["tests"]) + (" | porosity" if phi else "")
              + (" | floor share" if share else "") + " |",
              "|---|" + "---|" * (len(rep["tests"]) + phi + share)]
    for c in rep["candidates"]:
        sig = c["signature"]["relative_change"]
        dphi = c["signature"].get("porosity_change")
        dsh = c["signature"].get("base_share_change")
        lines.append(f"| {c['effect']} ({c['signature']['strength']:.3g}) | "
                     + " | ".join(f"{sig[t['test']]:+.1%}" for t in rep["tests"])
                     + ((f" | {np.mean(list(dphi.values())):+.4f}" if dphi else " | -") if phi else "")
                     + ((f" | {np.mean(list(dsh.values())):+.4f}" if dsh else " | -") if share else "") + " |")
    lines += ["", "## Tests", "", "| test | velocity [mm/s] | thickness [mm] | points | max displacement [mm] |",
              "|---|---|---|---|---|"]
    for t in rep["tests"]:
        lines.append(f"| {t['test']} | {t['plate_velocity_m_s'] * 1e3:.3g} | {t['layer_thickness_m'] * 1e3:.3g} | "
                     f"{t['points']} | {t['max_displacement_mm']:.3g} |")
    lines += ["", "![measured, baseline and improved curves](discovery.png)", ""]
    return "\n".join(lines)


def _sentence(text: str) -> str:
    """text as the start of a sentence: capitalised, unless it opens with an effect's name, which is
    set as code (`wall_friction`, not Wall_friction)."""
    first = text.split(" ", 1)[0]
    if first in EFFECTS:
        return f"`{first}`" + text[len(first):]
    return text[:1].upper() + text[1:]


def _disagreement_lines(rep) -> list[str]:
    """report.md's table of where the fitted baseline and the measurements disagree: the binned
    residual (baseline - measured) in units of its noise, per test and bin, and by condition."""
    res = rep.get("residuals") or []
    if not res:
        return []
    by_test: dict[str, list] = {}
    for r in res:
        by_test.setdefault(r["test"], []).append(r)
    bins = max(len(v) for v in by_test.values())
    lines = ["", "## Where the baseline and the measurements disagree", "",
             "The fitted baseline's binned residual (baseline - measured) over the noise of its bin: beyond "
             "±2 it is outside the noise. A rise along a row is a disagreement in shape, a common sign over "
             "the rows one in level; the last table compares the conditions.", "",
             "| test | " + " | ".join(f"bin {k + 1}" for k in range(bins)) + " | mean residual [N] |",
             "|---|" + "---|" * (bins + 1)]
    for t in rep["tests"]:
        rows = by_test.get(t["test"], [])
        cells = [f"{r['z']:+.1f} ({r['displacement_mm']:.2g} mm)" for r in rows] + ["-"] * (bins - len(rows))
        mean = np.mean([r["residual_N"] for r in rows]) if rows else float("nan")
        lines.append(f"| {t['test']} | " + " | ".join(cells) + f" | {mean:+.3g} |")
    cond: dict[tuple, list] = {}
    for t in rep["tests"]:
        cond.setdefault((t["plate_velocity_m_s"], t["layer_thickness_m"]), []).extend(by_test.get(t["test"], []))
    lines += ["", "| velocity [mm/s] | thickness [mm] | tests' bins | mean residual / noise | mean residual [N] |",
              "|---|---|---|---|---|"]
    for (v, h), rows in sorted(cond.items()):
        if rows:
            lines.append(f"| {v * 1e3:.3g} | {h * 1e3:.3g} | {len(rows)} | {np.mean([r['z'] for r in rows]):+.2f} | "
                         f"{np.mean([r['residual_N'] for r in rows]):+.3g} |")
    return lines


def _friction_end(friction: float, friction_range) -> str:
    """Which end of the friction range (lo, hi) a friction is nearer: "low" or "high"."""
    lo, hi = friction_range
    return "low" if friction - lo < hi - friction else "high"


def _friction_end_warning(friction: float, friction_range) -> str:
    """The report's warning for a baseline friction at an end of the range, by which end."""
    if _friction_end(friction, friction_range) == "low":
        return (" **It is at the low end of the friction range: the baseline can be no softer there. A "
                "softening effect (a compliant machine, soft contacts) may win for that reason, or a lower "
                "friction may be taking one up. Widen `--friction-range` only to frictions the material can "
                "have; a friction measured on its own (a tilting or shear test) narrows the range, or is given as "
                "`--friction` and kept fixed. The measured beds may also be a softer draw of packings than the "
                "design's few, which no friction of the range may make up: more design packings (`--design-seeds 6 "
                "--noise-seeds 5`) average that draw out.**")
    return (" **It is at the high end of the friction range: widen `--friction-range`, or an effect that "
            "only adds strength may win for the wrong reason.**")


def _friction_interval(b) -> str:
    r = b.get("friction_interval")
    return "-" if not r else f"{r['low']:.3f}-{r['high']:.3f}"


def _range(r) -> str:
    """A strength range as text."""
    text = f"within {r['delta_chi2']:g} of the best chi-square: {r['low']:.3g} to {r['high']:.3g}"
    return text + (", reaching the end of the design" if r["reaches_design_edge"] else "")


def _num(x):
    return "-" if x is None else f"{x:.1f}"


def extension_level(effect: str, strength: float, levels) -> tuple[float, str] | None:
    """(level, "high" or "low"): the design level one step beyond the end of ``levels`` on which a
    fitted strength sits (within EDGE_FRACTION of the spacing to the next level), or None (inside
    the levels, at the effect's "off" end, or at the end of what the effect allows). A step is the
    spacing of the two end levels, on a log scale for LOG_STRENGTH effects (at most
    EXTENSION_FACTOR); downwards only for those, since the others' lower end is their "off" point, 0."""
    lv = sorted(float(v) for v in levels)
    if not lv or effect in ANALYTIC or not strength > 0:
        return None
    lo_allowed, hi_allowed = EFFECTS[effect][2]
    log = effect in LOG_STRENGTH

    def near(end: float, inner: float) -> bool:
        if len(lv) < 2:
            return abs(strength - end) <= 1e-6 * abs(end)
        if log:
            return abs(math.log(strength / end)) <= EDGE_FRACTION * abs(math.log(inner / end))
        return abs(strength - end) <= EDGE_FRACTION * abs(inner - end)

    if strength >= lv[-1] or near(lv[-1], lv[-2] if len(lv) > 1 else lv[-1]):
        if log:
            new = lv[-1] * (min(lv[-1] / lv[-2], EXTENSION_FACTOR) if len(lv) > 1 else EXTENSION_FACTOR)
        else:
            new = lv[-1] + (lv[-1] - lv[-2] if len(lv) > 1 else lv[-1])
        new = min(new, hi_allowed)
        return (float(f"{new:.3g}"), "high") if new > lv[-1] * (1 + 1e-6) else None
    if log and (strength <= lv[0] or near(lv[0], lv[1] if len(lv) > 1 else lv[0])):
        new = float(f"{lv[0] / (min(lv[1] / lv[0], EXTENSION_FACTOR) if len(lv) > 1 else EXTENSION_FACTOR):.3g}")
        return (new, "low") if lo_allowed < new < lv[0] else None
    return None


def discover(cfg: CompressionConfig, measured, out, settings: DiscoverySettings | None = None, **kw) -> dict:
    """Run the workflow on a long-form measured CSV; writes out/report.json, report.md, discovery.png.

    When the named effect's fit, or that of a qualifying contender within the AIC margin of it, sits
    on an end of its design levels (the data ask for a strength the design does not reach, so the
    fit is a bound), a level one step beyond is added and the workflow run again on the same runs,
    up to MAX_DESIGN_EXTENSIONS times (design_steps); report.json's ``design_extended`` lists each
    step and the answer it replaced."""
    tests = load_tests(measured) if not isinstance(measured, list) else measured
    kw.setdefault("source", None if isinstance(measured, list) else measured)
    settings = settings or DiscoverySettings()
    log = kw.get("log", print)
    extensions: list[dict] = []
    while True:
        rep = Discovery(cfg, tests, settings, out, extensions=extensions, **kw).run()
        steps = [] if len(extensions) >= MAX_DESIGN_EXTENSIONS else design_steps(rep)
        if not steps:
            return rep
        levels = dict(settings.levels)
        for effect, strength, level, end in steps:
            before = rep["settings"]["levels"].get(effect, [])
            extensions.append({"effect": effect, "level": level, "end": end, "levels_before": list(before),
                               "answer_before": {"missing_effect": rep["missing_effect"], "strength": rep["strength"],
                                                 "gap_after": rep["gap_after"], "fit": strength}})
            log(f"design: {effect}'s fit, {strength:.4g}, sits on the {end} end of its levels; adding {level:g}")
            # from the levels as set, as for every other effect: one left out as unstable is tried and
            # reported again in the grown run's report
            levels[effect] = tuple(sorted({*settings.levels.get(effect, before), level}))
        log("design: running again with the grown design")
        settings = replace(settings, levels=levels)


def design_steps(rep: dict) -> list[tuple]:
    """[(effect, fitted strength, new level, end)]: the levels a report asks for beyond its design's
    ends, for the named effect and for every qualifying contender within GROWTH_AIC_MARGIN of it whose
    fit sits on an end of its levels (a bound, so the design's end, not the data, may have put it
    behind). Nothing for a `none`."""
    named = next((c for c in rep["candidates"] if c["effect"] == rep["missing_effect"]), None)
    if named is None:
        return []
    steps = []
    for c in rep["candidates"]:
        if c is named or (c["qualifies"] and c["aic"] - named["aic"] <= GROWTH_AIC_MARGIN):
            step = extension_level(c["effect"], c["strength"], rep["settings"]["levels"].get(c["effect"], []))
            if step:
                steps.append((c["effect"], c["strength"], *step))
    return steps


# ----- synthetic measurements -----------------------------------------------------------------
def synthesize(cfg: CompressionConfig, conditions, out_csv, effects: dict | None = None, seed=77,
               noise: float = 0.02, points: int = 40, runs_dir=None, beds_dir=None, workers=None,
               rng_seed: int = 0, log=print, base_force: bool = False) -> Path:
    """Long-form 'measured' curves made by the engine with effects switched on, on packing seed
    seed (or one repeat of every condition per seed of a sequence), plus Gaussian noise of noise x
    the test's largest force, and, with cfg.laying_effects (the beds laid with the effects, as a
    real material's are), each test's bed porosity: a bed laid without them says nothing of the
    effects, and its porosity would be scored as if it did. conditions: list of (plate_velocity
    [m/s], layer_thickness [m], depth [m]).
    base_force: also the box floor's load (column base_force_N, with its own noise of the same
    size, drawn after all the plate forces' so that those stay as without it). The file names no
    effect."""
    work = Path(runs_dir or Path(out_csv).parent / "synth_runs")
    seeds = [int(seed)] if np.isscalar(seed) else [int(x) for x in seed]
    configs, labels = [], []
    for k, (v, h, depth) in enumerate(conditions):
        for j, sd in enumerate(seeds):
            configs.append(replace(cfg, plate_velocity=float(v), layer_thickness=float(h), press_depth=float(depth),
                                   seed=sd, effects={**cfg.effects, **(effects or {})}).check())
            labels.append(f"T{k + 1}" if len(seeds) == 1 else f"T{k + 1}r{j + 1}")
    names = [run_name(c) for c in configs]
    if base_force:
        forget_runs_without_base(work, names)
    run_presses(list(zip(names, configs)), work, cfg, workers=workers, log=log,
                beds_dir=beds_dir or work / "beds", plot=False)
    rng = np.random.default_rng(rng_seed)
    with_porosity = bool(cfg.laying_effects)
    tests = []
    for label, name, c in zip(labels, names, configs):
        d, f = read_record(work / name / "force_displacement.csv")
        porosity = json.loads((work / name / "summary.json").read_text())["porosity"] if with_porosity else None
        keep = np.unique(np.linspace(1, len(d) - 1, min(points, len(d) - 1)).round().astype(int))
        sd = noise * max(float(np.max(np.abs(f))), 1e-9)
        tests.append((label, c, d[keep], f[keep] + rng.normal(0.0, sd, len(keep)), porosity, name, keep, sd))
    buf = io.StringIO()
    buf.write("test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N" + (",porosity" if with_porosity else "")
              + (",base_force_N" if base_force else "") + "\n")
    for label, c, dk, fn, porosity, name, keep, sd in tests:
        if base_force:
            _, b = read_base_record(work / name / "force_displacement.csv")
            bn = [f",{x:.5f}" for x in b[keep] + rng.normal(0.0, sd, len(keep))]
        for k, (dd, ff) in enumerate(zip(dk, fn)):
            buf.write(f"{label},{c.plate_velocity:.6g},{c.layer_thickness:.6g},{dd:.5f},{ff:.5f}"
                      + (f",{porosity:.4f}" if with_porosity else "") + (bn[k] if base_force else "") + "\n")
    atomic_write(out_csv, buf.getvalue())
    return Path(out_csv)
