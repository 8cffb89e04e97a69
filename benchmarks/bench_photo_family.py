"""Accuracy of the photo import on the phone-style photo family (shapes.synthetic.make_family_set).

python benchmarks/bench_photo_family.py [--seeds 101,102,103] [--sets jpeg,granite,...] [--json out.json]

For every named mix of conditions (shapes.synthetic.FAMILY_SETS) and seed: the photo set is drawn,
imported with --marker-mm 20 (the defaults otherwise), and compared with its ground truth. Prints per
set and seed the length/width/height and volume errors [%], the IoU of each view's traced outline
against the true silhouette, the clump's IoU against the outline, the warnings, or the refusal; then
the worst figure per condition. A refusal is right for the "scale" condition above 10 % (the views
disagree) and wrong elsewhere.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shapes import synthetic  # noqa: E402
from shapes.errors import InputError  # noqa: E402
from shapes.pipeline import VIEWS, Scale, import_views, view_from_photo_array  # noqa: E402

DEFAULT_SEEDS = (101, 102, 103)
"""Seeds the figures of docs/shapes.md are measured on; the segmentation was developed on seeds 1-6."""


def run_one(conditions, seed: int) -> dict:
    """One photo set: {'errors': {dimension: relative error}, 'volume_error', 'outline_iou': {view: IoU},
    'clump_iou': {view: IoU}, 'warnings': [...], 'refused': message or None, 'seconds'}."""
    photos, truth = synthetic.make_family_set(conditions, seed)
    t = time.perf_counter()
    row = {"set": "+".join(conditions), "seed": seed, "refused": None, "warnings": [], "odd_scale": truth["odd_scale"]}
    try:
        views = {v: view_from_photo_array(p, v, f"{v} photo") for v, p in photos.items()}
        row["outline_iou"] = {v: synthetic.outline_iou(views[v].unrectified().image_outline_px,
                                                       np.asarray(truth["views"][v]["outline_px"]))
                              for v in VIEWS}
        r = import_views(views, Scale(marker_mm=truth["marker_mm"])).report
    except InputError as e:
        row["refused"] = str(e)
        row["seconds"] = time.perf_counter() - t
        return row
    row["seconds"] = time.perf_counter() - t
    row["errors"] = {d: r[f"{d}_mm"] / truth[f"{d}_mm"] - 1 for d in ("length", "width", "height")}
    row["volume_error"] = r["volume_mm3"] / truth["volume_mm3"] - 1
    row["clump_iou"] = dict(r["iou"])
    row["warnings"] = list(r.get("warnings", []))
    return row


def fmt(row: dict) -> str:
    head = f"{row['set']:28s} seed {row['seed']:4d} "
    if row["refused"]:
        return head + "REFUSED: " + row["refused"][:160]
    e = row["errors"]
    return (head + " ".join(f"{d[0].upper()} {100 * e[d]:+5.1f}" for d in ("length", "width", "height"))
            + f"  V {100 * row['volume_error']:+5.1f}  IoU outline "
            + "/".join(f"{row['outline_iou'][v]:.3f}" for v in VIEWS)
            + "  clump " + "/".join(f"{row['clump_iou'][v]:.3f}" for v in VIEWS)
            + f"  {row['seconds']:.1f} s  warnings {len(row['warnings'])}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)))
    ap.add_argument("--sets", default=",".join(synthetic.FAMILY_SETS), help="names in FAMILY_SETS, or a+b mixes")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    ap.add_argument("-v", "--verbose", action="store_true", help="print each set's warnings")
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    rows = []
    for name in a.sets.split(","):
        conditions = synthetic.FAMILY_SETS.get(name, tuple(name.split("+")))
        for seed in seeds:
            row = run_one(conditions, seed)
            rows.append(row)
            print(fmt(row), flush=True)
            if a.verbose:
                for w in row["warnings"]:
                    print("    warning:", w)
    print("\nworst per set (|error| %, min IoU):")
    for name in dict.fromkeys(r["set"] for r in rows):
        sel = [r for r in rows if r["set"] == name and not r["refused"]]
        refused = sum(1 for r in rows if r["set"] == name and r["refused"])
        if not sel:
            print(f"  {name:28s} all {refused} refused")
            continue
        worst = {d: max(abs(r["errors"][d]) for r in sel) for d in ("length", "width", "height")}
        print(f"  {name:28s} L {100 * worst['length']:4.1f} W {100 * worst['width']:4.1f} "
              f"H {100 * worst['height']:4.1f} V {100 * max(abs(r['volume_error']) for r in sel):4.1f}  "
              f"outline IoU {min(min(r['outline_iou'].values()) for r in sel):.3f}  "
              f"clump IoU {min(min(r['clump_iou'].values()) for r in sel):.3f}  refused {refused}"
              f"  warned {sum(1 for r in sel if r['warnings'])}/{len(sel)}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
