"""Edge curves, Eq. 1 fits, Eqs. 2-3 and Eq. 6 on hand cases."""
import numpy as np
import pytest
from numpy.polynomial import Polynomial

from shapes.curves import circles_between, edge_curves, fit_view, n_left_rule, paper_power_form
from shapes.filling import projection_iou


def test_degree7_fit_recovers_known_polynomial_coefficients():
    # a known 7th-order polynomial on x in mm over a pebble-sized range
    p = np.array([2e-6, -1.5e-4, 4e-3, -5e-2, 0.3, -0.8, 1.2, 0.5])  # p1..p8
    x = np.linspace(0.0, 24.0, 200)
    y = np.polyval(p, x)
    fit = Polynomial.fit(x, y, 7)
    got = np.array(paper_power_form(fit))
    np.testing.assert_allclose(got, p, rtol=1e-6, atol=1e-10)
    # the raw-power Vandermonde at these x is far worse conditioned than the scaled domain
    raw = np.linalg.cond(np.vander(x, 8))
    scaled = np.linalg.cond(np.polynomial.polynomial.polyvander(fit.mapparms()[0] + fit.mapparms()[1] * x, 7))
    assert raw > 1e9 and scaled < 1e3


def test_edge_curves_of_an_ellipse():
    a, b = 10.0, 4.0
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    outline = np.column_stack([a + a * np.cos(t), b + b * np.sin(t)])
    x, up, down = edge_curves(outline, n_lines=50)
    assert len(x) == 52 and x[0] == pytest.approx(0.0) and x[-1] == pytest.approx(2 * a)
    true_half = b * np.sqrt(np.clip(1 - ((x - a) / a) ** 2, 0, 1))
    np.testing.assert_allclose(up - b, true_half, atol=2e-3)
    np.testing.assert_allclose(b - down, true_half, atol=2e-3)
    f = fit_view(x, up, down)
    assert f.rms_up < 0.15 and f.rms_down < 0.15  # a sqrt-tipped curve is not a polynomial: small, not 0
    assert f.rms_up > 1e-4


def test_eq2_eq3_hand_case():
    up = lambda x: 5.0 + 0.0 * x   # noqa: E731
    down = lambda x: 1.0 + 0.5 * x  # noqa: E731
    y, r = circles_between(np.array([0.0, 2.0, 4.0]), up, down)
    np.testing.assert_allclose(y, [3.0, 3.5, 4.0])
    np.testing.assert_allclose(r, [2.0, 1.5, 1.0])


@pytest.mark.parametrize("n_main,l,w,expected", [(5, 20.0, 12.0, 3), (3, 15.98, 11.82, 3), (10, 20.0, 10.0, 5),
                                                 (15, 29.17, 6.61, 4), (4, 10.0, 10.0, 4)])
def test_n_left_rule(n_main, l, w, expected):
    assert n_left_rule(n_main, l, w) == expected


def test_projection_iou_of_known_overlap():
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * 2.0
    # cv2.fillPoly also fills the cells the edge passes through: about one cell (1/600 of the frame) of bias
    assert projection_iou(square, np.array([[0.0, 0.0, 10.0]])) == pytest.approx(16 / (np.pi * 100), rel=0.025)
    circle = np.column_stack([3 * np.cos(t), 3 * np.sin(t)])
    assert projection_iou(circle, np.array([[0.0, 0.0, 3.0]])) > 0.99
    assert projection_iou(circle, np.array([[0.0, 0.0, 1.5]])) == pytest.approx(0.25, abs=0.01)
