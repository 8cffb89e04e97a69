"""Array helpers of the scene and the import tab's upload checks (no server needed for most)."""
from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from shapes.errors import InputError
from workbench.controller import clump_contact_counts, force_chains
from workbench.import_panel import MAX_UPLOAD_BYTES, check_upload, parse_scale, save_upload
from workbench.view import CHAIN_THICKNESS, chain_groups, map_colours, velocity_arrows

PHOTOS = Path(__file__).resolve().parents[1] / "assets" / "photos" / "pebble_a"


def fake_contacts():
    """Three clumps; spheres 0-1 -> clump 0, 2-3 -> clump 1, 4 -> clump 2."""
    owner = np.array([0, 0, 1, 1, 2])
    i = np.array([0, 1, 2, 3])
    j = np.array([2, 3, 4, 4])
    f = np.array([[1.0, 0, 0], [2.0, 0, 0], [0, 3.0, 0], [0, 1.0, 0]])
    sim = SimpleNamespace(s_owner=owner, n_clumps=3, c_pos=np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]),
                          active_contacts=lambda: (i, j, f, f * 0),
                          active_wall_contacts=lambda: (np.array([4]), None, None, None))
    return sim


def test_force_chains_sum_sphere_contacts_per_clump_pair():
    sim = fake_contacts()
    a, b, mag = force_chains(sim)
    got = sorted(zip(a[:, 0].tolist(), b[:, 0].tolist(), mag.tolist()))
    assert got == [(0.0, 1.0, pytest.approx(3.0)), (1.0, 2.0, pytest.approx(4.0))]
    a, b, mag = force_chains(sim, max_chains=1)
    assert mag.tolist() == [pytest.approx(4.0)]
    assert clump_contact_counts(sim).tolist() == [2, 4, 3]


def test_chain_groups_threshold_and_thickness_bins():
    a = np.zeros((5, 3), np.float32)
    b = np.ones((5, 3), np.float32)
    force = np.array([1.0, 10.0, 30.0, 60.0, 100.0], np.float32)
    fmax, groups = chain_groups(a, b, force, threshold=0.2, max_segments=100)
    assert fmax == 100.0 and len(groups) == len(CHAIN_THICKNESS)
    counts = [len(p) for p, _ in groups]
    assert counts == [0, 1, 1, 1]  # 0.3 | 0.6 | 1.0 of the max; 1 and 10 N are under the threshold
    pts, col = groups[3]
    assert pts.shape == (1, 2, 3) and col.shape == (1, 2, 3) and col.dtype == np.uint8
    _, capped = chain_groups(a, b, force, threshold=0.0, max_segments=2)
    assert [len(p) for p, _ in capped] == [0, 0, 1, 1]  # the two strongest


def test_colours_and_arrows():
    c = map_colours(np.array([0.0, 0.5, 1.0, 2.0]), 0.0, 1.0, "viridis")
    assert c.shape == (4, 3) and (c[2] == c[3]).all() and not (c[0] == c[2]).all()
    pos = np.zeros((3, 3))
    vel = np.array([[1.0, 0, 0], [0, 0.5, 0], [0, 0, 0.001]])
    pts, sp = velocity_arrows(pos, vel, length=0.01)
    assert len(pts) == 2  # the slowest is under 2 % of the fastest
    assert np.linalg.norm(pts[0, 1] - pts[0, 0]) == pytest.approx(0.01)


def test_plot_data_keeps_paper_points_apart():
    from workbench.app import WorkbenchApp
    x, ys = WorkbenchApp._plot_data({"displacement_mm": [0.0, 1.0, 5.0], "force_N": [0.0, 100.0, 700.0]})
    assert np.all(np.diff(x) >= 0) and len(ys) == 4 and all(len(y) == len(x) for y in ys)
    k = int(np.flatnonzero(ys[1] == 587.4)[0])
    assert x[k] == 4.2 and np.isnan(ys[0][k])
    assert np.nansum(ys[0]) == pytest.approx(800.0)


