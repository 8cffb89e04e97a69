"""The phone-style photo family (shapes.synthetic.make_family_set) against the issue's targets, on seeds
the segmentation was not developed on (it was on seeds 1-3)."""
import numpy as np
import pytest

from shapes import synthetic
from shapes.pipeline import VIEWS, Scale, import_views, view_from_photo_array

DIMS_TARGET, VOLUME_TARGET, IOU_TARGET = 0.05, 0.10, 0.90
"""The issue's targets: L, W, H within 5 %, volume within 10 %, IoU >= 0.9 in every view."""


@pytest.mark.parametrize("conditions, seed", [(("granite",), 211), (("shadow",), 212),
                                              (("granite", "shadow", "jpeg"), 213), (("granite", "shadow"), 214),
                                              (("granite", "paper"), 215)])
def test_family_set_within_the_targets(conditions, seed):
    photos, truth = synthetic.make_family_set(conditions, seed)
    views = {v: view_from_photo_array(p, v, f"{v} photo") for v, p in photos.items()}
    for v in VIEWS:
        iou = synthetic.outline_iou(views[v].image_outline_px, np.asarray(truth["views"][v]["outline_px"]))
        assert iou >= IOU_TARGET, (v, iou)
    r = import_views(views, Scale(marker_mm=truth["marker_mm"])).report
    for d in ("length", "width", "height"):
        assert abs(r[f"{d}_mm"] / truth[f"{d}_mm"] - 1) < DIMS_TARGET, (d, r[f"{d}_mm"], truth[f"{d}_mm"])
    assert abs(r["volume_mm3"] / truth["volume_mm3"] - 1) < VOLUME_TARGET
    assert min(r["iou"].values()) >= IOU_TARGET
    if "paper" in conditions:  # the colour outline is taken where it is whole (solid, not ragged)
        assert {views[v].segmentation["method"] for v in VIEWS} <= {"texture", "colour"}
        return
    expected = "texture" if "granite" in conditions else "shadow-free colour, GrabCut"
    assert {views[v].segmentation["method"] for v in VIEWS} == {expected}


def test_an_inconsistent_view_scale_is_warned_naming_the_views():
    """One view's marker printed 4-12 % large: between 3 and 10 % the import goes on with a warning that
    names the two views and the dimension; report.json's quality holds the figures."""
    photos, truth = synthetic.make_family_set(("scale",), 6)  # measured: 6.8 % on the length, 7.0 % on the width
    views = {v: view_from_photo_array(p, v, f"{v} photo") for v, p in photos.items()}
    r = import_views(views, Scale(marker_mm=truth["marker_mm"])).report
    off = {d for d, rel in r["view_agreement"].items() if rel > 0.03}
    assert off and len(r["warnings"]) >= len(off)
    for d in off:
        assert any(f"on the {d} by" in w and truth["odd_view"] in w for w in r["warnings"]), r["warnings"]
    assert set(r["quality"]["views"]) == set(VIEWS)
    assert all("contrast_margin" in q for q in r["quality"]["views"].values())
