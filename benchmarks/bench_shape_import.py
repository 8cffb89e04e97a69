"""Time to import three 12-megapixel photos (synthetic, rendered into a temp folder first).

python benchmarks/bench_shape_import.py   (target: under 2 s on a 2-core machine, default settings)

Prints best and median of 3 runs for the default import (fitted mode, n_main 5, budget "high" =
20 x n_main = 100 spheres) and for the library's compact budget ("paper", n_main x n_left), then where
the time of one default import goes; then the segmentation of a phone-style set (shapes.synthetic's
photo family, JPEG with vignette and lighting gradient, tilted camera, and granite beside a hard shadow)
at 2000 x 1500, the working size of a 12 MP photo: the uneven lighting's background field and the texture
map are the costs there.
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
from shapes.filling import fitted_fill, project_spheres, projection_iou, reconstruct_solid  # noqa: E402
from shapes.pipeline import (VIEWS, Scale, fitted_budget, geometry, import_pebble, load_views,  # noqa: E402
                             three_view_volume, view_scales)
from shapes.template import ClumpTemplate  # noqa: E402


def stages(paths) -> dict:
    """Seconds per stage of one default import (the same calls as shapes.pipeline.import_views)."""
    out = {}
    t = time.perf_counter()
    views = load_views(*paths)
    out["decode + silhouette (3 photos, 3 threads)"] = time.perf_counter() - t
    t = time.perf_counter()
    mmpp = view_scales(views, Scale(marker_mm=5.0))
    geoms = {k: geometry(views[k].outline_px * mmpp[k])[0] for k in VIEWS}
    out["edge curves + Eq. 1 fits"] = time.perf_counter() - t
    t = time.perf_counter()
    grid = reconstruct_solid(geoms["main"], geoms["left"], geoms["top"])
    out["solid reconstruction"] = time.perf_counter() - t
    t = time.perf_counter()
    c, r = fitted_fill(grid, fitted_budget(5, geoms["main"].size[0], geoms["top"].size[1]))
    out["ball filling + radius refinement"] = time.perf_counter() - t
    t = time.perf_counter()
    for k in VIEWS:
        projection_iou(geoms[k].outline, project_spheres(c, r, k))
    three_view_volume(geoms)
    out["accuracy (IoU, three-view volume)"] = time.perf_counter() - t
    t = time.perf_counter()
    ClumpTemplate.from_spheres(c * 1e-3, r * 1e-3)
    out["mass properties"] = time.perf_counter() - t
    return out


def phone_segmentation() -> None:
    """Best of 3: the three photos of a phone-style set segmented on three threads (load_views' way)."""
    from concurrent.futures import ThreadPoolExecutor

    from shapes.pipeline import view_from_photo_array

    for conditions in (("jpeg", "tilt"), ("granite", "shadow", "jpeg")):
        photos, _ = synthetic.make_family_set(conditions, 1, size=(2000, 1500))
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            with ThreadPoolExecutor(max_workers=3) as pool:
                views = list(pool.map(lambda kv: view_from_photo_array(kv[1], kv[0], kv[0]), photos.items()))
            times.append(time.perf_counter() - t0)
        print(f"segmentation of three 2000x1500 phone-style photos ({'+'.join(conditions)}; method "
              f"{views[0].segmentation['method']}): best {min(times):.2f} s, median {np.median(times):.2f} s")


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
        import_pebble(*paths, marker_mm=5.0, n_main=3, budget="paper")
        for label, budget in (("default (budget high, 20 x n_main)", "high"),
                              ("budget paper (n_main x n_left)", "paper")):
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                _, rep = import_pebble(*paths, marker_mm=5.0, budget=budget)
                times.append(time.perf_counter() - t0)
            print(f"import of three {size[0]}x{size[1]} photos (12 MP), mode fitted, n_main 5, {label}: "
                  f"best {min(times):.2f} s, median {np.median(times):.2f} s; {rep['n_spheres']} spheres, "
                  f"L x W x H = {rep['length_mm']:.2f} x {rep['width_mm']:.2f} x {rep['height_mm']:.2f} mm, "
                  f"min IoU {min(rep['iou'].values()):.3f}")
        runs = [stages(paths) for _ in range(3)]
        print("default import by stage (median of 3):")
        for k in runs[0]:
            print(f"  {k:45s} {np.median([s[k] for s in runs]):.3f} s")
    phone_segmentation()


if __name__ == "__main__":
    main()
