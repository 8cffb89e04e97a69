"""The paper's three studies (friction, plate velocity, layer thickness) and a report beside its
printed numbers (assets/paper_results.json)."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from .config import CompressionConfig, apply_overrides
from .studies import atomic_write, plot_curves, read_record, run_sweep

PAPER = Path(__file__).resolve().parents[1] / "assets" / "paper_results.json"


def paper_results() -> dict:
    return json.loads(PAPER.read_text())


def _linearity(d, f) -> float:
    """R^2 of a straight-line fit of force against displacement."""
    d, f = np.asarray(d), np.asarray(f)
    if len(d) < 3 or np.var(f) == 0:
        return float("nan")
    p = np.polyfit(d, f, 1)
    return float(1 - np.var(f - np.polyval(p, d)) / np.var(f))


def _stage_slopes(d, f, split_mm):
    d, f = np.asarray(d), np.asarray(f)
    a, b = d <= split_mm, d >= split_mm
    s1 = np.polyfit(d[a], f[a], 1)[0] if a.sum() > 2 else float("nan")
    s2 = np.polyfit(d[b], f[b], 1)[0] if b.sum() > 2 else float("nan")
    return float(s1), float(s2)


def _monotone(values) -> str:
    v = np.diff(np.asarray(values, float))
    if np.all(v > 0):
        return "increasing"
    if np.all(v < 0):
        return "decreasing"
    return "not monotone"


def _spread(values) -> str:
    """'mean' for one value, 'mean ± sd' over several (packing seeds)."""
    v = np.asarray(values, float)
    return f"{v.mean():.2f}" if len(v) == 1 else f"{v.mean():.2f} ± {v.std(ddof=1):.2f}"


def _per_packing(x, values) -> str:
    """values[k][s]: the force at x[k] on packing s. How many packings rise, each one's trend."""
    v = np.asarray(values, float).T
    trends = [_monotone(row) for row in v]
    rising = sum(np.polyfit(x, row, 1)[0] > 0 for row in v)
    return (f"the least-squares slope is positive on {rising} of {len(v)} packings; each packing: "
            + ", ".join(trends))


