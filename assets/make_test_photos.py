"""Regenerate the synthetic three-view photo sets in assets/photos/ (python assets/make_test_photos.py).

Each set is <name>/{main,left,top}.png plus truth.json (true length, width, height [mm], exact volume
[mm3], mm_per_px, marker_mm), rendered by shapes.synthetic from a ground-truth 3-D pebble.

Also one small phone-style set, phone_granite_shadow/{main,left,top}.jpg (shapes.synthetic's photo family:
a speckled granite pebble on concrete beside a hard cast shadow, the camera tilted 5-6 deg, JPEG, vignette
and lighting gradient; 1000 x 750, about 0.6 MB in all) with its truth.json (the true outlines left out).
python assets/make_test_photos.py phone_granite_shadow makes only it.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shapes import synthetic  # noqa: E402


PHONE_SET = ("phone_granite_shadow", ("granite", "shadow", "tilt", "jpeg"), 7, (1000, 750))
"""(folder, conditions, seed, size) of the small phone-style set; seed 7 is outside the seeds the
segmentation was developed on (1-3) and those the docs' figures are measured on (101-103)."""


def make_phone_set(out: Path) -> None:
    """Write the phone-style set: the photos, already JPEG-compressed at quality 70-80 by the family, are
    stored at quality 95 (a light second encoding, as a phone app re-saving them would)."""
    name, conditions, seed, size = PHONE_SET
    photos, truth = synthetic.make_family_set(conditions, seed, size=size)
    d = out / name
    d.mkdir(parents=True, exist_ok=True)
    for view, img in photos.items():
        cv2.imwrite(str(d / f"{view}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    for v in truth["views"].values():
        v.pop("outline_px")
    (d / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
    print(f"{name}: L={truth['length_mm']:.2f} W={truth['width_mm']:.2f} H={truth['height_mm']:.2f} mm, "
          f"V={truth['volume_mm3']:.1f} mm3")


def main(out=ROOT / "assets" / "photos", names=None) -> None:
    out = Path(out)
    if not names or PHONE_SET[0] in names:
        make_phone_set(out)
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
