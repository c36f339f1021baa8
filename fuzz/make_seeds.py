#!/usr/bin/env python3
"""Writes the seed inputs of the fuzz targets into fuzz/corpus/<target>/ (Python stdlib only).

Each seed is one valid input, or one near miss, per shape a target reads: small PNGs
(8-bit RGB, 16-bit grey depth, 8-bit grey, RGBA), a small JPEG, raw u16/f32 depth with
their sizes, camera and options JSON, whole multipart bodies, KServe JSON and binary
bodies, cutpose.v1 StreamFrame messages, and manifests. `scripts/fuzz` grows the corpus
from these and minimises it (`cargo fuzz cmin`) before it is committed.

    fuzz/make_seeds.py [--jpeg FILE]

The JPEG is any small baseline JPEG (the committed corpus has one that `cutpose score
--save-images` wrote for a 16x12 frame); without --jpeg, JPEG seeds are left out.
"""

import argparse
import json
import struct
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent
BOUNDARY = "XcutposeBoundaryX"  # fuzz/src/lib.rs BOUNDARY


def png(width, height, bit_depth, colour_type, pixel):
    """A PNG of one colour; `pixel` is the bytes of one pixel."""

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    rows = b"".join(b"\0" + pixel * width for _ in range(height))
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


RGB = png(16, 12, 8, 2, b"\x80\x40\x20")
RGBA = png(16, 12, 8, 6, b"\x80\x40\x20\xff")
DEPTH16 = png(16, 12, 16, 0, struct.pack(">H", 500))
GREY8 = png(16, 12, 8, 0, b"\x05")
CAMERA = b'{"fx": 20, "fy": 20, "cx": 8, "cy": 6, "depth_scale": 0.001}'
OPTIONS = [
    b"{}",
    b'{"pipeline": "tomato", "conf": 0.25, "iou": 0.7, "max_det": 10, "keypoint_threshold": 0.3}',
    b'{"pipeline": "grape", "detector": "det", "segmenter": "kp"}',
    b'{"keypoints": "det", "depth_fusion": "sample"}',
    b'{"detector": "kp"}',
    b'{"base_from_camera": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}',
    b'{"depth_raw": {"dtype": "u16", "width": 16, "height": 12}}',
    b'{"depth_raw": {"dtype": "f32", "width": 16, "height": 12}}',
    b'{"conf": NaN}',
]


def raw_u16(w, h, v=500):
    return struct.pack(f"<{w * h}H", *([v] * (w * h)))


def raw_f32(w, h, v=0.5):
    return struct.pack(f"<{w * h}f", *([v] * (w * h)))


def multipart(parts):
    out = b""
    for name, data in parts:
        out += (
            f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}\"\r\n"
            "Content-Type: application/octet-stream\r\n\r\n"
        ).encode() + data + b"\r\n"
    return out + f"--{BOUNDARY}--\r\n".encode()


# Protobuf wire format, enough for cutpose.v1 (proto/cutpose/v1/cutpose.proto).
def varint(n):
    out = b""
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out += bytes([b | 0x80])
        else:
            return out + bytes([b])


def field_bytes(num, data):
    return varint(num << 3 | 2) + varint(len(data)) + data


def field_varint(num, v):
    return varint(num << 3) + varint(v)


def field_double(num, v):
    return varint(num << 3 | 1) + struct.pack("<d", v)


def field_float(num, v):
    return varint(num << 3 | 5) + struct.pack("<f", v)


def camera_msg(fx=20.0, fy=20.0, cx=8.0, cy=6.0, scale=None):
    m = field_double(1, fx) + field_double(2, fy) + field_double(3, cx) + field_double(4, cy)
    return m + (field_double(5, scale) if scale is not None else b"")


def frame_msg(rgb=RGB, depth=b"", camera=None, options=b""):
    m = field_bytes(1, rgb)
    if depth:
        m += field_bytes(2, depth)
    if camera is not None:
        m += field_bytes(3, camera)
    if options:
        m += field_bytes(4, options)
    return m


def stream_frame(frame, frame_id=1, tracker=b""):
    return field_bytes(1, frame) + field_varint(2, frame_id) + (field_bytes(3, tracker) if tracker else b"")


def kserve(model_index, body, header_len=None):
    """The kserve_http target's framing: byte 0 = model (0 double, 1 det, 2 unknown) with
    bit 7 set when Inference-Header-Content-Length is sent, bytes 1-2 its value (LE)."""
    head = model_index | (0x80 if header_len is not None else 0)
    return bytes([head]) + struct.pack("<H", header_len or 0) + body


MANIFEST = (ROOT.parent / "models" / "manifest.toml").read_bytes()


