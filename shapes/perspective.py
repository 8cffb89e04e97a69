"""Perspective from the square scale marker: its four corners, the homography that makes it square, the
camera tilt it implies, and the check that a real square under a plausible camera can look like it.

Coordinates are working-image pixels (col, row). The marker lies on the background plane; the pebble's
outline is mapped through the same homography, which undoes the tilt for everything in that plane.
An outline a height h above the plane, seen from a camera centre at the perpendicular distance D from
the plane, comes out scaled by D / (D - h) ~ 1 + h / D (a homothety about the foot of the camera's
perpendicular on the plane), wherever the marker lies.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

NOMINAL_FOCAL = 0.65
"""Focal length assumed for the tilt figure and the square check, as a multiple of the image diagonal:
a 28 mm-equivalent lens (a 35 mm frame's diagonal is 43.3 mm), the common phone and compact lens. The
four corners of one small square do not fix the focal length (the perspective they show is a pixel or
two), so the tilt is reported for this lens; the rectification itself needs no focal length."""
MAX_TILT_DEG = 15.0
"""A photo taken from above by hand is tilted a few degrees; a marker that would have to be tilted
more than this to be a square is taken for a non-square one (a 1:1.04 rectangle seen square-on needs
15 deg)."""
CORNER_TOL_PX = 0.6
CORNER_TOL_FRAC = 0.01
"""A square seen by a pinhole camera must reproduce the four corners within CORNER_TOL_PX + CORNER_TOL_FRAC
x side (RMS): the corners are line intersections good to 0.1-0.3 px (noise, JPEG) and the side's 1 %
allows for a lens's slight barrel distortion over the marker."""
STRAIGHT_TOL = 0.02
"""The RMS distance of a side's points from its fitted line, as a fraction of the side: a flat printed
square's sides are straight to the edge noise (under 0.5 %); a folded or bent one's are not."""
SIGNIFICANCE = 3.0
"""The marker's perspective (its scale gradient) is applied when it is at least this many standard
errors: below, the four corners do not tell a tilt from the corner noise, and rectifying would only add
that noise (on 640 x 480 photos with 70-130 px markers, up to 7 % in a size)."""
MIN_CORNER_SIGMA_PX = 0.1
"""Floor of the corner noise [px] (the RMS residual of the sides' line fits, measured: 0.2-0.6 px)."""


@dataclass
class MarkerPerspective:
    """The marker seen in one photo.

    corners: (4, 2) [px] corners in contour order; homography: (3, 3) image px -> rectified px, where
    the marker is a square of side side_px [px] (the similarity closest to the image's own pixels);
    tilt_deg: angle between the camera axis and the marker plane's normal [deg] for a lens of focal_px
    [px] (NOMINAL_FOCAL); side_ratio: longest / shortest side in the photo; corner_rms_px: how far [px]
    the best square under that lens misses the corners; straightness: worst side's RMS line residual /
    side; problem: None, or why no plausible camera sees a square like this (a sentence).
    """

    corners: np.ndarray
    homography: np.ndarray
    side_px: float
    tilt_deg: float
    focal_px: float
    side_ratio: float
    corner_rms_px: float
    straightness: float
    problem: str | None = None
    gradient: float = 0.0
    gradient_sigma: float = 0.0

    @property
    def seen(self) -> bool:
        """Whether the marker shows a perspective (scale gradient >= SIGNIFICANCE standard errors)."""
        return self.problem is None and self.gradient >= SIGNIFICANCE * self.gradient_sigma

    @property
    def tilt_resolution_deg(self) -> float:
        """The smallest tilt [deg] this marker shows (SIGNIFICANCE standard errors, NOMINAL_FOCAL lens)."""
        return float(np.degrees(np.arctan(SIGNIFICANCE * self.gradient_sigma * self.focal_px)))

    def unseen_error(self, distance_px: float) -> float:
        """Relative size error a tilt too small for this marker to show can leave at distance_px [px] from
        the marker's centre (SIGNIFICANCE standard errors of the scale gradient x distance); with the
        marker's perspective applied, the same figure bounds the error of the rectification."""
        return float(SIGNIFICANCE * self.gradient_sigma * distance_px)

    def to_dict(self) -> dict:
        return {"tilt_deg": self.tilt_deg, "tilt_seen": self.seen, "tilt_resolution_deg": self.tilt_resolution_deg,
                "focal_px": self.focal_px, "side_px": self.side_px,
                "side_ratio": self.side_ratio, "corner_rms_px": self.corner_rms_px,
                "scale_gradient_per_px": self.gradient, "scale_gradient_sigma_per_px": self.gradient_sigma,
                "straightness": self.straightness, "corners_px": self.corners.tolist()}


def _line(pts: np.ndarray):
    """Total-least-squares line through pts (n, 2): (point (2,), unit direction (2,), RMS residual)."""
    c = pts.mean(axis=0)
    _, s, vt = np.linalg.svd(pts - c, full_matrices=False)
    return c, vt[0], float(s[-1] / np.sqrt(len(pts)))


def marker_corners(contour: np.ndarray):
    """Corners (4, 2) [px] of a quadrilateral outline (N, 2) [px] as intersections of its four sides,
    each a line fitted to the outline points of its middle 70 % (the corners themselves are rounded by
    the blur and the edge tracing). Returns (corners, worst side RMS residual / side length), or None
    when the outline is not a convex quadrilateral."""
    c = contour.astype(np.float32).reshape(-1, 1, 2)
    approx = cv2.approxPolyDP(c, 0.04 * cv2.arcLength(c, True), True).reshape(-1, 2).astype(float)
    if len(approx) != 4:
        return None
    lines, worst = [], 0.0
    for i in range(4):
        a, b = approx[i], approx[(i + 1) % 4]
        d = b - a
        L = float(np.linalg.norm(d))
        t = (contour - a) @ d / L ** 2
        off = np.abs((contour - a) @ np.array([-d[1], d[0]]) / L)
        sel = (t > 0.15) & (t < 0.85) & (off < 0.1 * L)
        if sel.sum() < 5:
            return None
        p, u, rms = _line(contour[sel])
        lines.append((p, u))
        worst = max(worst, rms / L)
    corners = []
    for i in range(4):
        (p0, u0), (p1, u1) = lines[i - 1], lines[i]
        A = np.column_stack([u0, -u1])
        if abs(np.linalg.det(A)) < 1e-9:
            return None
        s = np.linalg.solve(A, p1 - p0)
        corners.append(p0 + s[0] * u0)
    return np.asarray(corners), worst


def square_pose(corners: np.ndarray, image_shape, focal_px: float):
    """The square seen by a pinhole camera (focal length focal_px [px], principal point at the image
    centre) that best reproduces corners (4, 2) [px]: (tilt [deg] between the camera axis and the
    square's normal, RMS corner residual [px] / side [px]), via cv2.solvePnP (IPPE_SQUARE), both
    windings tried."""
    h, w = image_shape[:2]
    K = np.array([[focal_px, 0, 0.5 * (w - 1)], [0, focal_px, 0.5 * (h - 1)], [0, 0, 1.0]])
    obj = np.array([[-0.5, 0.5, 0], [0.5, 0.5, 0], [0.5, -0.5, 0], [-0.5, -0.5, 0]], np.float64)
    best = None
    for order in (corners, corners[::-1]):
        img_pts = np.ascontiguousarray(order, np.float64).reshape(-1, 1, 2)
        ok, rvec, tvec = cv2.solvePnP(obj, img_pts, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok or tvec[2, 0] <= 0:
            continue
        proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
        side = float(np.mean(np.linalg.norm(np.roll(order, -1, 0) - order, axis=1)))
        rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - order) ** 2, axis=1)))) / side
        R, _ = cv2.Rodrigues(rvec)
        tilt = float(np.degrees(np.arccos(min(abs(R[2, 2]), 1.0))))
        if best is None or rms < best[1]:
            best = (tilt, rms)
    return best if best is not None else (90.0, np.inf)


