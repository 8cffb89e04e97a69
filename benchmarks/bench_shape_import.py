"""Time to import three 12-megapixel photos (synthetic, rendered into a temp folder first).

python benchmarks/bench_shape_import.py   (target: under 2 s on a 2-core machine)
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shapes import synthetic  # noqa: E402
from shapes.pipeline import high_budget, import_pebble  # noqa: E402


def main() -> None:
    spec = synthetic.PHOTO_SETS["pebble_a"]
    mesh = synthetic.make_pebble(spec).mesh(6)
    size = (4000, 3000)
    mmpp = 24.0 / (0.54 * size[0])
    with tempfile.TemporaryDirectory() as d:
        paths = []
        for view, ang in zip(("main", "left", "top"), spec["angles"]):
            img = synthetic.render_photo(mesh, view, np.random.default_rng(1), mmpp, size=size, angle_deg=ang,
                                         marker_mm=5.0, pebble_bgr=spec["pebble_bgr"],
                                         background_bgr=spec["background_bgr"])
            p = Path(d) / f"{view}.png"
            cv2.imwrite(str(p), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
            paths.append(p)
        import_pebble(*paths, marker_mm=5.0, n_main=3)  # warm-up: numba compile / cache load
        for label, ms in (("paper budget n_main x n_left", None), ("high budget 20 x n_main", high_budget(5))):
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                _, rep = import_pebble(*paths, marker_mm=5.0, max_spheres=ms)
                times.append(time.perf_counter() - t0)
            print(f"import of three {size[0]}x{size[1]} photos (12 MP), mode fitted, n_main 5, {label}: "
                  f"best {min(times):.2f} s, median {np.median(times):.2f} s; {rep['n_spheres']} spheres, "
                  f"L x W x H = {rep['length_mm']:.2f} x {rep['width_mm']:.2f} x {rep['height_mm']:.2f} mm")


if __name__ == "__main__":
    main()