def write(target, name, data):
    d = ROOT / "corpus" / target
    d.mkdir(parents=True, exist_ok=True)
    (d / f"seed-{name}").write_bytes(data)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jpeg", type=Path, help="a small baseline JPEG to seed with")
    args = ap.parse_args()
    jpeg = args.jpeg.read_bytes() if args.jpeg else None

    # decode_images: byte 0 mod 4 = rgb, depth PNG, raw u16, raw f32; raw sizes are two LE u64.
    images = {"rgb-png": b"\0" + RGB, "rgba-png": b"\0" + RGBA, "depth-png": b"\1" + DEPTH16,
              "grey8-png": b"\1" + GREY8, "depth-as-rgb": b"\0" + DEPTH16}
    size = struct.pack("<QQ", 16, 12)
    images["raw-u16"] = b"\2" + size + raw_u16(16, 12)
    images["raw-f32"] = b"\3" + size + raw_f32(16, 12)
    images["raw-huge"] = b"\3" + struct.pack("<QQ", 4611686018427387906, 1) + raw_f32(2, 1)
    if jpeg:
        images["jpeg"] = b"\0" + jpeg
        images["jpeg-as-depth"] = b"\1" + jpeg
    for k, v in images.items():
        write("decode_images", k, v)

    # json_parts: the same bytes are parsed as camera and as options.
    for i, o in enumerate([CAMERA, b'{"fx": 1e999, "fy": 1, "cx": 0, "cy": 0}', b"[1, 2]"] + OPTIONS):
        write("json_parts", f"{i:02}", o)

    # http_cut_poses: whole bodies.
    bodies = {
        "rgb-only": multipart([("rgb", RGB)]),
        "rgbd": multipart([("rgb", RGB), ("depth", DEPTH16), ("camera", CAMERA)]),
        "rgbd-options": multipart([("rgb", RGB), ("depth", DEPTH16), ("camera", CAMERA), ("options", OPTIONS[1])]),
        "raw-f32": multipart([("rgb", RGB), ("depth", raw_f32(16, 12)), ("camera", CAMERA), ("options", OPTIONS[7])]),
        "raw-u16": multipart([("rgb", RGB), ("depth", raw_u16(16, 12)), ("camera", CAMERA), ("options", OPTIONS[6])]),
        "grape": multipart([("rgb", RGB), ("options", OPTIONS[2])]),
        "pose-as-keypoints": multipart([("rgb", RGB), ("options", OPTIONS[3])]),
        "unknown-part": multipart([("rgb", RGB), ("colour", RGB)]),
        "no-rgb": multipart([("camera", CAMERA)]),
    }
    if jpeg:
        bodies["jpeg"] = multipart([("rgb", jpeg), ("depth", DEPTH16), ("camera", CAMERA)])
    for k, v in bodies.items():
        write("http_cut_poses", k, v)

    # grpc_frame: StreamFrame messages.
    opts_raw = field_bytes(11, field_varint(1, 1) + field_varint(2, 16) + field_varint(3, 12))
    frames = {
        "rgb": stream_frame(frame_msg()),
        "rgbd": stream_frame(frame_msg(depth=DEPTH16, camera=camera_msg(scale=0.001))),
        "raw-u16": stream_frame(frame_msg(depth=raw_u16(16, 12), camera=camera_msg(), options=opts_raw)),
        "raw-overflow": stream_frame(frame_msg(depth=raw_f32(2, 1), camera=camera_msg(),
                                               options=field_bytes(11, field_varint(1, 2) + field_varint(2, 0xFFFFFFFF)
                                                                   + field_varint(3, 0xFFFFFFFF)))),
        "options": stream_frame(frame_msg(options=field_bytes(1, b"tomato") + field_float(5, 0.25)
                                          + field_varint(7, 10) + b"".join(field_double(10, float(v))
                                                                           for v in [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]))),
        "tracker": stream_frame(frame_msg(), tracker=field_double(1, 0.05) + field_double(4, 0.1)),
    }
    for k, v in frames.items():
        write("grpc_frame", k, v)

    # kserve_http: JSON and binary bodies for `double` (x FP32 [B,3], k INT32 [1]) and `det`.
    x = {"name": "x", "shape": [1, 3], "datatype": "FP32", "data": [1, 2, 3]}
    k = {"name": "k", "shape": [1], "datatype": "INT32", "data": [2]}
    write("kserve_http", "json", kserve(0, json.dumps({"id": "a", "inputs": [x, k]}).encode()))
    write("kserve_http", "json-nested", kserve(0, json.dumps(
        {"inputs": [dict(x, shape=[2, 3], data=[[1, 2, 3], [4, 5, 6]]), k],
         "outputs": [{"name": "argmax"}, {"name": "y", "parameters": {"binary_data": True}}]}).encode()))
    header = json.dumps({"inputs": [{"name": "x", "shape": [1, 3], "datatype": "FP32",
                                     "parameters": {"binary_data_size": 12}}, k],
                         "parameters": {"binary_data_output": True}}).encode()
    write("kserve_http", "binary", kserve(0, header + struct.pack("<3f", 1, 2, 3), header_len=len(header)))
    write("kserve_http", "det-int64", kserve(1, json.dumps(
        {"inputs": [{"name": "images", "shape": [1, 3, 2, 2], "datatype": "INT64", "data": [0] * 12}]}).encode()))
    write("kserve_http", "unknown-model", kserve(2, json.dumps({"inputs": [x]}).encode()))

    # manifest
    write("manifest", "demo", MANIFEST)
    write("manifest", "small", b'[[models]]\nname = "d"\nrole = "detector"\nformat = "yolov8"\nfile = "d.onnx"\n'
                               b'input_size = [320, 320]\nclasses = ["tomato"]\nconf = 0.25\n\n'
                               b'[pipelines.tomato]\ndetector = "d"\nkeypoints = "k"\n')
    write("manifest", "empty", b"")


if __name__ == "__main__":
    main()
