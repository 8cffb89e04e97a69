"""Silhouettes from photos: background model, threshold, components, scale marker, sub-pixel outline.

The pebble may be lighter or darker than the background and of any colour: the image is turned into a
distance-from-background map (background colour = median of the image border; under uneven lighting a
smooth field fitted to the background instead), thresholded with Otsu,
cleaned by morphology; connected components are sorted into square markers and pebble candidates.
The outline is then traced again on a 2-4x linearly upsampled crop at the mid level between background
and pebble, which places the edge to a fraction of a pixel.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba as nb
import numpy as np

from .errors import InputError


@dataclass
class Blob:
    """One foreground component. contour: (N, 2) float64 [px] (col, row), sub-pixel; area [px2]."""

    contour: np.ndarray
    area: float
    bbox: tuple
    touches_border: bool
    level: float = 0.0


@dataclass
class Segmentation:
    """pebble: the single pebble blob; marker: the square scale marker blob or None;
    marker_side_px: its side [px] or None; level: the distance-from-background level of the edge;
    figures: how the pebble was read and how clearly (see quality)."""

    pebble: Blob
    marker: Blob | None
    marker_side_px: float | None
    level: float
    figures: dict | None = None

    def quality(self) -> dict:
        """The segmentation's figures: method (colour, texture or shadow-free colour),
        colour_outline_solidity, texture_ratio (only where the colour outline was doubtful and the
        texture map traced: see COLOUR_SOLIDITY), shadow_left_out_share and shadow_suspect_beside_share / _inside_share (areas over the pebble's),
        contrast_margin (see contrast_margin)."""
        return dict(self.figures or {})


def distance_from_background(img: np.ndarray, border_frac: float = 0.02):
    """(H, W) float32 colour distance of each pixel from the background colour, and the border mask.

    img: (H, W, 3) uint8 BGR. The background colour is the median of a frame of width border_frac,
    or, where the frame's half-sides differ by more than UNEVEN_BORDER, a fitted smooth field.
    """
    dmap, frame, _, _ = background_model(img, border_frac)
    return dmap, frame


def background_model(img: np.ndarray, border_frac: float = 0.02):
    """(dmap (H, W) float32 colour distance from the background, frame (H, W) bool border mask,
    f (H, W, 3) uint8 the image blurred by 1 px, bg: (3,) float32 background colour or (H, W, 3)
    float32 fitted background field)."""
    f = cv2.GaussianBlur(img, (0, 0), 1.0)
    h, w = f.shape[:2]
    b = max(3, int(round(border_frac * min(h, w))))
    frame = np.zeros((h, w), bool)
    frame[:b] = frame[-b:] = True
    frame[:, :b] = frame[:, -b:] = True
    strips = [f[:b].reshape(-1, 3), f[-b:].reshape(-1, 3), f[b:-b, :b].reshape(-1, 3), f[b:-b, -b:].reshape(-1, 3)]
    bg = np.median(np.concatenate(strips), axis=0).astype(np.float32)
    if border_unevenness(f, b) > UNEVEN_BORDER:
        dmap, field = _distance_from_shaded_background(f, frame)
        return dmap, frame, f, field
    return _colour_distance(f, bg), frame, f, bg


UNEVEN_BORDER = 30.0  # colour distance between the border's half-sides that marks uneven lighting (of 0-441)


def border_unevenness(f: np.ndarray, b: int) -> float:
    """Largest colour distance between the medians of the eight half-sides of the border frame of width
    b [px]: a few units for even lighting (noise and specks do not move a median), tens under a
    lamp's fall-off or a vignetting lens."""
    h, w = f.shape[:2]
    parts = [f[:b, : w // 2], f[:b, w // 2:], f[-b:, : w // 2], f[-b:, w // 2:],
             f[: h // 2, :b], f[h // 2:, :b], f[: h // 2, -b:], f[h // 2:, -b:]]
    med = np.array([np.median(q.reshape(-1, 3), axis=0) for q in parts], np.float64)
    return float(np.max(np.linalg.norm(med[:, None] - med[None], axis=2)))


FIELD_FIT_PIXELS = 50_000
"""The lighting field (a quadratic per colour channel: six coefficients) is fitted on a grid of about
this many pixels of the photo; more move its coefficients by far less than the photo's noise."""


def _distance_from_shaded_background(f: np.ndarray, frame: np.ndarray):
    """((H, W) float32 distance of each pixel from a smooth background field, the field (H, W, 3)
    float32): a quadratic surface in x, y per colour channel, fitted to the pixels that look like
    background (the border frame first, then every pixel well below the Otsu level of the distance
    from the last fit). The fit and its choice of background pixels run on a grid of about
    FIELD_FIT_PIXELS (every step-th pixel); the last fit is then evaluated at every pixel, with the
    distance, in one pass."""
    h, w = f.shape[:2]
    step = max(1, int(np.sqrt(h * w / FIELD_FIT_PIXELS)))
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    u, v = (xs.ravel() / w - 0.5) * 2, (ys.ravel() / h - 0.5) * 2
    basis = np.column_stack([np.ones_like(u), u, v, u * u, u * v, v * v])
    fs = np.ascontiguousarray(f[::step, ::step])
    colours = fs.reshape(-1, 3).astype(np.float64)
    chosen = frame[::step, ::step].ravel()
    # keep the fit 9 photo pixels off anything above half the Otsu level: the dilation on the grid
    k = max(3, int(np.ceil(9 / step)) | 1)
    for it in range(3):
        a = basis[chosen]
        coef = np.linalg.solve(a.T @ a, a.T @ colours[chosen]).astype(np.float32)  # 6 x 6 normal equations
        if it == 2:
            break
        dgrid, _ = _quadratic_field_distance(fs, coef, step, h, w)
        top = max(float(np.percentile(dgrid, 99.9)), 1e-6)
        d8 = np.clip(dgrid * (255.0 / top), 0, 255).astype(np.uint8)
        t_otsu, _ = cv2.threshold(d8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        away = cv2.dilate((d8 >= 0.5 * t_otsu).astype(np.uint8), np.ones((k, k), np.uint8)) == 0
        sample = away.ravel()
        if sample.sum() < basis.shape[1] * 50:
            break
        chosen = sample
    return _quadratic_field_distance(f, coef, 1, h, w)


@nb.njit(cache=True, nogil=True)
def _quadratic_field_distance(img, coef, step, h_full, w_full):
    """(distance (h, w) float32 of each pixel of img (h, w, 3) uint8 from the field, field (h, w, 3)
    float32). img is the photo or its every step-th pixel; its pixel (i, j) sits at the photo's
    (row i step, col j step), where the field is sum_k basis_k coef[k], basis (1, u, v, u2, uv, v2),
    u = 2 col / w_full - 1, v = 2 row / h_full - 1; coef (6, 3) float32."""
    h, w = img.shape[0], img.shape[1]
    out = np.empty((h, w), np.float32)
    field = np.empty((h, w, 3), np.float32)
    for i in range(h):
        v = np.float32((i * step / h_full - 0.5) * 2)
        for j in range(w):
            u = np.float32((j * step / w_full - 0.5) * 2)
            s = np.float32(0.0)
            for c in range(3):
                val = coef[0, c] + coef[1, c] * u + coef[2, c] * v + coef[3, c] * u * u + coef[4, c] * u * v \
                    + coef[5, c] * v * v
                field[i, j, c] = val
                d = np.float32(img[i, j, c]) - val
                s += d * d
            out[i, j] = np.sqrt(s)
    return out, field


@nb.njit(cache=True, nogil=True)
def _colour_distance(img, bg):
    """(H, W) float32 Euclidean distance of each pixel of img (H, W, 3) uint8 from the colour bg (3,) float32."""
    h, w = img.shape[0], img.shape[1]
    out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            a = np.float32(img[i, j, 0]) - bg[0]
            b = np.float32(img[i, j, 1]) - bg[1]
            c = np.float32(img[i, j, 2]) - bg[2]
            out[i, j] = np.sqrt(a * a + b * b + c * c)
    return out


def _is_square(contour: np.ndarray) -> bool:
    """Whether a contour (N, 2) [px] is a square scale marker: four straight sides of about equal length
    that fill their bounding rectangle. A small marker's sides wobble by a pixel, which costs it a few
    per cent of the fill: it passes with a lower fill if its corners are sharp (each within 7 % of the
    side of the rectangle's corner; a rounded, squarish pebble's are 11 % away or more)."""
    c = contour.astype(np.float32).reshape(-1, 1, 2)
    peri = cv2.arcLength(c, True)
    approx = cv2.approxPolyDP(c, 0.04 * peri, True)
    if len(approx) != 4 or not cv2.isContourConvex(approx):
        return False
    rect = cv2.minAreaRect(c)
    rw, rh = rect[1]
    if min(rw, rh) <= 0 or min(rw, rh) / max(rw, rh) < 0.85:
        return False
    fill = cv2.contourArea(c) / (rw * rh)
    if fill >= 0.93:
        return True
    side = 0.5 * (rw + rh)
    corner_gap = max(float(np.min(np.linalg.norm(contour - k, axis=1))) for k in cv2.boxPoints(rect))
    return fill >= 0.90 and corner_gap <= max(2.5, 0.07 * side)


def _subpixel_contour(dmap: np.ndarray, comp_mask: np.ndarray, bbox, level: float) -> np.ndarray:
    """Outer contour (N, 2) [px] of one component traced at `level` on an upsampled crop."""
    x, y, w, h = bbox
    H, W = dmap.shape
    m = 3
    x0, y0, x1, y1 = max(x - m, 0), max(y - m, 0), min(x + w + m, W), min(y + h + m, H)
    crop = dmap[y0:y1, x0:x1]
    sel = cv2.dilate(comp_mask[y0:y1, x0:x1], np.ones((5, 5), np.uint8))
    f = int(np.clip(np.floor(np.sqrt(4.0e6 / max(crop.size, 1))), 1, 4))
    up = cv2.resize(crop, None, fx=f, fy=f, interpolation=cv2.INTER_LINEAR) if f > 1 else crop
    upsel = cv2.resize(sel, (up.shape[1], up.shape[0]), interpolation=cv2.INTER_NEAREST)
    binary = ((up >= level) & (upsel > 0)).astype(np.uint8)
    binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    cs, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    # boundary pixel centres lie half an (upsampled) pixel inside the edge: push them out along the normal
    tang = np.roll(c, -1, axis=0) - np.roll(c, 1, axis=0)
    nrm = np.stack([tang[:, 1], -tang[:, 0]], axis=1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-9)
    area2 = np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
    if area2 < 0:
        nrm = -nrm
    c = c + 0.5 * nrm
    c = (c + 0.5) / f - 0.5  # upsampled pixel centres -> crop pixel coordinates
    c = cv2.approxPolyDP(c.astype(np.float32).reshape(-1, 1, 2), 0.05, True).reshape(-1, 2).astype(np.float64)
    return c + np.array([x0, y0], float)


def watershed_contour(dmap: np.ndarray, comp: np.ndarray, core: np.ndarray, bbox) -> np.ndarray:
    """Outer contour (N, 2) [px] of one object, placed on its sharpest edge by a watershed.

    comp: (H, W) uint8 low-threshold component (pebble plus dark rim plus, possibly, a soft shadow);
    core: the part above the Otsu threshold. Seeds: the core slightly eroded (pebble) and everything
    outside the slightly dilated component (background); the watershed floods the ring between them
    through gentle slopes first, so the fronts meet on the steepest step: the silhouette edge, not the
    shadow's soft fall-off nor the shading inside a dark rim.
    """
    x, y, w, h = bbox
    H, W = dmap.shape
    m = 6
    x0, y0, x1, y1 = max(x - m, 0), max(y - m, 0), min(x + w + m, W), min(y + h + m, H)
    crop = dmap[y0:y1, x0:x1]
    k3 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    sure_fg = cv2.erode(core[y0:y1, x0:x1], k3)
    if not sure_fg.any():
        sure_fg = core[y0:y1, x0:x1]
    sure_bg = cv2.dilate(comp[y0:y1, x0:x1], k3) == 0
    markers = np.zeros(crop.shape, np.int32)
    markers[sure_bg] = 1
    markers[sure_fg > 0] = 2
    top = max(float(crop.max()), 1e-6)
    d8 = np.clip(crop * (255.0 / top), 0, 255).astype(np.uint8)
    cv2.watershed(cv2.merge([d8, d8, d8]), markers)
    region = (markers == 2).astype(np.uint8)
    cs, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    c = c + 0.5 * _normals(c)  # boundary pixel centres lie half a pixel inside the edge
    return c + np.array([x0, y0], float)


def _normals(c: np.ndarray) -> np.ndarray:
    """Outward unit normals (N, 2) of a closed polygon (N, 2) in image coordinates."""
    tang = np.roll(c, -2, axis=0) - np.roll(c, 2, axis=0)
    nrm = np.stack([tang[:, 1], -tang[:, 0]], axis=1)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-9)
    area2 = np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
    return -nrm if area2 < 0 else nrm


def refine_edges(dmap: np.ndarray, contour: np.ndarray, inward: float = 3.0, outward: float = 3.0,
                 step: float = 0.25, spacing: float = 1.0) -> np.ndarray:
    """Move contour points to the steepest fall of the distance-from-background map along the normal.

    A shaded pebble is often darker (or lighter) at its rim than inside, so a global threshold places
    the edge a few pixels inside; the silhouette edge itself is the sharpest step, a soft shadow is a
    gentle one. dmap: (H, W) float32; contour: (N, 2) [px]. Returns (M, 2) [px], resampled every
    `spacing` px, moves smoothed along the contour.
    """
    seg = np.linalg.norm(np.diff(np.vstack([contour, contour[:1]]), axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    m = max(int(total / spacing), 16)
    t = np.linspace(0.0, total, m, endpoint=False)
    closed = np.vstack([contour, contour[:1]])
    c = np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])
    n = _normals(c)
    offs = np.arange(-inward, outward + step / 2, step)
    px = (c[:, None, 0] + offs[None, :] * n[:, None, 0]).astype(np.float32)
    py = (c[:, None, 1] + offs[None, :] * n[:, None, 1]).astype(np.float32)
    prof = cv2.remap(dmap, px, py, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    fall = -(prof[:, 2:] - prof[:, :-2]) / (2 * step)
    k = np.argmax(fall, axis=1)
    k = np.clip(k, 1, fall.shape[1] - 2)
    rows = np.arange(len(k))
    f0, f1, f2 = fall[rows, k - 1], fall[rows, k], fall[rows, k + 1]
    den = f0 - 2 * f1 + f2
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(np.abs(den) > 1e-9, 0.5 * (f0 - f2) / den, 0.0)
    move = offs[1:-1][k] + np.clip(frac, -1, 1) * step
    # accept only clear steps, smooth the moves along the contour
    strong = f1 > 0.25 * np.median(f1)
    move = np.where(strong, move, 0.0)
    w = 5
    padded = np.concatenate([move[-w:], move, move[:w]])
    move = np.median(np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1), axis=1)
    return c + move[:, None] * n


def _objects(dmap: np.ndarray, frame: np.ndarray, top: float | None = None):
    """Components of one distance map (H, W) float32 [distance units], with the border mask frame
    (top: the map's 99.9th percentile, if the caller has it):
    (pebble candidates, square markers, fg_hi share of the image, (bg_level, t_lo, t_hi) levels).
    Candidates and markers are Blobs with sub-pixel outlines (watershed then steepest fall)."""
    h, w = dmap.shape
    top = float(np.percentile(dmap, 99.9)) if top is None else top
    d8 = np.clip(dmap * (255.0 / max(top, 1e-6)), 0, 255).astype(np.uint8)
    t_otsu, fg_hi = cv2.threshold(d8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    share = float(fg_hi.mean())
    bg_level = float(np.median(dmap[frame]))
    bg_spread = float(np.median(np.abs(dmap[frame] - bg_level))) + 1e-3
    t_hi = t_otsu * top / 255.0
    # low threshold: catches dark rims (and soft shadows, which the watershed then cuts off)
    t_lo = max(bg_level + 6.0 * bg_spread, bg_level + 0.3 * (t_hi - bg_level))
    fg_lo = (dmap >= t_lo).astype(np.uint8)
    k = max(3, int(round(min(h, w) / 300)) | 1)
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    fg_hi = cv2.morphologyEx(fg_hi, cv2.MORPH_OPEN, ker)
    fg_lo = cv2.morphologyEx(cv2.morphologyEx(fg_lo, cv2.MORPH_OPEN, ker), cv2.MORPH_CLOSE, ker)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg_lo, connectivity=8)
    min_area = max(100.0, 2e-4 * h * w)
    blobs, markers = [], []
    for i in range(1, n):
        x, y, bw, bh, area = stats[i]
        if area < min_area:
            continue
        sl = (slice(y, y + bh), slice(x, x + bw))
        comp = np.zeros((h, w), np.uint8)
        comp[sl] = labels[sl] == i
        core = comp & fg_hi
        if core.sum() < 0.25 * min_area:
            continue  # a shadow or a smudge, nothing above the main threshold
        level = 0.5 * (bg_level + float(np.median(dmap[core > 0])))
        contour = watershed_contour(dmap, comp, core, (x, y, bw, bh))
        contour = refine_edges(dmap, contour)
        x, y, bw, bh = cv2.boundingRect(np.round(contour).astype(np.int32).reshape(-1, 1, 2))
        touches = x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1
        blob = Blob(contour=contour, area=float(cv2.contourArea(contour.astype(np.float32))),
                    bbox=(int(x), int(y), int(bw), int(bh)), touches_border=bool(touches), level=level)
        if touches:
            blobs.append(blob)
            continue
        square = _is_square(contour)
        # A hard shadow beside the marker joins it: traced tighter, the marker is square again
        # (or, if it passed, 2 % smaller in area: its shadow had been counted in)
        (_, _), (rw, rh), _ = cv2.minAreaRect(contour.astype(np.float32).reshape(-1, 1, 2))
        squarish = min(rw, rh) >= 0.8 * max(rw, rh)  # a shadowed marker is (0.89-0.97); most pebbles are not
        tight = _tight_square(dmap, comp, core, (x, y, bw, bh), bg_level) if squarish else None
        if tight is not None:
            tight_area = float(cv2.contourArea(tight.astype(np.float32)))
            if not square or tight_area < 0.98 * blob.area:
                blob = Blob(contour=tight, area=tight_area, bbox=blob.bbox, touches_border=False, level=level)
                square = True
        (markers if square else blobs).append(blob)
    blobs.sort(key=lambda b: -b.area)
    return blobs, markers, share, (bg_level, t_lo, t_hi)


SHADOW_MIN_LUMINANCE = 0.3
"""The darkest shadow taken for one: a cast shadow lowers the background's luminance by up to 70 %
(a hard shadow from a single lamp or the sun is 40-60 % darker), keeping its chroma."""
SHADOW_CHROMA_BLUR_PX = 2.0
"""The chroma is compared after a blur of this sigma [px]: a shadow is a large region, and the blur
takes the sensor's and JPEG's chroma noise (a few units per channel) down by about four."""
TEXTURE_HIGHPASS_PX, TEXTURE_WINDOW_PX = 1.5, 2.5
"""Texture energy: the local RMS (Gaussian window of TEXTURE_WINDOW_PX) of the luminance minus its
blur of TEXTURE_HIGHPASS_PX [px]; grains of 1-3 px (granite's crystals, concrete's sand) respond, the
pebble's shading and a lighting gradient do not."""
TEXTURED_RATIO = 2.0
"""A pebble is read by its texture when the RMS texture inside its candidate outline is at least
this multiple of the border's 95th percentile (measured: speckled granite 3.5-4.5, the smooth pebbles
of the bundled sets and the family 1.1-1.4)."""
MARKER_TEXTURE_HALO_PX = 27
"""The texture map is traced with the markers (their outlines dilated by 7 px) and this much more
around them [px] set to nothing: texture_energy's widest blur reaches about 20 px (4 sigma of 2 TEXTURE_WINDOW_PX)."""
COLOUR_SOLIDITY = 0.9
COLOUR_RAGGEDNESS = 1.10
"""The colour outline is doubtful (and the texture map is made and traced, the costlier half of the
segmentation) when its solidity (area over its convex hull's) is below COLOUR_SOLIDITY, its
raggedness (perimeter over its convex hull's) above COLOUR_RAGGEDNESS, it holds shadow-like pixels of
SHADOW_CHANGE of its area or more, or there is no single colour outline. Measured on the family's
seeds 1-3: the colour outline of a speckled granite pebble on concrete has a solidity of 0.31-0.73
(the grains that match the background make holes and bays), on white paper 0.82-0.99 but a raggedness
of 1.13-1.66 (light grains on the lit rim bite into it); every smooth pebble (bundled sets, 12 MP
bench photos, JPEG, tilt) 0.95-0.999 and 1.03-1.07."""
TEXTURE_COVERS = 0.95
"""The texture outline is taken when the colour outline covers less than this share of its area (the
colour misses grains that match the background, or finds no single pebble); a dark pebble's sensor
noise is a texture too, relative to its light, but there the colour outline is whole."""
TEXTURED_SOLIDITY = 0.85
"""A texture candidate must be solid (area over its convex hull's): a pebble is 0.9-1; the fragments of
an edge's ring that a smooth pebble leaves in the texture map are not."""


def _raggedness(contour: np.ndarray) -> float:
    """A closed outline's perimeter over its convex hull's: 1 for a convex one, more for a ragged edge."""
    c = contour.astype(np.float32).reshape(-1, 1, 2)
    hull = float(cv2.arcLength(cv2.convexHull(c), True))
    return float(cv2.arcLength(c, True)) / hull if hull > 0 else 1.0


def _solidity(contour: np.ndarray) -> float:
    c = contour.astype(np.float32).reshape(-1, 1, 2)
    hull = float(cv2.contourArea(cv2.convexHull(c)))
    return float(cv2.contourArea(c)) / hull if hull > 0 else 0.0


SHADOW_CHANGE = 0.03
"""The colour outline is cut again without its shadow (GrabCut) when it holds a shadow-like region
outside the shadow-free outline of more than this share of its area: a change smaller than the edge
tracing's own (0.5-1 %, a few times over) is not a shadow."""


def luminance_and_chroma(f: np.ndarray, bg: np.ndarray):
    """Each pixel against the background: (luminance ratio k (H, W) float32, the projection of its colour
    on the background colour over |bg|^2; chroma residual r (H, W) float32, the colour distance from
    k bg, after a blur of SHADOW_CHROMA_BLUR_PX). f: (H, W, 3) uint8; bg: (3,) or (H, W, 3) float32."""
    ff = cv2.GaussianBlur(f, (0, 0), SHADOW_CHROMA_BLUR_PX)
    b = np.broadcast_to(np.asarray(bg, np.float32), ff.shape)  # a view: no copy of a constant colour
    k, r, _ = _against_background(ff, b, np.float32(SHADOW_MIN_LUMINANCE))
    return k, r


def shadow_free_distance(f: np.ndarray, bg: np.ndarray) -> np.ndarray:
    """(H, W) float32 distance of each pixel from the nearest shadowed background colour: the segment
    k bg, k in [SHADOW_MIN_LUMINANCE, 1], of colour space. A cast shadow (the background's chroma at
    a lower luminance) is near 0; a pebble is away by its own chroma or by being darker than the
    darkest shadow. f: (H, W, 3) uint8 (blurred by 1 px); bg: (3,) or (H, W, 3) float32."""
    b = np.broadcast_to(np.asarray(bg, np.float32), f.shape)  # a view: no copy of a constant colour
    return _against_background(f, b, np.float32(SHADOW_MIN_LUMINANCE))[2]


@nb.njit(cache=True, nogil=True)
def _against_background(img, bg, k_min):
    """Per pixel of img (H, W, 3) uint8 against bg (H, W, 3) float32: (k = img.bg / bg.bg, |img - k bg|,
    |img - clip(k, k_min, 1) bg|), each (H, W) float32."""
    h, w = img.shape[0], img.shape[1]
    k_out = np.empty((h, w), np.float32)
    r_out = np.empty((h, w), np.float32)
    d_out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            c0, c1, c2 = np.float32(img[i, j, 0]), np.float32(img[i, j, 1]), np.float32(img[i, j, 2])
            b0, b1, b2 = bg[i, j, 0], bg[i, j, 1], bg[i, j, 2]
            bb = max(b0 * b0 + b1 * b1 + b2 * b2, np.float32(1e-6))
            k = (c0 * b0 + c1 * b1 + c2 * b2) / bb
            e0, e1, e2 = c0 - k * b0, c1 - k * b1, c2 - k * b2
            kc = min(max(k, k_min), np.float32(1.0))
            g0, g1, g2 = c0 - kc * b0, c1 - kc * b1, c2 - kc * b2
            k_out[i, j] = k
            r_out[i, j] = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            d_out[i, j] = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    return k_out, r_out, d_out


def texture_energy(img: np.ndarray) -> np.ndarray:
    """(H, W) float32 local mean square of the fine luminance detail relative to the local luminance
    (TEXTURE_HIGHPASS_PX, TEXTURE_WINDOW_PX; a grain's contrast is a share of the light it gets, so the
    shaded side of a speckled pebble reads as its lit side). The mean square, not its root: the window's
    blur is linear in it, so a step in texture keeps its half level on the edge (the root would move
    it outwards by about a window)."""
    lum = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    detail = lum - cv2.GaussianBlur(lum, (0, 0), TEXTURE_HIGHPASS_PX)
    local = np.maximum(cv2.GaussianBlur(lum, (0, 0), 2 * TEXTURE_WINDOW_PX), 8.0)
    return cv2.GaussianBlur(detail * detail, (0, 0), TEXTURE_WINDOW_PX) / (local * local)


def _texture_objects(texture: np.ndarray, frame: np.ndarray) -> list:
    """Pebble candidates (Blobs, outlines in photo px, largest first) of the texture energy map (H, W)
    float32: the components are found and traced on the map reduced to half size (it is a blur of
    TEXTURE_WINDOW_PX, so half the pixels hold its shape; a quarter of the work), then each outline is
    moved to the steepest fall of the full map (refine_edges), which places it to a fraction of a
    photo pixel again."""
    h, w = texture.shape
    h2, w2 = h // 2, w // 2
    half = cv2.resize(texture[:2 * h2, :2 * w2], (w2, h2), interpolation=cv2.INTER_AREA)
    fhalf = cv2.resize(frame[:2 * h2, :2 * w2].astype(np.uint8), (w2, h2), interpolation=cv2.INTER_NEAREST) > 0
    level = float(np.median(texture[frame]))
    blobs, _, _, _ = _objects(np.maximum(half - level, 0.0), fhalf)
    full = np.maximum(texture - level, 0.0)
    out = []
    for b in blobs:
        c = refine_edges(full, 2.0 * b.contour + 0.5, inward=1.0, outward=1.0)  # half px centre i -> 2 i + 0.5
        x, y, bw, bh = cv2.boundingRect(np.round(c).astype(np.int32).reshape(-1, 1, 2))
        touches = x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1
        out.append(Blob(contour=c, area=float(cv2.contourArea(c.astype(np.float32))),
                        bbox=(int(x), int(y), int(bw), int(bh)), touches_border=bool(touches or b.touches_border),
                        level=b.level))
    out.sort(key=lambda b: -b.area)
    return out


def _filled(blob: Blob, shape) -> np.ndarray:
    m = np.zeros(shape[:2], np.uint8)
    cv2.fillPoly(m, [np.round(blob.contour * 16).astype(np.int32).reshape(-1, 1, 2)], 1, shift=4)
    return m


def _shadow_like(k: np.ndarray, r: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """(H, W) bool: darker than the background by a shadow's range with the background's chroma (the
    chroma residual under three times the border's 99th percentile, at least 2 units)."""
    r_lim = max(3.0 * float(np.percentile(r[frame], 99)), 2.0)
    return (k >= SHADOW_MIN_LUMINANCE) & (k <= 0.92) & (r <= r_lim)


def _pebble_of(blobs, markers, source, min_area):
    """The single pebble among candidates (largest first); InputError for none, several or cut."""
    if not blobs:
        raise InputError(f"{source}: no pebble found (no object of at least {min_area:.0f} pixels "
                         "that is not the square scale marker)")
    if len(blobs) > 1 and blobs[1].area > 0.2 * blobs[0].area:
        similar = [b for b in blobs if b.area > 0.2 * blobs[0].area]
        where = ", ".join(f"{b.area:,.0f} px2 at ({b.bbox[0] + b.bbox[2] // 2}, {b.bbox[1] + b.bbox[3] // 2})"
                          for b in similar[:4])
        raise InputError(f"{source}: several pebbles found ({len(similar)} objects of similar size: {where}, "
                         "x, y in pixels); photograph one pebble at a time. If one of them is the scale marker "
                         "or the pebble with its shadow, light the scene from several sides or from above")
    peb = blobs[0]
    if peb.touches_border:
        raise InputError(f"{source}: the pebble is cut by the image border; leave background all around it")
    return peb


def segment(img: np.ndarray, source: str = "photo") -> Segmentation:
    """Find the pebble (and a square marker, if any) in one photo.

    img: (H, W, 3) uint8 BGR. The marker and a first pebble outline come from the colour distance
    from the background. Where that outline is doubtful (COLOUR_SOLIDITY) the pebble is then read by
    its texture energy when it is textured against the border (TEXTURED_RATIO: a speckled pebble on
    concrete); else from the distance to the nearest
    shadowed background colour when that leaves out a shadow-like region beside it (SHADOW_CHANGE).
    Raises InputError naming `source` if no pebble, several pebbles, or a pebble cut by the image
    border is found.
    """
    h, w = img.shape[:2]
    dmap, frame, f, bg = background_model(img)
    top = float(np.percentile(dmap, 99.9))
    if top < 12.0:
        raise InputError(f"{source}: no pebble found (the image is nearly uniform; "
                         "photograph the pebble on a plain contrasting background)")
    blobs, markers, share, levels = _objects(dmap, frame, top)
    if share > 0.85:
        raise InputError(f"{source}: no pebble found (foreground covers {100 * share:.0f} % of the "
                         "image; the border must show plain background)")
    min_area = max(100.0, 2e-4 * h * w)
    quality = {"method": "colour"}
    marker_masks = [cv2.dilate(_filled(m, img.shape), np.ones((15, 15), np.uint8)) for m in markers]

    def not_marker(bs):
        return [b for b in bs if not any(mm[int(np.clip(b.contour[:, 1].mean(), 0, h - 1)),
                                             int(np.clip(b.contour[:, 0].mean(), 0, w - 1))] for mm in marker_masks)]

    try:
        colour_peb = _pebble_of(blobs, markers, source, min_area)
    except InputError:
        colour_peb = None
    k, r = luminance_and_chroma(f, bg)
    shadowish = _shadow_like(k, r, frame)
    peb = None
    doubtful = colour_peb is None
    if colour_peb is not None:
        colour_in = _filled(colour_peb, img.shape) > 0
        quality["colour_outline_solidity"] = _solidity(colour_peb.contour)
        quality["colour_outline_raggedness"] = _raggedness(colour_peb.contour)
        doubtful = (quality["colour_outline_solidity"] < COLOUR_SOLIDITY
                    or quality["colour_outline_raggedness"] > COLOUR_RAGGEDNESS
                    or float((colour_in & shadowish).sum()) >= SHADOW_CHANGE * colour_peb.area)
    texture, tex_blobs = None, []
    if doubtful:
        texture = texture_energy(img)
        t_border = float(np.sqrt(np.percentile(texture[frame], 95)))
        # the marker's edges are the photo's strongest texture (a black square on white paper): left
        # in, they set the map's top level and the pebble falls under its threshold
        tex_traced = texture
        if markers:
            halo = cv2.dilate(np.maximum.reduce(marker_masks), np.ones((MARKER_TEXTURE_HALO_PX,) * 2, np.uint8))
            tex_traced = np.where(halo > 0, np.float32(0), texture)
        tex_blobs = [b for b in not_marker(_texture_objects(tex_traced, frame))
                     if b.area >= min_area and _solidity(b.contour) >= TEXTURED_SOLIDITY]
    if tex_blobs:
        inner = cv2.erode(_filled(tex_blobs[0], img.shape), np.ones((15, 15), np.uint8)) > 0
        ratio = float(np.sqrt(np.median(texture[inner]))) / max(t_border, 1e-6) if inner.any() else 0.0
        quality["texture_ratio"] = ratio
        if ratio >= TEXTURED_RATIO:
            tex_peb = _pebble_of(tex_blobs, markers, source, min_area)
            colour_area = colour_peb.area if colour_peb is not None else 0.0
            # A colour outline that reaches beyond the texture outline by a shadow-like region, and
            # whose shadow-unlike part does not cover it, is a shadow and part of the pebble (granite
            # beside the concrete's shadow); a dark pebble's shadow-unlike colour outline covers it whole,
            # and the shadow is then cut off by GrabCut below
            beyond, unshadowed = 0.0, 1.0
            if colour_peb is not None:
                tex_in = _filled(tex_peb, img.shape) > 0
                beyond = float((colour_in & shadowish & ~tex_in).sum()) / tex_peb.area
                unshadowed = float((colour_in & ~shadowish & tex_in).sum()) / tex_peb.area
                quality["colour_shadow_beyond_texture_share"] = beyond
                quality["colour_unshadowed_cover_share"] = unshadowed
            if colour_area < TEXTURE_COVERS * tex_peb.area or (beyond >= SHADOW_CHANGE
                                                              and unshadowed < TEXTURE_COVERS):
                peb = tex_peb
                quality["method"] = "texture"
    if peb is None:
        colour_peb = _pebble_of(blobs, markers, source, min_area)
        peb = colour_peb
        colour_in = _filled(colour_peb, img.shape) > 0
        sf_blobs = []
        if float((colour_in & shadowish).sum()) >= SHADOW_CHANGE * colour_peb.area:
            sf_blobs, _, _, _ = _objects(shadow_free_distance(f, bg), frame)
            sf_blobs = not_marker(sf_blobs)
        if sf_blobs and not sf_blobs[0].touches_border:
            cand = sf_blobs[0]
            if cand.area < (1 - SHADOW_CHANGE) * colour_peb.area and cand.area > 0.05 * colour_peb.area:
                removed = colour_in & (_filled(cand, img.shape) == 0)
                if float((removed & shadowish).sum()) >= SHADOW_CHANGE * colour_peb.area:
                    peb = _grabcut_without_shadow(img, dmap, colour_peb, cand, shadowish) or cand
                    quality["method"] = "shadow-free colour, GrabCut"
                    quality["shadow_left_out_share"] = float(max(colour_peb.area - peb.area, 0.0) / max(peb.area, 1.0))
    # figures of the chosen outline
    inside = _filled(peb, img.shape) > 0
    ring_out = (cv2.dilate(inside.astype(np.uint8), np.ones((31, 31), np.uint8)) > 0) & ~inside
    ring_out &= cv2.dilate(inside.astype(np.uint8), np.ones((7, 7), np.uint8)) == 0
    for mm in marker_masks:
        ring_out &= mm == 0
    quality["shadow_suspect_beside_share"] = float(shadowish[ring_out].sum() / max(peb.area, 1.0))
    quality["shadow_suspect_inside_share"] = float(shadowish[inside].mean()) if inside.any() else 0.0
    quality["contrast_margin"] = contrast_margin(dmap if quality["method"] == "colour" else (
        texture if quality["method"] == "texture" else shadow_free_distance(f, bg)), inside, frame)
    marker, side = None, None
    if markers:
        marker = max(markers, key=lambda b: b.area)
        side = float(np.sqrt(marker.area))
    return Segmentation(pebble=peb, marker=marker, marker_side_px=side, level=float(peb.level), figures=quality)


GRABCUT_PIXELS = 250_000
"""GrabCut runs on the pebble's crop reduced to about this many pixels (its edge is then placed on the
full photo's colour distance, to a fraction of a pixel)."""


def _grabcut_without_shadow(img, dmap, colour_peb: Blob, shadow_free_peb: Blob, shadowish) -> Blob | None:
    """The pebble without its cast shadow, by GrabCut (cv2.grabCut) on the crop around the colour
    outline: background for certain outside it, probably background on its shadow-like pixels,
    pebble for certain in the shadow-free outline's shadow-unlike core, probably pebble elsewhere. The
    colour models then tell a lit patch of a dark pebble (the pebble's colours) from the shadow (the
    background's, darker); the edge is moved to the steepest fall of the colour distance. None if
    GrabCut leaves no pebble."""
    h, w = dmap.shape
    x, y, bw, bh = colour_peb.bbox
    m = 20
    x0, y0, x1, y1 = max(x - m, 0), max(y - m, 0), min(x + bw + m, w), min(y + bh + m, h)
    scale = min(1.0, float(np.sqrt(GRABCUT_PIXELS / max((x1 - x0) * (y1 - y0), 1))))
    crop = img[y0:y1, x0:x1]
    colour_in = _filled(colour_peb, img.shape)[y0:y1, x0:x1]
    core = (_filled(shadow_free_peb, img.shape)[y0:y1, x0:x1] > 0) & ~shadowish[y0:y1, x0:x1]
    core = cv2.erode(core.astype(np.uint8), np.ones((7, 7), np.uint8))
    mask = np.full(crop.shape[:2], cv2.GC_BGD, np.uint8)
    mask[colour_in > 0] = cv2.GC_PR_FGD
    mask[(colour_in > 0) & shadowish[y0:y1, x0:x1]] = cv2.GC_PR_BGD
    mask[core > 0] = cv2.GC_FGD
    if scale < 1.0:
        small = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        mask = cv2.resize(mask, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
    else:
        small = crop
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.grabCut(small, mask, None, bgd, fgd, 4, cv2.GC_INIT_WITH_MASK)
    fg = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
    if scale < 1.0:
        fg = cv2.resize(fg, (crop.shape[1], crop.shape[0]), interpolation=cv2.INTER_LINEAR)
    cs, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return None
    c = max(cs, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    c = c + 0.5 * _normals(c) + np.array([x0, y0], float)
    c = refine_edges(dmap, c)
    bx, by, bw2, bh2 = cv2.boundingRect(np.round(c).astype(np.int32).reshape(-1, 1, 2))
    return Blob(contour=c, area=float(cv2.contourArea(c.astype(np.float32))), bbox=(bx, by, bw2, bh2),
                touches_border=False, level=shadow_free_peb.level)


def contrast_margin(dmap: np.ndarray, inside: np.ndarray, frame: np.ndarray) -> float:
    """How far the pebble stands from the background in its own distance map: (median inside a 5 px
    inset of the outline - 99th percentile of the border) / (99th - 50th percentile of the border).
    Above 3 a clear separation; near or below 1 the outline is guesswork."""
    inset = cv2.erode(inside.astype(np.uint8), np.ones((11, 11), np.uint8)) > 0
    if not inset.any():
        inset = inside
    b50, b99 = np.percentile(dmap[frame], [50, 99])
    return float((np.median(dmap[inset]) - b99) / max(b99 - b50, 1e-3))


def _tight_square(dmap: np.ndarray, comp: np.ndarray, core: np.ndarray, bbox, bg_level: float):
    """The outline (N, 2) [px] of a component traced halfway between the background and its own
    darkest (most distant) tenth, when that outline is a square: a uniform marker keeps its edge
    there, while a hard shadow beside it (a darker background, not as far from it as the marker)
    falls outside. None when the component is not a marker seen so."""
    inside = dmap[core > 0]
    if inside.size < 16:
        return None
    level = 0.5 * (bg_level + float(np.percentile(inside, 90)))
    x, y, w, h = bbox
    sel = ((dmap >= level) & (comp > 0)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(sel[y:y + h, x:x + w], connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    mask = np.zeros_like(sel)
    mask[y:y + h, x:x + w] = labels == k
    kx, ky, kw, kh = (int(v) for v in stats[k, :4])
    contour = _subpixel_contour(dmap, mask, (x + kx, y + ky, kw, kh), level)
    return contour if _is_square(contour) else None


def major_axis_angle(contour: np.ndarray) -> float:
    """Angle [rad] in (-pi/2, pi/2] of the major axis of a closed polygon (N, 2) in y-up coordinates."""
    m = cv2.moments(contour.astype(np.float32).reshape(-1, 1, 2))
    if m["m00"] == 0:
        return 0.0
    ang = 0.5 * np.arctan2(2 * m["mu11"], m["mu20"] - m["mu02"])
    if ang <= -np.pi / 2:
        ang += np.pi
    return float(ang)


def align_contour(contour_px: np.ndarray):
    """Rotate an image contour so its major axis is horizontal, vertical axis up, bbox corner at 0.

    contour_px: (N, 2) [px] (col, row). Returns (aligned (N, 2) [px], affine (2, 3)) where affine maps
    image (col, row) to aligned (u, v) coordinates.
    """
    p = np.column_stack([contour_px[:, 0], -contour_px[:, 1]])
    ang = major_axis_angle(p)
    c, s = np.cos(-ang), np.sin(-ang)
    rot = np.array([[c, -s], [s, c]])
    q = p @ rot.T
    lo = q.min(axis=0)
    q -= lo
    # (col, row) -> (col, -row) -> rot -> -lo
    flip = np.array([[1.0, 0.0], [0.0, -1.0]])
    lin = rot @ flip
    affine = np.column_stack([lin, -lo])
    return q, affine, float(np.rad2deg(ang))
