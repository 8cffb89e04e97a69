"""Hidden-effect study of the discovery workflow on the tiny scene: every effect (and none) hidden in
synthetic measurements, each file one repeat of every condition on each packing seed of a set;
prints the confusion table (hidden vs named), the strength recovery and the gap before and after,
as markdown.

    python benchmarks/discovery_confusion.py [--sets "77,78,79;80,81,82;83,84,85"] [--design-seeds 3]
        [--effect-seeds 3] [--friction-range 0.2:0.8] [--friction-levels 4] [--hidden none,wall_friction] [--strengths wall_friction=1.0,...] [--levels EFFECT=V1,V2,...]
        [--set key=value ...] [--conditions v:h:depth,...] [--work DIR]

With ``--set laying_effects=true`` the hidden effects act while the synthetic beds are laid, so the
files' porosity column carries them, and the workflow scores it (its design's beds are then laid
with each effect on; dem.discovery.tiny_laid_settings: the laid levels and frictions 0.1-0.6). Without it the porosity column is the
plain bed's and the workflow scores the force curves only, as before.

All cases share one simulation design (cached in DIR/runs), so the first case pays for it
(about 400 presses of about a second each, plus the beds) and the others cost a few presses each,
plus the beds of every new seed.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dem.config import apply_overrides, preset  # noqa: E402
from dem.discovery import (TINY_CONDITIONS, TINY_SCENE, discover, synthesize, tiny_laid_settings,  # noqa: E402
                           tiny_settings)
from workbench.discover_commands import parse_levels, parse_strengths  # noqa: E402

HIDDEN = {"none": None, "rig_compliance": 1e5, "hertz_contact": 2e7, "rolling_resistance": 1.0,
          "wall_friction": 2.0, "viscous_damping": 0.9}


def phi_gap(r) -> str:
    if r["porosity_gap_before"] is None:
        return "-"
    return f"{r['porosity_gap_before']:.4f} -> {r['porosity_gap_after']:.4f}"


def share_gap(r) -> str:
    if r["base_share_gap_before"] is None:
        return "-"
    return f"{r['base_share_gap_before']:.3f} -> {r['base_share_gap_after']:.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default="77,78,79;80,81,82;83,84,85",
                    help="packing seeds of the synthetic measurements: one file per set, one repeat per seed")
    ap.add_argument("--noise", type=float, default=0.02, help="measurement noise, fraction of the largest force")
    ap.add_argument("--work", default="discovery_confusion", help="work folder (runs, beds, reports)")
    ap.add_argument("--design-seeds", type=int, default=3,
                    help="packings of the workflow's design (baseline and every effect level); the noise "
                         "model gets that many minus one more")
    ap.add_argument("--effect-seeds", type=int, default=None,
                    help="packings every effect level is pressed on (the first of the design's; default: all)")
    ap.add_argument("--friction-range", default=None, help="LO:HI of the baseline friction (default: the design's); LO = HI: "
                         "a friction measured on its own, kept fixed (discover --friction)")
    ap.add_argument("--friction-levels", type=int, default=None, help="frictions of the design (default: the design's)")
    ap.add_argument("--set", action="append", default=[],
                    help="override of the tiny scene, key=value (a larger bed: box_size, plate_size, ...)")
    ap.add_argument("--conditions", default=None,
                    help="velocity [m/s]:thickness [m]:depth [m],... (default: the tiny scene's "
                         + ",".join(":".join(f"{x:g}" for x in c) for c in TINY_CONDITIONS) + ")")
    ap.add_argument("--workers", type=int, default=None, help="parallel presses (default: all cores)")
    ap.add_argument("--hidden", default=",".join(HIDDEN),
                    help=f"hidden cases to run, comma separated (of {', '.join(HIDDEN)})")
    ap.add_argument("--strengths", default="",
                    help="hidden strengths instead of the defaults, effect=value,... (default "
                         + ",".join(f"{k}={v:g}" for k, v in HIDDEN.items() if v) + ")")
    ap.add_argument("--levels", action="append", default=[], metavar="EFFECT=V1,V2,...",
                    help="strength levels of an effect's design instead of the tiny scene's")
    ap.add_argument("--base-force", action="store_true",
                    help="the measured files give the box floor's load too (base_force_N), and it is scored")
    args = ap.parse_args()
    work = Path(args.work)
    cfg = apply_overrides(preset("quick"), list(TINY_SCENE) + args.set).check()
    conditions = (TINY_CONDITIONS if args.conditions is None else
                  [tuple(float(x) for x in c.split(":")) for c in args.conditions.split(",")])
    n = args.design_seeds
    make = tiny_laid_settings if cfg.laying_effects else tiny_settings
    levels = {**make().levels, **parse_levels(args.levels)}
    friction = {}
    if args.friction_range:
        friction["friction_range"] = tuple(float(x) for x in args.friction_range.split(":"))
    if args.friction_levels:
        friction["friction_levels"] = args.friction_levels
    settings = make(design_seeds=n, effect_seeds=args.effect_seeds or n, noise_seeds=max(2, n - 1),
                    use_porosity=cfg.laying_effects, **friction,
                    levels=levels)
    strengths = {**HIDDEN}
    strengths.update(parse_strengths(args.strengths))
    cases = {h: strengths[h] for h in args.hidden.split(",")}
    seeds = [tuple(int(x) for x in part.split(",")) for part in args.sets.split(";")]
    results = []
    t_start = time.perf_counter()
    for seed in seeds:
        for hidden, strength in cases.items():
            t0 = time.perf_counter()
            fx = {hidden: strength} if strength is not None else {}
            # the measured file and report of a laid study do not overwrite the press-only study's
            tag = (f"{'laid_' if cfg.laying_effects else ''}{'floored_' if args.base_force else ''}"
                   f"{hidden}{'' if strength is None else f'-{strength:g}'}"
                   f"_seeds{'-'.join(map(str, seed))}")
            csv = synthesize(cfg, conditions, work / "measured" / f"{tag}.csv", effects=fx, seed=seed,
                             noise=args.noise, runs_dir=work / "runs", beds_dir=work / "beds", workers=args.workers,
                             log=lambda m: None, base_force=args.base_force)
            rep = discover(cfg, csv, work / "reports" / tag, settings, runs_dir=work / "runs",
                           beds_dir=work / "beds", workers=args.workers, log=lambda m: None)
            row = {"hidden": hidden, "true_strength": strength, "seed": "/".join(map(str, seed)), "named": rep["missing_effect"],
                   "strength": rep["strength"],
                   "strength_range": rep["strength_range"], "gap_before": rep["gap_before"], "gap_after": rep["gap_after"],
                   "gap_floor": rep["gap_floor"], "gap_beyond_floor_before": rep["gap_beyond_floor_before"],
                   "gap_beyond_floor_after": rep["gap_beyond_floor_after"],
                   "porosity_gap_before": rep["porosity_gap_before"], "porosity_gap_after": rep["porosity_gap_after"],
                   "base_share_gap_before": rep["base_share_gap_before"], "base_share_gap_after": rep["base_share_gap_after"],
                   "tie": [c["effect"] for c in rep["tie"]["contenders"]] if rep["tie"] else None,
                   "confidence": rep["confidence"], "baseline_p": rep["baseline"]["p_value"],
                   "hidden_detectable_at": next((c["detection"]["detectable"] for c in rep["candidates"]
                                                 if c["effect"] == hidden), None),
                   "wall_s": time.perf_counter() - t0}
            results.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    (work / "confusion.json").write_text(json.dumps(results, indent=1))
    names = list(HIDDEN)
    print(f"## Confusion table ({len(seeds)} measured files, packing seeds {args.sets}; noise "
          f"{args.noise:.0%})\n")
    print("| hidden \\ named | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for h in names:
        counts = [sum(1 for r in results if r["hidden"] == h and r["named"] == n) for n in names]
        print(f"| {h} | " + " | ".join(str(c) for c in counts) + " |")
    print("\n## Per case\n")
    print("| hidden | true strength | seeds | named | fitted strength | error | range (chi-square + 4) | gap before [N] | "
          "gap after [N] | gap floor [N] | beyond the floor before -> after [N] | porosity gap before -> after | "
          "floor share gap before -> after | confidence | "
          "hidden effect detectable at |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        err = (f"{(r['strength'] - r['true_strength']) / r['true_strength']:+.0%}"
               if r["strength"] is not None and r["true_strength"] else "-")
        ts = "-" if r["true_strength"] is None else f"{r['true_strength']:.3g}"
        fs = "-" if r["strength"] is None else f"{r['strength']:.3g}"
        rg = r["strength_range"]
        rs = "-" if rg is None else f"{rg['low']:.3g}-{rg['high']:.3g}"
        print(f"| {r['hidden']} | {ts} | {r['seed']} | {r['named']} | {fs} | {err} | {rs} | {r['gap_before']:.3g} | "
              f"{r['gap_after']:.3g} | {r['gap_floor']:.3g} | {r['gap_beyond_floor_before']:.3g} -> "
              f"{r['gap_beyond_floor_after']:.3g} | {phi_gap(r)} | {share_gap(r)} | "
              f"{'-' if r['confidence'] is None else format(r['confidence'], '.2f')} | "
              f"{r['hidden_detectable_at'] or '-'} |")
    print(f"\n{len(results)} discoveries in {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
