"""Reading photos safely: header size check before decoding, then OpenCV, at a bounded working size."""
from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError

MAX_PIXELS = 50_000_000
"""Photos above this many pixels (from the file header) are refused before decoding."""
WORK_PIXELS = 3_500_000
"""Photos are decoded at 1/2, 1/4 or 1/8 size (cv2.IMREAD_REDUCED_*) to stay near this many pixels."""


def _png_size(head: bytes):
    if len(head) >= 24 and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        return w, h
    return None


def _jpeg_size(fh):
    fh.seek(2)
    while True:
        b = fh.read(1)
        while b and b != b"\xff":
            b = fh.read(1)
        while b == b"\xff":
            b = fh.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            continue
        seg = fh.read(2)
        if len(seg) < 2:
            return None
        (length,) = struct.unpack(">H", seg)
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            data = fh.read(5)
            if len(data) < 5:
                return None
            h, w = struct.unpack(">HH", data[1:5])
            return w, h
        fh.seek(length - 2, 1)


def _tiff_size(fh, head: bytes):
    endian = "<" if head[:2] == b"II" else ">"
    (magic,) = struct.unpack(endian + "H", head[2:4])
    if magic != 42:
        return None  # BigTIFF and others: let the decoder decide after the file-size check
    (ifd,) = struct.unpack(endian + "I", head[4:8])
    fh.seek(ifd)
    raw = fh.read(2)
    if len(raw) < 2:
        return None
    (n,) = struct.unpack(endian + "H", raw)
    w = h = None
    for _ in range(min(n, 4096)):
        e = fh.read(12)
        if len(e) < 12:
            break
        tag, typ = struct.unpack(endian + "HH", e[:4])
        val = struct.unpack(endian + ("H" if typ == 3 else "I"), e[8:10] if typ == 3 else e[8:12])[0]
        if tag == 256:
            w = val
        elif tag == 257:
            h = val
    return (w, h) if w is not None and h is not None else None


def image_size(path) -> tuple[int, int, str]:
    """(width, height, format) from the file header of a PNG, JPEG or TIFF, without decoding pixels.

    Raises InputError naming the file when it is missing, unreadable or not one of these formats.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(32)
            if head.startswith(b"\x89PNG\r\n\x1a\n"):
                fmt, size = "PNG", _png_size(head)
            elif head.startswith(b"\xff\xd8"):
                fmt, size = "JPEG", _jpeg_size(fh)
            elif head[:4] in (b"II*\x00", b"MM\x00*"):
                fmt, size = "TIFF", _tiff_size(fh, head)
            else:
                raise InputError(f"{path}: not a PNG, JPEG or TIFF image (unknown file header)")
    except FileNotFoundError:
        raise InputError(f"{path}: photo file not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected a photo file") from None
    except (OSError, struct.error) as exc:
        raise InputError(f"{path}: cannot read photo ({exc})") from None
    if size is None:
        raise InputError(f"{path}: damaged {fmt} header (no image size found)")
    w, h = size
    if w == 0 or h == 0:
        raise InputError(f"{path}: empty image ({w} x {h} pixels)")
    if w * h > MAX_PIXELS:
        raise InputError(f"{path}: image too large ({w} x {h} = {w * h / 1e6:.0f} megapixels; "
                         f"the limit is {MAX_PIXELS / 1e6:.0f}); downscale it first")
    return int(w), int(h), fmt


def read_photo(path) -> tuple[np.ndarray, float]:
    """Decode a photo as (H, W, 3) uint8 BGR at a reduced working size.

    Returns (image, reduction): the factor (1, or about 2, 4, 8) the pixel size grew by; multiply the
    original photo's mm_per_px by it.
    """
    w, h, fmt = image_size(path)
    reduction = 1
    while reduction < 8 and w * h / (reduction * reduction) > WORK_PIXELS:
        reduction *= 2
    flag = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8}[reduction]
    img = cv2.imread(str(path), flag)
    if img is None or img.size == 0:
        raise InputError(f"{path}: cannot decode the {fmt} image (damaged or unsupported variant)")
    if img.shape[0] < 16 or img.shape[1] < 16:
        raise InputError(f"{path}: image too small ({img.shape[1]} x {img.shape[0]} pixels)")
    return img, (1.0 if reduction == 1 else w / img.shape[1])
