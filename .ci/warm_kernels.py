"""Compile and cache the Numba kernels (a minute on 2 cores) while CI installs chromium.

Numba writes its cache next to the sources (cache=True), so the test suite then loads the kernels
instead of compiling them in its first tests. Lays a small bed, presses it with the plain contact
law and with every contact effect, and imports the bundled pebble photos. A failure here fails
nothing: the tests compile what is missing.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    t0 = time.perf_counter()
    from dem.config import apply_overrides, preset
    from dem.studies import ensure_bed, press_from_bed
    from shapes.pipeline import Scale, analyse_photos

    small = ["box_size=0.06,0.06,0.05", "layer_thickness=0.03", "settle_max_time=0.02", "press_depth=0.0005"]
    with tempfile.TemporaryDirectory() as tmp:
        cfg = apply_overrides(preset("tiny"), small).check()
        bed = ensure_bed(cfg, Path(tmp) / "bed.npz")
        press_from_bed(cfg, bed)
        fx = apply_overrides(cfg, ["effects.viscous_damping=0.3", "effects.rolling_resistance=0.2",
                                   "effects.hertz_contact=2e7"]).check()
        press_from_bed(fx, bed)
    photos = ROOT / "assets" / "photos" / "pebble_b"
    analyse_photos(str(photos / "main.png"), str(photos / "left.png"), str(photos / "top.png"),
                   Scale(marker_mm=5.0).validate(), n_main=5, mode="paper")
    print(f"Numba kernels compiled and cached in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
