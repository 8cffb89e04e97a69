"""Outputs of a compression test: force-displacement CSV, summary JSON, plot PNG, legacy VTK of spheres.

Called on the simulation thread (the Controller's export command), so the state is consistent.
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from shapes.template import atomic_write

PAPER_POINTS = Path(__file__).with_name("paper_points.json")


def paper_points() -> dict:
    """The paper's measured / calibrated force-displacement points (workbench/paper_points.json)."""
    return json.loads(PAPER_POINTS.read_text())


def _atomic_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, data, "wb")


def force_displacement_csv(record: dict, plate_velocity: float, layer_thickness: float,
                           porosity: float | None, name: str = "workbench") -> str:
    """Long-form CSV: test,plate_velocity_m_s,layer_thickness_m,displacement_mm,force_N,porosity
    and base_force_N (the box floor's load) where the record has it."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    d = np.asarray(record.get("displacement_mm", []), float)
    f = np.asarray(record.get("force_N", []), float)
    base = record.get("base_force_N")
    base = None if base is None or len(base) != len(d) else np.asarray(base, float)
    w.writerow(["test", "plate_velocity_m_s", "layer_thickness_m", "displacement_mm", "force_N", "porosity"]
               + (["base_force_N"] if base is not None else []))
    por = "" if porosity is None else f"{porosity:.5f}"
    for k, (x, y) in enumerate(zip(d, f)):
        w.writerow([name, f"{plate_velocity:.6g}", f"{layer_thickness:.6g}", f"{x:.6g}", f"{y:.6g}", por]
                   + ([f"{base[k]:.6g}"] if base is not None else []))
    return out.getvalue()


def plot_png(record: dict, path: Path, title: str = "") -> None:
    """Force against plate displacement with the paper's measured and calibrated points."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = paper_points()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    d = np.asarray(record.get("displacement_mm", []), float)
    f = np.asarray(record.get("force_N", []), float)
    ax.plot(d, f, color="#1f77b4", lw=1.6, label="this simulation")
    for p in pts["points"]:
        ax.plot([p["displacement_mm"]], [p["force_N"]], p.get("marker", "o"), ms=8,
                color=p.get("color", "black"), label=p["label"])
    ax.set_xlabel("plate displacement [mm]")
    ax.set_ylabel("plate force [N]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(title or "compression test: force against displacement", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    _atomic_bytes(path, buf.getvalue())


def vtk_spheres(sim) -> str:
    """Legacy ASCII VTK polydata of sphere centres with point data radius, rigid-body velocity and
    clump id (ParaView: Glyph filter, sphere glyphs scaled by radius)."""
    pos = sim.s_pos
    owner = sim.s_owner
    vel = sim.c_vel[owner] + np.cross(sim.c_angvel[owner], pos - sim.c_pos[owner])
    S = len(pos)
    lines = ["# vtk DataFile Version 3.0", f"arrester spheres t={sim.time:.6g} s step {sim.steps}", "ASCII",
             "DATASET POLYDATA", f"POINTS {S} double"]
    lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in pos]
    lines += [f"VERTICES {S} {2 * S}"] + [f"1 {k}" for k in range(S)]
    lines += [f"POINT_DATA {S}", "SCALARS radius double 1", "LOOKUP_TABLE default"]
    lines += [f"{r:.9g}" for r in sim.s_rad]
    lines += ["SCALARS clump_id int 1", "LOOKUP_TABLE default"] + [str(int(o)) for o in owner]
    lines += ["VECTORS velocity double"] + [f"{a:.9g} {b:.9g} {c:.9g}" for a, b, c in vel]
    return "\n".join(lines) + "\n"


def summary(test, frame=None) -> dict:
    """The test's summary plus the workbench's view of it (settings, counts)."""
    out = dict(test.summary()) if test is not None and hasattr(test, "summary") else {}
    if frame is not None:
        out.setdefault("settings", frame.settings)
        out["steps"] = frame.steps
        out["time_s"] = frame.time_s
        out["contacts"] = frame.n_contacts
    return out


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return o


def export_all(test, out_dir, frame=None) -> dict:
    """Write force_displacement.csv, summary.json, force_displacement.png and spheres.vtk to out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if test is None:
        raise ValueError("nothing to export: no bed yet")
    cfg = getattr(test, "cfg", None)
    settings = frame.settings if frame is not None else {}
    v = float(settings.get("plate_velocity", getattr(cfg, "plate_velocity", float("nan"))))
    h = float(settings.get("layer_thickness", getattr(cfg, "layer_thickness", float("nan"))))
    paths = {"csv": out / "force_displacement.csv", "summary": out / "summary.json",
             "png": out / "force_displacement.png"}
    _atomic_bytes(paths["csv"], force_displacement_csv(test.record, v, h, test.porosity).encode())
    _atomic_bytes(paths["summary"], json.dumps(_jsonable(summary(test, frame)), indent=1).encode())
    por = test.porosity
    plot_png(test.record, paths["png"], title=f"plate {v * 1e3:.2f} mm/s, layer {h * 1e3:.1f} mm"
             + (f", porosity {por:.3f}" if por is not None else ""))
    if test.sim is not None:
        paths["vtk"] = out / "spheres.vtk"
        _atomic_bytes(paths["vtk"], vtk_spheres(test.sim).encode())
    if cfg is not None and hasattr(cfg, "to_toml"):
        paths["config"] = out / "config.toml"
        _atomic_bytes(paths["config"], cfg.to_toml().encode())
    return {k: str(p) for k, p in paths.items()}
