"""The 3-D scene of a Frame: box, plate, clumps (one batched mesh per template), force chains, velocities.

Array helpers (colours, chain binning, arrows) are plain functions; SceneView keeps the viser handles
and sends only what a new frame changed. Callers wrap update() in ``server.atomic()``.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

COLOUR_MODES = ("clump", "speed", "height")
CHAIN_BINS = (0.25, 0.5, 0.75)
"""Force chains are drawn in four groups of |F| / max |F|, each thicker than the last."""
CHAIN_THICKNESS = (0.25, 0.45, 0.7, 1.0)
"""Line thickness of each group, in units of the mean sphere radius."""


def colormap_lut(name: str, n: int = 256) -> np.ndarray:
    """(n, 3) uint8 samples of a matplotlib colormap."""
    import matplotlib

    cmap = matplotlib.colormaps[name]
    return (np.asarray(cmap(np.linspace(0.0, 1.0, n)))[:, :3] * 255).round().astype(np.uint8)


_LUTS: dict = {}


def lut(name: str) -> np.ndarray:
    if name not in _LUTS:
        _LUTS[name] = colormap_lut(name)
    return _LUTS[name]


def map_colours(values: np.ndarray, lo: float, hi: float, cmap: str) -> np.ndarray:
    """(N,) values -> (N, 3) uint8 on a colormap spanning [lo, hi]."""
    table = lut(cmap)
    span = hi - lo if hi > lo else 1.0
    k = np.clip((np.asarray(values, np.float64) - lo) / span, 0.0, 1.0) * (len(table) - 1)
    return table[k.astype(np.int64)]


def for_display(colours: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 sRGB colours -> the uint8 values to send as per-instance or per-vertex colours.
    The viewer takes those as linear light (then tone-maps and encodes them to sRGB), which lifts
    every colour: viridis' dark purple (68, 1, 84) shows as (149, 0, 166) on an unlit line. Linearised
    first, it shows as (48, 0, 74), and the scene's colours follow the legend's colour bar."""
    return _SRGB_TO_LINEAR[np.asarray(colours, np.uint8)]


def _srgb_to_linear_table() -> np.ndarray:
    c = np.arange(256) / 255.0
    return np.round(np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4) * 255.0).astype(np.uint8)


_SRGB_TO_LINEAR = _srgb_to_linear_table()


def clump_palette(n: int) -> np.ndarray:
    """(n, 3) uint8 distinct muted colours, one per clump id (golden-ratio hues)."""
    import colorsys

    h = (np.arange(n) * 0.618033988749895) % 1.0
    s = 0.35 + 0.25 * ((np.arange(n) * 7) % 3) / 2
    v = 0.72 + 0.2 * ((np.arange(n) * 5) % 4) / 3
    return (np.array([colorsys.hsv_to_rgb(a, b, c) for a, b, c in zip(h, s, v)]).reshape(n, 3) * 255).astype(np.uint8)


@dataclass(frozen=True)
class Legend:
    """A colour scale: title, unit, range and colormap name (None for categorical colours)."""

    title: str
    unit: str = ""
    lo: float = 0.0
    hi: float = 1.0
    cmap: str | None = None

    def html(self) -> str:
        if self.cmap is None:
            return f"<div style='font-size:0.8em'><b>{self.title}</b></div>"
        stops = ", ".join(f"rgb({r},{g},{b})" for r, g, b in lut(self.cmap)[::32].tolist() + [lut(self.cmap)[-1].tolist()])
        return (f"<div style='font-size:0.8em'><b>{self.title}</b> [{self.unit}]"
                f"<div style='height:12px;border-radius:3px;margin:3px 0;background:linear-gradient(to right, {stops})'></div>"
                f"<div style='display:flex;justify-content:space-between'><span>{self.lo:.3g}</span>"
                f"<span>{0.5 * (self.lo + self.hi):.3g}</span><span>{self.hi:.3g}</span></div></div>")


