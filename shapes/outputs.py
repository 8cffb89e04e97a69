"""Writing an import's results: template JSON/CSV, curves and coefficients CSV, figure, GLB/STL, report.

Everything goes into a temporary folder next to the target, which is renamed into place at the end, so
a failed run leaves nothing half-written.
"""
from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from .template import ClumpTemplate, atomic_write_text


def round_floats(obj, digits: int = 7):
    """Copy of a JSON-like object with floats rounded to `digits` significant digits."""
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}") if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: round_floats(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [round_floats(v, digits) for v in obj]
    if isinstance(obj, np.ndarray):
        return round_floats(obj.tolist(), digits)
    if isinstance(obj, np.generic):
        return round_floats(obj.item(), digits)
    return obj


def write_json(path, obj, digits: int = 7, indent=None) -> None:
    atomic_write_text(path, json.dumps(round_floats(obj, digits), indent=indent) + "\n")


def write_template(template: ClumpTemplate, json_path, csv_path=None, digits: int = 7) -> None:
    """Template as compact JSON (floats to `digits` significant digits) and optionally CSV x,y,z,r [m]."""
    write_json(json_path, template.to_dict(), digits)
    if csv_path is not None:
        template.save_csv(csv_path)


@contextlib.contextmanager
def staged_dir(out):
    """Yield a temporary folder next to `out`; on success it replaces `out`, on error it is removed."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    tmp.chmod(0o755)
    for p in tmp.iterdir():
        p.chmod(0o644)
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{tmp.name}"
        out.rename(old)
    tmp.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def clump_mesh(centers: np.ndarray, radii: np.ndarray, subdivisions: int = 2):
    """Surface of a union of spheres as one trimesh: icospheres with faces hidden inside others removed.

    centers: (S, 3), radii: (S,) in any length unit. Not watertight at the seams (fine for viewing).
    """
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    verts, faces = [], []
    base = 0
    for i, (c, r) in enumerate(zip(centers, radii)):
        v = np.asarray(ico.vertices) * r + c
        d = np.linalg.norm(v[:, None, :] - centers[None, :, :], axis=2) < radii[None, :] * 0.999
        d[:, i] = False
        hidden = d.any(axis=1)
        f = np.asarray(ico.faces)
        f = f[~hidden[f].all(axis=1)]
        verts.append(v)
        faces.append(f + base)
        base += len(v)
    mesh = trimesh.Trimesh(vertices=np.vstack(verts), faces=np.vstack(faces), process=False)
    mesh.remove_unreferenced_vertices()
    return mesh


def _view_background(view, geom, mm_per_px: float, px_mm: float):
    """Photo warped into the centred view frame [mm] for display; returns (image RGB, extent)."""
    A = view.image_to_aligned() if view.image is not None else None
    if A is None:
        return None, None
    margin = 0.08 * float(geom.size.max())
    x0, x1 = -0.5 * geom.size[0] - margin, 0.5 * geom.size[0] + margin
    y0, y1 = -0.5 * geom.size[1] - margin, 0.5 * geom.size[1] + margin
    w, h = int(np.ceil((x1 - x0) / px_mm)), int(np.ceil((y1 - y0) / px_mm))
    # image (col, row) -> (rectified) aligned px (u, v) -> centred mm (X, Y) -> display (c, r)
    S = np.array([[mm_per_px, 0, -0.5 * geom.size[0]], [0, mm_per_px, -0.5 * geom.size[1]], [0, 0, 1]])
    D = np.array([[1 / px_mm, 0, -x0 / px_mm], [0, -1 / px_mm, y1 / px_mm], [0, 0, 1]])
    M = D @ S @ A
    img = cv2.warpPerspective(view.image, M, (w, h), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REPLICATE)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB), (x0, x1, y0, y1)


def plot_import(res, path) -> None:
    """Figure like the paper's Figs. 5-6: each photo with its outline, Eq. 1 fits and the clump's circles."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    from .filling import project_spheres

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    labels = {"main": ("x (length) [mm]", "z (height) [mm]"), "left": ("y (width) [mm]", "z (height) [mm]"),
              "top": ("x (length) [mm]", "y (width) [mm]")}
    for ax, k in zip(axes, ("main", "left", "top")):
        g, view = res.geoms[k], res.views[k]
        mmpp = res.report["mm_per_px"][k] * view.reduction
        bg, ext = _view_background(view, g, mmpp, float(g.size.max()) / 500)
        if bg is not None:
            ax.imshow(bg, extent=ext, origin="upper", alpha=0.85)
        o = np.vstack([g.outline, g.outline[:1]])
        ax.plot(o[:, 0], o[:, 1], color="#00c0ff", lw=1.0, label="outline")
        xs = np.linspace(g.x.min(), g.x.max(), 300)
        ax.plot(xs, g.fit_up(xs), color="red", lw=1.4, label="Eq. 1 fit (upper)")
        ax.plot(xs, g.fit_down(xs), color="orange", lw=1.4, label="Eq. 1 fit (lower)")
        circ = project_spheres(res.centres_mm, res.radii_mm, k)
        patches = [Circle((u, v), r) for u, v, r in circ]
        ax.add_collection(PatchCollection(patches, facecolor="none", edgecolor="lime", lw=0.6, alpha=0.8))
        ax.set_aspect("equal")
        ax.set_xlabel(labels[k][0])
        ax.set_ylabel(labels[k][1])
        ax.set_title(f"{k} view: IoU {res.report['iou'][k]:.3f}, fit rms "
                     f"{max(res.fits[k].rms_up, res.fits[k].rms_down):.3f} mm")
        if ext is not None:
            ax.set_xlim(ext[0], ext[1])
            ax.set_ylim(ext[2], ext[3])
    axes[0].legend(loc="lower left", fontsize=7)
    r = res.report
    fig.suptitle(f"{r['name']}: mode {r['mode']}, n_main {r['n_main']}, {r['n_spheres']} spheres, "
                 f"L x W x H = {r['length_mm']:.2f} x {r['width_mm']:.2f} x {r['height_mm']:.2f} mm, "
                 f"V = {r['volume_mm3']:.0f} mm3 (three-view estimate {r['volume_3view_mm3']:.0f})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curves_csv(res) -> str:
    """Long-form edge curves: view,x_mm,y_up_mm,y_down_mm,fit_up_mm,fit_down_mm (x from the left tip)."""
    lines = ["view,x_mm,y_up_mm,y_down_mm,fit_up_mm,fit_down_mm"]
    for k in ("main", "left", "top"):
        x, up, down = res.curves[k]
        fu, fd = res.fits[k].upper(x), res.fits[k].lower(x)
        lines += [f"{k},{a:.5f},{b:.5f},{c:.5f},{d:.5f},{e:.5f}" for a, b, c, d, e in zip(x, up, down, fu, fd)]
    return "\n".join(lines) + "\n"


def coefficients_csv(res) -> str:
    """Table 1: view,edge,p1..p8 (raw power form, x in mm from the left tip), rms and max residual [mm]."""
    lines = ["view,edge," + ",".join(f"p{i}" for i in range(1, 9)) + ",rms_mm,max_abs_mm"]
    for k in ("main", "left", "top"):
        f = res.fits[k]
        raw = f.raw_coefficients()
        for edge, rms, mx in (("upper", f.rms_up, f.max_up), ("lower", f.rms_down, f.max_down)):
            lines.append(f"{k},{edge}," + ",".join(f"{p:.9e}" for p in raw[edge]) + f",{rms:.5f},{mx:.5f}")
    return "\n".join(lines) + "\n"


def write_import(res, out) -> Path:
    """All outputs of one import into folder `out` (replaced atomically). Returns out."""
    out = Path(out)
    with staged_dir(out) as tmp:
        write_template(res.template, tmp / "template.json", tmp / "template.csv")
        atomic_write_text(tmp / "curves.csv", curves_csv(res))
        atomic_write_text(tmp / "coefficients.csv", coefficients_csv(res))
        plot_import(res, tmp / "figure.png")
        mesh = clump_mesh(res.template.centers * 1e3, res.template.radii * 1e3)
        mesh.export(tmp / "clump.glb")
        mesh.export(tmp / "clump.stl")
        rep = dict(res.report)
        rep["files"] = sorted(p.name for p in tmp.iterdir()) + ["report.json"]
        rep["mesh_units"] = "mm, principal frame"
        write_json(tmp / "report.json", rep, indent=1)
    return out


def plot_accuracy(rows: list, path, truth: dict | None = None) -> None:
    """Accuracy against sphere count (per-view IoU, volume and dimension errors) for each mode."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    series = []
    for r in rows:
        key = (r["mode"], str(r.get("budget", "paper")))
        if key not in series:
            series.append(key)
    for mode, budget in series:
        style = "--" if mode == "paper" else ("-" if budget == "paper" else ":")
        rr = [r for r in rows if r["mode"] == mode and str(r.get("budget", "paper")) == budget]
        label = mode if budget == "paper" else f"{mode} {budget}"
        n = [r["n_spheres"] for r in rr]
        for k, c in (("main", "C0"), ("left", "C1"), ("top", "C2")):
            a1.plot(n, [r[f"iou_{k}"] for r in rr], style, marker="o", color=c, label=f"{label} {k}")
        ref = "volume_error" if truth else "volume_vs_3view"
        a2.plot(n, [100 * r[ref] for r in rr], style, marker="s", color="k", label=f"{label} volume")
        if truth:
            for d, c in (("length", "C3"), ("width", "C4"), ("height", "C5")):
                a2.plot(n, [100 * r[f"{d}_error"] for r in rr], style, marker=".", color=c, label=f"{label} {d}")
        for r in rr:
            a1.annotate(f"n_main {r['n_main']}", (r["n_spheres"], r["iou_main"]), fontsize=6)
    a1.set_xscale("log")
    a2.set_xscale("log")
    a1.set_xlabel("number of spheres")
    a2.set_xlabel("number of spheres")
    a1.set_ylabel("IoU of projection vs photo outline")
    a2.set_ylabel("error [%]" + (" vs truth" if truth else " (volume vs three-view estimate)"))
    a2.axhline(0, color="grey", lw=0.5)
    a1.legend(fontsize=7)
    a2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
