"""Perspective from the marker's corners: tilted phone photos rectified, the tilt reported per photo,
the residual error against the marker's distance and the outline's height, the other scales unchanged."""
import numpy as np
import pytest

from shapes import perspective, synthetic
from shapes.pipeline import VIEWS, Scale, import_views, view_from_photo_array

DIMS_TARGET, VOLUME_TARGET = 0.05, 0.10
"""The issue's targets for photo sets under the phone conditions (tilt included)."""
TILT_TOL_DEG = 1.0
"""The tilt is reported for the nominal 28 mm-equivalent lens, the lens the family's camera has; the
four corners of a 330-400 px marker fix a 5-6 deg tilt to about 0.3 deg (measured 0.05-0.5 deg)."""


def _views(photos):
    return {v: view_from_photo_array(p, v, f"{v} view") for v, p in photos.items()}


@pytest.fixture(scope="module")
def tilted_set():
    """A family set with every camera tilted 5-6 deg (random azimuth), 1600 x 1200, 20 mm marker."""
    photos, truth = synthetic.make_family_set(("tilt",), seed=41)
    return _views(photos), truth


def _errors(report, truth):
    return {d: report[f"photo_{d}_mm"] / truth[f"{d}_mm"] - 1 for d in ("length", "width", "height")}


def test_tilted_photos_are_rectified_within_the_targets(tilted_set):
    views, truth = tilted_set
    r = import_views(views, Scale(marker_mm=truth["marker_mm"])).report
    assert all(r["rectified"].values())
    for d, e in _errors(r, truth).items():
        assert abs(e) < DIMS_TARGET, (d, e)
    assert abs(r["volume_mm3"] / truth["volume_mm3"] - 1) < VOLUME_TARGET


def test_the_tilt_is_reported_per_photo(tilted_set):
    views, truth = tilted_set
    r = import_views(views, Scale(marker_mm=truth["marker_mm"])).report
    for v in VIEWS:
        assert r["tilt_deg"][v] == pytest.approx(truth["views"][v]["tilt_deg"], abs=TILT_TOL_DEG), v
        assert r["perspective"][v]["tilt_seen"] is True


def test_unrectified_the_same_photos_miss_by_the_tilt(tilted_set):
    """The counterfactual: with the marker's perspective never applied (the marker's scale taken for
    the whole photo), the same photos are refused (the views disagree by over 10 %) or off by several
    per cent in some size."""
    from shapes.errors import InputError

    views, truth = tilted_set
    plain = {k: v.unrectified() for k, v in views.items()}
    rect = import_views(views, Scale(marker_mm=truth["marker_mm"])).report
    worst_rect = max(abs(e) for e in _errors(rect, truth).values())
    try:
        r = import_views(plain, Scale(marker_mm=truth["marker_mm"])).report
    except InputError as e:
        assert "disagree" in str(e)
        return
    assert not any(r["rectified"].values())
    worst_plain = max(abs(e) for e in _errors(r, truth).values())
    assert worst_plain > 0.02 and worst_plain > 2 * worst_rect, (worst_plain, worst_rect)


def test_mm_per_px_and_dims_mm_measure_in_the_photos_own_pixels(tilted_set):
    """--mm-per-px and --dims-mm work as before the rectification: the photo's own pixels, never the
    marker's homography (their scale does not come from the marker)."""
    views, truth = tilted_set
    plain = {k: v.unrectified() for k, v in views.items()}
    a = import_views(views, Scale(mm_per_px=truth["mm_per_px"])).report
    b = import_views(plain, Scale(mm_per_px=truth["mm_per_px"])).report
    assert not any(a["rectified"].values())
    assert a["view_sizes_mm"] == b["view_sizes_mm"]
    dims = (truth["length_mm"], truth["width_mm"], truth["height_mm"])
    c = import_views(views, Scale(dims_mm=dims)).report
    assert not any(c["rectified"].values())
    for d, want in zip(("length", "width", "height"), dims):
        # each view is scaled to the caliper sizes (geometric mean of its two): the views' own
        # disagreement under the tilt (a few per cent) is what is left
        assert c[f"photo_{d}_mm"] == pytest.approx(want, rel=DIMS_TARGET)


# ---------------------------------------------------------------- residual error

