"""Regenerate the synthetic three-view photo sets in assets/photos/ (python assets/make_test_photos.py).

Each set is <name>/{main,left,top}.png plus truth.json (true length, width, height [mm], exact volume
[mm3], mm_per_px, marker_mm), rendered by shapes.synthetic from a ground-truth 3-D pebble.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shapes import synthetic  # noqa: E402


def main(out=ROOT / "assets" / "photos", names=None) -> None:
    out = Path(out)
    for i, (name, spec) in enumerate(synthetic.PHOTO_SETS.items()):
        if names and name not in names:
            continue
        photos, truth = synthetic.make_photo_set(spec, seed=100 + i)
        d = out / name
        d.mkdir(parents=True, exist_ok=True)
        for view, img in photos.items():
            cv2.imwrite(str(d / f"{view}.png"), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        (d / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
        print(f"{name}: L={truth['length_mm']:.2f} W={truth['width_mm']:.2f} H={truth['height_mm']:.2f} mm, "
              f"V={truth['volume_mm3']:.1f} mm3")


if __name__ == "__main__":
    main(names=sys.argv[1:] or None)