def clump_colours(frame, mode: str, palette: np.ndarray | None = None):
    """(N, 3) uint8 colours of the frame's clumps and their Legend."""
    n = frame.n_clumps
    if mode == "clump":
        pal = palette if palette is not None and len(palette) >= n else clump_palette(max(n, 1))
        return pal[:n], Legend("coloured by clump id (each clump its own colour)")
    if mode == "speed":
        sp = np.linalg.norm(frame.clump_vel, axis=1) * 1e3
        hi = float(np.percentile(sp, 99)) if n else 1.0
        hi = hi if hi > 0 else 1.0
        return map_colours(sp, 0.0, hi, "viridis"), Legend("clump speed", "mm/s", 0.0, hi, "viridis")
    if mode == "height":
        z = frame.clump_pos[:, 2] * 1e3 if n else np.zeros(0)
        lo, hi = (float(z.min()), float(z.max())) if n else (0.0, 1.0)
        return map_colours(z, lo, hi, "cividis"), Legend("clump height z", "mm", lo, hi, "cividis")
    raise ValueError(f"unknown colour mode {mode!r}; choose one of {', '.join(COLOUR_MODES)}")


def chain_groups(a, b, force, threshold: float, max_segments: int):
    """Force chains at or above threshold x max |F| split into len(CHAIN_THICKNESS) groups.

    Returns (fmax, [(points (M, 2, 3) float32, colours (M, 2, 3) uint8) per group]); beyond
    max_segments only the strongest are kept.
    """
    if len(force) == 0:
        return 0.0, [(np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)) for _ in CHAIN_THICKNESS]
    fmax = float(force.max())
    fmax = fmax if fmax > 0 else 1.0
    keep = np.flatnonzero(force >= threshold * fmax)
    if len(keep) > max_segments:
        keep = keep[np.argpartition(-force[keep], max_segments)[:max_segments]]
    rel = force[keep] / fmax
    group = np.searchsorted(np.asarray(CHAIN_BINS), rel, side="right")
    col = map_colours(rel, 0.0, 1.0, "inferno")
    out = []
    for g in range(len(CHAIN_THICKNESS)):
        sel = keep[group == g]
        pts = np.stack([a[sel], b[sel]], axis=1).astype(np.float32)
        c = col[group == g]
        out.append((pts, np.repeat(c[:, None, :], 2, axis=1)))
    return fmax, out


def velocity_arrows(pos, vel, length: float, min_fraction: float = 0.02, max_arrows: int = 20000):
    """Arrows (M, 2, 3) from clump centres along their velocity, the fastest `length` [m] long, and
    their speeds (M,) [m/s]; clumps slower than min_fraction of the fastest are left out."""
    sp = np.linalg.norm(vel, axis=1)
    if len(sp) == 0 or sp.max() <= 0:
        return np.zeros((0, 2, 3), np.float32), np.zeros(0)
    vmax = float(sp.max())
    sel = np.flatnonzero(sp >= min_fraction * vmax)
    if len(sel) > max_arrows:
        sel = sel[np.argsort(-sp[sel])[:max_arrows]]
    start = pos[sel]
    end = start + vel[sel] * (length / vmax)
    return np.stack([start, end], axis=1).astype(np.float32), sp[sel]


def template_mesh(template, subdivisions: int = 1):
    """(vertices (V, 3) float32 [m], faces (F, 3) uint32) of a clump template's surface."""
    from shapes.outputs import clump_mesh

    m = clump_mesh(np.asarray(template.centers), np.asarray(template.radii), subdivisions=subdivisions)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)


def box_edges(size) -> np.ndarray:
    """(12, 2, 3) edges of the box [0, Lx] x [0, Ly] x [0, Lz]."""
    lx, ly, lz = size
    c = np.array([[x, y, z] for x in (0, lx) for y in (0, ly) for z in (0, lz)], np.float32)
    pairs = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]
    return np.stack([c[[p for p, _ in pairs]], c[[q for _, q in pairs]]], axis=1)


@dataclass
class ViewOptions:
    colour_by: str = "clump"
    show_clumps: bool = True
    show_box: bool = True
    show_chains: bool = True
    chain_threshold: float = 0.2
    show_arrows: bool = False
    arrow_length_mm: float = 15.0


