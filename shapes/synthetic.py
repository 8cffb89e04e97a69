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


def silhouette_mask(tri2d: np.ndarray, mm_per_px: float, shape, center_px, angle_deg: float = 0.0,
                    supersample: int = 4) -> np.ndarray:
    """Anti-aliased coverage (H, W) float32 in [0, 1] of the projected triangles.

    tri2d: (T, 3, 2) [mm] view coordinates (vertical up); center_px: where the view origin lands (col, row);
    angle_deg: in-plane rotation (counter-clockwise as seen in the image).
    """
    h, w = shape
    th = np.deg2rad(angle_deg)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    p = tri2d.reshape(-1, 2) @ rot.T / mm_per_px
    cols = center_px[0] + p[:, 0]
    rows = center_px[1] - p[:, 1]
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
                 noise_sigma: float = 3.0, dust: int = 25, center_px=None) -> np.ndarray:
    """One synthetic photo (H, W, 3) uint8 BGR of a pebble view on a plain background.

    Shading from a dome height map of the silhouette (Lambert, light from the upper left), mottled
    albedo, a soft offset shadow, Gaussian noise, dust specks and an optional dark square marker of side
    marker_mm [mm] in the upper-right corner, rotated with the photo.
    """
    w, h = size
    tri2d, _ = project_view(pebble_mesh, view)
    center = center_px if center_px is not None else (0.44 * w, 0.52 * h)
    cover = silhouette_mask(tri2d, mm_per_px, (h, w), center, angle_deg)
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
    pebble = np.asarray(pebble_bgr, np.float32)[None, None, :] * (shade * albedo)[..., None]

    bg = np.empty((h, w, 3), np.float32)
    bg[:] = np.asarray(background_bgr, np.float32)
    bg *= (1.0 + 0.015 * _smooth_noise(rng, (h, w), 40.0))[..., None]
    if shadow > 0:
        off = np.float32([[1, 0, 0.02 * dmax + 8], [0, 1, 0.03 * dmax + 10]])
        sh = cv2.warpAffine(cover, off, (w, h))
        sh = cv2.GaussianBlur(sh, (0, 0), 10.0)
        bg *= (1.0 - shadow * sh)[..., None]
    if marker_mm:
        side = marker_mm / mm_per_px
        mc = (w - 0.6 * side - 40, 0.6 * side + 40)
        box = cv2.boxPoints((mc, (side, side), -angle_deg))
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
