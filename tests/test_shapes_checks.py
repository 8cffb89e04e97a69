"""An import's self-checks on the outline (notches and roughness against the 7th-order fit, report.json
quality and warnings) and the command line's refusals of photos that cannot be read."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from shapes.pipeline import NOTCH_WARNING, ROUGHNESS_WARNING, VIEWS, Scale, import_views, view_from_photo_array
from shapes.silhouette import segment
from workbench.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
SET = ROOT / "assets" / "photos" / "pebble_a"


def _photos():
    return {v: cv2.imread(str(SET / f"{v}.png")) for v in VIEWS}


def _import(photos):
    views = {v: view_from_photo_array(p, v, f"{v} photo") for v, p in photos.items()}
    return import_views(views, Scale(marker_mm=5.0)).report


def bite(img: np.ndarray, depth_share: float):
    """The photo with a disc of the background's colour bitten out of the middle of the pebble's upper
    long side, its centre on the outline and its radius depth_share of the pebble's height (its extent
    across the major axis): a notch of that depth. Returns (photo, depth [px])."""
    seg = segment(img)
    c = seg.pebble.contour
    centre = c.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((c - centre).T))
    major, minor = vecs[:, 1], vecs[:, 0]
    if minor[1] > 0:
        minor = -minor  # pointing up the photo
    along, across = (c - centre) @ major, (c - centre) @ minor
    height = across.max() - across.min()
    mid = np.abs(along) < 0.05 * (along.max() - along.min())
    p = c[mid][np.argmax(across[mid])]
    out = img.copy()
    h, w = img.shape[:2]
    border = np.concatenate([img[:10].reshape(-1, 3), img[-10:].reshape(-1, 3)])
    colour = tuple(float(v) for v in np.median(border, axis=0))
    r = depth_share * height
    cv2.circle(out, tuple(int(round(v * 16)) for v in p), int(round(r * 16)), colour, -1, cv2.LINE_AA, shift=4)
    return out, r


def test_a_notched_outline_is_measured_against_its_fit_and_warned():
    """A notch of 15 % of the main view's height bitten out of its upper side: quality holds its depth
    (the 7th-order fit follows a notch a little, so the distance is less than the bite: at least half of
    it, never more than the bite plus a pixel) and a warning names the main photo. The same photos
    without the notch stay under both limits (measured 1.4 % and 0.6 % on this view)."""
    photos = _photos()
    clean = _import(photos)
    q = clean["quality"]["views"]["main"]
    assert q["notch_share"] < NOTCH_WARNING and q["roughness_share"] < ROUGHNESS_WARNING
    assert not any("notch" in w for w in clean["warnings"])
    photos["main"], depth_px = bite(photos["main"], 0.15)
    r = _import(photos)
    q = r["quality"]["views"]["main"]
    depth_mm = depth_px * r["mm_per_px"]["main"]
    assert 0.5 * depth_mm <= q["notch_mm"] <= depth_mm + r["mm_per_px"]["main"], (q["notch_mm"], depth_mm)
    assert q["notch_share"] > NOTCH_WARNING
    # where: the middle of the length, as bitten
    assert abs(q["notch_x_mm"] / r["view_sizes_mm"]["main"][0] - 0.5) < 0.1
    warned = [w for w in r["warnings"] if w.startswith("main photo: the outline has a notch")]
    assert len(warned) == 1 and f"{q['notch_mm']:.2f} mm deep" in warned[0]
    assert all(r["quality"]["views"][v]["notch_share"] < NOTCH_WARNING for v in ("left", "top"))


def _cli(tmp_path, capsys, main, left, top, *scale):
    out = tmp_path / "out"
    rc = cli_main(["shape", "import", "--main", str(main), "--left", str(left), "--top", str(top),
                   *scale, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("error: ") and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
    return err


def _write(tmp_path, name, img) -> Path:
    p = tmp_path / name
    cv2.imwrite(str(p), img)
    return p


@pytest.mark.parametrize("case", ["no marker", "pebble at the border", "all grey"])
def test_the_cli_refuses_an_unreadable_photo_naming_the_cause_and_what_to_change(tmp_path, capsys, case):
    """Exit code 2, one line naming the photo and the cause and saying what to change when taking it,
    no traceback, no output folder."""
    main = cv2.imread(str(SET / "main.png"))
    if case == "no marker":
        seg = segment(main)
        x, y, w, h = cv2.boundingRect(np.round(seg.marker.contour).astype(np.int32).reshape(-1, 1, 2))
        colour = tuple(float(v) for v in np.median(main[:10].reshape(-1, 3), axis=0))
        cv2.rectangle(main, (x - 6, y - 6), (x + w + 6, y + h + 6), colour, -1)
        want = ("no square scale marker found", "--marker-mm needs a square of known side in every photo")
    elif case == "pebble at the border":
        seg = segment(main)
        x0 = int(seg.pebble.contour[:, 0].min())
        main = main[:, x0 + 20:]  # the photo cut through the pebble
        want = ("the pebble is cut by the image border", "leave background all around it")
    else:
        main = np.full_like(main, 128)
        want = ("no pebble found", "nearly uniform", "photograph the pebble on a plain contrasting background")
    bad = _write(tmp_path, "bad_main.png", main)
    err = _cli(tmp_path, capsys, bad, SET / "left.png", SET / "top.png", "--marker-mm", "5")
    assert str(bad) in err, err
    for part in want:
        assert part in err, (part, err)


def test_the_arrester_command_exits_2_on_a_photo_without_pebble(tmp_path):
    """The real entry point (a fresh interpreter): the exit status and stderr a shell sees."""
    bad = _write(tmp_path, "grey.png", np.full((300, 400, 3), 128, np.uint8))
    p = subprocess.run([sys.executable, "-m", "workbench.cli", "shape", "import", "--main", str(bad),
                        "--left", str(SET / "left.png"), "--top", str(SET / "top.png"), "--marker-mm", "5",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith(f"error: {bad}: no pebble found") and "Traceback" not in p.stderr
    assert p.stdout == "" and not (tmp_path / "out").exists()


def test_report_json_holds_the_outline_figures(tmp_path, capsys):
    """The command's report.json: per view the outline's notch, bump and roughness against its fit."""
    out = tmp_path / "out"
    assert cli_main(["shape", "import", "--main", str(SET / "main.png"), "--left", str(SET / "left.png"),
                     "--top", str(SET / "top.png"), "--marker-mm", "5", "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    for v in VIEWS:
        q = rep["quality"]["views"][v]
        for k in ("notch_mm", "notch_share", "notch_x_mm", "bump_mm", "bump_share", "roughness_rms_mm",
                  "roughness_share"):
            assert np.isfinite(q[k]) and q[k] >= 0, (v, k, q[k])
        assert q["roughness_rms_mm"] <= max(q["notch_mm"], q["bump_mm"])  # an RMS is below the largest


PHONE = ROOT / "assets" / "photos" / "phone_granite_shadow"
DIMS_TARGET, VOLUME_TARGET, IOU_TARGET = 0.05, 0.10, 0.90
"""The issue's targets: L, W, H within 5 %, volume within 10 %, IoU >= 0.9 in every view."""


