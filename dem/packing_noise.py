"""The packing noise of a scene, and the statistics that judge a gap against it.

One packing is one draw: the same press on another rainfall seed gives another curve. An ensemble
(`benchmarks/packing_ensemble.py`, shipped as `assets/noise/<preset>.json`, format
`arrester.packing_ensemble/1`) presses each of a scene's test conditions on 20 or more packings and
keeps every observable per packing: the plate force in equal displacement bins, the bed's porosity
and the floor's share of the plate force.

From it this module gives, per observable and jointly over all of them:

- the **scatter** of one packing around the mean of others (`Scatter.covariance`): per bin, with a
  pooled correlation between the bins of a curve; the force's scatter is relative and scaled by the
  *model's* mean (scaling by the measured force would favour models that predict low);
- the **null distribution** of the discrepancy statistic (`leave_one_out`): each packing in turn is
  scored as "measured" against the mean and scatter of the others. Its 95th percentile is the
  threshold of a disagreement, and it carries the small-sample uncertainty of a scatter estimated
  from P - 1 packings, which a chi-square table would not;
- the **power** of a test (`power`): the noncentrality an effect's shift gives with n measured
  tests and m design packings, the probability that the statistic then passes the null's 95th
  percentile, and how many measured tests would make the effect testable (power 0.8).

Everything is a pure function of arrays; no simulation runs here.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import optimize, stats

from .errors import InputError

FORMAT = "arrester.packing_ensemble/1"
OBSERVABLES = ("force", "porosity", "floor_share")
# The probability of passing the threshold that makes an effect testable with the data given.
TESTABLE_POWER = 0.8
# The quantile of the null distribution a disagreement must pass.
NULL_QUANTILE = 0.95
ASSETS = Path(__file__).resolve().parent.parent / "assets" / "noise"


@dataclass(frozen=True)
class Scatter:
    """One observable of one test condition over P packings.

    observable: "force", "porosity" or "floor_share"; condition: a label (for the force and the
    floor share: (plate_velocity [m/s], layer_thickness [m], press_depth [m]); for the porosity:
    (layer_thickness [m],)); values: (P, B) float64, packing by bin (B = 1 for a scalar) in the
    observable's unit ([N] for the force, a fraction otherwise); relative: whether the scatter is
    taken relative to the mean (the force) or absolute."""

    observable: str
    condition: tuple
    values: np.ndarray
    relative: bool

    @property
    def packings(self) -> int:
        return int(self.values.shape[0])

    @property
    def bins(self) -> int:
        return int(self.values.shape[1])

    def deviations(self, keep=None) -> np.ndarray:
        """(P', B) deviations of the packings `keep` (bool (P,), default all) from their mean,
        relative to the mean where `relative`."""
        v = self.values if keep is None else self.values[keep]
        mean = v.mean(axis=0)
        dev = v - mean
        if self.relative:
            dev = dev / np.where(np.abs(mean) > 0, np.abs(mean), np.nan)
        return dev

    def scatter(self, keep=None) -> tuple[np.ndarray, float]:
        """(sd (B,), rho): the per-bin standard deviation of one packing (relative where
        `relative`) and the correlation between the bins of one packing, pooled over the pairs of
        bins (0 for a scalar), over the packings `keep`."""
        dev = self.deviations(keep)
        sd = np.nanstd(dev, axis=0, ddof=1)
        return sd, pooled_correlation(dev)

    def covariance(self, model_mean=None, keep=None) -> np.ndarray:
        """(B, B) covariance of one packing's values: sd_b sd_c (rho + (1 - rho) [b == c]) from
        `scatter`, the relative sd scaled by model_mean (B,) (the model's prediction; default the
        packings' own mean)."""
        sd, rho = self.scatter(keep)
        if self.relative:
            v = self.values if keep is None else self.values[keep]
            mean = v.mean(axis=0) if model_mean is None else np.asarray(model_mean, float)
            sd = sd * np.abs(mean)
        return correlated_covariance(sd, rho)


def binned(d_mm: np.ndarray, f: np.ndarray, edges_mm: np.ndarray) -> np.ndarray:
    """(B,) mean of f over the displacement bins of edges_mm (B+1,) [mm], d_mm (n,) [mm] the
    displacement of each value of f (n,); NaN where a bin holds no sample."""
    edges_mm = np.asarray(edges_mm, float)
    bins = len(edges_mm) - 1
    idx = np.clip(np.searchsorted(edges_mm, d_mm, side="left") - 1, 0, bins - 1)
    keep = (d_mm > edges_mm[0]) & (d_mm <= edges_mm[-1] + 1e-9)
    s = np.bincount(idx[keep], weights=f[keep], minlength=bins)
    n = np.bincount(idx[keep], minlength=bins)
    return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def pooled_correlation(dev: np.ndarray) -> float:
    """The mean correlation between the bins of one curve, from deviations (P, B): the average
    off-diagonal correlation, clipped to [0, 0.95] so that the covariance stays well conditioned
    (0 for B = 1 or too few packings)."""
    dev = dev[:, np.all(np.isfinite(dev), axis=0)]
    p, b = dev.shape
    if b < 2 or p < 3:
        return 0.0
    sd = dev.std(axis=0, ddof=1)
    ok = sd > 0
    if ok.sum() < 2:
        return 0.0
    c = np.corrcoef(dev[:, ok], rowvar=False)
    off = c[~np.eye(len(c), dtype=bool)]
    return float(np.clip(np.mean(off), 0.0, 0.95))


def correlated_covariance(sd: np.ndarray, rho: float) -> np.ndarray:
    """(B, B) covariance of bins with standard deviations sd (B,) and a common correlation rho."""
    sd = np.asarray(sd, float)
    b = len(sd)
    corr = rho + (1.0 - rho) * np.eye(b)
    return corr * np.outer(sd, sd)


def statistic(residual: np.ndarray, cov: np.ndarray) -> float:
    """The discrepancy r' C^-1 r of a residual (B,) under a covariance (B, B); bins whose residual
    or variance is not finite or whose variance is zero are left out."""
    r = np.asarray(residual, float)
    ok = np.isfinite(r) & np.isfinite(np.diag(cov)) & (np.diag(cov) > 0)
    if not ok.any():
        return 0.0
    c = cov[np.ix_(ok, ok)]
    return float(r[ok] @ np.linalg.solve(c, r[ok]))


@dataclass(frozen=True)
class NullDistribution:
    """The discrepancy statistic of controls: each packing scored against the others.

    per_observable: {observable: (P,) statistics summed over its conditions}; joint: (P,) their
    sum; dof: {observable: bins summed over its conditions} and "joint"."""

    per_observable: dict
    joint: np.ndarray
    dof: dict

    def p95(self, observable: str = "joint") -> float:
        """The NULL_QUANTILE of an observable's (or the joint) statistic."""
        x = self.joint if observable == "joint" else self.per_observable[observable]
        return float(np.quantile(x, NULL_QUANTILE))

    def excess_p95(self, observable: str = "joint") -> float:
        """The NULL_QUANTILE of the excess statistic (statistic - dof)."""
        return self.p95(observable) - self.dof[observable]


def leave_one_out(scatters: list[Scatter]) -> NullDistribution:
    """The null distribution of the discrepancy: each packing p in turn is the "measured" one and
    the mean of the others the model; its statistic is r' C^-1 r with the scatter of the others
    and the residual's variance (1 + 1/(P-1)) times one packing's (a model that is itself a mean of
    P - 1 packings). scatters: every observable and condition of one ensemble, all on the same
    packings in the same order (P each)."""
    if not scatters:
        raise ValueError("no scatters")
    p = scatters[0].packings
    if any(s.packings != p for s in scatters):
        raise ValueError("the scatters hold different numbers of packings")
    if p < 4:
        raise InputError(f"a packing ensemble of {p} packings is too small for a null distribution: "
                         "give at least 4 (20 or more to calibrate a 95th percentile)")
    per = {o: np.zeros(p) for o in {s.observable for s in scatters}}
    dof = {o: 0 for o in per}
    for s in scatters:
        dof[s.observable] += s.bins
        for k in range(p):
            keep = np.arange(p) != k
            mean = s.values[keep].mean(axis=0)
            cov = s.covariance(mean, keep) * (1.0 + 1.0 / (p - 1))
            per[s.observable][k] += statistic(s.values[k] - mean, cov)
    joint = np.sum(list(per.values()), axis=0)
    dof["joint"] = sum(dof.values())
    return NullDistribution(per, joint, dof)


def noncentrality(shift: np.ndarray, cov_one: np.ndarray, measured: int, design: int | None) -> float:
    """The noncentrality delta' C^-1 delta of a mean shift delta (B,) [the observable's unit] seen
    through the mean of `measured` tests (independent packings) against a model that is the mean of
    `design` packings (None: an exact model): C = cov_one (1/measured + 1/design)."""
    factor = 1.0 / measured + (0.0 if design is None else 1.0 / design)
    return statistic(shift, cov_one * factor)


def power_at(lam: float, dof: int, threshold: float) -> float:
    """P(noncentral chi-square(dof, lam) > threshold)."""
    if lam <= 0:
        return float(stats.chi2.sf(threshold, dof))
    return float(stats.ncx2.sf(threshold, dof, lam))


def noncentrality_for_power(dof: int, threshold: float, power: float = TESTABLE_POWER) -> float:
    """The noncentrality at which a statistic of `dof` degrees of freedom passes `threshold` with
    probability `power`."""
    if stats.chi2.sf(threshold, dof) >= power:
        return 0.0
    hi = 1.0
    while stats.ncx2.sf(threshold, dof, hi) < power:
        hi *= 2.0
    return float(optimize.brentq(lambda lam: stats.ncx2.sf(threshold, dof, lam) - power, 0.0, hi, xtol=1e-6))


@dataclass(frozen=True)
class Power:
    """Whether an effect can be seen in an observable with the tests given.

    noncentrality: delta' C^-1 delta summed over the observable's conditions; threshold: the
    null's 95th percentile of the statistic; dof: its degrees of freedom; power: P(statistic >
    threshold) when the effect is there; needed: the noncentrality that gives TESTABLE_POWER;
    testable: power >= TESTABLE_POWER; tests_needed: the measured tests per condition that would
    make it testable with these design packings (None: no number of tests does, the design's own
    scatter is too large; then design_needed, the design packings that would with the tests given,
    or None when neither alone does)."""

    observable: str
    noncentrality: float
    threshold: float
    dof: int
    power: float
    needed: float
    testable: bool
    measured: int
    design: int | None
    tests_needed: int | None
    design_needed: int | None = None
    notes: list = field(default_factory=list)

    def statement(self) -> str:
        """One sentence for a report."""
        if self.testable:
            return (f"testable in {self.observable}: power {self.power:.2f} (noncentrality "
                    f"{self.noncentrality:.1f}, needs {self.needed:.1f})")
        needs = []
        if self.tests_needed is not None:
            needs.append(f"{self.tests_needed} measured tests per condition")
        if self.design_needed is not None:
            needs.append(f"{self.design_needed} design packings")
        what = " or ".join(needs) if needs else "another protocol (no number of tests or packings suffices)"
        return (f"not testable in {self.observable} with these tests (power {self.power:.2f}, noncentrality "
                f"{self.noncentrality:.1f} of {self.needed:.1f} needed): needs {what}")


def power(observable: str, shifts: list[np.ndarray], scatters: list[Scatter], null: NullDistribution,
          measured: int, design: int | None, model_means: list[np.ndarray] | None = None) -> Power:
    """The power of an observable to show an effect.

    shifts: per condition of the observable (in the order of `scatters`), the effect's mean shift
    (B,) in the observable's unit; scatters: that observable's Scatters; measured: measured tests
    per condition (each on its own packing); design: the packings the model's mean is taken over
    (None: exact); model_means: per condition the model's mean (B,) that scales a relative scatter
    (default: the ensemble's own)."""
    one = [s.covariance(None if model_means is None else model_means[k]) for k, s in enumerate(scatters)]
    lam = sum(noncentrality(d, c, measured, design) for d, c in zip(shifts, one))
    threshold = null.p95(observable)
    dof = null.dof[observable]
    need = noncentrality_for_power(dof, threshold)
    pw = power_at(lam, dof, threshold)
    # the noncentrality per unit of 1/(1/n + 1/m): lam = base / (1/n + 1/m)
    base = lam * (1.0 / measured + (0.0 if design is None else 1.0 / design))
    tests_needed = design_needed = None
    if base > 0:
        room = base / need - (0.0 if design is None else 1.0 / design)  # the 1/n that reaches `need`
        if room > 0:
            tests_needed = max(1, math.ceil(1.0 / room - 1e-9))
        if design is not None:
            room_m = base / need - 1.0 / measured
            if room_m > 0:
                design_needed = max(1, math.ceil(1.0 / room_m - 1e-9))
    return Power(observable, float(lam), threshold, int(dof), pw, need, pw >= TESTABLE_POWER, measured, design,
                 tests_needed, design_needed)


def excess_removed(gap_before: float, gap_after: float, floor: float) -> float | None:
    """The share of the excess gap (gap^2 - floor^2) an added effect removes:
    (gap_before^2 - gap_after^2) / (gap_before^2 - floor^2); None when there was no excess."""
    excess = gap_before ** 2 - floor ** 2
    if excess <= 0:
        return None
    return (gap_before ** 2 - gap_after ** 2) / excess


@dataclass(frozen=True)
class PackingEnsemble:
    """A scene's packing ensemble as read from its JSON file: preset, friction, seeds (P,),
    conditions (per condition a dict of plate_velocity_m_s, layer_thickness_m, press_depth_m,
    bin_edges_mm and the per-packing values), command (what regenerates it), path."""

    preset: str
    friction: float
    seeds: tuple
    conditions: tuple
    command: str
    path: Path | None = None

    def scatters(self, observables=OBSERVABLES) -> list[Scatter]:
        """The Scatters of the observables asked for: the force per condition, the porosity per
        distinct layer thickness (the conditions of one thickness share their beds), the floor
        share per condition where every packing has one."""
        out = []
        layers_seen = set()
        for c in self.conditions:
            cond = (c["plate_velocity_m_s"], c["layer_thickness_m"], c["press_depth_m"])
            packs = c["packings"]
            if "force" in observables:
                out.append(Scatter("force", cond, np.array([p["force_N"] for p in packs], float), True))
            if "porosity" in observables and c["layer_thickness_m"] not in layers_seen:
                layers_seen.add(c["layer_thickness_m"])
                out.append(Scatter("porosity", (c["layer_thickness_m"],),
                                   np.array([[p["porosity"]] for p in packs], float), False))
            if "floor_share" in observables and all(p.get("floor_share") is not None for p in packs):
                out.append(Scatter("floor_share", cond, np.array([[p["floor_share"]] for p in packs], float), False))
        return out


def read_ensemble(path) -> PackingEnsemble:
    """A packing ensemble file (format arrester.packing_ensemble/1); InputError naming the file and
    what is wrong with it."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such packing ensemble; make it with "
                         "`python benchmarks/packing_ensemble.py --preset <name>`") from None
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not a readable packing ensemble ({e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path}: not a packing ensemble (expected format {FORMAT!r})")
    seeds = data.get("seeds") or []
    conditions = data.get("conditions") or []
    if not conditions:
        raise InputError(f"{path}: the ensemble holds no conditions")
    for k, c in enumerate(conditions):
        packs = c.get("packings") or []
        if len(packs) != len(seeds):
            raise InputError(f"{path}: condition {k + 1} holds {len(packs)} packings for {len(seeds)} seeds")
        bins = {len(p.get("force_N") or []) for p in packs}
        if len(bins) != 1 or 0 in bins:
            raise InputError(f"{path}: condition {k + 1}: the packings' force bins differ or are empty")
        if any(not np.all(np.isfinite(np.asarray(p["force_N"], float))) or p.get("porosity") is None for p in packs):
            raise InputError(f"{path}: condition {k + 1}: a packing has a missing force bin or porosity")
    return PackingEnsemble(str(data.get("preset", "")), float(data.get("friction", math.nan)), tuple(seeds),
                           tuple(conditions), str(data.get("command", "")), path)


def shipped_ensemble(preset: str) -> PackingEnsemble:
    """The ensemble shipped for a preset (assets/noise/<preset>.json)."""
    return read_ensemble(ASSETS / f"{preset}.json")
