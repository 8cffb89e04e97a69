"""``arrester shape ...``: import a pebble from three photos, build a template library, sweep accuracy.

Only argument parsing and file writing live here; the work is in shapes.pipeline / shapes.library.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

from shapes.errors import InputError


def _dims(text: str):
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected L,W,H in mm, got {text!r}") from None
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"expected three numbers L,W,H in mm, got {text!r}")
    return vals


def _add_scale(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--mm-per-px", type=float, help="pixel size of the photos [mm]")
    g.add_argument("--marker-mm", type=float, help="side of the square scale marker in each photo [mm]")
    g.add_argument("--dims-mm", type=_dims, help="caliper dimensions L,W,H [mm]")


def _add_photos(p, required: bool) -> None:
    p.add_argument("--main", required=required, help="main view photo (length x height)")
    p.add_argument("--left", required=required, help="left view photo (width x height)")
    p.add_argument("--top", required=required, help="top view photo (length x width)")


def _scale(args, truth=None):
    from shapes.pipeline import Scale

    if args.mm_per_px is None and args.marker_mm is None and args.dims_mm is None and truth:
        return Scale(marker_mm=truth.get("marker_mm"))
    return Scale(mm_per_px=args.mm_per_px, marker_mm=args.marker_mm, dims_mm=args.dims_mm).validate()


# gravel on the Wentworth scale, granules to cobbles [mm]: a pebble outside it is most likely a wrong scale
GRAVEL_MM = (2.0, 256.0)


def size_warning(length_mm: float, args) -> str | None:
    """A warning when an imported pebble's length [mm] is outside gravel's sizes, naming the scale
    it was fitted at and the usual mix-up; None when it is gravel."""
    lo, hi = GRAVEL_MM
    if lo <= length_mm <= hi:
        return None
    if args.mm_per_px is not None:
        scale = (f"--mm-per-px {args.mm_per_px:g} is the size of one pixel; a scale marker's side goes in "
                 "--marker-mm")
    elif args.marker_mm is not None:
        scale = f"--marker-mm {args.marker_mm:g} is the side of the square marker in each photo, in mm"
    else:
        scale = "--dims-mm takes the caliper's L,W,H in mm"
    return (f"warning: the pebble is {length_mm:.4g} mm long, outside gravel's {lo:g}-{hi:g} mm; check the "
            f"scale ({scale}). Written anyway; a bed can only be laid of it on a rainfall grid wider than the pebble.")


def cmd_import(args) -> int:
    from shapes.outputs import write_import
    from shapes.pipeline import analyse_photos

    res = analyse_photos(args.main, args.left, args.top, _scale(args), n_main=args.n_main, mode=args.mode,
                         density=args.density, name=args.name, max_spheres=args.max_spheres, budget=args.budget)
    out = write_import(res, args.out)
    r = res.report
    print(f"{r['name']}: mode {r['mode']}, n_main {r['n_main']}, {r['n_spheres']} spheres; "
          f"L x W x H = {r['length_mm']:.2f} x {r['width_mm']:.2f} x {r['height_mm']:.2f} mm "
          f"(photos {r['photo_length_mm']:.2f} x {r['photo_width_mm']:.2f} x {r['photo_height_mm']:.2f}); "
          f"IoU main {r['iou']['main']:.3f} left {r['iou']['left']:.3f} top {r['iou']['top']:.3f}; "
          f"V = {r['volume_mm3']:.1f} mm3 (three-view estimate {r['volume_3view_mm3']:.1f}) -> {out}")
    warning = size_warning(r["length_mm"], args)
    if warning:
        print(warning, file=sys.stderr)
    for w in r.get("warnings", []):  # the import's own checks (report.json "warnings")
        print(f"warning: {w}", file=sys.stderr)
    return 0


def cmd_library(args) -> int:
    from shapes.library import make_library
    from shapes.outputs import staged_dir, write_json, write_template

    items = make_library(count=args.count, seed=args.seed, n_main=args.n_main, mode=args.mode,
                         density=args.density, max_spheres=args.max_spheres, budget=args.budget)
    with staged_dir(args.out) as tmp:
        index = []
        for t, r in items:
            write_template(t, tmp / f"{t.name}.json", tmp / f"{t.name}.csv", digits=6)
            index.append({"name": t.name, "length_mm": r["length_mm"], "width_mm": r["width_mm"],
                          "height_mm": r["height_mm"], "true_dims_mm": r["true_dims_mm"],
                          "volume_mm3": r["volume_mm3"], "true_volume_mm3": r["true_volume_mm3"],
                          "n_spheres": r["n_spheres"], "iou": r["iou"], "mass_g": r["mass_g"]})
        import numpy as np
        summary = {k: {"min": float(np.min([e[f"{k}_mm"] for e in index])),
                       "max": float(np.max([e[f"{k}_mm"] for e in index])),
                       "mean": float(np.mean([e[f"{k}_mm"] for e in index]))} for k in ("length", "width", "height")}
        write_json(tmp / "library.json", {"format": "arrester.template_library/1", "count": len(index),
                                          "seed": args.seed, "n_main": args.n_main, "mode": args.mode,
                                          "max_spheres": args.max_spheres, "budget": args.budget,
                                          "size_summary_mm": summary, "templates": index}, digits=6, indent=1)
    mean_n = float(np.mean([e["n_spheres"] for e in index]))
    print(f"{len(items)} templates ({mean_n:.2f} spheres each on average) -> {args.out}; length {summary['length']['min']:.2f}-"
          f"{summary['length']['max']:.2f} (mean {summary['length']['mean']:.2f}) mm, width mean "
          f"{summary['width']['mean']:.2f}, height mean {summary['height']['mean']:.2f} mm")
    return 0


def cmd_accuracy(args) -> int:
    from shapes.outputs import plot_accuracy, staged_dir, write_json
    from shapes.pipeline import MODES, SWEEP_N_MAIN, accuracy_sweep, load_views

    truth = None
    if args.dir:
        d = Path(args.dir)
        paths = [d / f"{k}.png" for k in ("main", "left", "top")]
        if (d / "truth.json").is_file():
            truth = json.loads((d / "truth.json").read_text())
    elif args.main and args.left and args.top:
        paths = [args.main, args.left, args.top]
    else:
        raise InputError("give --dir PHOTOSET or all of --main, --left, --top")
    scale = _scale(args, truth)
    views = load_views(*paths)
    modes = [args.mode] if args.mode else list(MODES)
    rows = accuracy_sweep(views, scale, modes=modes, n_mains=SWEEP_N_MAIN, density=args.density, truth=truth)
    if args.max_spheres is not None and "fitted" in modes:  # one more fitted row at the given budget
        from shapes.pipeline import import_views
        r = import_views(views, scale, n_main=SWEEP_N_MAIN[-1], mode="fitted", density=args.density,
                         max_spheres=args.max_spheres).report
        row = dict.fromkeys(rows[0])
        row.update({"mode": "fitted", "budget": f"max_spheres {args.max_spheres}", "n_main": r["n_main"],
                    "n_spheres": r["n_spheres"], "length_mm": r["length_mm"], "width_mm": r["width_mm"],
                    "height_mm": r["height_mm"], "iou_main": r["iou"]["main"], "iou_left": r["iou"]["left"],
                    "iou_top": r["iou"]["top"], "volume_mm3": r["volume_mm3"],
                    "volume_3view_mm3": r["volume_3view_mm3"], "volume_vs_3view": r["volume_vs_3view"]})
        if truth:
            row["volume_error"] = r["volume_mm3"] / truth["volume_mm3"] - 1
            for d in ("length", "width", "height"):
                row[f"{d}_error"] = r[f"{d}_mm"] / truth[f"{d}_mm"] - 1
        rows.append(row)
    with staged_dir(args.out) as tmp:
        buf = io.StringIO()
        wr = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
        wr.writeheader()
        wr.writerows(rows)
        (tmp / "accuracy.csv").write_text(buf.getvalue())
        write_json(tmp / "accuracy.json", {"photos": [str(p) for p in paths], "truth": truth, "rows": rows},
                   indent=1)
        plot_accuracy(rows, tmp / "accuracy.png", truth)
    print("mode   budget  n_main spheres  IoU main/left/top     V mm3" + ("   V err %" if truth else ""))
    for r in rows:
        line = (f"{r['mode']:6s} {str(r['budget'])[:7]:7s} {r['n_main']:6d} {r['n_spheres']:7d}  "
                f"{r['iou_main']:.3f}/{r['iou_left']:.3f}/{r['iou_top']:.3f}  {r['volume_mm3']:8.1f}")
        if truth:
            line += f"  {100 * r['volume_error']:+7.1f}"
        print(line)
    return 0


def register(subparsers) -> None:
    """Add the ``shape`` command (import, library, accuracy) to an argparse subparsers object."""
    from shapes.pipeline import BUDGETS, DEFAULT_MODE, DEFAULT_N_MAIN, IMPORT_BUDGET, LIBRARY_BUDGET, MODES

    shape = subparsers.add_parser("shape", help="photos of a pebble -> DEM clump templates")
    sub = shape.add_subparsers(dest="shape_command", required=True, metavar="SUBCOMMAND")

    p = sub.add_parser("import", help="three photos of one pebble -> clump template, figures, report")
    _add_photos(p, required=True)
    _add_scale(p)
    p.add_argument("--n-main", type=int, default=DEFAULT_N_MAIN, help="circles in the main view (default 5)")
    p.add_argument("--mode", choices=MODES, default=DEFAULT_MODE, help="ball filling (default fitted)")
    p.add_argument("--density", type=float, default=2777.0, help="kg/m3 (default 2777)")
    p.add_argument("--budget", choices=BUDGETS, default=IMPORT_BUDGET,
                   help="fitted mode's sphere count: high = 20 x n_main (default; per-view IoU >= 0.95 at "
                        "n_main 5), paper = n_main x n_left (the library's compact DEM count)")
    p.add_argument("--max-spheres", type=int, default=None,
                   help="fitted mode: sphere budget N, overriding --budget (exactly N up to 40, else at most N)")
    p.add_argument("--name", default=None, help="template name (default: the photo folder's name)")
    p.add_argument("--out", required=True, help="output folder (replaced)")
    p.set_defaults(handler=cmd_import)

    p = sub.add_parser("library", help="random pebble templates following the paper's size distribution")
    p.add_argument("--count", type=int, default=50)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--n-main", type=int, default=4)
    p.add_argument("--mode", choices=MODES, default=DEFAULT_MODE)
    p.add_argument("--budget", choices=BUDGETS, default=LIBRARY_BUDGET,
                   help="fitted mode's sphere count: paper = n_main x n_left (default; DEM cost scales with "
                        "spheres), high = 20 x n_main")
    p.add_argument("--max-spheres", type=int, default=None,
                   help="fitted mode: sphere budget N per template, overriding --budget (exactly N up to 40, "
                        "else at most N)")
    p.add_argument("--density", type=float, default=2777.0)
    p.add_argument("--out", required=True)
    p.set_defaults(handler=cmd_library)

    p = sub.add_parser("accuracy", help="accuracy against sphere count, n_main 3, 5, 10, 15 (Fig. 8): both "
                                        "modes at n_main x n_left spheres, fitted also at 20 x n_main")
    _add_photos(p, required=False)
    p.add_argument("--dir", help="photo set folder with main.png, left.png, top.png (and truth.json)")
    _add_scale(p)
    p.add_argument("--mode", choices=MODES, default=None, help="one mode (default: both)")
    p.add_argument("--max-spheres", type=int, default=None,
                   help="also run the fitted mode once at this budget (the sweep itself always reports both "
                        "modes at n_main x n_left and the fitted mode at 20 x n_main)")
    p.add_argument("--density", type=float, default=2777.0)
    p.add_argument("--out", required=True)
    p.set_defaults(handler=cmd_accuracy)
