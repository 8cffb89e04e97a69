"""Photo-to-clump import tab: three uploads, a scale, the fitted outlines, a 3-D preview, add to library.

After a fit each photo is shown with the traced outline drawn over it (and the marker's corners), beside
that view's figures from report.json's ``quality`` (segmentation method, contrast margin, shadow-like
shares, tilt, the outline's notch, bump and roughness against its fit), under the import's ``warnings``.

Uploads are checked for size and type (file signature) before anything decodes them and are written
only to fixed names inside the session's work folder (``<work_dir>/uploads``); the user's file name
is never used as a path.
"""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from shapes.errors import InputError

MAX_UPLOAD_BYTES = 50 * 1024 * 1024
VIEWS = ("main", "left", "top")
SIGNATURES = ((b"\x89PNG\r\n\x1a\n", ".png"), (b"\xff\xd8\xff", ".jpg"), (b"II*\x00", ".tif"), (b"MM\x00*", ".tif"))
SCALE_KINDS = ("mm per pixel", "marker side [mm]", "caliper L,W,H [mm]")


def check_upload(name: str, content: bytes) -> str:
    """The file suffix for an uploaded photo, after checking its size and signature; raises InputError."""
    if len(content) == 0:
        raise InputError(f"{name}: the upload is empty")
    if len(content) > MAX_UPLOAD_BYTES:
        raise InputError(f"{name}: {len(content) / 2**20:.1f} MB is over the {MAX_UPLOAD_BYTES // 2**20} MB limit")
    for sig, ext in SIGNATURES:
        if content.startswith(sig):
            return ext
    raise InputError(f"{name}: not a PNG, JPEG or TIFF photo (unknown file signature)")


def save_upload(folder: Path, view: str, name: str, content: bytes) -> Path:
    """Write a checked upload as <folder>/<view><ext> (any older photo of that view is removed)."""
    if view not in VIEWS:
        raise InputError(f"unknown view {view!r}")
    ext = check_upload(name, content)
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob(f"{view}.*"):
        old.unlink()
    path = folder / f"{view}{ext}"
    tmp = folder / f".{view}.part"
    tmp.write_bytes(content)
    tmp.replace(path)
    return path


def parse_scale(kind: str, text: str):
    """A shapes.pipeline.Scale from the scale dropdown and its text field; raises InputError."""
    from shapes.pipeline import Scale

    try:
        vals = [float(v) for v in text.replace(";", ",").split(",") if v.strip()]
    except ValueError:
        raise InputError(f"scale {text!r} is not a number") from None
    if kind == SCALE_KINDS[2]:
        if len(vals) != 3:
            raise InputError("caliper scale needs three numbers L,W,H in mm")
        return Scale(dims_mm=tuple(vals)).validate()
    if len(vals) != 1:
        raise InputError(f"{kind} needs one number")
    if kind == SCALE_KINDS[0]:
        return Scale(mm_per_px=vals[0]).validate()
    return Scale(marker_mm=vals[0]).validate()


def accuracy_markdown(report: dict) -> str:
    r = report
    iou = r["iou"]
    v3 = r.get("volume_vs_3view")
    return (f"**{r['name']}** · mode {r['mode']} · n_main {r['n_main']} · **{r['n_spheres']} spheres**  \n"
            f"L × W × H = {r['length_mm']:.2f} × {r['width_mm']:.2f} × {r['height_mm']:.2f} mm "
            f"(photos {r['photo_length_mm']:.2f} × {r['photo_width_mm']:.2f} × {r['photo_height_mm']:.2f})  \n"
            f"IoU main {iou['main']:.3f} · left {iou['left']:.3f} · top {iou['top']:.3f}  \n"
            f"volume {r['volume_mm3']:.0f} mm³ (three-view estimate {r['volume_3view_mm3']:.0f}"
            + (f", {v3 * 100:+.1f} %" if v3 is not None else "") + f") · mass {r['mass_g']:.2f} g")


OVERLAY_SIDE = 640
"""The photos with their outlines are shown at most this many pixels on their longer side."""
OUTLINE_RGB = (255, 60, 200)
MARKER_RGB = (40, 200, 255)


def outline_overlay(view, max_side: int = OVERLAY_SIDE) -> np.ndarray | None:
    """(h, w, 3) uint8 RGB: the view's photo reduced to at most max_side pixels, the traced outline
    drawn over it (magenta) and, with a marker, its four corners joined (cyan); None for a view
    without a photo (imported from outlines)."""
    import cv2

    img = getattr(view, "image", None)
    outline = getattr(view, "image_outline_px", None)
    if img is None or outline is None:
        return None
    h, w = img.shape[:2]
    f = min(1.0, max_side / max(h, w))
    small = cv2.resize(img, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA) \
        if f < 1 else img.copy()
    rgb = cv2.cvtColor(small, cv2.COLOR_BGR2RGB)
    thick = max(1, round(max(small.shape[:2]) / 320))

    def draw(pts, colour):
        q = np.round((np.asarray(pts, float) + 0.5) * f * 16 - 8).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(rgb, [q], True, colour, thick, cv2.LINE_AA, shift=4)

    draw(outline, OUTLINE_RGB)
    persp = getattr(view, "perspective", None)
    if persp is not None and getattr(persp, "corners", None) is not None:
        draw(persp.corners, MARKER_RGB)
    return rgb