def reproduce(cfg: CompressionConfig, preset_name: str, out, log=print, seeds=None) -> dict:
    """The three studies; with several seeds every point is pressed on each packing and the report
    gives the mean ± standard deviation over them (trends are judged on the means)."""
    ref = paper_results()
    out = Path(out)
    seeds = [int(x) for x in (seeds or [cfg.seed])]
    studies = {}
    frics = ref["dem_calibration"]["friction_sweep"]["friction"]
    vels = ref["velocity_sweep"]["plate_velocity_m_s"]
    thick = ref["thickness_sweep"]["layer_thickness_m"]
    base = replace(cfg, press_depth=max(cfg.press_depth, 0.0042))
    by_seed = {"seed": [str(x) for x in seeds]} if len(seeds) > 1 else {}
    if not by_seed:
        base = replace(base, seed=seeds[0])
    log("study 1: friction")
    studies["friction"] = run_sweep(base, {"friction": [str(x) for x in frics], **by_seed}, out / "friction",
                                    log=log, beds_dir=out / "beds")
    log("study 2: plate velocity")
    studies["velocity"] = run_sweep(base, {"plate_velocity": [str(x) for x in vels], **by_seed}, out / "velocity",
                                    log=log, beds_dir=out / "beds")
    log("study 3: layer thickness")
    th_cfg = replace(base, plate_velocity=ref["thickness_sweep"]["plate_velocity_mm_per_min"] / 60000.0)
    studies["thickness"] = run_sweep(th_cfg, {"layer_thickness": [str(x) for x in thick], **by_seed},
                                     out / "thickness", log=log, beds_dir=out / "beds")

    def curves(study, key, value):
        """The curves of every packing at one value of the study's key."""
        rows = [r for r in studies[study] if float(r[key]) == float(value)]
        return rows, [read_record(out / study / r["run"] / "force_displacement.csv") for r in rows]

    lines = [f"# Reproduction of the paper's compression studies ({preset_name} preset)", "",
             f"Made by `arrester reproduce --preset {preset_name} --out {out}`. Settings: "
             f"box {list(cfg.box_size)} m, plate {list(cfg.plate_size)} m, layer {cfg.layer_thickness} m "
             f"(friction and velocity studies), kn {cfg.kn:g} N/m, ks {cfg.ks:g} N/m, damping {cfg.damping}, "
             + (f"seed {seeds[0]}" if len(seeds) == 1 else
                f"packing seeds {', '.join(map(str, seeds))} (our values: mean ± standard deviation over them)")
             + f", pressing inertia scale {cfg.press_mass_scale:g} (see docs/compression.md on its "
             "effect). Forces are the plate's normal force; the paper's are for its full rig "
             "(0.1 x 0.1 m plate, 0.343 x 0.236 m box).", ""]
    fr = ref["dem_calibration"]["friction_sweep"]
    lines += ["## Study 1: friction coefficient (paper Fig. 18)", "",
              "| friction | paper F(0.9255 mm) [N] | ours [N] | paper F(4.2 mm) [N] | ours [N] | ours R² linear | stage-2/stage-1 slope (mean slopes) |",
              "|---|---|---|---|---|---|---|"]
    ours_42 = []
    for mu, p1, p2 in zip(frics, fr["force_at_stage1_end_N"], fr["force_at_4p2mm_N"]):
        _, cs = curves("friction", "friction", mu)
        f1 = [np.interp(0.9255, d, f) for d, f in cs]
        f2 = [np.interp(4.2, d, f) for d, f in cs]
        ours_42.append(float(np.mean(f2)))
        # slopes averaged over the packings first: one packing's stage-1 slope can be near zero
        s1, s2 = np.mean([_stage_slopes(d, f, 0.9255) for d, f in cs], axis=0)
        ratio = s2 / s1 if s1 > 0 else float("nan")
        lin = np.mean([_linearity(d, f) for d, f in cs])
        lines.append(f"| {mu} | {p1} | {_spread(f1)} | {p2} | {_spread(f2)} | {lin:.3f} | {ratio:.2f} |")
    lines += ["", f"Trend of F(4.2 mm) with friction: paper {_monotone(fr['force_at_4p2mm_N'])}, "
              f"ours {_monotone(ours_42)}.", "", "![friction](friction/sweep.png)", ""]
    vs = ref["velocity_sweep"]
    lines += ["## Study 2: plate velocity (paper Fig. 20)", "",
              "| velocity [m/s] | paper F(4 mm) [N] | ours [N] | ours R² linear |", "|---|---|---|---|"]
    ours_4, per_packing = [], []
    for v, p in zip(vels, vs["force_at_4mm_N"]):
        _, cs = curves("velocity", "plate_velocity", v)
        f4 = [np.interp(4.0, d, f) for d, f in cs]
        ours_4.append(float(np.mean(f4)))
        per_packing.append(f4)
        lines.append(f"| {v} | {p} | {_spread(f4)} | {np.mean([_linearity(d, f) for d, f in cs]):.3f} |")
    slope = np.polyfit(vels, ours_4, 1)[0]
    pslope = np.polyfit(vels, vs["force_at_4mm_N"], 1)[0]
    lines += ["", f"Trend with velocity: paper {_monotone(vs['force_at_4mm_N'])} ({pslope:.0f} N per m/s), "
              f"ours {_monotone(ours_4)} ({slope:.0f} N per m/s, least squares). "
              + ("One packing seed: the differences between neighbouring speeds include how the plate meets "
                 "the pebbles under it, which changes from run to run as the plate's arrival time changes."
                 if len(seeds) == 1 else f"Means over {len(seeds)} packings; " + _per_packing(vels, per_packing) + "."), "",
              "![velocity](velocity/sweep.png)", ""]
    ts = ref["thickness_sweep"]
    lines += ["## Study 3: layer thickness (paper Fig. 21)", "",
              "| thickness [m] | paper F(3.5 mm) [N] | ours [N] | porosity | ours R² linear |", "|---|---|---|---|---|"]
    ours_35, per_packing = [], []
    for h, p in zip(thick, ts["force_at_3p5mm_N"]):
        rows, cs = curves("thickness", "layer_thickness", h)
        f35 = [np.interp(3.5, d, f) for d, f in cs]
        ours_35.append(float(np.mean(f35)))
        per_packing.append(f35)
        por = np.mean([r.get("porosity", float("nan")) for r in rows])
        lines.append(f"| {h} | {p} | {_spread(f35)} | {por:.3f} | {np.mean([_linearity(d, f) for d, f in cs]):.3f} |")
    lines += ["", f"Trend with thickness: paper's numbers {_monotone(ts['force_at_3p5mm_N'])} (its text says "
              f"decreasing), ours {_monotone(ours_35)}"
              + (f" (means over {len(seeds)} packings; " + _per_packing(thick, per_packing) + ")." if len(seeds) > 1
                 else "."), "", "![thickness](thickness/sweep.png)", ""]
    atomic_write(out / "report.md", "\n".join(lines) + "\n")
    res = {"friction_F4p2": ours_42, "velocity_F4": ours_4, "thickness_F3p5": ours_35}
    atomic_write(out / "reproduce.json", json.dumps(res, indent=1, default=float))
    return res