def _similar_square(corners: np.ndarray):
    """The square closest (least squares) to the corners (4, 2) [px] in their order: (target (4, 2) [px],
    side [px])."""
    z = corners[:, 0] + 1j * corners[:, 1]
    area2 = np.sum(corners[:, 0] * np.roll(corners[:, 1], -1) - np.roll(corners[:, 0], -1) * corners[:, 1])
    w = np.array([0, 1, 1 + 1j, 1j]) if area2 > 0 else np.array([0, 1j, 1 + 1j, 1])
    wc, zc = w - w.mean(), z - z.mean()
    a = np.sum(np.conj(wc) * zc) / np.sum(np.abs(wc) ** 2)
    t = a * wc + z.mean()
    return np.column_stack([t.real, t.imag]), float(abs(a))


def _gradient(corners: np.ndarray) -> np.ndarray:
    """Scale gradient (2,) [1/px]: the projective row of the homography taking corners (4, 2) [px] to
    their closest square (its relative change of scale per pixel is minus this, to first order)."""
    c = corners.mean(axis=0)
    s = float(np.mean(np.linalg.norm(np.roll(corners, -1, 0) - corners, axis=1)))
    q = (corners - c) / s
    t, _ = _similar_square(q)
    H = cv2.getPerspectiveTransform(q.astype(np.float32), t.astype(np.float32)).astype(float)
    return H[2, :2] / H[2, 2] / s