class SceneView:
    """viser scene nodes for frames. update() may be called from any thread; it takes a lock."""

    def __init__(self, scene, mesh_detail: int = 1, max_chain_segments: int = 40000, max_arrows: int = 20000,
                 on_clump_click=None, move_tolerance: float = 2e-5, turn_tolerance: float = 2e-4):
        """move_tolerance [m], turn_tolerance (quaternion components): a template's instances are
        re-sent only when one of its clumps moved or turned more than this since the last send."""
        self.scene = scene
        self.mesh_detail = mesh_detail
        self.max_chain_segments = max_chain_segments
        self.max_arrows = max_arrows
        self.on_clump_click = on_clump_click
        self.options = ViewOptions()
        self.legend = Legend("")
        self.frame = None
        self._lock = threading.RLock()
        self._template_key = None
        self._meshes: list = []
        self._groups: list = []
        self._sent: dict = {}
        self._visible: dict = {}
        self._sent_mode = None
        self.move_tolerance = move_tolerance
        self.turn_tolerance = turn_tolerance
        self._mesh_cache: dict = {}
        self._box_size = None
        self._box = self._edges = self._plate = None
        self._chains: list = []
        self._arrows = None
        self._palette = np.zeros((0, 3), np.uint8)
        self._radius = 0.003
        self.chain_fmax = 0.0
        self.n_chains_shown = 0

    # ----- public --------------------------------------------------------------------------------
    def update(self, frame=None) -> None:
        """Show frame (or redraw the last one with the current options)."""
        with self._lock:
            if frame is None:
                frame = self.frame
            if frame is None:
                return
            self._update_box(frame)
            self._update_plate(frame)
            self._update_clumps(frame)
            self._update_chains(frame)
            self._update_arrows(frame)
            self.frame = frame

    def clump_id(self, template_index: int, instance_index: int) -> int | None:
        """Clump id of instance instance_index of template template_index in the frame on show."""
        with self._lock:
            if template_index >= len(self._groups):
                return None
            g = self._groups[template_index]
            return int(g[instance_index]) if 0 <= instance_index < len(g) else None

    # ----- parts -----------------------------------------------------------------------------
    def _update_box(self, frame) -> None:
        size = tuple(float(v) for v in frame.box_size)
        if size != self._box_size:
            for h in (self._box, self._edges):
                if h is not None:
                    h.remove()
            # back faces only: the far walls and the floor, behind everything inside. A translucent
            # face writes depth, so the near walls and the top drawn first would hide the plate
            self._box = self.scene.add_box("/rig/box", color=(150, 180, 210), dimensions=size, opacity=0.12,
                                           side="back", cast_shadow=False, receive_shadow=False,
                                           position=(size[0] / 2, size[1] / 2, size[2] / 2))
            self._edges = self.scene.add_line_segments("/rig/box_edges", box_edges(size), (90, 110, 140),
                                                       thickness=1.5, thickness_units="screen")
            self._box_size = size
        vis = bool(self.options.show_box)
        self._box.visible = vis
        self._edges.visible = vis

    def _update_plate(self, frame) -> None:
        if frame.plate_center is None:
            if self._plate is not None:
                self._plate.visible = False
            return
        t = float(frame.plate_thickness)
        pos = (float(frame.plate_center[0]), float(frame.plate_center[1]), float(frame.plate_center[2]) + t / 2)
        if self._plate is None:
            self._plate = self.scene.add_box("/rig/plate", color=(200, 80, 60),
                                             dimensions=(frame.plate_size[0], frame.plate_size[1], t),
                                             opacity=0.45, position=pos)
        self._plate.position = pos
        self._plate.visible = True

    def _update_clumps(self, frame) -> None:
        key = tuple((t.name, t.n_spheres, float(t.mass)) for t in frame.templates)
        if key != self._template_key:
            for h in self._meshes:
                h.remove()
            self._meshes = []
            r = [float(np.mean(t.radii)) for t in frame.templates]
            self._radius = float(np.mean(r)) if r else 0.003
            for k, t in enumerate(frame.templates):
                mk = (key[k], self.mesh_detail)
                if mk not in self._mesh_cache:
                    self._mesh_cache[mk] = template_mesh(t, self.mesh_detail)
                v, f = self._mesh_cache[mk]
                h = self.scene.add_batched_meshes_simple(
                    f"/clumps/t{k:03d}", v, f, batched_wxyzs=np.array([[1.0, 0, 0, 0]], np.float32),
                    batched_positions=np.zeros((1, 3), np.float32), lod="off", visible=False,
                    cast_shadow=False, receive_shadow=False)
                h.on_click(self._click_handler(k))
                self._meshes.append(h)
            self._template_key = key
            self._groups = [np.zeros(0, np.int64)] * len(self._meshes)
            self._sent = {}
            self._visible = {}
        if len(self._palette) < frame.n_clumps:
            self._palette = clump_palette(max(frame.n_clumps, 64))
        colours, self.legend = clump_colours(frame, self.options.colour_by, self._palette)
        order = np.argsort(frame.clump_template, kind="stable")
        counts = np.bincount(frame.clump_template, minlength=len(self._meshes)) if frame.n_clumps else \
            np.zeros(len(self._meshes), np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)])
        groups = []
        recolour = self.options.colour_by != "clump" or self._sent_mode != self.options.colour_by
        for k, h in enumerate(self._meshes):
            idx = order[starts[k]:starts[k + 1]]
            groups.append(idx)
            if len(idx) == 0 or not self.options.show_clumps:
                self._show(h, False)
                continue
            pos, quat = frame.clump_pos[idx], frame.clump_quat[idx]
            last = self._sent.get(k)
            same = last is not None and len(last[0]) == len(idx) and np.array_equal(last[0], idx)
            if not (same and np.abs(pos - last[1]).max() < self.move_tolerance
                    and np.abs(quat - last[2]).max() < self.turn_tolerance):
                h.batched_positions = pos
                h.batched_wxyzs = quat
                self._sent[k] = (idx, pos, quat)
            if recolour or not same:
                h.batched_colors = for_display(colours[idx])
            self._show(h, True)
        self._sent_mode = self.options.colour_by
        self._groups = groups

    def _show(self, handle, visible: bool) -> None:
        """Assign visibility only when it changes (every assignment costs a props cast in viser)."""
        if self._visible.get(id(handle)) != visible:
            handle.visible = visible
            self._visible[id(handle)] = visible

    def _click_handler(self, template_index: int):
        def handler(event):
            if self.on_clump_click is None or event.instance_index is None:
                return
            cid = self.clump_id(template_index, int(event.instance_index))
            if cid is not None:
                self.on_clump_click(cid)
        return handler

    def _update_chains(self, frame) -> None:
        if not self._chains:
            for g, w in enumerate(CHAIN_THICKNESS):
                # per-vertex colours from the start: the viewer compiles a line's material once, and
                # one made with a single colour stays white when per-vertex colours come later
                self._chains.append(self.scene.add_line_segments(
                    f"/force_chains/g{g}", np.zeros((1, 2, 3), np.float32), np.zeros((1, 2, 3), np.uint8),
                    thickness=w * 0.6 * self._radius, visible=False))
        fmax, groups = chain_groups(frame.chain_a, frame.chain_b, frame.chain_force,
                                    self.options.chain_threshold, self.max_chain_segments)
        self.chain_fmax = fmax
        self.n_chains_shown = int(sum(len(p) for p, _ in groups))
        for h, (pts, col), w in zip(self._chains, groups, CHAIN_THICKNESS):
            if len(pts) == 0 or not self.options.show_chains:
                self._show(h, False)
                continue
            h.points = pts
            h.colors = for_display(col)
            h.thickness = w * 0.6 * self._radius
            self._show(h, True)

    def _update_arrows(self, frame) -> None:
        if not self.options.show_arrows:
            if self._arrows is not None:
                self._arrows.visible = False
            return
        pts, sp = velocity_arrows(frame.clump_pos, frame.clump_vel, self.options.arrow_length_mm * 1e-3,
                                  max_arrows=self.max_arrows)
        if len(pts) == 0:
            if self._arrows is not None:
                self._arrows.visible = False
            return
        hi = float(sp.max())
        col = map_colours(sp, 0.0, hi, "viridis")
        r = self._radius
        if self._arrows is None:
            self._arrows = self.scene.add_arrows("/velocity", pts, for_display(col), shaft_radius=0.12 * r,
                                                 head_radius=0.3 * r, head_length=0.7 * r)
        else:
            self._arrows.points = pts
            self._arrows.colors = for_display(col)
        self._arrows.visible = True
