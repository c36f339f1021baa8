#!/usr/bin/env python3
"""Writes the apple demo RGB-D frame in examples/apple/ (rgb.png, depth.png, camera.json).

A 640x480 scene for the demo repository's planted apple models (models/planted/
apple-yolov8.onnx, apple-branch-semantic.onnx): an apple, a sphere of radius 40 mm centred
at (0, 0.02, 0.5) m, ray-cast exactly; a branch (a vertical bar 20 px wide at u = 400-420,
0.55 m) and a leaf patch (u 150-250, v 330-460, 0.45 m); a wall at 0.90 m. Flat colours of
the planted segmenter's classes. Depth is a 16-bit PNG in millimetres. Only numpy and the
standard library (the PNG writer is the one of make_demo_frame.py).
"""
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_demo_frame import png  # noqa: E402

FX = FY = 600.0
CX, CY = 320.0, 240.0
CENTRE = np.array([0.0, 0.02, 0.5])
RADIUS = 0.04


def main(out):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    w, h = 640, 480
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:] = (90, 90, 90)
    depth = np.full((h, w), 0.90)
    branch = (u >= 400) & (u < 420)
    depth[branch], rgb[branch] = 0.55, (120, 70, 30)
    leaf = (u >= 150) & (u < 250) & (v >= 330) & (v < 460)
    depth[leaf], rgb[leaf] = 0.45, (40, 160, 40)
    # Ray-sphere: point = t·(x', y', 1), near root of |t·r − c|² = R².
    r = np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u)], axis=-1)
    a = (r * r).sum(-1)
    b = (r * CENTRE).sum(-1)
    disc = b * b - a * (CENTRE @ CENTRE - RADIUS ** 2)
    hit = disc >= 0
    t = (b - np.sqrt(np.where(hit, disc, 0))) / a
    fruit = hit & (t < depth)
    depth[fruit], rgb[fruit] = t[fruit], (200, 30, 25)
    png(out / "rgb.png", rgb, 8)
    png(out / "depth.png", np.round(depth * 1000).astype(np.uint16), 16)
    (out / "camera.json").write_text(json.dumps({"fx": FX, "fy": FY, "cx": CX, "cy": CY, "depth_scale": 0.001}) + "\n")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "examples" / "apple")