def _fmt(value, spec: str, scale: float = 1.0, unit: str = "") -> str:
    return "–" if value is None else f"{value * scale:{spec}}{unit}"


def view_quality_markdown(view: str, q: dict, tilt_deg=None) -> str:
    """One view's figures of report.json's quality (quality["views"][view]) as markdown lines."""
    q = q or {}
    lines = [f"**{view}** · outline by {q.get('method', '–')} · contrast margin "
             f"{_fmt(q.get('contrast_margin'), '.1f')}"]
    lines.append(f"shadow-like: inside {_fmt(q.get('shadow_suspect_inside_share'), '.1f', 100, ' %')}, beside "
                 f"{_fmt(q.get('shadow_suspect_beside_share'), '.1f', 100, ' %')}"
                 + (f", left out {100 * q['shadow_left_out_share']:.1f} %" if "shadow_left_out_share" in q else ""))
    if "notch_mm" in q:
        lines.append(f"outline vs fit: notch {q['notch_mm']:.2f} mm ({100 * q['notch_share']:.1f} % of the "
                     f"height), bump {q['bump_mm']:.2f} mm ({100 * q['bump_share']:.1f} %), roughness RMS "
                     f"{q['roughness_rms_mm']:.3f} mm ({100 * q['roughness_share']:.2f} %)")
    persp = []
    if tilt_deg is not None:
        persp.append(f"tilt {tilt_deg:.1f}°")
    if q.get("perspective_error_bound") is not None:
        persp.append(f"scale at the pebble within {100 * q['perspective_error_bound']:.1f} %")
    if persp:
        lines.append("marker: " + ", ".join(persp))
    return "  \n".join(lines)


def warnings_markdown(warnings) -> str:
    """report.json's warnings as a markdown list, or a line saying there are none."""
    if not warnings:
        return "_checks: no warnings_"
    return f"**{len(warnings)} warning{'s' if len(warnings) > 1 else ''}:**\n\n" + "\n".join(
        f"- {w}" for w in warnings)


