"""Ground-truth pebbles and synthetic three-view photos.

A synthetic pebble is a star-shaped solid about the origin given by a radial function
``radius(dirs)`` with ``dirs: (N, 3)`` unit vectors -> ``(N,)`` [mm], scaled per axis. Its exact volume
comes from quadrature of r^3/3 over the sphere of directions, its surface from a displaced icosphere.

View convention (shared with :mod:`shapes.pipeline`): main view looks along -y and shows (x right, z up);
left view shows (y right, z up); top view looks down -z and shows (x right, y up). Image rows grow
downwards, so image ``v`` = -(vertical coordinate).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from math import gamma

import cv2
import numpy as np
import trimesh

VIEW_AXES = {"main": (0, 2), "left": (1, 2), "top": (0, 1)}
"""view name -> (horizontal axis, vertical axis) indices into (x, y, z)."""


@dataclass
class SyntheticPebble:
    """A star-shaped ground-truth pebble.

    kind: short description; params: generator parameters (JSON-serialisable);
    scale: (3,) per-axis stretch applied after the radial function; radial: callable dirs (N,3) -> (N,) [mm].
    """

    kind: str
    radial: object
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    params: dict = field(default_factory=dict)

    def mesh(self, subdivisions: int = 6) -> trimesh.Trimesh:
        """Surface as a displaced icosphere [mm]."""
        ico = trimesh.creation.icosphere(subdivisions=subdivisions)
        d = np.asarray(ico.vertices)
        v = d * self.radial(d)[:, None] * self.scale[None, :]
        return trimesh.Trimesh(vertices=v, faces=ico.faces, process=False)

    def volume(self, n_mu: int = 600, n_phi: int = 1200) -> float:
        """Exact volume [mm3] (quadrature of r^3/3 over directions; Gauss-Legendre in cos(theta))."""
        mu, w = np.polynomial.legendre.leggauss(n_mu)
        phi = (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
        s = np.sqrt(1 - mu ** 2)
        dirs = np.stack([np.outer(s, np.cos(phi)), np.outer(s, np.sin(phi)),
                         np.outer(mu, np.ones(n_phi))], axis=-1).reshape(-1, 3)
        r = self.radial(dirs).reshape(n_mu, n_phi)
        return float((w[:, None] * r ** 3 / 3.0).sum() * (2 * np.pi / n_phi) * np.prod(self.scale))

    def extents(self, subdivisions: int = 7) -> np.ndarray:
        """(3,) true bounding-box size [mm] along x, y, z."""
        v = np.asarray(self.mesh(subdivisions).vertices)
        return v.max(axis=0) - v.min(axis=0)

    def fit_to_dims(self, dims_mm) -> "SyntheticPebble":
        """Stretch the axes so the bounding box is exactly dims_mm (3,) [mm]."""
        ext = self.extents(subdivisions=6)
        self.scale = self.scale * np.asarray(dims_mm, float) / ext
        return self


def _superellipsoid_radial(a, b, c, n):
    def radial(d):
        q = np.abs(d[:, 0] / a) ** n + np.abs(d[:, 1] / b) ** n + np.abs(d[:, 2] / c) ** n
        return q ** (-1.0 / n)
    return radial


def ellipsoid(a: float, b: float, c: float) -> SyntheticPebble:
    """Ellipsoid with semi-axes a, b, c [mm]; exact volume 4/3 pi a b c."""
    return SyntheticPebble("ellipsoid", _superellipsoid_radial(a, b, c, 2.0), params={"a": a, "b": b, "c": c})


def superellipsoid_volume(a, b, c, n) -> float:
    """|x/a|^n + |y/b|^n + |z/c|^n <= 1 volume [mm3]."""
    return 8 * a * b * c * gamma(1 + 1 / n) ** 3 / gamma(1 + 3 / n)


def superellipsoid(a, b, c, n) -> SyntheticPebble:
    return SyntheticPebble("superellipsoid", _superellipsoid_radial(a, b, c, n),
                           params={"a": a, "b": b, "c": c, "n": n})


def random_pebble(rng: np.random.Generator, dims_mm, roughness: float = 0.06,
                  fracture: bool = False) -> SyntheticPebble:
    """Smooth random pebble with bounding box dims_mm (L, W, H) [mm].

    A superellipsoid (exponent 2-2.6, i.e. oval to slightly flat-sided) times a sum of six low-frequency
    cosines of the direction (relative amplitude ``roughness``). fracture=True cuts it by an oblique plane
    (a flat fracture face with sharp edges) before the stretch to dims_mm.
    """
    n = float(rng.uniform(2.0, 2.6))
    base = _superellipsoid_radial(1.0, 1.0, 1.0, n)
    omegas = rng.normal(size=(6, 3))
    omegas *= rng.uniform(1.2, 2.6, size=(6, 1)) / np.linalg.norm(omegas, axis=1, keepdims=True)
    phases = rng.uniform(0, 2 * np.pi, 6)
    amps = roughness * rng.uniform(0.3, 1.0, 6) / np.sqrt(6)
    cut = None
    if fracture:
        nrm = np.array([rng.uniform(0.5, 0.9), rng.uniform(-0.3, 0.3), rng.uniform(0.3, 0.6)])
        nrm /= np.linalg.norm(nrm)
        cut = (nrm, float(rng.uniform(0.45, 0.6)))

    def radial(d):
        r = base(d) * (1.0 + np.cos(d @ omegas.T + phases) @ amps)
        if cut is not None:
            nd = d @ cut[0]
            with np.errstate(divide="ignore"):
                r = np.where(nd > 1e-9, np.minimum(r, cut[1] / np.maximum(nd, 1e-9)), r)
        return r

    p = SyntheticPebble("fractured pebble" if fracture else "random pebble", radial,
                        params={"exponent": n, "roughness": roughness, "fracture": bool(fracture)})
    return p.fit_to_dims(dims_mm)


# ---------------------------------------------------------------- rendering

def project_view(mesh: trimesh.Trimesh, view: str) -> tuple[np.ndarray, np.ndarray]:
    """Front-facing triangles of the mesh projected on a view plane.

    Returns tri2d (T, 3, 2) [mm] in (horizontal, vertical) view coordinates and their (T, 3) normals.
    """
    hu, hv = VIEW_AXES[view]
    depth_axis = 3 - hu - hv
    normals = np.asarray(mesh.face_normals)
    tri = np.asarray(mesh.triangles)
    keep = normals[:, depth_axis] > 1e-12
    return tri[keep][:, :, [hu, hv]], normals[keep]


@dataclass
class Camera:
    """Pinhole camera over the plane of the photo's background (the marker's plane).

    The flat photo render_photo draws without a camera is the plane seen square-on: plane pixel (u, v)
    is the plane point X = (u - cx) s, Y = -(v - cy) s [mm], s = mm_per_px, (cx, cy) the image centre.
    The camera looks at the plane point under the image centre from the distance D = focal_px s [mm]
    along its axis (so an untilted camera shows the plane at s mm per pixel), its axis turned from the
    plane's normal by tilt_deg towards the azimuth azimuth_deg (counter-clockwise from the image's +u).
    focal_px: focal length [px]; 0.65 x the image diagonal is a 28 mm-equivalent lens.
    """

    size: tuple
    mm_per_px: float
    tilt_deg: float = 0.0
    azimuth_deg: float = 0.0
    focal_px: float | None = None

    @property
    def focal(self) -> float:
        """Focal length [px]."""
        return float(self.focal_px) if self.focal_px else 0.65 * float(np.hypot(*self.size))

    @property
    def distance_mm(self) -> float:
        """Distance D [mm] from the camera centre to the plane point under the image centre."""
        return self.focal * self.mm_per_px

    def _frame(self):
        th, ph = np.deg2rad(self.tilt_deg), np.deg2rad(self.azimuth_deg)
        axis = np.array([-np.sin(ph), np.cos(ph), 0.0])
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k  # Rodrigues
        centre = rot @ np.array([0.0, 0.0, self.distance_mm])
        return centre, rot @ np.array([1.0, 0.0, 0.0]), rot @ np.array([0.0, -1.0, 0.0]), rot @ np.array([0.0, 0.0, -1.0])

    def project(self, plane_px: np.ndarray, height_mm: float = 0.0) -> np.ndarray:
        """Camera image positions (N, 2) [px] of plane pixels (N, 2) [px] lifted height_mm [mm] off the
        plane towards the camera."""
        w, h = self.size
        cx, cy = 0.5 * w, 0.5 * h
        pts = np.column_stack([(plane_px[:, 0] - cx) * self.mm_per_px, -(plane_px[:, 1] - cy) * self.mm_per_px,
                               np.full(len(plane_px), float(height_mm))])
        c, ex, ey, ez = self._frame()
        d = pts - c[None, :]
        depth = d @ ez
        return np.column_stack([cx + self.focal * (d @ ex) / depth, cy + self.focal * (d @ ey) / depth])

    def homography(self, height_mm: float = 0.0) -> np.ndarray:
        """(3, 3) plane pixel -> camera pixel at height_mm [mm] above the plane."""
        w, h = self.size
        src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
        return cv2.getPerspectiveTransform(src, self.project(src.astype(float), height_mm).astype(np.float32))


def silhouette_mask(tri2d: np.ndarray, mm_per_px: float, shape, center_px, angle_deg: float = 0.0,
                    supersample: int = 4, warp=None) -> np.ndarray:
    """Anti-aliased coverage (H, W) float32 in [0, 1] of the projected triangles.

    tri2d: (T, 3, 2) [mm] view coordinates (vertical up); center_px: where the view origin lands (col, row);
    angle_deg: in-plane rotation (counter-clockwise as seen in the image); warp: None or a callable
    (N, 2) plane px -> (N, 2) image px (a camera's projection; straight edges stay straight under it).
    """
    h, w = shape
    th = np.deg2rad(angle_deg)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    p = tri2d.reshape(-1, 2) @ rot.T / mm_per_px
    cols = center_px[0] + p[:, 0]
    rows = center_px[1] - p[:, 1]
    if warp is not None:
        cols, rows = warp(np.column_stack([cols, rows])).T
    ss = supersample
    shift = 4
    pts = np.round(np.stack([cols, rows], axis=1) * ss * (1 << shift)).astype(np.int32).reshape(-1, 3, 2)
    big = np.zeros((h * ss, w * ss), np.uint8)
    cv2.fillPoly(big, list(pts), 255, lineType=cv2.LINE_8, shift=shift)
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


def _smooth_noise(rng, shape, sigma):
    n = rng.normal(size=shape).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigma)
    return n / (n.std() + 1e-9)


def render_photo(pebble_mesh: trimesh.Trimesh, view: str, rng: np.random.Generator, mm_per_px: float,
                 size=(800, 600), angle_deg: float = 0.0, marker_mm: float | None = 5.0,
                 pebble_bgr=(80, 105, 135), background_bgr=(225, 228, 230), shadow: float = 0.22,
                 noise_sigma: float = 3.0, dust: int = 25, center_px=None, camera: "Camera | None" = None,
                 outline_height_mm: float = 0.0, marker_center_px=None, cast_shadow: float = 0.0,
                 cast_offset=(0.35, 0.25), background_texture: float = 0.0,
                 pebble_speckle: float = 0.0) -> np.ndarray:
    """One synthetic photo (H, W, 3) uint8 BGR of a pebble view on a plain background.

    Shading from a dome height map of the silhouette (Lambert, light from the upper left), mottled
    albedo, a soft offset shadow, Gaussian noise, dust specks and an optional dark square marker of side
    marker_mm [mm] in the upper-right corner (or centred on marker_center_px, plane px), rotated with
    the photo.

    camera: None (the plane seen square-on at mm_per_px) or a Camera over the plane (perspective);
    outline_height_mm: height [mm] of the pebble's outline above the marker's plane (seen by the camera
    only). cast_shadow: 0, or the fraction (e.g. 0.5) by which a hard cast shadow darkens the background,
    every channel alike (a shadow keeps the background's chroma), cast away from the light by
    cast_offset (fractions of the pebble's bounding box width and height, (col, row)), with a 1 px
    penumbra. background_texture: relative amplitude of a fine grey texture of the
    background (paper, concrete: 1-3 px grain); pebble_speckle: relative amplitude of dark and light
    grains on the pebble (granite-like).
    """
    w, h = size
    tri2d, _ = project_view(pebble_mesh, view)
    center = center_px if center_px is not None else (0.44 * w, 0.52 * h)
    warp = None if camera is None else (lambda q: camera.project(q, outline_height_mm))
    cover = silhouette_mask(tri2d, mm_per_px, (h, w), center, angle_deg, warp=warp)
    inside = (cover > 0.5).astype(np.uint8)
    dist = cv2.distanceTransform(inside, cv2.DIST_L2, 5).astype(np.float32)
    dmax = max(float(dist.max()), 1.0)
    t = np.clip(dist / (0.6 * dmax), 0, 1)
    height = np.sqrt(np.clip(1 - (1 - t) ** 2, 0, 1)) * 0.6 * dmax
    height = cv2.GaussianBlur(height, (0, 0), 2.0)
    gy, gx = np.gradient(height)
    nrm = np.stack([-gx, gy, np.ones_like(gx)], axis=-1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    light = np.array([-0.45, 0.5, 0.74])
    light /= np.linalg.norm(light)
    lambert = np.clip(nrm @ light, 0, 1)
    shade = 0.45 + 0.65 * lambert
    albedo = 1.0 + 0.08 * _smooth_noise(rng, (h, w), 6.0) + 0.04 * _smooth_noise(rng, (h, w), 1.5)
    if pebble_speckle > 0:
        grains = rng.normal(size=(h, w)).astype(np.float32)
        grains = cv2.GaussianBlur(grains, (0, 0), 0.8)
        albedo += pebble_speckle * np.clip(grains / (grains.std() + 1e-9), -2.5, 2.5)
    pebble = np.asarray(pebble_bgr, np.float32)[None, None, :] * (shade * albedo)[..., None]

    bg = np.empty((h, w, 3), np.float32)
    bg[:] = np.asarray(background_bgr, np.float32)
    bg *= (1.0 + 0.015 * _smooth_noise(rng, (h, w), 40.0))[..., None]
    if background_texture > 0:
        grain = 0.6 * _smooth_noise(rng, (h, w), 1.0) + 0.4 * _smooth_noise(rng, (h, w), 3.0)
        bg *= (1.0 + background_texture * grain)[..., None]
    if shadow > 0:
        off = np.float32([[1, 0, 0.02 * dmax + 8], [0, 1, 0.03 * dmax + 10]])
        sh = cv2.warpAffine(cover, off, (w, h))
        sh = cv2.GaussianBlur(sh, (0, 0), 10.0)
        bg *= (1.0 - shadow * sh)[..., None]
    if cast_shadow > 0:
        x0, y0, bw, bh = cv2.boundingRect(inside)
        off = np.float32([[1, 0, cast_offset[0] * bw], [0, 1, cast_offset[1] * bh]])
        sh = cv2.GaussianBlur(cv2.warpAffine(cover, off, (w, h)), (0, 0), 1.0)
        bg *= (1.0 - cast_shadow * sh)[..., None]
    if marker_mm:
        side = marker_mm / mm_per_px
        mc = marker_center_px if marker_center_px is not None else (w - 0.6 * side - 40, 0.6 * side + 40)
        box = cv2.boxPoints((mc, (side, side), -angle_deg))
        if camera is not None:
            box = camera.project(box.astype(float), 0.0).astype(np.float32)
        ss = 4
        big = np.zeros((h * ss, w * ss), np.uint8)
        cv2.fillPoly(big, [np.round(box * ss * 16).astype(np.int32)], 255, shift=4)
        mk = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)[..., None] / 255.0
        marker_level = 25.0 if np.mean(background_bgr) > 128 else 240.0
        bg = bg * (1 - mk) + mk * np.float32(marker_level)
    img = bg * (1 - cover[..., None]) + pebble * cover[..., None]
    for _ in range(dust):
        c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
        cv2.circle(img, c, int(rng.integers(1, 3)), tuple(float(v) for v in rng.uniform(40, 200, 3)), -1)
    img += rng.normal(0, noise_sigma, img.shape[:2]).astype(np.float32)[..., None]  # sensor (luminance) noise
    return np.clip(img, 0, 255).astype(np.uint8)


PHOTO_SETS = {
    # name: (generator, photo options)
    "ellipsoid": dict(kind="ellipsoid", dims=(22.0, 14.0, 7.0), angles=(12.0, -8.0, 25.0),
                      pebble_bgr=(70, 95, 125), background_bgr=(226, 228, 231)),
    "superellipsoid": dict(kind="superellipsoid", dims=(18.0, 12.0, 6.5), exponent=3.0, angles=(-15.0, 6.0, 18.0),
                           pebble_bgr=(185, 195, 205), background_bgr=(70, 45, 30)),
    "pebble_a": dict(kind="random", dims=(24.0, 15.5, 8.5), seed=11, angles=(20.0, -12.0, -30.0),
                     pebble_bgr=(95, 110, 120), background_bgr=(232, 232, 228)),
    "pebble_b": dict(kind="random", dims=(13.5, 10.0, 4.8), seed=23, angles=(-35.0, 15.0, 40.0),
                     pebble_bgr=(200, 205, 210), background_bgr=(45, 60, 40)),
    "fractured": dict(kind="fractured", dims=(20.0, 13.0, 7.5), seed=5, angles=(8.0, -20.0, 14.0),
                      pebble_bgr=(85, 100, 115), background_bgr=(228, 226, 222)),
}


def make_pebble(spec: dict) -> SyntheticPebble:
    """Ground-truth pebble for one PHOTO_SETS entry."""
    L, W, H = spec["dims"]
    if spec["kind"] == "ellipsoid":
        return ellipsoid(L / 2, W / 2, H / 2)
    if spec["kind"] == "superellipsoid":
        return superellipsoid(L / 2, W / 2, H / 2, spec["exponent"])
    rng = np.random.default_rng(spec["seed"])
    return random_pebble(rng, spec["dims"], fracture=spec["kind"] == "fractured")


def make_photo_set(spec: dict, seed: int = 0, size=(640, 480), marker_mm: float = 5.0):
    """Render the three photos of one photo set.

    Returns (photos dict view -> (H, W, 3) uint8, truth dict with length/width/height [mm], exact volume
    [mm3], mm_per_px, marker_mm).
    """
    peb = make_pebble(spec)
    mesh = peb.mesh(6)
    ext = np.asarray(mesh.vertices).max(axis=0) - np.asarray(mesh.vertices).min(axis=0)
    mm_per_px = float(round(max(ext) / (0.54 * size[0]), 5))
    rng = np.random.default_rng(seed)
    photos = {}
    for view, ang in zip(("main", "left", "top"), spec["angles"]):
        photos[view] = render_photo(mesh, view, rng, mm_per_px, size=size, angle_deg=ang,
                                    marker_mm=marker_mm, pebble_bgr=spec["pebble_bgr"],
                                    background_bgr=spec["background_bgr"])
    if spec["kind"] == "ellipsoid":
        vol = 4 / 3 * np.pi * np.prod(np.asarray(spec["dims"]) / 2)
    elif spec["kind"] == "superellipsoid":
        vol = superellipsoid_volume(*(np.asarray(spec["dims"]) / 2), spec["exponent"])
    else:
        vol = peb.volume(1200, 2400)
    ext_true = np.asarray(spec["dims"], float) if spec["kind"] in ("ellipsoid", "superellipsoid") \
        else peb.extents(7)
    truth = {"kind": peb.kind, "length_mm": float(ext_true[0]), "width_mm": float(ext_true[1]),
             "height_mm": float(ext_true[2]), "volume_mm3": float(vol), "mm_per_px": mm_per_px,
             "marker_mm": marker_mm, "rotation_deg": dict(zip(("main", "left", "top"), spec["angles"])),
             "params": peb.params}
    return photos, truth


# ---------------------------------------------------------------- phone-photo family

FAMILY_CONDITIONS = ("jpeg", "granite", "tilt", "tilt10", "shadow", "scale", "paper")
"""Conditions of a phone-style photo set (combined freely, e.g. ("granite", "shadow", "jpeg")):
jpeg: JPEG quality 70-80, a vignette (corners 30-45 % darker) and a lighting gradient (15-25 % across);
granite: a speckled granite-like pebble about as bright as grey concrete with a fine texture;
tilt: the camera tilted 5-6 deg (random azimuth); tilt10: 8-10 deg;
shadow: a dark pebble on white paper with a hard cast shadow 45-55 % darker than the paper;
scale: one view's marker printed 4-12 % larger than the stated side (an inconsistent view scale);
paper: with granite, the granite pebble on white paper (every other pebble lies on paper already)."""
FAMILY_SETS = {
    "jpeg": ("jpeg",), "granite": ("granite",), "tilt": ("tilt",), "tilt10": ("tilt10",),
    "shadow": ("shadow",), "jpeg+tilt": ("jpeg", "tilt"), "granite+shadow": ("granite", "shadow"),
    "granite+tilt+jpeg": ("granite", "tilt", "jpeg"), "shadow+tilt+jpeg": ("shadow", "tilt", "jpeg"),
    "granite+shadow+tilt10+jpeg": ("granite", "shadow", "tilt10", "jpeg"), "granite+paper": ("granite", "paper"),
}
"""The named mixes the accuracy table of docs/shapes.md reports (benchmarks/bench_photo_family.py)."""


def phone_effects(img: np.ndarray, rng: np.random.Generator, jpeg_quality: int | None = None,
                  vignette: float = 0.0, gradient: float = 0.0) -> np.ndarray:
    """A photo (H, W, 3) uint8 BGR as a phone would store it: darkened towards the corners by
    `vignette` (relative, at the corners), by a linear lighting gradient of relative amplitude
    `gradient` across the image in a random direction, then JPEG-compressed at jpeg_quality (or not)."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    u, v = (xx - 0.5 * w) / (0.5 * w), (yy - 0.5 * h) / (0.5 * h)
    gain = 1.0 - vignette * (u * u + v * v) / 2.0
    ang = rng.uniform(0, 2 * np.pi)
    gain *= 1.0 + 0.5 * gradient * (np.cos(ang) * u + np.sin(ang) * v) / np.sqrt(2.0)
    out = np.clip(img.astype(np.float32) * gain[..., None], 0, 255).astype(np.uint8)
    if jpeg_quality:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


def _free_marker_centre(cover_bbox, side, size, rng):
    """A marker centre (col, row) [px] in a random image corner whose square of side `side` [px]
    (rotated anyhow) keeps 30 px from the pebble's bounding box (x, y, w, h) and the border; None if
    no corner has room."""
    w, h = size
    x, y, bw, bh = cover_bbox
    r = 0.5 * np.sqrt(2.0) * side
    corners = [(w - r - 40, r + 40), (r + 40, r + 40), (w - r - 40, h - r - 40), (r + 40, h - r - 40)]
    order = rng.permutation(4)
    for i in order:
        cx, cy = corners[i]
        if cx - r > x + bw + 30 or cx + r < x - 30 or cy - r > y + bh + 30 or cy + r < y - 30:
            return (float(cx), float(cy))
    return None


def true_outline(tri2d: np.ndarray, mm_per_px: float, shape, center_px, angle_deg: float, warp=None) -> np.ndarray:
    """The silhouette's outline (N, 2) [px] (col, row) in the photo: the 0.5 level of the coverage that
    render_photo draws (same arguments as silhouette_mask), as a polygon good to 0.25 px."""
    cover = silhouette_mask(tri2d, mm_per_px, shape, center_px, angle_deg, warp=warp)
    cs, _ = cv2.findContours((cover >= 0.5).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cs, key=cv2.contourArea).astype(np.float32)
    return cv2.approxPolyDP(c, 0.25, True).reshape(-1, 2).astype(np.float64)


def outline_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two closed outlines (N, 2), (M, 2) [px] (col, row), filled at 4x
    sub-pixel resolution."""
    pts = [np.vstack([a, b])]
    lo = np.floor(np.min(pts[0], axis=0)).astype(int) - 2
    hi = np.ceil(np.max(pts[0], axis=0)).astype(int) + 2
    ss = 4
    size = tuple(((hi - lo) * ss)[::-1])
    masks = []
    for c in (a, b):
        m = np.zeros(size, np.uint8)
        cv2.fillPoly(m, [np.round((c - lo) * ss * 16).astype(np.int32).reshape(-1, 1, 2)], 1, shift=4)
        masks.append(m.astype(bool))
    inter, union = np.logical_and(*masks).sum(), np.logical_or(*masks).sum()
    return float(inter / union) if union else 0.0


def make_family_set(conditions, seed: int, size=(1600, 1200), marker_mm: float = 20.0):
    """One phone-style photo set under `conditions` (a subset of FAMILY_CONDITIONS), drawn from `seed`.

    A random smooth pebble (length 18-30 mm, width/length 0.55-0.8, height/width 0.45-0.7), each view
    rotated by -40..40 deg, its length 24-30 % of the image width, and a square marker of marker_mm [mm]
    in a free corner. Returns (photos view -> (H, W, 3) uint8 BGR, truth dict: length/width/height [mm],
    volume [mm3], marker_mm, and per view: rotation, tilt_deg, azimuth_deg, marker_scale, the marker's and
    pebble's centres and the true outline outline_px (N, 2) [px] in the photo).
    """
    conditions = tuple(conditions)
    unknown = set(conditions) - set(FAMILY_CONDITIONS)
    if unknown:
        raise ValueError(f"unknown conditions {sorted(unknown)}; choose from {FAMILY_CONDITIONS}")
    rng = np.random.default_rng(seed)
    L = rng.uniform(18.0, 30.0)
    W = L * rng.uniform(0.55, 0.8)
    H = W * rng.uniform(0.45, 0.7)
    peb = random_pebble(rng, (L, W, H))
    mesh = peb.mesh(6)
    ext = np.asarray(mesh.vertices).max(axis=0) - np.asarray(mesh.vertices).min(axis=0)
    mm_per_px = float(ext[0] / (rng.uniform(0.24, 0.3) * size[0]))
    if "granite" in conditions:
        grey = rng.uniform(120, 150)
        background = tuple(float(grey * f) for f in (rng.uniform(0.97, 1.03), 1.0, rng.uniform(0.97, 1.03)))
        pebble = tuple(float(grey * rng.uniform(1.0, 1.15) * f) for f in (rng.uniform(0.92, 1.0), 1.0,
                                                                           rng.uniform(1.0, 1.1)))
        texture, speckle = float(rng.uniform(0.05, 0.08)), float(rng.uniform(0.18, 0.25))
        if "paper" in conditions:  # drawn after the concrete's, so the other mixes' sets stay as they were
            background = tuple(float(v) for v in rng.uniform(222, 235) + rng.uniform(-3, 3, 3))
            texture = 0.015
    else:
        background = tuple(float(v) for v in rng.uniform(222, 235) + rng.uniform(-3, 3, 3))
        base = rng.uniform(45, 70) if "shadow" in conditions else rng.uniform(80, 130)
        pebble = tuple(float(base * f) for f in (rng.uniform(0.8, 0.95), 1.0, rng.uniform(1.05, 1.25)))
        texture, speckle = 0.015, 0.0
    cast = float(rng.uniform(0.45, 0.55)) if "shadow" in conditions else 0.0
    odd_view = VIEWS_ORDER[int(rng.integers(3))] if "scale" in conditions else None
    odd_scale = float(rng.uniform(1.04, 1.12))
    jpeg = int(rng.integers(70, 81)) if "jpeg" in conditions else None
    photos, per_view = {}, {}
    tri_views = {view: project_view(mesh, view)[0] for view in VIEWS_ORDER}
    for view in VIEWS_ORDER:
        tilt = float(rng.uniform(5, 6)) if "tilt" in conditions else (
            float(rng.uniform(8, 10)) if "tilt10" in conditions else 0.0)
        azimuth = float(rng.uniform(0, 360)) if tilt else 0.0
        camera = Camera(size=size, mm_per_px=mm_per_px, tilt_deg=tilt, azimuth_deg=azimuth) if tilt else None
        scale_here = odd_scale if view == odd_view else 1.0
        side = marker_mm * scale_here / mm_per_px
        for _ in range(50):  # a pose of the pebble that leaves a corner free for the marker
            ang = float(rng.uniform(-40, 40))
            centre = (float(rng.uniform(0.3, 0.7) * size[0]), float(rng.uniform(0.35, 0.65) * size[1]))
            probe = silhouette_mask(tri_views[view], mm_per_px, (size[1], size[0]), centre, ang, supersample=1)
            if probe[0].any() or probe[-1].any() or probe[:, 0].any() or probe[:, -1].any():
                continue
            bx, by, bw, bh = cv2.boundingRect((probe > 0.5).astype(np.uint8))
            if cast:  # the cast shadow lies beside the pebble: keep the marker clear of it too
                bw, bh = int(bw * 1.4), int(bh * 1.3)
            mc = _free_marker_centre((bx, by, bw, bh), 1.15 * side, size, rng)
            if mc is not None:
                break
        else:
            raise ValueError(f"seed {seed}: no room for the marker beside the pebble in the {view} view")
        img = render_photo(mesh, view, rng, mm_per_px, size=size, angle_deg=ang,
                           marker_mm=marker_mm * scale_here, pebble_bgr=pebble, background_bgr=background,
                           shadow=0.0 if cast else 0.22, noise_sigma=3.0, center_px=centre, camera=camera,
                           marker_center_px=mc, cast_shadow=cast, background_texture=texture,
                           pebble_speckle=speckle)
        if "jpeg" in conditions:
            img = phone_effects(img, rng, jpeg_quality=jpeg, vignette=float(rng.uniform(0.3, 0.45)),
                                gradient=float(rng.uniform(0.15, 0.25)))
        photos[view] = img
        warp = None if camera is None else (lambda q, cam=camera: cam.project(q, 0.0))
        per_view[view] = {"rotation_deg": ang, "tilt_deg": tilt, "azimuth_deg": azimuth,
                          "marker_scale": scale_here, "marker_centre_px": list(mc), "pebble_centre_px": list(centre),
                          "outline_px": true_outline(tri_views[view], mm_per_px, (size[1], size[0]), centre, ang,
                                                     warp).tolist()}
    ext_true = peb.extents(7)
    truth = {"kind": peb.kind, "conditions": list(conditions), "seed": int(seed),
             "length_mm": float(ext_true[0]), "width_mm": float(ext_true[1]), "height_mm": float(ext_true[2]),
             "volume_mm3": float(peb.volume(120, 240)), "mm_per_px": mm_per_px, "marker_mm": marker_mm,
             "views": per_view, "odd_view": odd_view, "odd_scale": odd_scale if odd_view else 1.0}
    return photos, truth


VIEWS_ORDER = ("main", "left", "top")
