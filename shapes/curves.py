"""Edge curves of an aligned outline and their 7th-order polynomial fits (paper steps 1-3, Eq. 1)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Polynomial

DEGREE = 7


def edge_curves(outline: np.ndarray, n_lines: int = 120):
    """Upper and lower edge of a closed outline along equally spaced vertical lines.

    outline: (N, 2) float64 [mm], major axis horizontal. Returns x (n_lines + 2,), y_up, y_down [mm]:
    n_lines interior lines at the centres of equal parts of [x_min, x_max] plus the two tips, where
    y_up = y_down = the tip point's height.
    """
    a = outline
    b = np.roll(outline, -1, axis=0)
    x0, x1 = float(a[:, 0].min()), float(a[:, 0].max())
    xs = x0 + (np.arange(n_lines) + 0.5) * (x1 - x0) / n_lines
    ax, bx = a[:, 0][None, :], b[:, 0][None, :]
    X = xs[:, None]
    cross = ((ax <= X) & (bx > X)) | ((bx <= X) & (ax > X))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (X - ax) / (bx - ax)
    y = a[:, 1][None, :] + t * (b[:, 1] - a[:, 1])[None, :]
    y_up = np.where(cross, y, -np.inf).max(axis=1)
    y_down = np.where(cross, y, np.inf).min(axis=1)
    ok = np.isfinite(y_up) & np.isfinite(y_down)
    xs, y_up, y_down = xs[ok], y_up[ok], y_down[ok]
    i0, i1 = int(np.argmin(a[:, 0])), int(np.argmax(a[:, 0]))
    x = np.concatenate([[x0], xs, [x1]])
    up = np.concatenate([[a[i0, 1]], y_up, [a[i1, 1]]])
    down = np.concatenate([[a[i0, 1]], y_down, [a[i1, 1]]])
    return x, up, down


@dataclass
class EdgeFit:
    """7th-order fits of one view's upper and lower edge.

    upper, lower: numpy Polynomial with scaled domain (x [mm] -> y [mm]);
    rms_up, rms_down: fit residual RMS [mm]; max_up, max_down: largest |residual| [mm];
    x_range: (x_min, x_max) [mm].
    """

    upper: Polynomial
    lower: Polynomial
    rms_up: float
    rms_down: float
    max_up: float
    max_down: float
    x_range: tuple

    def raw_coefficients(self) -> dict:
        """The paper's Table 1 form: p1..p8 of f(x) = p1 x^7 + ... + p8, x in mm, for each edge."""
        return {"upper": paper_power_form(self.upper), "lower": paper_power_form(self.lower)}

    def to_dict(self) -> dict:
        return {
            "degree": DEGREE,
            "x_range_mm": [float(v) for v in self.x_range],
            "upper_scaled": {"domain": [float(v) for v in self.upper.domain], "coef": self.upper.coef.tolist()},
            "lower_scaled": {"domain": [float(v) for v in self.lower.domain], "coef": self.lower.coef.tolist()},
            "p1_p8": self.raw_coefficients(),
            "rms_mm": {"upper": self.rms_up, "lower": self.rms_down},
            "max_abs_mm": {"upper": self.max_up, "lower": self.max_down},
        }


def fit_edge(x: np.ndarray, y: np.ndarray, degree: int = DEGREE) -> Polynomial:
    """Least-squares polynomial of y(x) on a domain scaled to [-1, 1] (stable at degree 7)."""
    return Polynomial.fit(x, y, degree)


def paper_power_form(poly: Polynomial) -> list:
    """[p1, ..., p8] (highest power first) of the polynomial in raw x [mm]."""
    c = poly.convert().coef
    c = np.pad(c, (0, DEGREE + 1 - len(c)))
    return [float(v) for v in c[::-1]]


def fit_view(x: np.ndarray, y_up: np.ndarray, y_down: np.ndarray) -> EdgeFit:
    """Fit both edges of one view. x, y_up, y_down: (n,) [mm]."""
    up, lo = fit_edge(x, y_up), fit_edge(x, y_down)
    ru, rl = up(x) - y_up, lo(x) - y_down
    return EdgeFit(upper=up, lower=lo, rms_up=float(np.sqrt(np.mean(ru ** 2))),
                   rms_down=float(np.sqrt(np.mean(rl ** 2))), max_up=float(np.abs(ru).max()),
                   max_down=float(np.abs(rl).max()), x_range=(float(x.min()), float(x.max())))


def n_left_rule(n_main: int, length: float, width: float) -> int:
    """Eq. 6: number of circles in the left view, ceil(n_main * w / l)."""
    return int(np.ceil(n_main * width / length - 1e-9))


def circles_between(x_centres: np.ndarray, upper, lower):
    """Eqs. 2-3: circle centres y = (y_up + y_down)/2 and radii r = (y_up - y_down)/2 at given x.

    upper, lower: callables x [mm] -> y [mm]. Returns (y (n,), r (n,)) [mm].
    """
    yu, yd = upper(x_centres), lower(x_centres)
    return 0.5 * (yu + yd), 0.5 * (yu - yd)