class ImportPanel:
    """The Import tab. Fitting runs on the callback thread, never on the simulation thread."""

    def __init__(self, server, controller, preview_offset=None):
        self.server = server
        self.controller = controller
        self.folder = Path(controller.work_dir) / "uploads"
        self.paths: dict = {}
        self.result = None
        self._lock = threading.Lock()
        self._count = 0
        gui = server.gui
        gui.add_markdown("Three photos of one pebble: **main** (length × height), **left** (width × height), "
                         "**top** (length × width). PNG, JPEG or TIFF, at most 50 MB each.")
        self.uploads = {}
        self.upload_notes = {}
        for v in VIEWS:
            self.uploads[v] = gui.add_upload_button(f"Upload {v} photo", icon=None,
                                                    mime_type="image/png,image/jpeg,image/tiff")
            self.upload_notes[v] = gui.add_markdown(f"_{v}: no photo yet_")
            self.uploads[v].on_upload(self._upload_handler(v))
        self.scale_kind = gui.add_dropdown("Scale from", SCALE_KINDS, initial_value=SCALE_KINDS[1])
        self.scale_value = gui.add_text("Scale value", "5.0", hint="mm per pixel, marker side in mm, or L,W,H in mm")
        self.n_main = gui.add_slider("Balls along the length (n_main)", 1, 20, 1, 5)
        self.mode = gui.add_dropdown("Ball filling", ("fitted", "paper"), initial_value="fitted")
        self.fit_button = gui.add_button("Fit clump", disabled=True)
        self.error_box = gui.add_markdown("", visible=False)
        self.figure = gui.add_image(np.full((8, 8, 3), 255, np.uint8), label="silhouettes and fitted curves",
                                    visible=False)
        self.accuracy = gui.add_markdown("")
        self.warnings_box = gui.add_markdown("", visible=False)
        self.view_images, self.view_notes = {}, {}
        self.checks_folder = gui.add_folder("Outlines and checks", visible=False)
        with self.checks_folder:
            for v in VIEWS:
                self.view_images[v] = gui.add_image(np.full((8, 8, 3), 255, np.uint8),
                                                    label=f"{v} photo, traced outline", visible=False)
                self.view_notes[v] = gui.add_markdown("")
        self.add_button = gui.add_button("Add to the bed's template library", disabled=True)
        self.fit_button.on_click(lambda _: self.fit())
        self.add_button.on_click(lambda _: self.add_to_library())
        self._preview = None
        box = controller.cfg.box_size
        self.preview_position = preview_offset or (float(box[0]) + 0.04, float(box[1]) / 2, 0.02)

    def _upload_handler(self, view: str):
        def handler(_event):
            f = self.uploads[view].value
            self.receive(view, f.name, f.content)
        return handler

    def receive(self, view: str, name: str, content: bytes) -> Path | None:
        """Check and store one photo; shows the problem in the page and returns None when bad."""
        try:
            path = save_upload(self.folder, view, name, content)
        except InputError as exc:
            self.paths.pop(view, None)
            self.upload_notes[view].content = f"_{view}: refused_"
            self._error(str(exc))
            self.fit_button.disabled = True
            return None
        self.paths[view] = path
        self.upload_notes[view].content = f"{view}: **{name}** ({len(content) / 1024:.0f} kB)"
        self._error(None)
        self.fit_button.disabled = not all(v in self.paths for v in VIEWS)
        return path

    def _error(self, text: str | None) -> None:
        self.error_box.content = f"**import error:** {text}" if text else ""
        self.error_box.visible = bool(text)

    def fit(self):
        """Import the three stored photos; returns the ImportResult or None (error shown)."""
        from shapes.outputs import clump_mesh, plot_import
        from shapes.pipeline import analyse_photos

        with self._lock:
            try:
                missing = [v for v in VIEWS if v not in self.paths]
                if missing:
                    raise InputError(f"upload the {', '.join(missing)} photo first")
                scale = parse_scale(self.scale_kind.value, self.scale_value.value)
                self._count += 1
                res = analyse_photos(self.paths["main"], self.paths["left"], self.paths["top"], scale,
                                     n_main=int(self.n_main.value), mode=self.mode.value,
                                     name=f"imported_{self._count:02d}")
                png = self.folder / "fit.png"
                plot_import(res, png)
            except (InputError, ValueError) as exc:
                self._error(str(exc))
                self._hide_checks()
                self.add_button.disabled = True
                return None
            except Exception as exc:  # a photo the pipeline cannot handle: say so, stay usable
                self._error(f"{type(exc).__name__}: {exc}")
                self._hide_checks()
                self.add_button.disabled = True
                return None
            import cv2
            img = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB)
            self.result = res
            with self.server.atomic():
                self._error(None)
                self.figure.image = img
                self.figure.visible = True
                self.accuracy.content = accuracy_markdown(res.report)
                self.show_checks(res)
                mesh = clump_mesh(res.template.centers, res.template.radii, subdivisions=2)
                if self._preview is not None:
                    self._preview.remove()
                self._preview = self.server.scene.add_mesh_simple(
                    "/import_preview", np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32),
                    color=(230, 170, 60), position=self.preview_position)
                self.add_button.disabled = False
            return res

    def show_checks(self, res) -> None:
        """The import's warnings and, per view, the photo with its outline beside its quality figures."""
        rep = res.report
        self.warnings_box.content = warnings_markdown(rep.get("warnings", []))
        self.warnings_box.visible = True
        views_q = rep.get("quality", {}).get("views", {})
        for v in VIEWS:
            overlay = outline_overlay(res.views.get(v))
            if overlay is not None:
                self.view_images[v].image = overlay
            self.view_images[v].visible = overlay is not None
            self.view_notes[v].content = view_quality_markdown(v, views_q.get(v), rep.get("tilt_deg", {}).get(v))
        self.checks_folder.visible = True

    def _hide_checks(self) -> None:
        """A failed fit: the last fit's outlines and warnings no longer belong to the photos."""
        self.warnings_box.visible = False
        self.checks_folder.visible = False

    def add_to_library(self) -> None:
        if self.result is None:
            self._error("fit a clump first")
            return
        from dem.procedure import too_wide_for_rainfall

        t = self.result.template
        spacing = float(self.controller.cfg.grid_spacing)
        across = too_wide_for_rainfall([t], spacing)
        if across is not None:
            # the rainfall would refuse it at the next Build bed: say so now, while the scale is at hand
            self._error(f"{t.name} is {across * 1e3:.1f} mm across, more than the rainfall grid's "
                        f"{spacing * 1e3:.1f} mm cells, so no bed can be built with it. Check the scale "
                        f"({self.scale_kind.value} = {self.scale_value.value}), or start the workbench with "
                        f"--set grid_spacing={across * 1.05:.3g} for pebbles this large")
            return
        self._error(None)
        self.controller.add_template(t)
        self.accuracy.content += "  \n_added to the bed's template library; press **Build bed** to use it_"
        self.add_button.disabled = True
