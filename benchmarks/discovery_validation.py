"""Discovery validated on files it was never tuned on: the rules are frozen, fresh packing seeds are
drawn at run time from a base seed, and a confusion table of hidden effect against named effect is
printed with Clopper-Pearson 95 % intervals, the controls' false-alarm rate and the strength
intervals' coverage.

    python benchmarks/discovery_validation.py --base-seed 424242 [--files 10] [--preset tiny]
                                              [--out docs/discovery_validation] [--runs runs/validation]

Cells: controls (nothing hidden) and every candidate effect at two strengths (STRENGTHS). Each file
is made by `synthesize` on packing seeds drawn for it, and the discovery's own design packings are
drawn for it too (the design's first seed), so that no fixed draw leans every fit. A seed that appears
as a number in tests/ or docs/ is never drawn. Every file's answer is kept in results.jsonl as it
finishes, so an interrupted run resumes; table.md and table.json are written at the end. It is a
benchmark, not a test: about 2 hours on 2 cores for 10 files per cell.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy import stats

from dem.config import preset
from dem.discovery import TINY_CONDITIONS, discover, synthesize, tiny_settings
from shapes.template import atomic_write

ROOT = Path(__file__).resolve().parent.parent
# Each effect at a strength the tiny scene's tests should show and at one nearer the edge of what
# they can (the strengths named in the discovery issue's trials among them).
STRENGTHS = {"rig_compliance": (1.3e5, 5.7e4), "hertz_contact": (1e8, 2.5e7), "rolling_resistance": (0.3, 0.8),
             "viscous_damping": (0.3, 0.9), "wall_friction": (0.02, 2.0)}
MEASURED_PER_FILE = 3   # packings of a file: one repeat of every condition on each
SEED_RANGE = (10_000, 2_000_000_000)


def forbidden_seeds(roots=(ROOT / "tests", ROOT / "docs")) -> set[int]:
    """Every whole number of 3 or more digits written in the files under roots: seeds the tests and
    docs use, which a held-out file must not share."""
    out: set[int] = set()
    for root in roots:
        for path in Path(root).rglob("*"):
            if path.is_file() and path.suffix in (".py", ".md", ".json", ".csv", ".toml", ".txt"):
                out.update(int(x) for x in re.findall(r"(?<![\d.])\d{3,10}(?![\d.])", path.read_text(errors="ignore")))
    return out


def draw_seeds(rng: np.random.Generator, count: int, forbidden: set[int], taken: set[int]) -> list[int]:
    """count fresh packing seeds in SEED_RANGE, none in forbidden or already taken (taken is updated)."""
    seeds = []
    while len(seeds) < count:
        s = int(rng.integers(*SEED_RANGE))
        # a design packs seed + 1000 k as well: keep those clear too
        family = {s + 1000 * k for k in range(4)}
        if family & (forbidden | taken):
            continue
        taken.update(family)
        seeds.append(s)
    return seeds


def cells() -> list[tuple[str, float | None]]:
    """(effect or "none", strength) of every cell of the table."""
    return [("none", None)] + [(e, s) for e, levels in STRENGTHS.items() for s in levels]


def interval(k: int, n: int) -> tuple[float, float]:
    """Clopper-Pearson 95 % interval of a rate k / n."""
    if n == 0:
        return (0.0, 1.0)
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    return (float(ci.low), float(ci.high))


def table(results: list[dict]) -> dict:
    """The confusion table and its rates from the files' answers (each: hidden, strength, named,
    strength_range, testable (bool or None))."""
    names = ["none"] + list(STRENGTHS)
    rows = []
    for hidden, level in cells():
        mine = [r for r in results if r["hidden"] == hidden and r["strength"] == level]
        n = len(mine)
        counts = {nm: sum(r["named"] == nm for r in mine) for nm in names}
        right = counts.get(hidden, 0)
        wrong = sum(c for nm, c in counts.items() if nm not in (hidden, "none"))
        covered = [r for r in mine if r["named"] == hidden and r.get("strength_range")]
        cov = sum(r["strength_range"][0] <= level <= r["strength_range"][1] for r in covered) if level else 0
        untestable = sum(r.get("testable") is False for r in mine)
        rows.append({"hidden": hidden, "strength": level, "files": n, "named": counts,
                     "right": right, "right_rate": right / n if n else None, "right_ci": interval(right, n),
                     "wrong": wrong, "wrong_rate": wrong / n if n else None, "wrong_ci": interval(wrong, n),
                     "coverage": (cov / len(covered)) if covered and level else None,
                     "coverage_ci": interval(cov, len(covered)) if covered and level else None,
                     "not_testable": untestable})
    return {"rows": rows, "names": names}


def table_markdown(tab: dict, base_seed: int) -> str:
    names = tab["names"]
    lines = [f"Held-out discovery validation, base seed {base_seed}: hidden effect (rows) against the effect named "
             "(columns); rates with Clopper-Pearson 95 % intervals.", "",
             "| hidden | strength | files | " + " | ".join(names) + " | right [95 % CI] | wrong effect [95 % CI] | "
             "strength covered | not testable |",
             "|---|---|---|" + "---|" * len(names) + "---|---|---|---|"]
    for r in tab["rows"]:
        ci = lambda rate, c: "-" if rate is None else f"{rate:.2f} [{c[0]:.2f}, {c[1]:.2f}]"
        cov = "-" if r["coverage"] is None else f"{r['coverage']:.2f} [{r['coverage_ci'][0]:.2f}, {r['coverage_ci'][1]:.2f}]"
        level = "" if r["strength"] is None else f"{r['strength']:g}"
        lines.append(f"| {r['hidden']} | {level} | {r['files']} | "
                     + " | ".join(str(r["named"][nm]) for nm in names)
                     + f" | {ci(r['right_rate'], r['right_ci'])} | {ci(r['wrong_rate'], r['wrong_ci'])} | {cov} | "
                       f"{r['not_testable']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base-seed", type=int, required=True)
    ap.add_argument("--files", type=int, default=10, help="files per cell")
    ap.add_argument("--preset", default="tiny", choices=("tiny",))
    ap.add_argument("--out", default="docs/discovery_validation")
    ap.add_argument("--runs", default="runs/validation")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args(argv)
    forbidden = forbidden_seeds()
    if a.base_seed in forbidden:
        print(f"base seed {a.base_seed} appears in tests/ or docs/: choose another", file=sys.stderr)
        return 2
    out, runs = Path(a.out), Path(a.runs)
    out.mkdir(parents=True, exist_ok=True)
    done_path = out / "results.jsonl"
    results = [json.loads(x) for x in done_path.read_text().splitlines()] if done_path.exists() else []
    done = {(r["hidden"], r["strength"], r["file"]) for r in results}
    rng = np.random.default_rng(a.base_seed)
    taken: set[int] = set()
    cfg0 = preset(a.preset)
    t0 = time.perf_counter()
    plan = [(h, s, k) for h, s in cells() for k in range(a.files)]
    for i, (hidden, level, k) in enumerate(plan):
        # the draws are made for every file, done or not, so that a resumed run draws the same seeds
        measured = draw_seeds(rng, MEASURED_PER_FILE, forbidden, taken)
        design_seed = draw_seeds(rng, 1, forbidden, taken)[0]
        if (hidden, level, k) in done:
            continue
        tag = f"{hidden}_{level:g}_{k}" if level is not None else f"none_{k}"
        cfg = replace(cfg0, seed=design_seed)
        effects = {} if hidden == "none" else {hidden: level}
        csv = synthesize(cfg, TINY_CONDITIONS, runs / "files" / f"{tag}.csv", effects=effects, seed=measured,
                         noise=0.02, runs_dir=runs / "synth", beds_dir=runs / "beds", workers=a.workers,
                         rng_seed=int(measured[0]), log=lambda m: None)
        rep = discover(cfg, csv, runs / "reports" / tag, tiny_settings(), runs_dir=runs / "design",
                       beds_dir=runs / "beds", workers=a.workers, log=lambda m: None)
        testable = rep.get("testable", {}).get(hidden, {}).get("testable") if hidden != "none" else None
        row = {"hidden": hidden, "strength": level, "file": k, "measured_seeds": measured, "design_seed": design_seed,
               "named": rep["missing_effect"], "strength_found": rep.get("strength"),
               "strength_range": rep.get("strength_range"), "testable": testable}
        results.append(row)
        with done_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"[{i + 1}/{len(plan)}, {time.perf_counter() - t0:.0f} s] {tag}: named {row['named']}", flush=True)
    tab = table(results)
    atomic_write(out / "table.json", json.dumps({"base_seed": a.base_seed, "files_per_cell": a.files, **tab},
                                                indent=1) + "\n")
    text = table_markdown(tab, a.base_seed)
    atomic_write(out / "table.md", text + f"\nMade by `python benchmarks/discovery_validation.py --base-seed "
                                          f"{a.base_seed} --files {a.files}`.\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
