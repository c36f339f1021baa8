#!/usr/bin/env python3
"""Writes the demo RGB-D frame in examples/frame/ (rgb.png, depth.png, camera.json).

A 640x480 scene for the demo repository's planted models: a red fruit disc under a green
pedicel, on a grey background; depth is a plane at 0.90 m with the fruit at 0.50 m and the
pedicel at 0.48 m (16-bit PNG, millimetres). Only numpy and the standard library.
"""
import json
import struct
import sys
import zlib
from pathlib import Path

import numpy as np


def png(path, array, bit_depth):
    h, w = array.shape[:2]
    color_type = 2 if array.ndim == 3 else 0
    if bit_depth == 16:
        raw = array.astype(">u2").tobytes()
        row = w * 2
    else:
        raw = array.astype(np.uint8).tobytes()
        row = w * (3 if color_type == 2 else 1)
    data = b"".join(b"\x00" + raw[y * row:(y + 1) * row] for y in range(h))

    def chunk(tag, payload):
        return struct.pack(">I", len(payload)) + tag + payload + struct.pack(">I", zlib.crc32(tag + payload))

    header = struct.pack(">IIBBBBB", w, h, bit_depth, color_type, 0, 0, 0)
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(data, 9)) + chunk(b"IEND", b""))


def main(out):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    w, h = 640, 480
    v, u = np.mgrid[0:h, 0:w]
    rgb = np.full((h, w, 3), 90, np.uint8)
    depth = np.full((h, w), 900, np.uint16)
    fruit = (u - 322) ** 2 + (v - 260) ** 2 < 58 ** 2
    rgb[fruit] = (200, 30, 25)
    depth[fruit] = 500
    pedicel = (np.abs(u - 322) < 4) & (v > 140) & (v < 205)
    rgb[pedicel] = (40, 160, 40)
    depth[pedicel] = 480
    png(out / "rgb.png", rgb, 8)
    png(out / "depth.png", depth, 16)
    (out / "camera.json").write_text(json.dumps({"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0, "depth_scale": 0.001}) + "\n")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "examples" / "frame")