def test_the_plot_says_when_the_papers_points_come_from_another_rig_than_the_scene():
    from dem.config import preset
    from workbench.app import default_config, rig_note
    quick = default_config(scene="quick")
    note = rig_note(quick.plate_size, quick.layer_thickness, quick.box_size)
    assert "plate 0.05 x 0.05 m, layer 40 mm" in note and "Compare trends, not magnitudes" in note
    paper = preset("paper")
    assert "the size of this scene" in rig_note(paper.plate_size, paper.layer_thickness, paper.box_size)


@pytest.mark.parametrize("scene", ["quick", "tiny"])
def test_embedded_beds_open_with_their_contacts(scene):
    """The page opens on a bed ready to press; its last step's contact forces are saved with it, so
    the contact count and the force chains show before the first step."""
    from dem.engine import Simulation
    from workbench.app import SCENES, default_config
    sim = Simulation.load(SCENES[scene][1])
    cfg = default_config(scene=scene)
    assert sim.extra["config"]["layer_thickness"] == cfg.layer_thickness
    assert sim.n_contacts > sim.n_clumps  # a settled bed: more contacts than pebbles
    i, j, f, _ = sim.active_contacts()
    assert len(i) > 0 and np.all(np.linalg.norm(f, axis=1) > 0)


def test_upload_checks(tmp_path):
    png = (PHOTOS / "main.png").read_bytes()
    assert check_upload("a.png", png) == ".png"
    with pytest.raises(InputError, match="not a PNG"):
        check_upload("evil.png", b"<html>" + b"0" * 100)
    with pytest.raises(InputError, match="over the 50 MB limit"):
        check_upload("big.png", b"\x89PNG\r\n\x1a\n" + b"0" * MAX_UPLOAD_BYTES)
    with pytest.raises(InputError, match="empty"):
        check_upload("e.png", b"")
    p = save_upload(tmp_path / "up", "main", "../../../../etc/passwd.png", png)
    assert p == tmp_path / "up" / "main.png" and p.read_bytes() == png
    assert list((tmp_path / "up").iterdir()) == [p]
    with pytest.raises(InputError):
        save_upload(tmp_path / "up", "../x", "a.png", png)


def test_scale_parsing():
    assert parse_scale("marker side [mm]", "5").marker_mm == 5.0
    assert parse_scale("caliper L,W,H [mm]", "24, 15.5, 8.5").dims_mm == (24.0, 15.5, 8.5)
    with pytest.raises(InputError):
        parse_scale("mm per pixel", "abc")
    with pytest.raises(InputError):
        parse_scale("mm per pixel", "-1")


def test_import_tab_fits_photos_and_adds_template(tmp_path):
    """The Import tab with real photos (assets/photos/pebble_a, 5 mm marker) and a bad photo."""
    import socket
    from workbench.app import WorkbenchApp
    from workbench.controller import Controller
    from dem.config import preset

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctl = Controller(preset("quick"), work_dir=tmp_path / "work")
    app = WorkbenchApp(ctl, port=port)
    ctl.start()
    try:
        panel = app.import_panel
        assert panel.receive("main", "x.txt", b"hello") is None
        assert panel.error_box.visible and "not a PNG" in panel.error_box.content
        for v in ("main", "left", "top"):
            assert panel.receive(v, f"{v}.png", (PHOTOS / f"{v}.png").read_bytes()) is not None
        assert not panel.fit_button.disabled
        panel.scale_kind.value = "marker side [mm]"
        panel.scale_value.value = "5"
        panel.n_main.value = 3
        res = panel.fit()
        assert res is not None, panel.error_box.content
        assert panel.figure.visible and "IoU" in panel.accuracy.content
        assert res.report["n_main"] == 3 and not panel.add_button.disabled
        panel.add_to_library()
        fr = ctl.wait_for(lambda f: f.library_version == 1, 10)
        assert fr.pending_bed.get("imported templates") == 1
        assert all(p.parent == tmp_path / "work" / "uploads" for p in panel.paths.values())
        # a scale typed in the wrong field (5 mm per pixel for the 5 mm marker): the clump fits, but a
        # pebble metres across is refused before it reaches the library, naming the scale
        panel.scale_kind.value = "mm per pixel"
        res = panel.fit()
        assert res is not None and res.template.bounding_radius > 0.5  # [m]
        panel.add_to_library()
        msg = panel.error_box.content
        assert panel.error_box.visible and "mm across" in msg and "Check the scale (mm per pixel = 5)" in msg
        assert "--set grid_spacing=" in msg and not panel.add_button.disabled
        time.sleep(0.5)
        assert ctl.latest().library_version == 1
        # a photo with no pebble in it: the error shows in the page
        blank = np.full((200, 200, 3), 255, np.uint8)
        import cv2
        ok, buf = cv2.imencode(".png", blank)
        panel.receive("main", "blank.png", buf.tobytes())
        assert panel.fit() is None and panel.error_box.visible
    finally:
        ctl.stop()
        app.server.stop()