def gradient_and_sigma(corners: np.ndarray, sigma_px: float):
    """(|scale gradient| [1/px], its standard error [1/px]) for corners (4, 2) [px] each known to
    sigma_px [px]: the error is propagated through the finite-difference Jacobian of _gradient, along
    the gradient's direction (the largest direction when it is zero)."""
    g = _gradient(corners)
    J = np.empty((2, 8))
    flat = corners.astype(float).ravel()
    step = 1e-3
    for i in range(8):
        d = flat.copy()
        d[i] += step
        J[:, i] = (_gradient(d.reshape(4, 2)) - g) / step
    cov = sigma_px ** 2 * (J @ J.T)
    mag = float(np.linalg.norm(g))
    if mag > 0:
        u = g / mag
        sig = float(np.sqrt(max(u @ cov @ u, 0.0)))
    else:
        sig = float(np.sqrt(np.linalg.eigvalsh(cov).max()))
    return mag, sig


def marker_perspective(contour: np.ndarray, image_shape) -> MarkerPerspective | None:
    """Rectification and tilt from a marker outline (N, 2) [px] in a photo of shape (H, W[, 3]).

    homography: the four corners -> the square closest to them (cv2.getPerspectiveTransform), exact for
    the marker's plane whatever the lens. tilt: the pose of a square that best reproduces the corners
    through a NOMINAL_FOCAL lens. The marker is refused (problem set) when its sides are not straight,
    when that square misses the corners by more than CORNER_TOL_PX + CORNER_TOL_FRAC x side, or when it
    has to be tilted more than MAX_TILT_DEG. `seen` says whether the perspective is measurable (the
    view is rectified only then). None when the outline has no four sides.
    """
    got = marker_corners(contour)
    if got is None:
        return None
    corners, straight = got
    h, w = image_shape[:2]
    f = NOMINAL_FOCAL * float(np.hypot(w, h))
    tilt, rms = square_pose(corners, image_shape, f)
    target, side = _similar_square(corners)
    H = cv2.getPerspectiveTransform(corners.astype(np.float32), target.astype(np.float32)).astype(float)
    sides = np.linalg.norm(np.roll(corners, -1, 0) - corners, axis=1)
    ratio = float(sides.max() / sides.min())
    gradient, gsig = gradient_and_sigma(corners, max(straight * side, MIN_CORNER_SIGMA_PX))
    problem = None
    if straight > STRAIGHT_TOL:
        problem = (f"its sides are not straight (a side departs from its line by {100 * straight:.1f} % of "
                   f"its length RMS; limit {100 * STRAIGHT_TOL:.0f} %): a folded, bent or partly hidden marker")
    elif rms * side > CORNER_TOL_PX + CORNER_TOL_FRAC * side:
        problem = (f"no camera tilt makes it square: the best square misses its corners by {rms * side:.1f} px "
                   f"RMS (limit {CORNER_TOL_PX + CORNER_TOL_FRAC * side:.1f} px; sides {ratio:.3f}:1 longest to "
                   "shortest): a rectangle, or a folded or partly hidden marker")
    elif tilt > MAX_TILT_DEG:
        problem = (f"it is square only if the camera is tilted by {tilt:.0f} deg (sides {ratio:.3f}:1 longest to "
                   f"shortest; a photo from above is within {MAX_TILT_DEG:g} deg): a rectangle, or a folded or "
                   "partly hidden marker, or a photo taken too obliquely")
    return MarkerPerspective(corners=corners, homography=H, side_px=side, tilt_deg=tilt, focal_px=f,
                             side_ratio=ratio, corner_rms_px=rms * side, straightness=straight, problem=problem,
                             gradient=gradient, gradient_sigma=gsig)


def apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (N, 2) [px] mapped through a (3, 3) homography."""
    return cv2.perspectiveTransform(pts.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