SIZE, MM_PER_PX, PEBBLE_CENTRE = (1600, 1200), 0.06, (420.0, 620.0)
TRUE_TOP = np.array([22.0, 14.0])
"""The top view of an ellipsoid 22 x 14 x 7 mm: its outline's size [mm]."""
MARKER_PLACES = {"near": (850.0, 300.0), "far": (1330.0, 930.0)}
"""Marker centres (plane px): 540 px and 960 px from the pebble's centre."""


def _top_view(marker_mm, tilt_deg, outline_height_mm, marker_centre):
    mesh = synthetic.ellipsoid(11.0, 7.0, 3.5).mesh(5)
    camera = synthetic.Camera(size=SIZE, mm_per_px=MM_PER_PX, tilt_deg=tilt_deg, azimuth_deg=30.0)
    img = synthetic.render_photo(mesh, "top", np.random.default_rng(1), MM_PER_PX, size=SIZE, angle_deg=10.0,
                                 marker_mm=marker_mm, camera=camera, outline_height_mm=outline_height_mm,
                                 marker_center_px=marker_centre, center_px=PEBBLE_CENTRE)
    view = view_from_photo_array(img, "top", "top view")
    size_mm = view.size_px * marker_mm / view.marker_side_px
    distance = float(np.hypot(*np.subtract(marker_centre, PEBBLE_CENTRE)))
    return view, size_mm / TRUE_TOP - 1, camera.distance_mm, distance


@pytest.mark.parametrize("place", list(MARKER_PLACES))
def test_an_outline_above_the_marker_plane_is_magnified_by_the_camera_distance(place):
    """An outline h above the marker's plane, seen from D, comes out D / (D - h) too large, wherever the
    marker lies and whatever the tilt (a homothety about the camera's foot). Measured with a 20 mm
    marker, D = 78 mm, h = 4 mm: +5.5 to +6.0 % against the law's +5.4 %, the same near and far."""
    _, flat, _, _ = _top_view(20.0, 5.5, 0.0, MARKER_PLACES[place])
    view, raised, D, _ = _top_view(20.0, 5.5, 4.0, MARKER_PLACES[place])
    assert view.homography is not None
    law = 4.0 / (D - 4.0)
    # the raised outline's extra error against the flat one's: the law to the edge tracing (0.5 %)
    np.testing.assert_allclose((1 + raised) / (1 + flat) - 1, law, atol=0.005)


def test_the_residual_error_grows_with_the_marker_distance_within_its_bound():
    """The corners' noise leaves a scale gradient error that grows linearly with the distance from the
    marker: the bound 2 x unseen_error(d) (a size along the gradient changes twice as fast as across
    it) holds near and far. A small marker far away does not show a 5.5 deg tilt at all: its bound
    then says so (over 5 %) and the size is off by about that much."""
    bounds = {}
    for place, centre in MARKER_PLACES.items():
        view, err, _, d = _top_view(20.0, 5.5, 0.0, centre)
        bounds[place] = 2 * view.perspective.unseen_error(d)
        assert view.homography is not None
        assert np.max(np.abs(err)) <= bounds[place], (place, err, bounds[place])
    assert bounds["far"] > 1.5 * bounds["near"]  # 960 px against 540 px
    view, err, _, d = _top_view(12.0, 5.5, 0.0, MARKER_PLACES["far"])
    bound = 2 * view.perspective.unseen_error(d)
    assert view.homography is None and bound > 0.05
    assert 0.03 < np.max(np.abs(err)) <= bound, (err, bound)


def test_a_marker_no_camera_makes_square_is_refused():
    """A 1:1.08 rectangle seen square-on and a square with a corner hidden: each names the problem."""
    def outline(pts, n=60):
        pts = np.asarray(pts, float)
        out = []
        for a, b in zip(pts, np.roll(pts, -1, axis=0)):
            out.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
        return np.vstack(out)

    rect = outline([[500, 300], [824, 300], [824, 600], [500, 600]])
    p = perspective.marker_perspective(rect, (1200, 1600))
    assert p.problem is not None and "square" in p.problem
    notched = outline([[500, 300], [800, 300], [800, 520], [720, 600], [500, 600]])
    q = perspective.marker_perspective(notched, (1200, 1600))
    assert q is None or q.problem is not None
