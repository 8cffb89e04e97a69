"""Bad input: every case raises InputError naming the file and the problem; the CLI exits 2, writes nothing."""
import shutil
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from shapes.errors import InputError
from shapes.photo_io import image_size, read_photo
from shapes.pipeline import Scale, import_pebble
from workbench.cli import main as cli_main

PHOTOS = Path(__file__).resolve().parents[1] / "assets" / "photos"
SET = PHOTOS / "ellipsoid"


def _png_header(w, h):
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk


def _scene(tmp_path, name, ellipses, size=(640, 480)):
    img = np.full((size[1], size[0], 3), 225, np.uint8)
    for (cx, cy, ax, ay, ang) in ellipses:
        cv2.ellipse(img, (cx, cy), (ax, ay), ang, 0, 360, (70, 90, 120), -1, cv2.LINE_AA)
    img = np.clip(img + np.random.default_rng(0).normal(0, 3, img.shape), 0, 255).astype(np.uint8)
    p = tmp_path / name
    cv2.imwrite(str(p), img)
    return p


def _raises(match, fn, *a, **k):
    with pytest.raises(InputError) as ei:
        fn(*a, **k)
    assert match in str(ei.value), str(ei.value)
    return str(ei.value)


def test_not_an_image(tmp_path):
    p = tmp_path / "notes.png"
    p.write_text("hello, not a photo")
    msg = _raises("not a PNG, JPEG or TIFF", image_size, p)
    assert str(p) in msg
    _raises("photo file not found", image_size, tmp_path / "missing.png")


def test_damaged_png_body(tmp_path):
    p = tmp_path / "broken.png"
    p.write_bytes(_png_header(640, 480) + b"\x00" * 100)
    assert image_size(p)[:2] == (640, 480)
    msg = _raises("cannot decode", read_photo, p)
    assert str(p) in msg


def test_empty_and_huge_images_refused_from_header(tmp_path):
    p = tmp_path / "empty.png"
    p.write_bytes(_png_header(0, 480))
    _raises("empty image", image_size, p)
    p = tmp_path / "huge.png"
    p.write_bytes(_png_header(10000, 6000))  # 60 MP, no pixel data at all: never decoded
    msg = _raises("too large", read_photo, p)
    assert "60 megapixels" in msg and str(p) in msg
    # JPEG: SOI + SOF0 with 9000 x 7000
    j = tmp_path / "huge.jpg"
    j.write_bytes(b"\xff\xd8" + b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, 7000, 9000, 3) + b"\x00" * 9)
    assert "9000 x 7000" in _raises("too large", read_photo, j)
    # TIFF (little endian) with tags 256/257
    t = tmp_path / "huge.tif"
    ifd = struct.pack("<H", 2) + struct.pack("<HHII", 256, 4, 1, 8000) + struct.pack("<HHII", 257, 4, 1, 8000)
    t.write_bytes(b"II*\x00" + struct.pack("<I", 8) + ifd + b"\x00\x00\x00\x00")
    assert "8000 x 8000" in _raises("too large", read_photo, t)


def test_no_pebble(tmp_path):
    p = _scene(tmp_path, "blank.png", [])
    msg = _raises("no pebble found", import_pebble, p, p, p, mm_per_px=0.05)
    assert str(p) in msg


def test_several_pebbles(tmp_path):
    p = _scene(tmp_path, "two.png", [(180, 240, 120, 50, 10), (470, 240, 110, 45, -20)])
    _raises("several pebbles", import_pebble, p, p, p, mm_per_px=0.05)


def test_pebble_cut_by_border(tmp_path):
    p = _scene(tmp_path, "cut.png", [(60, 240, 150, 60, 0)])
    msg = _raises("cut by the image border", import_pebble, p, p, p, mm_per_px=0.05)
    assert str(p) in msg


