"""The held-out validation's bookkeeping (benchmarks/discovery_validation.py): seeds that the tests
and docs use are never drawn, and the confusion table's rates and intervals are the counts'."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

SPEC = importlib.util.spec_from_file_location(
    "discovery_validation", Path(__file__).resolve().parent.parent / "benchmarks" / "discovery_validation.py")
validation = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(validation)


def test_seeds_written_in_tests_or_docs_are_never_drawn(tmp_path):
    (tmp_path / "t.py").write_text("SEEDS = (77, 5001, 123456)\nx = 0.4321\n")
    (tmp_path / "d.md").write_text("seed 20000 and 2.5e7 Pa\n")
    forbidden = validation.forbidden_seeds([tmp_path])
    assert {5001, 123456, 20000} <= forbidden and 77 not in forbidden and 4321 not in forbidden
    rng = np.random.default_rng(0)
    taken = set()
    seeds = validation.draw_seeds(rng, 50, forbidden | {20000 + 1000}, taken)
    assert len(set(seeds)) == 50
    # neither a seed nor the design's seed + 1000 k of it is ever one that is written down
    assert not ({s + 1000 * k for s in seeds for k in range(4)} & forbidden)
    # the same base seed draws the same seeds (a resumed run files the same packings)
    assert validation.draw_seeds(np.random.default_rng(0), 50, forbidden | {21000}, set()) == seeds


def test_the_repository_forbids_its_own_seeds():
    forbidden = validation.forbidden_seeds()
    # the discovery tests' measured packings and the ensemble's seeds are written in tests/ and docs/
    assert 5001 in forbidden or 1001 in forbidden


def test_the_table_counts_rates_intervals_and_coverage():
    res = ([{"hidden": "none", "strength": None, "named": "none"}] * 19
           + [{"hidden": "none", "strength": None, "named": "hertz_contact"}]
           + [{"hidden": "hertz_contact", "strength": 1e8, "named": "hertz_contact", "strength_range": [5e7, 2e8]}] * 8
           + [{"hidden": "hertz_contact", "strength": 1e8, "named": "hertz_contact", "strength_range": [2e8, 4e8]}]
           + [{"hidden": "hertz_contact", "strength": 1e8, "named": "rig_compliance", "testable": False}])
    tab = validation.table(res)
    none = tab["rows"][0]
    assert none["files"] == 20 and none["right"] == 19 and none["wrong"] == 1
    # Clopper-Pearson for 1 of 20: 0.0013-0.249
    assert none["wrong_ci"] == pytest.approx((0.00127, 0.24873), abs=1e-4)
    hertz = next(r for r in tab["rows"] if r["hidden"] == "hertz_contact" and r["strength"] == 1e8)
    assert hertz["right"] == 9 and hertz["wrong"] == 1 and hertz["coverage"] == pytest.approx(8 / 9)
    assert hertz["not_testable"] == 1
    text = validation.table_markdown(tab, 7)
    assert "| none |  | 20 | 19 |" in text and "base seed 7" in text