def test_the_box_glass_cannot_hide_the_plate():
    """The box's translucent faces write depth: only its back faces (far walls, floor) are drawn, so
    no glass lies between the camera and the plate or the pebbles, from any side."""
    from workbench.view import SceneView

    calls = []

    class Scene:
        def add_box(self, name, **kw):
            calls.append((name, kw))
            return SimpleNamespace(visible=True, position=kw.get("position"), remove=lambda: None)

        def add_line_segments(self, name, *a, **kw):
            return SimpleNamespace(visible=True, remove=lambda: None)

    view = SceneView(Scene())
    frame = SimpleNamespace(box_size=(0.12, 0.10, 0.08), plate_center=np.array([0.06, 0.05, 0.043]),
                            plate_size=(0.05, 0.05), plate_thickness=0.01)
    view._update_box(frame)
    view._update_plate(frame)
    box = dict(calls)["/rig/box"]
    assert box["opacity"] < 1 and box["side"] == "back"
    plate = dict(calls)["/rig/plate"]
    # the plate's centre sits above the box's: drawn after it, a double-sided box would hide it
    assert plate["position"][2] > box["position"][2]


def test_scene_colours_are_sent_as_the_viewer_reads_them():
    """The viewer reads per-vertex colours as linear light and encodes them to sRGB, so the view sends
    linearised colours; and it makes each chain line with per-vertex colours from the start (a line
    made with one colour keeps a material without them, and its chains show white)."""
    from workbench.view import SceneView, for_display

    srgb = np.array([[0, 0, 0], [68, 1, 84], [255, 255, 255], [128, 128, 128]], np.uint8)
    lin = for_display(srgb)
    assert lin.dtype == np.uint8 and lin.tolist()[0] == [0, 0, 0] and lin.tolist()[2] == [255, 255, 255]
    assert lin.tolist()[1] == [15, 0, 23] and lin.tolist()[3] == [55, 55, 55]
    encoded = lin / 255.0
    back = np.where(encoded <= 0.0031308, 12.92 * encoded, 1.055 * encoded ** (1 / 2.4) - 0.055) * 255
    assert np.abs(back - srgb).max() <= 6  # uint8 in linear light is coarse in the darkest tones only

    made = []

    class Scene:
        def add_line_segments(self, name, points, colors, **kw):
            h = SimpleNamespace(name=name, colors=np.asarray(colors), points=points, thickness=kw["thickness"],
                                visible=kw.get("visible", True), first_colours=np.asarray(colors).shape)
            made.append(h)
            return h

    view = SceneView(Scene())
    a = np.zeros((3, 3), np.float32)
    b = np.ones((3, 3), np.float32)
    frame = SimpleNamespace(chain_a=a, chain_b=b, chain_force=np.array([30.0, 60.0, 100.0]))
    view._update_chains(frame)
    assert len(made) == 4
    for h in made:  # created with per-vertex colours, not one colour
        assert h.name.startswith("/force_chains/") and h.first_colours == (1, 2, 3)
    _, groups = chain_groups(a, b, frame.chain_force, 0.2, 100)
    shown = [h for h in made if h.visible]
    assert len(shown) == 3
    for h, (pts, col) in zip(made, groups):
        if len(pts):
            assert h.visible and np.array_equal(h.colors, for_display(col))
