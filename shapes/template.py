"""Clump templates: spheres in the clump's principal frame plus mass properties and provenance.

Format: one JSON file (``spheres`` as rows ``[x, y, z, r]`` in metres, principal frame, centre of mass
at the origin) and optionally a CSV ``x,y,z,r`` beside it.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .massprops import mass_properties

FORMAT = "arrester.clump_template/1"


@dataclass(frozen=True)
class ClumpTemplate:
    """A rigid multi-sphere pebble.

    centers: (S, 3) float64 [m] in the principal frame (centre of mass at the origin)
    radii: (S,) float64 [m]
    volume [m3], mass [kg], inertia: (3,) principal moments [kg m2], density [kg/m3]
    meta: provenance, fit coefficients, accuracy metrics (JSON-serialisable)
    """

    name: str
    centers: np.ndarray
    radii: np.ndarray
    volume: float
    mass: float
    inertia: np.ndarray
    density: float
    meta: dict = field(default_factory=dict)

    @property
    def n_spheres(self) -> int:
        return int(len(self.radii))

    @property
    def extent(self) -> np.ndarray:
        """(3,) bounding-box size [m] along the principal axes."""
        lo = (self.centers - self.radii[:, None]).min(axis=0)
        hi = (self.centers + self.radii[:, None]).max(axis=0)
        return hi - lo

    @property
    def bounding_radius(self) -> float:
        """Radius [m] of the sphere about the centre of mass that holds the whole clump."""
        return float(np.max(np.linalg.norm(self.centers, axis=1) + self.radii))

    @classmethod
    def from_spheres(cls, centers, radii, density: float = 2777.0, name: str = "clump",
                     meta: dict | None = None, overlap: bool = True,
                     cells_on_short_side: int = 40) -> "ClumpTemplate":
        """Build a template from spheres in any frame: moves them into the principal frame.

        The principal axes are ordered by ascending moment, so x is the long axis of an elongated
        pebble. Returns the template; ``meta['frame_rotation']`` and ``meta['frame_origin']`` give
        the input-frame pose (input = origin + R @ principal).
        """
        centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
        radii = np.asarray(radii, dtype=np.float64).reshape(-1)
        mp = mass_properties(centers, radii, density, cells_on_short_side, overlap=overlap)
        local = (centers - mp.com) @ mp.axes
        meta = dict(meta or {})
        meta.setdefault("frame_rotation", mp.axes.tolist())
        meta.setdefault("frame_origin", mp.com.tolist())
        return cls(name=name, centers=local, radii=radii.copy(), volume=mp.volume, mass=mp.mass,
                   inertia=mp.inertia.copy(), density=float(density), meta=meta)

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "name": self.name,
            "units": "SI (m, kg, kg m2)",
            "density": self.density,
            "volume": self.volume,
            "mass": self.mass,
            "inertia": [float(v) for v in self.inertia],
            "spheres": np.column_stack([self.centers, self.radii]).tolist(),
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "template") -> "ClumpTemplate":
        try:
            sph = np.asarray(d["spheres"], dtype=np.float64)
            if sph.ndim != 2 or sph.shape[1] != 4 or len(sph) == 0:
                raise ValueError("'spheres' must be a non-empty list of [x, y, z, r]")
            t = cls(name=str(d.get("name", "clump")), centers=sph[:, :3].copy(), radii=sph[:, 3].copy(),
                    volume=float(d["volume"]), mass=float(d["mass"]),
                    inertia=np.asarray(d["inertia"], dtype=np.float64).reshape(3),
                    density=float(d.get("density", 2777.0)), meta=dict(d.get("meta", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{source}: not a clump template ({exc}); expected keys spheres, volume, "
                             "mass, inertia as written by 'arrester shape import' or 'shape library'") from None
        if not (np.all(np.isfinite(sph)) and np.all(t.radii > 0) and t.mass > 0 and np.all(t.inertia > 0)):
            raise InputError(f"{source}: template has non-finite or non-positive values")
        return t

    def save_json(self, path) -> None:
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1))

    def save_csv(self, path) -> None:
        rows = "\n".join(f"{x:.9g},{y:.9g},{z:.9g},{r:.9g}" for x, y, z, r in
                         np.column_stack([self.centers, self.radii]))
        atomic_write_text(path, "x,y,z,r\n" + rows + "\n")


def atomic_write(path, data, mode: str = "w") -> None:
    """Write text (mode "w") or bytes ("wb") to path through a temporary file in the same folder
    and a rename, so a crash never leaves a half-written file. Permissions follow the umask."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str) -> None:
    """Write text to path atomically (see atomic_write)."""
    atomic_write(path, text, "w")


def load_template(path) -> ClumpTemplate:
    """Read a template JSON file."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: template file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read template JSON ({exc})") from None
    return ClumpTemplate.from_dict(d, source=str(path))


def default_library_dir() -> Path:
    """The bundled 50-template library in the repository's assets/ folder."""
    return Path(__file__).resolve().parents[1] / "assets" / "library"


def load_library(folder=None) -> list[ClumpTemplate]:
    """All templates (``*.json`` except ``library.json``/``report.json``) in a folder, sorted by name."""
    folder = Path(folder) if folder is not None else default_library_dir()
    if not folder.is_dir():
        raise InputError(f"template library {folder} not found; make one with "
                         "'arrester shape library --count 50 --seed 1 --out DIR'")
    files = sorted(p for p in folder.glob("*.json") if p.name not in ("library.json", "report.json"))
    if not files:
        raise InputError(f"template library {folder} holds no template JSON files")
    return [load_template(p) for p in files]
