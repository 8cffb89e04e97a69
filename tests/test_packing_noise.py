"""The packing-noise statistics (dem/packing_noise.py) on ensembles drawn from a known scatter: the
null's 95th percentile gives 5 % false alarms on fresh controls, the analytic power matches the
rate at which a known shift is detected, and the tests it says are needed are enough."""
import json

import numpy as np
import pytest
from scipy import stats

from dem.errors import InputError
from dem.packing_noise import (FORMAT, Scatter, binned, correlated_covariance, excess_removed, leave_one_out,
                               noncentrality_for_power, power, read_ensemble, statistic)

BINS = 8
MEAN = np.linspace(20.0, 160.0, BINS)  # a rising force curve [N]
REL_SD, RHO = 0.2, 0.6                  # the relative scatter of one packing and its bin correlation
TRUE_COV = correlated_covariance(REL_SD * MEAN, RHO)


def draw(rng, n, shift=0.0):
    """(n, BINS) packings' binned forces [N] of a scene whose scatter is TRUE_COV."""
    return rng.multivariate_normal(MEAN * (1.0 + shift), TRUE_COV, size=n)


def test_the_scatter_is_recovered_and_scaled_by_the_models_mean():
    rng = np.random.default_rng(1)
    s = Scatter("force", (0.2, 0.06, 0.002), draw(rng, 4000), True)
    sd, rho = s.scatter()
    # 4,000 packings: the standard error of a relative sd of 0.2 is about 0.2 / sqrt(8000) = 0.002
    assert sd == pytest.approx(np.full(BINS, REL_SD), abs=0.01)
    assert rho == pytest.approx(RHO, abs=0.03)
    # the relative scatter scales with the mean it is given, not the packings' own
    assert s.covariance(2.0 * MEAN) == pytest.approx(4.0 * s.covariance(MEAN))


@pytest.mark.parametrize("packings", [8, 24])
def test_the_null_95th_percentile_gives_five_percent_false_alarms_on_fresh_controls(packings):
    """A control (a fresh packing, no effect) scored against an ensemble passes the ensemble's
    leave-one-out 95th percentile in 5 % of cases: by exchangeability its rank among the P + 1
    packings is uniform. 400 trials: the binomial 99 % interval of 5 % is 2.2-7.8 %; the
    quantile's interpolation between the P values moves the exact rate by at most 1/(P + 1)."""
    rng = np.random.default_rng(7 + packings)
    alarms, table_alarms = 0, 0
    trials = 400
    table = stats.chi2.ppf(0.95, BINS)
    for _ in range(trials):
        ens = Scatter("force", (0,), draw(rng, packings), True)
        null = leave_one_out([ens])
        control = draw(rng, 1)[0]
        mean = ens.values.mean(axis=0)
        q = statistic(control - mean, ens.covariance(mean) * (1.0 + 1.0 / packings))
        alarms += q > null.p95("force")
        table_alarms += q > table
    slack = 1.0 / (packings + 1)
    assert 0.022 - slack <= alarms / trials <= 0.078 + slack
    if packings == 8:
        # the chi-square table ignores that the scatter was estimated from 7 packings: it raises
        # far more false alarms (26 % measured on these draws, 9 % for the leave-one-out null)
        assert table_alarms / trials > 0.12


@pytest.mark.parametrize("measured,design", [(1, 3), (3, 3), (2, None)])
def test_the_power_is_the_rate_at_which_a_known_shift_is_detected(measured, design):
    """An effect raising the force by 25 %: the analytic power (noncentral chi-square at the null's
    95th percentile) against the rate at which the mean of `measured` fresh packings with the
    effect, scored against the mean of `design` fresh packings without it, passes that percentile.
    1,000 trials: the binomial standard error is at most 0.016; 0.06 allows 3.5 of them and the
    error of an ensemble of 60 packings' scatter."""
    rng = np.random.default_rng(11)
    ens = Scatter("force", (0,), draw(rng, 60), True)
    null = leave_one_out([ens])
    shift = 0.25 * MEAN
    pw = power("force", [shift], [ens], null, measured, design, model_means=[MEAN])
    cov = ens.covariance(MEAN) * (1.0 / measured + (0.0 if design is None else 1.0 / design))
    hits = 0
    trials = 1000
    for _ in range(trials):
        meas = draw(rng, measured, 0.25).mean(axis=0)
        model = MEAN if design is None else draw(rng, design).mean(axis=0)
        hits += statistic(meas - model, cov) > pw.threshold
    assert abs(hits / trials - pw.power) < 0.06, (hits / trials, pw)
    assert pw.testable == (pw.power >= 0.8)


