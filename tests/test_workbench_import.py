"""The Import tab's checks, headless: report.json's warnings and quality shown beside the outline drawn
over each photo (workbench.import_panel), with a real viser server and a stand-in controller."""
from __future__ import annotations

import socket
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from workbench.import_panel import (OUTLINE_RGB, ImportPanel, outline_overlay, view_quality_markdown,
                                    warnings_markdown)

PHOTOS = Path(__file__).resolve().parents[1] / "assets" / "photos" / "pebble_a"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def panel(tmp_path):
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    ctl = SimpleNamespace(work_dir=tmp_path / "work", cfg=SimpleNamespace(box_size=(0.1, 0.1, 0.1)))
    try:
        yield ImportPanel(server, ctl)
    finally:
        server.stop()


def _outline_pixels(rgb: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels drawn in the outline's colour (anti-aliasing leaves some blended: within 60)."""
    return np.abs(rgb.astype(int) - np.array(OUTLINE_RGB)).max(axis=2) < 60


def test_outline_overlay_draws_the_traced_outline_where_it_lies():
    """A square outline on a grey 1000 x 800 photo, reduced to 640 px: the drawn pixels lie on the
    square's sides (within the line's width and the reduction's rounding, 3 px), and cover them."""
    img = np.full((800, 1000, 3), 128, np.uint8)
    sq = np.array([[200.0, 200.0], [600.0, 200.0], [600.0, 500.0], [200.0, 500.0]])
    rgb = outline_overlay(SimpleNamespace(image=img, image_outline_px=sq, perspective=None))
    assert rgb.shape == (512, 640, 3)
    on = _outline_pixels(rgb)
    f = 640 / 1000
    ys, xs = np.nonzero(on)
    x0, x1, y0, y1 = 200 * f, 600 * f, 200 * f, 500 * f
    d = np.minimum.reduce([np.abs(xs - x0) + np.maximum(0, np.maximum(y0 - ys, ys - y1)),
                           np.abs(xs - x1) + np.maximum(0, np.maximum(y0 - ys, ys - y1)),
                           np.abs(ys - y0) + np.maximum(0, np.maximum(x0 - xs, xs - x1)),
                           np.abs(ys - y1) + np.maximum(0, np.maximum(x0 - xs, xs - x1))])
    assert d.max() <= 3
    assert on[int(y0), int(x0) + 10: int(x1) - 10].mean() > 0.9  # the top side is drawn along its length
    assert outline_overlay(SimpleNamespace(image=None, image_outline_px=None)) is None


def test_markdown_of_the_checks():
    q = {"method": "texture", "contrast_margin": 4.25, "shadow_suspect_inside_share": 0.012,
         "shadow_suspect_beside_share": 0.3, "notch_mm": 0.61, "notch_share": 0.071, "bump_mm": 0.2,
         "bump_share": 0.023, "roughness_rms_mm": 0.05, "roughness_share": 0.006, "perspective_error_bound": 0.021}
    md = view_quality_markdown("left", q, tilt_deg=5.4)
    for part in ("**left**", "texture", "4.2", "inside 1.2 %", "beside 30.0 %", "notch 0.61 mm", "7.1 % of the height", "bump 0.20 mm",
                 "tilt 5.4°", "within 2.1 %"):
        assert part in md, (part, md)
    assert "no warnings" in warnings_markdown([])
    md = warnings_markdown(["the main and top views disagree", "left photo: low contrast"])
    assert md.startswith("**2 warnings:**") and "- left photo: low contrast" in md


def test_import_tab_shows_outlines_quality_and_warnings(panel):
    """The bundled pebble_a photos (5 mm marker): each view's photo is shown with its outline drawn, beside
    its figures; then a set whose left or top marker is printed 7 % large (the family's "scale" seed 6):
    the warning naming the views is shown; a failed fit hides the stale checks."""
    from shapes import synthetic

    for v in ("main", "left", "top"):
        assert panel.receive(v, f"{v}.png", (PHOTOS / f"{v}.png").read_bytes()) is not None
    panel.scale_kind.value = "marker side [mm]"
    panel.scale_value.value = "5"
    res = panel.fit()
    assert res is not None, panel.error_box.content
    assert panel.checks_folder.visible and panel.warnings_box.visible
    assert panel.warnings_box.content == warnings_markdown(res.report["warnings"])
    for v in ("main", "left", "top"):
        img = panel.view_images[v].image
        assert panel.view_images[v].visible and img.ndim == 3 and max(img.shape[:2]) <= 640
        assert _outline_pixels(img).sum() > 100, v
        note = panel.view_notes[v].content
        q = res.report["quality"]["views"][v]
        assert f"**{v}**" in note and q["method"] in note and f"{q['contrast_margin']:.1f}" in note
        assert "outline vs fit" in note
    photos, truth = synthetic.make_family_set(("scale",), 6)
    for v, img in photos.items():
        ok, buf = cv2.imencode(".png", img)
        panel.receive(v, f"{v}.png", buf.tobytes())
    panel.scale_value.value = str(truth["marker_mm"])
    res = panel.fit()
    assert res is not None, panel.error_box.content
    warned = [w for w in res.report["warnings"] if truth["odd_view"] in w and "disagree" in w]
    assert warned and all(f"- {w}" in panel.warnings_box.content for w in warned)
    panel.scale_value.value = "-1"
    assert panel.fit() is None
    assert not panel.checks_folder.visible and not panel.warnings_box.visible