def test_the_bundled_phone_style_set_imports_within_the_targets(tmp_path, capsys):
    """assets/photos/phone_granite_shadow (made by assets/make_test_photos.py from the photo family, seed
    7: speckled granite on concrete beside a hard shadow, camera tilted 5-6 deg, JPEG): imported from its
    JPEG files by the command, each view read by its texture and rectified, the tilt found within 0.5 deg
    (the marker's corners fix it to a few tenths at this size), sizes and volume within the targets."""
    out = tmp_path / "out"
    assert cli_main(["shape", "import", "--main", str(PHONE / "main.jpg"), "--left", str(PHONE / "left.jpg"),
                     "--top", str(PHONE / "top.jpg"), "--marker-mm", "20", "--out", str(out)]) == 0
    truth = json.loads((PHONE / "truth.json").read_text())
    r = json.loads((out / "report.json").read_text())
    for d in ("length", "width", "height"):
        assert abs(r[f"{d}_mm"] / truth[f"{d}_mm"] - 1) < DIMS_TARGET, (d, r[f"{d}_mm"], truth[f"{d}_mm"])
    assert abs(r["volume_mm3"] / truth["volume_mm3"] - 1) < VOLUME_TARGET
    assert min(r["iou"].values()) >= IOU_TARGET
    for v in VIEWS:
        assert r["quality"]["views"][v]["method"] == "texture" and r["rectified"][v]
        assert abs(r["tilt_deg"][v] - truth["views"][v]["tilt_deg"]) < 0.5, (v, r["tilt_deg"][v])
    assert sum(p.stat().st_size for p in PHONE.iterdir()) < 1_000_000  # the assets stay small