def test_the_tests_said_to_be_needed_make_the_effect_testable_and_one_fewer_does_not():
    rng = np.random.default_rng(3)
    ens = Scatter("force", (0,), draw(rng, 24), True)
    null = leave_one_out([ens])
    shift = 0.3 * MEAN  # a shift along the bins' correlation: one packing's draw hides it
    weak = power("force", [shift], [ens], null, measured=1, design=10)
    assert not weak.testable and weak.tests_needed is not None and weak.tests_needed > 1
    enough = power("force", [shift], [ens], null, measured=weak.tests_needed, design=10)
    fewer = power("force", [shift], [ens], null, measured=weak.tests_needed - 1, design=10)
    assert enough.testable and not fewer.testable
    assert "not testable in force" in weak.statement() and f"{weak.tests_needed} measured tests" in weak.statement()
    # a design of 2 packings: its own scatter caps the noncentrality, no number of tests reaches it,
    # more design packings do
    capped = power("force", [shift], [ens], null, measured=20, design=2)
    assert capped.tests_needed is None and capped.design_needed is not None


def test_the_noncentrality_for_eighty_percent_power_is_the_textbooks():
    # chi-square with 1 degree of freedom at its 95th percentile (3.84): 7.85 for 80 % power
    assert noncentrality_for_power(1, stats.chi2.ppf(0.95, 1)) == pytest.approx(7.85, abs=0.01)
    assert noncentrality_for_power(10, stats.chi2.ppf(0.95, 10)) == pytest.approx(16.24, abs=0.02)


def test_the_joint_null_sums_the_observables_of_one_packing():
    rng = np.random.default_rng(5)
    force = Scatter("force", (0,), draw(rng, 20), True)
    phi = Scatter("porosity", (0.06,), rng.normal(0.42, 0.01, (20, 1)), False)
    null = leave_one_out([force, phi])
    assert null.joint == pytest.approx(null.per_observable["force"] + null.per_observable["porosity"])
    assert null.dof == {"force": BINS, "porosity": 1, "joint": BINS + 1}
    assert null.excess_p95("porosity") == pytest.approx(null.p95("porosity") - 1)


def test_excess_removed():
    assert excess_removed(3.0, 1.0, 1.0) == pytest.approx(1.0)
    assert excess_removed(3.0, 2.0, 1.0) == pytest.approx(5.0 / 8.0)
    assert excess_removed(1.0, 0.5, 1.5) is None


def _ensemble_file(path, packings=5, bins=4):
    rng = np.random.default_rng(0)
    data = {"format": FORMAT, "preset": "tiny", "friction": 0.4, "seeds": list(range(packings)), "command": "x",
            "conditions": [{"plate_velocity_m_s": v, "layer_thickness_m": 0.06, "press_depth_m": 0.002,
                            "packings": [{"seed": s, "force_N": list(rng.uniform(1, 2, bins)), "porosity": 0.42,
                                          "floor_share": 0.9} for s in range(packings)]} for v in (0.2, 0.5)]}
    path.write_text(json.dumps(data))
    return data


def test_an_ensemble_file_is_read_and_bad_ones_are_refused_by_name(tmp_path):
    good = tmp_path / "good.json"
    data = _ensemble_file(good)
    ens = read_ensemble(good)
    sc = ens.scatters()
    # two force curves, one porosity (both conditions share the 0.06 m beds), two floor shares
    assert sorted(s.observable for s in sc) == ["floor_share", "floor_share", "force", "force", "porosity"]
    with pytest.raises(InputError, match="no such packing ensemble.*packing_ensemble.py"):
        read_ensemble(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**data, "format": "other"}))
    with pytest.raises(InputError, match="not a packing ensemble"):
        read_ensemble(bad)
    data["conditions"][1]["packings"] = data["conditions"][1]["packings"][:3]
    bad.write_text(json.dumps(data))
    with pytest.raises(InputError, match="condition 2 holds 3 packings for 5 seeds"):
        read_ensemble(bad)
    bad.write_text("{")
    with pytest.raises(InputError, match="not a readable"):
        read_ensemble(bad)


def test_binned_means_each_displacement_interval_and_leaves_empty_ones_nan():
    d = np.array([0.0, 0.1, 0.5, 1.0, 1.5, 2.0])
    f = np.array([9.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    # (0, 1]: 1, 2, 3 (the sample at 0 lies before the first bin); (1, 2]: 4, 5; (2, 3]: none
    out = binned(d, f, np.array([0.0, 1.0, 2.0, 3.0]))
    assert out[:2] == pytest.approx([2.0, 4.5]) and np.isnan(out[2])