def test_views_disagree(tmp_path):
    other = PHOTOS / "pebble_b" / "top.png"
    msg = _raises("disagree on the pebble length", import_pebble, SET / "main.png", SET / "left.png", other,
                  marker_mm=5.0)
    assert str(SET / "main.png") in msg and str(other) in msg


def test_missing_scale_and_missing_marker(tmp_path):
    _raises("missing scale", import_pebble, SET / "main.png", SET / "left.png", SET / "top.png")
    p = _scene(tmp_path, "nomarker.png", [(320, 240, 150, 60, 0)])
    msg = _raises("no square scale marker", import_pebble, p, p, p, marker_mm=5.0)
    assert str(p) in msg
    _raises("only one scale", Scale(mm_per_px=0.05, marker_mm=5.0).validate)
    _raises("three positive numbers", Scale(dims_mm=(10.0, -1.0, 3.0)).validate)


def test_jpeg_and_tiff_photos(tmp_path):
    paths = {}
    for v in ("main", "left", "top"):
        img = cv2.imread(str(SET / f"{v}.png"))
        ext = {"main": "jpg", "left": "tif", "top": "png"}[v]
        paths[v] = tmp_path / f"{v}.{ext}"
        cv2.imwrite(str(paths[v]), img, [cv2.IMWRITE_JPEG_QUALITY, 92] if ext == "jpg" else [])
    t, r = import_pebble(paths["main"], paths["left"], paths["top"], marker_mm=5.0)
    assert abs(r["photo_length_mm"] / 22.0 - 1) < 0.02 and abs(r["photo_height_mm"] / 7.0 - 1) < 0.02
    assert image_size(paths["main"])[2] == "JPEG" and image_size(paths["left"])[2] == "TIFF"


def test_cli_bad_input_exit_2_and_nothing_written(tmp_path, capsys):
    bad = tmp_path / "bad.png"
    bad.write_text("nope")
    out = tmp_path / "result"
    rc = cli_main(["shape", "import", "--main", str(bad), "--left", str(SET / "left.png"),
                   "--top", str(SET / "top.png"), "--marker-mm", "5", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and str(bad) in err and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]
    rc = cli_main(["shape", "import", "--main", str(SET / "main.png"), "--left", str(SET / "left.png"),
                   "--top", str(SET / "top.png"), "--out", str(out)])
    assert rc == 2 and "missing scale" in capsys.readouterr().err
    assert not out.exists()


def test_a_small_scale_marker_is_found_and_a_squarish_pebble_is_not_taken_for_one():
    """A marker of 27-33 px side wobbles by a pixel along its sides and fills its rectangle by less than
    0.93; its sharp corners let it pass (the fill rule alone lost 2 of 8 such photos each at 1.6 and
    2.0 mm). A pebble of nearly square outline with rounded corners (superellipse exponent 4) stays a
    pebble."""
    from shapes import synthetic
    from shapes.silhouette import segment

    mesh = synthetic.make_pebble(synthetic.PHOTO_SETS["pebble_a"]).mesh(5)
    for marker_mm in (1.6, 2.0):
        for seed in range(8):
            img = synthetic.render_photo(mesh, "main", np.random.default_rng(seed), 0.06, size=(640, 480),
                                         angle_deg=20.0 * seed, marker_mm=marker_mm)
            seg = segment(img, f"marker {marker_mm} mm, seed {seed}")
            assert seg.marker is not None, (marker_mm, seed)
            assert abs(seg.marker_side_px / (marker_mm / 0.06) - 1) < 0.03, (marker_mm, seed)
    boxy = synthetic.superellipsoid(8.0, 7.8, 3.0, 4.0).mesh(6)
    img = synthetic.render_photo(boxy, "top", np.random.default_rng(1), 0.05, size=(640, 480), angle_deg=10.0,
                                 marker_mm=3.0)
    seg = segment(img, "boxy pebble")
    assert seg.pebble.area > 8e4 and abs(seg.marker_side_px / 60.0 - 1) < 0.02
