#!/usr/bin/env python3
"""Generates cutpose's tiny ONNX models with the exact I/O contracts of real exports.

    python models/generate.py             write models/tiny/*.onnx, models/planted/*.onnx,
                                          models/planted/truth.json and models/classifier/*
                                          (P4's colour samples and the SVM trained on them)
    python models/generate.py --check     regenerate into a temporary folder and compare
                                          byte for byte with the committed files
    python models/generate.py --selftest  run every committed file through onnxruntime and
                                          check shapes, ranges and every planted value
    python models/generate.py --bench [--out models/bench]
                                          write realistic-size graphs (not committed)

Everything is deterministic: each model draws its weights from its own
`numpy.random.RandomState(seed)` (whose stream numpy freezes), only from `random_sample`
(integer arithmetic, no libm), so the bytes do not depend on the CPU or the numpy build.
No timestamps are stored; the producer is "cutpose-generate", IR version 8, opset 17.

See models/README.md for what each file is.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

HERE = Path(__file__).resolve().parent

OPSET = 17
IR_VERSION = 8
PRODUCER_NAME = "cutpose-generate"
PRODUCER_VERSION = "1"

ULTRALYTICS_VERSION = "8.4.190"
STRIDES = (8, 16, 32)
REG_MAX = 16  # Ultralytics DFL bins per box side
NUM_PROTOS = 32  # YOLOv8-seg mask coefficients / prototypes
SIMCC_SPLIT = 2.0
KEYPOINTS = ["branch_point", "abscission", "calyx", "fruit_center"]
IMAGENET_MEAN = (123.675, 116.28, 103.53)  # RGB, 0-255
IMAGENET_STD = (58.395, 57.12, 57.375)
# Background score of planted detectors: sigmoid(-10).
BACKGROUND_LOGIT = -10.0
# YOLOv5 default anchors (pixels) per stride, as in yolov5s.yaml.
YOLOV5_ANCHORS = {8: [(10, 13), (16, 30), (33, 23)], 16: [(30, 61), (62, 45), (59, 119)],
                  32: [(116, 90), (156, 198), (373, 326)]}

F32 = TensorProto.FLOAT
I64 = TensorProto.INT64


def sigmoid_f32(logit: float) -> float:
    """sigmoid(logit) rounded to float32, returned as a Python float."""
    return float(np.float32(1.0 / (1.0 + math.exp(-logit))))


def f32(v: float) -> float:
    """v rounded to float32 (what a float32 output holds)."""
    return float(np.float32(v))


# --------------------------------------------------------------------------------------
# Graph builder
# --------------------------------------------------------------------------------------


class Builder:
    """Accumulates nodes and initializers of one graph; weights from a seeded stream."""

    def __init__(self, name: str, seed: int):
        self.name = name
        self.rs = np.random.RandomState(seed)
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self.count = 0

    def _fresh(self, prefix: str) -> str:
        self.count += 1
        return f"{prefix}_{self.count}"

    def const(self, array, prefix: str = "const") -> str:
        name = self._fresh(prefix)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def i64(self, values, prefix: str = "shape") -> str:
        return self.const(np.asarray(values, dtype=np.int64), prefix)

    def f(self, values, prefix: str = "k") -> str:
        return self.const(np.asarray(values, dtype=np.float32), prefix)

    def op(self, op_type: str, inputs: list[str], outputs: int | list[str] = 1, **attrs):
        name = self._fresh(op_type)
        if isinstance(outputs, int):
            outs = [f"{name}_out{i}" if outputs > 1 else f"{name}_out" for i in range(outputs)]
        else:
            outs = list(outputs)
        self.nodes.append(helper.make_node(op_type, inputs, outs, name=name, **attrs))
        return outs[0] if len(outs) == 1 else outs

    def uniform(self, shape, bound: float) -> np.ndarray:
        u = self.rs.random_sample(size=shape)
        return ((2.0 * u - 1.0) * bound).astype(np.float32)

    # -- layers ------------------------------------------------------------------------

    def silu(self, x: str, out: str | None = None) -> str:
        s = self.op("Sigmoid", [x])
        return self.op("Mul", [x, s], [out] if out else 1)

    def conv(self, x: str, cin: int, cout: int, k: int = 3, s: int = 1, act: bool = True,
             bias=None, gain: float = 1.0, out: str | None = None,
             zero_mean: bool = False) -> str:
        """Conv k×k stride s, 'same' padding, He-uniform weights; SiLU unless act=False.

        `bias` (a value or one per output channel) fixes the biases, e.g. a prior on class
        logits; otherwise they are drawn like the weights. `zero_mean` makes each filter sum
        to zero, so the (positive) common mode of SiLU features does not shift the output."""
        fan_in = cin * k * k
        w = self.uniform((cout, cin, k, k), gain * math.sqrt(6.0 / fan_in))
        if zero_mean:  # math.fsum: exactly rounded, whatever numpy's summation order
            means = np.array([math.fsum(f.ravel().tolist()) / f.size for f in w], dtype=np.float64)
            w = (w - means.reshape(-1, 1, 1, 1)).astype(np.float32)
        if bias is None:
            b = self.uniform((cout,), 1.0 / math.sqrt(fan_in))
        else:
            b = np.broadcast_to(np.asarray(bias, dtype=np.float32), (cout,)).copy()
        p = (k - 1) // 2
        name_out = [out] if (out and not act) else 1
        y = self.op("Conv", [x, self.const(w, "w"), self.const(b, "b")], name_out,
                    kernel_shape=[k, k], strides=[s, s], pads=[p, p, p, p])
        return self.silu(y, out) if act else y

    def conv_transpose2(self, x: str, c: int) -> str:
        """ConvTranspose 2×2 stride 2 (Ultralytics Proto upsampling), then SiLU."""
        w = self.uniform((c, c, 2, 2), math.sqrt(6.0 / (c * 4)))
        b = self.uniform((c,), 1.0 / math.sqrt(c * 4))
        y = self.op("ConvTranspose", [x, self.const(w, "w"), self.const(b, "b")],
                    kernel_shape=[2, 2], strides=[2, 2])
        return self.silu(y)

    def linear(self, x: str, cin: int, cout: int, out: str | None = None) -> str:
        w = self.uniform((cin, cout), math.sqrt(6.0 / cin))
        b = self.uniform((cout,), 1.0 / math.sqrt(cin))
        y = self.op("MatMul", [x, self.const(w, "w")])
        return self.op("Add", [y, self.const(b, "b")], [out] if out else 1)

    def slice(self, x: str, start: int, end: int, axis: int) -> str:
        return self.op("Slice", [x, self.i64([start]), self.i64([end]), self.i64([axis])])

    def reshape(self, x: str, shape, out: str | None = None) -> str:
        return self.op("Reshape", [x, self.i64(shape)], [out] if out else 1)

    def zero_of_input(self, x: str, cin: int = 3) -> str:
        """A [B,1,1] tensor of exact zeros computed from the image (conv → mean → ·0).

        The Sigmoid bounds the value so that ·0 is exactly +0 for any finite input; the
        planted outputs are then `zero + constant`, broadcast over the batch."""
        y = self.conv(x, cin, 1, 3, 2)
        m = self.op("ReduceMean", [y], axes=[2, 3], keepdims=0)  # [B,1]
        m = self.op("Unsqueeze", [m, self.i64([2])])  # [B,1,1]
        m = self.op("Sigmoid", [m])
        return self.op("Mul", [m, self.f(0.0)])

    def backbone(self, x: str, widths, extra=0, cin: int = 3) -> dict[int, tuple[str, int]]:
        """Stride-2 Conv+SiLU stages, each followed by `extra` 3×3 Conv+SiLU (a number, or
        one per stage). Returns {stride: (tensor, channels)}."""
        feats = {}
        stride, c = 1, cin
        extras = [extra] * len(widths) if isinstance(extra, int) else list(extra)
        for w, n_extra in zip(widths, extras):
            x = self.conv(x, c, w, 3, 2)
            for _ in range(n_extra):
                x = self.conv(x, w, w, 3, 1)
            stride *= 2
            c = w
            feats[stride] = (x, c)
        return feats

    def model(self, inputs, outputs, metadata: dict[str, str] | None = None,
              doc: str = "") -> onnx.ModelProto:
        graph = helper.make_graph(self.nodes, self.name, inputs, outputs, initializer=self.inits,
                                  doc_string=doc)
        m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name=PRODUCER_NAME, producer_version=PRODUCER_VERSION,
                              ir_version=IR_VERSION)
        if metadata:
            helper.set_model_props(m, metadata)
        onnx.checker.check_model(m, full_check=True)
        return m


def image_input(name: str, h: int, w: int, batch: str | int = "batch") -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, F32, [batch, 3, h, w])


def out_info(name: str, shape, dtype=F32) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, dtype, shape)


def serialize(model: onnx.ModelProto) -> bytes:
    return model.SerializeToString(deterministic=True)


# --------------------------------------------------------------------------------------
# Anchors and metadata
# --------------------------------------------------------------------------------------


def anchor_layout(h: int, w: int):
    """Per-stride grids in Ultralytics order: stride 8 first, row-major (y, x)."""
    layout, offset = [], 0
    for s in STRIDES:
        gh, gw = h // s, w // s
        layout.append({"stride": s, "grid_hw": [gh, gw], "offset": offset, "count": gh * gw})
        offset += gh * gw
    return layout, offset


def anchor_points(h: int, w: int, offset: float = 0.5):
    """Anchor points in grid units ([2,N]: x, y) and the stride of each ([1,N])."""
    pts, strides = [], []
    for s in STRIDES:
        gh, gw = h // s, w // s
        ys, xs = np.meshgrid(np.arange(gh, dtype=np.float64), np.arange(gw, dtype=np.float64),
                             indexing="ij")
        pts.append(np.stack([xs.ravel() + offset, ys.ravel() + offset]))
        strides.append(np.full((1, gh * gw), s, dtype=np.float64))
    return (np.concatenate(pts, axis=1).astype(np.float32),
            np.concatenate(strides, axis=1).astype(np.float32))


def anchor_index(h: int, w: int, stride: int, gx: int, gy: int) -> int:
    layout, _ = anchor_layout(h, w)
    for level in layout:
        if level["stride"] == stride:
            gh, gw = level["grid_hw"]
            assert 0 <= gx < gw and 0 <= gy < gh
            return level["offset"] + gy * gw + gx
    raise ValueError(stride)


def names_literal(names: list[str]) -> str:
    return "{" + ", ".join(f"{i}: {n!r}" for i, n in enumerate(names)) + "}"


def ultralytics_metadata(description: str, task: str, h: int, w: int, names: list[str],
                         dynamic: bool = True, end2end: bool = False,
                         kpt_shape: tuple[int, int] | None = None) -> dict[str, str]:
    """metadata_props as Ultralytics writes them (values are Python literals), minus the
    export date (not reproducible) and the licence/docs links."""
    head = {"detect": "Detect", "segment": "Segment", "pose": "Pose"}[task]
    md = {
        "description": description,
        "author": "Ultralytics",
        "version": ULTRALYTICS_VERSION,
        "stride": str(max(STRIDES)),
        "task": task,
        "head": head,
        "batch": "1",
        "imgsz": f"[{h}, {w}]",
        "names": names_literal(names),
    }
    if kpt_shape is not None:
        md["kpt_shape"] = f"[{kpt_shape[0]}, {kpt_shape[1]}]"
    md["args"] = ("{'batch': 1, 'half': False, 'dynamic': " + str(dynamic)
                  + ", 'simplify': False, 'nms': None, 'opset': " + str(OPSET) + "}")
    md["channels"] = "3"
    md["end2end"] = str(end2end)
    return md


# --------------------------------------------------------------------------------------
# Heads
# --------------------------------------------------------------------------------------


def v8_branches(g: Builder, feats, width: int, outs: int, depth: int = 1,
                bias=None, gain: float = None) -> str:
    """One Ultralytics head branch per stride (`depth` 3×3 Conv+SiLU then a raw 1×1 Conv to
    `outs` channels), flattened and concatenated over strides 8/16/32: [B, outs, N].

    The last Conv's weights are scaled by `gain` (default HEAD_GAIN) so that random heads
    give spread-out outputs rather than a near-constant one."""
    gain = HEAD_GAIN if gain is None else gain
    flat = []
    for s in STRIDES:
        x, c = feats[s]
        for _ in range(depth):
            x = g.conv(x, c, width, 3, 1)
            c = width
        y = g.conv(x, c, outs, 1, 1, act=False, bias=bias, gain=gain, zero_mean=True)
        flat.append(g.reshape(y, [0, outs, -1]))
    return g.op("Concat", flat, axis=2)


def v8_dfl_boxes(g: Builder, box_raw: str, h: int, w: int, xyxy: bool = False) -> str:
    """Ultralytics DFL + dist2bbox: [B, 4·16, N] → [B, 4, N] in input pixels (cx,cy,w,h,
    or x1,y1,x2,y2 when `xyxy`)."""
    x = g.reshape(box_raw, [0, 4, REG_MAX, -1])
    x = g.op("Transpose", [x], perm=[0, 2, 1, 3])  # [B,16,4,N]
    x = g.op("Softmax", [x], axis=1)
    dfl_w = np.arange(REG_MAX, dtype=np.float32).reshape(1, REG_MAX, 1, 1)
    x = g.op("Conv", [x, g.const(dfl_w, "dfl")], kernel_shape=[1, 1])  # [B,1,4,N]
    dist = g.reshape(x, [0, 4, -1])
    anchors, strides = anchor_points(h, w)
    a = g.const(anchors, "anchors")
    st = g.const(strides, "strides")
    lt = g.slice(dist, 0, 2, 1)
    rb = g.slice(dist, 2, 4, 1)
    x1y1 = g.op("Sub", [a, lt])
    x2y2 = g.op("Add", [a, rb])
    if xyxy:
        box = g.op("Concat", [x1y1, x2y2], axis=1)
    else:
        cxy = g.op("Mul", [g.op("Add", [x1y1, x2y2]), g.f(0.5)])
        wh = g.op("Sub", [x2y2, x1y1])
        box = g.op("Concat", [cxy, wh], axis=1)
    return g.op("Mul", [box, st])


def v8_keypoints(g: Builder, kpt_raw: str, k: int, h: int, w: int) -> str:
    """Ultralytics Pose.kpts_decode: x,y = (raw·2 + anchor − 0.5)·stride, v = sigmoid."""
    x = g.reshape(kpt_raw, [0, k, 3, -1])
    xy = g.slice(x, 0, 2, 2)
    v = g.op("Sigmoid", [g.slice(x, 2, 3, 2)])
    anchors, strides = anchor_points(h, w)
    a = g.const((anchors - np.float32(0.5)).reshape(1, 1, 2, -1), "anchors")
    st = g.const(strides.reshape(1, 1, 1, -1), "strides")
    xy = g.op("Mul", [g.op("Add", [g.op("Mul", [xy, g.f(2.0)]), a]), st])
    x = g.op("Concat", [xy, v], axis=2)
    return g.reshape(x, [0, 3 * k, -1])


def topk_gather(g: Builder, boxes_bn4: str, scores_bnc: str, k: int):
    """Picks the k anchors with the highest class score: boxes [B,k,4], scores [B,k],
    labels [B,k,1] int64."""
    best = g.op("ReduceMax", [scores_bnc], axes=[2], keepdims=0)  # [B,N]
    values, idx = g.op("TopK", [best, g.i64([k])], 2, axis=1, largest=1, sorted=1)
    idx3 = g.op("Unsqueeze", [idx, g.i64([2])])  # [B,k,1]
    boxes = g.op("GatherND", [boxes_bn4, idx3], batch_dims=1)  # [B,k,4]
    label = g.op("ArgMax", [scores_bnc], axis=2, keepdims=1)  # [B,N,1] int64
    label = g.op("GatherND", [label, idx3], batch_dims=1)  # [B,k,1]
    return boxes, values, label


# --------------------------------------------------------------------------------------
# Random (tiny) models
# --------------------------------------------------------------------------------------

TINY_WIDTHS = (8, 8, 16, 16, 24)
TINY_HEAD = 12
# Random heads: the last Conv of each head branch is scaled by HEAD_GAIN (random SiLU stacks
# shrink activations, and a near-constant output would make every anchor alike), and class
# logits get a prior so that some anchors (a few percent, not all, not none) pass conf 0.25:
# random detectors then give the pipelines a few boxes to chew on.
# The priors below were picked by hand (python models/generate.py --selftest prints the
# counts) so that about 2 % of the anchors of a noise image pass; they are plain constants,
# not calibrated at generation time, so the bytes never depend on onnxruntime.
HEAD_GAIN = 10.0
TINY_CLS_BIAS = -4.0
TINY_PRIORS = {"tomato-yolov8": -2.0, "tomato-seg": -5.0, "tomato-pose": -9.5,
               "tomato-end2end": -10.5, "tomato-rtmdet": -4.5, "tomato-yolov5": -6.5}


def build_yolov8_family(name: str, seed: int, task: str, h: int = 320, w: int = 320,
                        names=("tomato",), k: int = 4, widths=TINY_WIDTHS, head=TINY_HEAD,
                        depth: int = 1, extra=0, neck: bool = False,
                        description: str | None = None,
                        cls_bias: float = TINY_CLS_BIAS) -> onnx.ModelProto:
    """Ultralytics YOLOv8 detect / segment / pose with random weights."""
    nc = len(names)
    g = Builder(name, seed)
    feats = g.backbone("images", widths, extra=extra)
    if neck:
        feats = fpn_neck(g, feats)
    box = v8_dfl_boxes(g, v8_branches(g, feats, head, 4 * REG_MAX, depth), h, w)
    cls = g.op("Sigmoid", [v8_branches(g, feats, max(head, nc), nc, depth, bias=cls_bias)])
    parts = [box, cls]
    n = anchor_layout(h, w)[1]
    outputs = []
    if task == "segment":
        parts.append(v8_branches(g, feats, head, NUM_PROTOS, depth))
        p3, c3 = feats[8]
        p = g.conv(p3, c3, head, 3)
        p = g.conv_transpose2(p, head)
        p = g.conv(p, head, head, 3)
        g.conv(p, head, NUM_PROTOS, 1, out="output1")
        outputs.append(out_info("output1", ["batch", NUM_PROTOS, h // 4, w // 4]))
    if task == "pose":
        parts.append(v8_keypoints(g, v8_branches(g, feats, head, 3 * k, depth), k, h, w))
    g.op("Concat", parts, ["output0"], axis=1)
    channels = 4 + nc + (NUM_PROTOS if task == "segment" else 0) + (3 * k if task == "pose" else 0)
    outputs.insert(0, out_info("output0", ["batch", channels, n]))
    md = ultralytics_metadata(description or f"Ultralytics YOLOv8 {task} model (cutpose {name}, random weights)",
                              task, h, w, list(names), kpt_shape=(k, 3) if task == "pose" else None)
    return g.model([image_input("images", h, w)], outputs, md)


def fpn_neck(g: Builder, feats):
    """A small PAN-style neck: top-down (nearest ×2 upsample, concat, 1×1 Conv+SiLU) then
    bottom-up (stride-2 3×3 Conv, concat, 1×1 Conv+SiLU) over strides 8/16/32."""
    p5, c5 = feats[32]
    p4, c4 = feats[16]
    p3, c3 = feats[8]
    scales = g.f([1.0, 1.0, 2.0, 2.0])
    up = g.op("Resize", [p5, "", scales], mode="nearest")
    t4 = g.conv(g.op("Concat", [up, p4], axis=1), c5 + c4, c4, 1)
    up = g.op("Resize", [t4, "", scales], mode="nearest")
    n3 = g.conv(g.op("Concat", [up, p3], axis=1), c4 + c3, c3, 1)
    down = g.conv(n3, c3, c3, 3, 2)
    n4 = g.conv(g.op("Concat", [down, t4], axis=1), c3 + c4, c4, 1)
    down = g.conv(n4, c4, c4, 3, 2)
    n5 = g.conv(g.op("Concat", [down, p5], axis=1), c4 + c5, c5, 1)
    return {8: (n3, c3), 16: (n4, c4), 32: (n5, c5)}


def build_yolov5(name: str, seed: int, h: int = 320, w: int = 320,
                 names=("tomato",), obj_bias: float = TINY_CLS_BIAS) -> onnx.ModelProto:
    """YOLOv5 (static batch 1): output0 [1, 3·Σ cells, 5+nc], sigmoided, xywh in pixels."""
    nc = len(names)
    no = 5 + nc
    g = Builder(name, seed)
    feats = g.backbone("images", TINY_WIDTHS)
    rows = []
    for s in STRIDES:
        x, c = feats[s]
        gh, gw = h // s, w // s
        x = g.conv(x, c, TINY_HEAD, 3)
        # Biases per (anchor, channel): box offsets 0, priors on objectness and classes.
        bias = np.tile(np.array([0.0] * 4 + [obj_bias] + [2.0] * nc, dtype=np.float32), 3)
        y = g.conv(x, TINY_HEAD, 3 * no, 1, act=False, bias=bias, gain=HEAD_GAIN, zero_mean=True)
        y = g.reshape(y, [1, 3, no, gh, gw])
        y = g.op("Sigmoid", [g.op("Transpose", [y], perm=[0, 1, 3, 4, 2])])  # [1,3,gh,gw,no]
        ys, xs = np.meshgrid(np.arange(gh, dtype=np.float32), np.arange(gw, dtype=np.float32),
                             indexing="ij")
        grid = (np.stack([xs, ys], axis=-1) - np.float32(0.5)).reshape(1, 1, gh, gw, 2)
        anchor_grid = np.array(YOLOV5_ANCHORS[s], dtype=np.float32).reshape(1, 3, 1, 1, 2)
        xy = g.op("Mul", [g.op("Add", [g.op("Mul", [g.slice(y, 0, 2, 4), g.f(2.0)]),
                                       g.const(grid, "grid")]), g.f(float(s))])
        wh = g.op("Mul", [g.slice(y, 2, 4, 4), g.f(2.0)])
        wh = g.op("Mul", [g.op("Mul", [wh, wh]), g.const(anchor_grid, "anchor_grid")])
        y = g.op("Concat", [xy, wh, g.slice(y, 4, no, 4)], axis=4)
        rows.append(g.reshape(y, [1, 3 * gh * gw, no]))
    g.op("Concat", rows, ["output0"], axis=1)
    n = 3 * anchor_layout(h, w)[1]
    md = {"stride": str(max(STRIDES)), "names": names_literal(list(names))}
    return g.model([image_input("images", h, w, batch=1)], [out_info("output0", [1, n, no])], md)


def build_end2end(name: str, seed: int, h: int = 320, w: int = 320,
                  names=("tomato",), max_det: int = 300,
                  cls_bias: float = TINY_CLS_BIAS) -> onnx.ModelProto:
    """End-to-end export (YOLOv10/26 style): output0 [B,300,6] = x1,y1,x2,y2,score,class."""
    g = Builder(name, seed)
    feats = g.backbone("images", TINY_WIDTHS)
    box = v8_dfl_boxes(g, v8_branches(g, feats, TINY_HEAD, 4 * REG_MAX), h, w, xyxy=True)
    cls = g.op("Sigmoid", [v8_branches(g, feats, TINY_HEAD, len(names), bias=cls_bias)])
    boxes = g.op("Transpose", [box], perm=[0, 2, 1])
    scores = g.op("Transpose", [cls], perm=[0, 2, 1])
    b, v, lab = topk_gather(g, boxes, scores, max_det)
    v = g.op("Unsqueeze", [v, g.i64([2])])
    lab = g.op("Cast", [lab], to=F32)
    g.op("Concat", [b, v, lab], ["output0"], axis=2)
    md = ultralytics_metadata(f"Ultralytics YOLOv10-style end-to-end detect model (cutpose {name}, random weights)",
                              "detect", h, w, list(names), end2end=True)
    return g.model([image_input("images", h, w)], [out_info("output0", ["batch", max_det, 6])], md)


def build_rtmdet(name: str, seed: int, h: int = 320, w: int = 320, nc: int = 1,
                 keep: int = 100, cls_bias: float = TINY_CLS_BIAS) -> onnx.ModelProto:
    """mmdeploy RTMDet: dets [B,100,5] (x1,y1,x2,y2,score px), labels [B,100] int64."""
    g = Builder(name, seed)
    feats = g.backbone("input", TINY_WIDTHS)
    cls = g.op("Sigmoid", [v8_branches(g, feats, TINY_HEAD, nc, bias=cls_bias)])
    reg = v8_branches(g, feats, TINY_HEAD, 4)
    # Distances to the box sides, in pixels: softplus(reg)·2·stride.
    _, strides = anchor_points(h, w)
    dist = g.op("Mul", [g.op("Softplus", [reg]), g.const(strides * np.float32(2.0), "strides")])
    # mmdet MlvlPointGenerator points: cell corners (offset 0), in pixels.
    anchors, _ = anchor_points(h, w, offset=0.0)
    pts = g.const(anchors * strides, "points")
    x1y1 = g.op("Sub", [pts, g.slice(dist, 0, 2, 1)])
    x2y2 = g.op("Add", [pts, g.slice(dist, 2, 4, 1)])
    box = g.op("Concat", [x1y1, x2y2], axis=1)
    # distance2bbox(max_shape=...) clamps to the image.
    box = g.op("Max", [box, g.f(0.0)])
    box = g.op("Min", [box, g.f(np.array([w, h, w, h], dtype=np.float32).reshape(1, 4, 1))])
    boxes = g.op("Transpose", [box], perm=[0, 2, 1])
    scores = g.op("Transpose", [cls], perm=[0, 2, 1])
    b, v, lab = topk_gather(g, boxes, scores, keep)
    g.op("Concat", [b, g.op("Unsqueeze", [v, g.i64([2])])], ["dets"], axis=2)
    g.op("Squeeze", [lab, g.i64([2])], ["labels"])
    return g.model([image_input("input", h, w)],
                   [out_info("dets", ["batch", "num_dets", 5]),
                    out_info("labels", ["batch", "num_dets"], I64)])


def build_simcc(name: str, seed: int, widths=TINY_WIDTHS, extra: int = 0, hidden: int = 16,
                mlp: int = 0, k: int = 4, h: int = 256, w: int = 192) -> onnx.ModelProto:
    """RTMPose/SimCC (mmdeploy): simcc_x [B,K,2W], simcc_y [B,K,2H], raw logits."""
    g = Builder(name, seed)
    feats = g.backbone("input", widths, extra=extra)
    x, c = feats[32]
    x = g.conv(x, c, k, 7, 1, act=False)  # RTMCCHead final_layer: 7×7 Conv to K
    cells = (h // 32) * (w // 32)
    x = g.reshape(x, [0, k, cells])  # [B,K,h/32·w/32]
    x = g.silu(g.linear(x, cells, hidden))
    for _ in range(mlp):
        x = g.silu(g.linear(x, hidden, hidden))
    g.linear(x, hidden, int(w * SIMCC_SPLIT), out="simcc_x")
    g.linear(x, hidden, int(h * SIMCC_SPLIT), out="simcc_y")
    return g.model([image_input("input", h, w)],
                   [out_info("simcc_x", ["batch", k, int(w * SIMCC_SPLIT)]),
                    out_info("simcc_y", ["batch", k, int(h * SIMCC_SPLIT)])])


def build_semantic(name: str, seed: int, h: int = 128, w: int = 128, c: int = 4) -> onnx.ModelProto:
    """Semantic segmentation: logits [B,C,H/4,W/4]."""
    g = Builder(name, seed)
    x = g.conv("input", 3, 8, 3, 2)
    x = g.conv(x, 8, 16, 3, 2)
    x = g.conv(x, 16, 16, 3, 1)
    g.conv(x, 16, c, 1, 1, act=False, out="logits")
    return g.model([image_input("input", h, w)], [out_info("logits", ["batch", c, h // 4, w // 4])])


# --------------------------------------------------------------------------------------
# Planted models (outputs fixed and recorded in truth.json)
# --------------------------------------------------------------------------------------

DET_SIZE = (320, 320)

# Planted boxes: (id, stride, cell x, cell y, (cx, cy, w, h), score, expected fate).
TOMATO_BOXES = [
    ("A", 16, 10, 9, (160.0, 150.0, 60.0, 120.0), 0.90, "kept"),
    ("B", 16, 11, 9, (165.0, 152.0, 60.0, 120.0), 0.80, "suppressed: IoU with A > 0.7"),
    ("C", 8, 7, 7, (60.0, 60.0, 20.0, 20.0), 0.10, "dropped: score under conf 0.25"),
]
GRAPE_BOXES = [
    ("A", 16, 10, 11, (160.0, 190.0, 80.0, 100.0), 0.90, "kept"),
]
# Keypoints of the planted pose model (input pixels, inside box A), visibility 0.9.
POSE_KEYPOINTS = [(160.0, 96.0), (158.0, 118.0), (161.0, 136.0), (162.0, 176.0)]
POSE_VISIBILITY = 0.9
# Planted SimCC keypoints: crop pixels (x, y) of the 256×192 crop and peak logits.
SIMCC_KEYPOINTS = [((96.0, 40.0), 0.90), ((96.0, 70.0), 0.85), ((100.0, 100.0), 0.80),
                   ((98.0, 160.0), 0.95)]
SIMCC_NEIGHBOURS = [(1, 0.5), (2, 0.25)]  # (bin offset, fraction of the peak), both sides
SEMANTIC_CLASSES = [("background", (0, 0, 0)), ("grape", (128, 0, 128)), ("stem", (0, 255, 0)),
                    ("branch", (160, 82, 45))]
# Apple (P3): one fruit box for the demo frame examples/apple/ (the apple's projection:
# image box [272, 216, 368, 312] letterboxed 640×480 → 320×320), and a branch/leaf segmenter.
APPLE_BOXES = [
    ("A", 16, 10, 10, (160.0, 172.0, 50.0, 50.0), 0.90, "kept"),
]
APPLE_SEMANTIC_CLASSES = [("background", (90, 90, 90)), ("apple", (200, 30, 25)), ("branch", (120, 70, 30)),
                          ("leaf", (40, 160, 40))]
SEMANTIC_SIZE = (128, 128)
SEMANTIC_POOL = 4


def xyxy(cxcywh):
    cx, cy, w, h = cxcywh
    return [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]


def iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    area = lambda r: (r[2] - r[0]) * (r[3] - r[1])  # noqa: E731
    return inter / (area(a) + area(b) - inter)


def planted_rows(h: int, w: int, nc: int, boxes, k: int = 0, keypoints=None) -> np.ndarray:
    """The constant [1, 4+nc+3k, N] output of a planted YOLOv8 (detect or pose)."""
    anchors, strides = anchor_points(h, w)
    n = anchors.shape[1]
    rows = np.zeros((4 + nc + 3 * k, n), dtype=np.float32)
    centres = anchors * strides
    rows[0:2] = centres
    rows[2:4] = strides  # background boxes: one stride square on each anchor
    rows[4:4 + nc] = sigmoid_f32(BACKGROUND_LOGIT)
    for j in range(k):
        rows[4 + nc + 3 * j: 4 + nc + 3 * j + 2] = centres
        rows[4 + nc + 3 * j + 2] = sigmoid_f32(BACKGROUND_LOGIT)
    for (_, stride, gx, gy, box, score, _), kpts in zip(boxes, keypoints or [None] * len(boxes)):
        a = anchor_index(h, w, stride, gx, gy)
        rows[0:4, a] = box
        rows[4:4 + nc, a] = sigmoid_f32(BACKGROUND_LOGIT)
        rows[4, a] = score  # class 0
        if kpts is not None:
            for j, (x, y, v) in enumerate(kpts):
                rows[4 + nc + 3 * j: 4 + nc + 3 * j + 3, a] = (x, y, v)
    return rows[None]


def build_planted_yolov8(name: str, seed: int, names, boxes, task: str = "detect",
                         keypoints=None) -> onnx.ModelProto:
    h, w = DET_SIZE
    nc = len(names)
    k = 0 if keypoints is None else len(keypoints[0])
    g = Builder(name, seed)
    zero = g.zero_of_input("images")
    const = planted_rows(h, w, nc, boxes, k, keypoints)
    g.op("Add", [zero, g.const(const, "planted")], ["output0"])
    md = ultralytics_metadata(f"Ultralytics YOLOv8 {task} model (cutpose {name}, planted outputs)",
                              task, h, w, list(names), kpt_shape=(k, 3) if k else None)
    return g.model([image_input("images", h, w)], [out_info("output0", ["batch", const.shape[1], const.shape[2]])],
                   md)


def simcc_planted_logits(h: int = 256, w: int = 192):
    lx = np.zeros((1, len(SIMCC_KEYPOINTS), int(w * SIMCC_SPLIT)), dtype=np.float32)
    ly = np.zeros((1, len(SIMCC_KEYPOINTS), int(h * SIMCC_SPLIT)), dtype=np.float32)
    for j, ((x, y), p) in enumerate(SIMCC_KEYPOINTS):
        bx, by = int(x * SIMCC_SPLIT), int(y * SIMCC_SPLIT)
        for logits, b in ((lx, bx), (ly, by)):
            logits[0, j, b] = p
            for off, frac in SIMCC_NEIGHBOURS:
                logits[0, j, b - off] = p * frac
                logits[0, j, b + off] = p * frac
    return lx, ly


def build_planted_simcc(name: str, seed: int, h: int = 256, w: int = 192) -> onnx.ModelProto:
    g = Builder(name, seed)
    zero = g.zero_of_input("input")
    lx, ly = simcc_planted_logits(h, w)
    g.op("Add", [zero, g.const(lx, "planted_x")], ["simcc_x"])
    g.op("Add", [zero, g.const(ly, "planted_y")], ["simcc_y"])
    k = lx.shape[1]
    return g.model([image_input("input", h, w)],
                   [out_info("simcc_x", ["batch", k, lx.shape[2]]),
                    out_info("simcc_y", ["batch", k, ly.shape[2]])])


def semantic_prototypes(classes=SEMANTIC_CLASSES) -> np.ndarray:
    """Class colours in the normalised input space: (rgb − mean) / std, [C,3] float64."""
    rgb = np.array([c for _, c in classes], dtype=np.float64)
    return (rgb - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)


def build_planted_semantic(name: str, seed: int, classes=SEMANTIC_CLASSES) -> onnx.ModelProto:
    """Nearest-colour classifier: logit_c = x·p_c − |p_c|²/2 (1×1 Conv), AveragePool 4×4."""
    h, w = SEMANTIC_SIZE
    protos = semantic_prototypes(classes)
    c = protos.shape[0]
    weight = protos.astype(np.float32).reshape(c, 3, 1, 1)
    bias = (-0.5 * (protos ** 2).sum(axis=1)).astype(np.float32)
    g = Builder(name, seed)
    y = g.op("Conv", ["input", g.const(weight, "prototypes"), g.const(bias, "half_norm2")],
             kernel_shape=[1, 1])
    g.op("AveragePool", [y], ["logits"], kernel_shape=[SEMANTIC_POOL] * 2, strides=[SEMANTIC_POOL] * 2)
    return g.model([image_input("input", h, w)],
                   [out_info("logits", ["batch", c, h // SEMANTIC_POOL, w // SEMANTIC_POOL])])


# Planted row segmenter (pipeline P5, examples/row): a linear colour rule on raw pixels,
# logit_c = 0.1 * (A_c . rgb + b_c) — the same rule the Rust test row
# (server/cutpose-core/tests/common/row.rs, `class_logits`) paints its colours for.
ROW_CLASSES = ["background", "fruit", "ribbon-blue", "ribbon-yellow"]
ROW_RULE = [((0, 0, 0), 0.0), ((1, -1, 0), -80.0), ((-1, -1, 2), -150.0), ((1, 1, -2), -250.0)]
ROW_SIZE = (256, 320)  # (h, w) of the example row's images
ROW_COLOURS = [(50, 120, 45), (210, 40, 38), (40, 70, 215), (232, 212, 40)]


def build_planted_row_semantic(name: str, seed: int) -> onnx.ModelProto:
    """Row segmenter: the colour rule on the ImageNet-normalised input as one 1×1 Conv."""
    h, w = ROW_SIZE
    a = np.array([r for r, _ in ROW_RULE], dtype=np.float64)
    b = np.array([c for _, c in ROW_RULE], dtype=np.float64)
    std, mean = np.array(IMAGENET_STD), np.array(IMAGENET_MEAN)
    weight = (0.1 * a * std).astype(np.float32).reshape(len(ROW_RULE), 3, 1, 1)
    bias = (0.1 * (a @ mean + b)).astype(np.float32)
    g = Builder(name, seed)
    g.op("Conv", ["input", g.const(weight, "rule"), g.const(bias, "rule_bias")], ["logits"], kernel_shape=[1, 1])
    return g.model([image_input("input", h, w)], [out_info("logits", ["batch", len(ROW_RULE), h, w])])


def row_semantic_truth() -> dict:
    h, w = ROW_SIZE
    return {
        "file": "planted/row-seg-semantic.onnx",
        "format": "semantic",
        "input": "input",
        "input_size": [h, w],
        "output": "logits",
        "output_size": [h, w],
        "input_independent": False,
        "classifier": "logit_c = 0.1 * (A_c . rgb + b_c) on 0-255 pixels (1x1 Conv on the "
                      "ImageNet-normalised input)",
        "classes": [{"id": i, "name": n, "a": list(r), "b": c, "example_rgb": list(ROW_COLOURS[i])}
                    for i, (n, (r, c)) in enumerate(zip(ROW_CLASSES, ROW_RULE))],
    }


def detector_truth(file: str, names, boxes, keypoints=None) -> dict:
    h, w = DET_SIZE
    layout, n = anchor_layout(h, w)
    entries = []
    box_a = xyxy(boxes[0][4])
    for i, (bid, stride, gx, gy, box, score, fate) in enumerate(boxes):
        e = {
            "id": bid,
            "anchor": anchor_index(h, w, stride, gx, gy),
            "stride": stride,
            "cell_xy": [gx, gy],
            "class_id": 0,
            "class": names[0],
            "cxcywh": list(box),
            "xyxy": xyxy(box),
            "score": score,
            "fate": fate,
        }
        if i > 0:
            e["iou_with_A"] = round(iou(box_a, xyxy(box)), 6)
        if keypoints is not None:
            e["keypoints"] = [{"index": j, "name": KEYPOINTS[j], "xy": [x, y], "visibility": v}
                              for j, (x, y, v) in enumerate(keypoints[i])]
        entries.append(e)
    kept = [e for e in entries if e["fate"] == "kept"]
    return {
        "file": file,
        "format": "yolov8-pose" if keypoints is not None else "yolov8",
        "input": "images",
        "input_size": [h, w],
        "classes": list(names),
        "num_anchors": n,
        "anchor_grids": layout,
        "input_independent": True,
        "background": {
            "score_logit": BACKGROUND_LOGIT,
            "score": sigmoid_f32(BACKGROUND_LOGIT),
            "box": "cx, cy = anchor centre, w = h = stride (input pixels)",
            **({"keypoints": "x, y = anchor centre, visibility = background score"}
               if keypoints is not None else {}),
        },
        "boxes": entries,
        "expected_after_nms": {
            "conf": 0.25, "iou": 0.7,
            "detections": [{"id": e["id"], "xyxy": e["xyxy"], "score": e["score"],
                            "class_id": e["class_id"]} for e in kept],
        },
    }


def pose_keypoints():
    return [[(x, y, POSE_VISIBILITY) for x, y in POSE_KEYPOINTS]]


def simcc_truth() -> dict:
    kps = []
    for j, ((x, y), p) in enumerate(SIMCC_KEYPOINTS):
        kps.append({"index": j, "name": KEYPOINTS[j], "xy": [x, y],
                    "bin_x": int(x * SIMCC_SPLIT), "bin_y": int(y * SIMCC_SPLIT), "peak": p})
    return {
        "file": "planted/pedicel-simcc.onnx",
        "format": "simcc",
        "input": "input",
        "input_size": [256, 192],
        "split_ratio": SIMCC_SPLIT,
        "bins_x": 384,
        "bins_y": 512,
        "input_independent": True,
        "logits": "0 everywhere except, per keypoint, the peak at bin_x (simcc_x) and bin_y "
                  "(simcc_y) and symmetric smaller neighbours",
        "neighbours": [{"offset": o, "fraction_of_peak": f} for o, f in SIMCC_NEIGHBOURS],
        "decode": "xy = argmax bin / split_ratio (crop pixels); score = min(max_x, max_y) = "
                  "mean(max_x, max_y) = peak",
        "keypoints": kps,
    }


def semantic_truth(file: str = "planted/grape-stem-semantic.onnx", classes=SEMANTIC_CLASSES) -> dict:
    protos = semantic_prototypes(classes)
    names = [n for n, _ in classes]
    h, w = SEMANTIC_SIZE
    return {
        "file": file,
        "format": "semantic",
        "input": "input",
        "input_size": [h, w],
        "output": "logits",
        "output_size": [h // SEMANTIC_POOL, w // SEMANTIC_POOL],
        "input_independent": False,
        "normalisation": {"order": "RGB", "mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD),
                          "formula": "x_c = (pixel_c - mean_c) / std_c, pixels 0-255"},
        "classifier": "logit_c = x . p_c - |p_c|^2 / 2 (1x1 Conv: weight p_c, bias -|p_c|^2/2), "
                      "then AveragePool 4x4 stride 4; argmax = nearest prototype colour",
        "classes": [{"id": i, "name": n, "rgb": list(rgb),
                     "prototype": [round(float(v), 9) for v in protos[i]]}
                    for i, (n, rgb) in enumerate(classes)],
        "example": {
            "image": f"128x128 RGB, quadrants of 64x64: top-left {names[0]}, top-right {names[1]}, "
                     f"bottom-left {names[2]}, bottom-right {names[3]}",
            "expected_argmax": "32x32, quadrants of 16x16: [[0, 1], [2, 3]]",
        },
    }


# --------------------------------------------------------------------------------------
# The colour classifier of pipeline P4 (models/classifier/)
# --------------------------------------------------------------------------------------

# Base colours of the rendered trusses (server/cutpose-core/src/cloud/synthetic.rs).
TRUSS_FRUIT = (205.0, 35.0, 25.0)
TRUSS_STEM = (85.0, 130.0, 45.0)
TRUSS_LEAF = (50.0, 125.0, 40.0)
TRUSS_WALL = (120.0, 105.0, 90.0)
CLASSIFIER_SAMPLES = "classifier/tomato-color-samples.csv"
CLASSIFIER = "classifier/tomato-color-svm.json"


def classifier_samples(seed: int = 301, per_class: int = 300) -> list[tuple[int, int, int, bool]]:
    """Labelled 8-bit colours as the truss renderer makes them: a base colour (fruit tinted
    ±25/±15/±10, a leaf shaded ±15), times the view-angle shade 0.55-1, plus noise of
    sigma 8 levels (Irwin-Hall: 12 uniforms - 6, no libm), clamped and truncated to 8 bits.
    Half tomato; the other half stem, leaf and wall in turn."""
    rs = np.random.RandomState(seed)

    def u(lo: float, hi: float) -> float:
        return lo + (hi - lo) * float(rs.random_sample())

    def pixel(base) -> tuple[int, int, int]:
        shade = 0.55 + 0.45 * float(rs.random_sample())
        out = []
        for c in base:
            noise = sum(float(v) for v in rs.random_sample(12)) - 6.0
            out.append(int(min(255.0, max(0.0, c * shade + 8.0 * noise))))
        return out[0], out[1], out[2]

    samples = []
    for i in range(per_class):
        fruit = (TRUSS_FRUIT[0] + u(-25, 25), TRUSS_FRUIT[1] + u(-15, 15), TRUSS_FRUIT[2] + u(-10, 10))
        samples.append(pixel(fruit) + (True,))
        if i % 3 == 0:
            other = TRUSS_STEM
        elif i % 3 == 1:
            shade = u(-15, 15)
            other = (TRUSS_LEAF[0] + shade, TRUSS_LEAF[1] + shade, TRUSS_LEAF[2] + shade * 0.5)
        else:
            other = TRUSS_WALL
        samples.append(pixel(other) + (False,))
    return samples


def train_linear_svm(samples, c: float = 1.0, max_epochs: int = 200, tolerance: float = 0.01,
                     seed: int = 0x5EED) -> tuple[list[float], float]:
    """The solver of `cutpose train-svm` (cutpose_core::cloud::svm): dual coordinate descent
    for the L2-regularised hinge loss (Hsieh et al., ICML 2008), the bias as a constant
    feature, class-balanced costs. Plain Python floats (IEEE +, -, *, /; no numpy reductions),
    the pass order from RandomState.permutation: the same bytes on every machine. Returns
    (weights, bias) on channels in [0, 1]."""
    n = len(samples)
    tomato = sum(1 for s in samples if s[3])
    cost = {True: c * n / (2.0 * tomato), False: c * n / (2.0 * (n - tomato))}
    xs = [(r / 255.0, g / 255.0, b / 255.0, 1.0) for r, g, b, _ in samples]
    w = [0.0, 0.0, 0.0, 0.0]
    alpha = [0.0] * n
    rs = np.random.RandomState(seed)
    for _ in range(max_epochs):
        max_pg, min_pg = -math.inf, math.inf
        for i in rs.permutation(n):
            xi, t = xs[i], samples[i][3]
            yi, ub = (1.0 if t else -1.0), cost[t]
            g = yi * (w[0] * xi[0] + w[1] * xi[1] + w[2] * xi[2] + w[3] * xi[3]) - 1.0
            pg = min(g, 0.0) if alpha[i] <= 0.0 else (max(g, 0.0) if alpha[i] >= ub else g)
            max_pg, min_pg = max(max_pg, pg), min(min_pg, pg)
            if abs(pg) > 1e-12:
                qii = xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2] + xi[3] * xi[3]
                old = alpha[i]
                alpha[i] = min(max(old - g / qii, 0.0), ub)
                step = (alpha[i] - old) * yi
                for k in range(4):
                    w[k] += step * xi[k]
        if max_pg - min_pg < tolerance:
            break
    return w[:3], w[3]


def classifier_files() -> dict[str, str]:
    """The samples CSV (`cutpose train-svm` reads it) and the classifier trained on it, in
    the layout of `ColorClassifier::to_json`."""
    samples = classifier_samples()
    csv = "r,g,b,label\n" + "".join(f"{r},{g},{b},{'tomato' if t else 'other'}\n" for r, g, b, t in samples)
    weights, bias = train_linear_svm(samples)
    svm = {"kind": "linear-svm", "features": "rgb", "weights": weights, "bias": bias}
    return {CLASSIFIER_SAMPLES: csv, CLASSIFIER: json.dumps(svm, indent=2) + "\n"}


# --------------------------------------------------------------------------------------
# The committed set
# --------------------------------------------------------------------------------------


def committed_models():
    """(relative path, builder) of every committed graph; seeds fixed per file."""
    return [
        ("tiny/tomato-yolov8.onnx", lambda: build_yolov8_family(
            "tomato-yolov8", 101, "detect", cls_bias=TINY_PRIORS["tomato-yolov8"])),
        ("tiny/tomato-yolov5.onnx", lambda: build_yolov5(
            "tomato-yolov5", 102, obj_bias=TINY_PRIORS["tomato-yolov5"])),
        ("tiny/tomato-end2end.onnx", lambda: build_end2end(
            "tomato-end2end", 103, cls_bias=TINY_PRIORS["tomato-end2end"])),
        ("tiny/tomato-rtmdet.onnx", lambda: build_rtmdet(
            "tomato-rtmdet", 104, cls_bias=TINY_PRIORS["tomato-rtmdet"])),
        ("tiny/tomato-seg.onnx", lambda: build_yolov8_family(
            "tomato-seg", 105, "segment", cls_bias=TINY_PRIORS["tomato-seg"])),
        ("tiny/tomato-pose.onnx", lambda: build_yolov8_family(
            "tomato-pose", 106, "pose", cls_bias=TINY_PRIORS["tomato-pose"])),
        ("tiny/pedicel-simcc.onnx", lambda: build_simcc("pedicel-simcc", 107)),
        ("tiny/grape-stem-semantic.onnx", lambda: build_semantic("grape-stem-semantic", 108)),
        ("planted/tomato-yolov8.onnx",
         lambda: build_planted_yolov8("planted-tomato-yolov8", 201, ["tomato"], TOMATO_BOXES)),
        ("planted/grape-yolov8.onnx",
         lambda: build_planted_yolov8("planted-grape-yolov8", 202, ["grape"], GRAPE_BOXES)),
        ("planted/pedicel-simcc.onnx", lambda: build_planted_simcc("planted-pedicel-simcc", 203)),
        ("planted/tomato-pose.onnx",
         lambda: build_planted_yolov8("planted-tomato-pose", 204, ["tomato"], TOMATO_BOXES[:1],
                                      task="pose", keypoints=pose_keypoints())),
        ("planted/grape-stem-semantic.onnx",
         lambda: build_planted_semantic("planted-grape-stem-semantic", 205)),
        ("planted/apple-yolov8.onnx",
         lambda: build_planted_yolov8("planted-apple-yolov8", 206, ["apple"], APPLE_BOXES)),
        ("planted/apple-branch-semantic.onnx",
         lambda: build_planted_semantic("planted-apple-branch-semantic", 207, APPLE_SEMANTIC_CLASSES)),
        ("planted/row-seg-semantic.onnx",
         lambda: build_planted_row_semantic("planted-row-seg-semantic", 208)),
    ]


def truth() -> dict:
    return {
        "schema": 1,
        "generator": "models/generate.py",
        "note": "Planted outputs; every value is stored as float32, so compare against "
                "f32(value). Pixel values are in model input pixels.",
        "models": {
            "tomato-yolov8": detector_truth("planted/tomato-yolov8.onnx", ["tomato"], TOMATO_BOXES),
            "grape-yolov8": detector_truth("planted/grape-yolov8.onnx", ["grape"], GRAPE_BOXES),
            "tomato-pose": detector_truth("planted/tomato-pose.onnx", ["tomato"], TOMATO_BOXES[:1],
                                          keypoints=pose_keypoints()),
            "pedicel-simcc": simcc_truth(),
            "grape-stem-semantic": semantic_truth(),
            "apple-yolov8": detector_truth("planted/apple-yolov8.onnx", ["apple"], APPLE_BOXES),
            "apple-branch-semantic": semantic_truth("planted/apple-branch-semantic.onnx", APPLE_SEMANTIC_CLASSES),
            "row-seg-semantic": row_semantic_truth(),
        },
    }


def generate(root: Path) -> list[str]:
    """Writes every committed file under `root`; returns their relative paths."""
    written = []
    for rel, build in committed_models():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(serialize(build()))
        written.append(rel)
    rel = "planted/truth.json"
    (root / rel).write_text(json.dumps(truth(), indent=2) + "\n")
    written.append(rel)
    for rel, text in classifier_files().items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
        written.append(rel)
    return written


def committed_files(root: Path) -> set[str]:
    found = set()
    for sub in ("tiny", "planted", "classifier"):
        for p in (root / sub).glob("*"):
            if p.is_file():
                found.add(p.relative_to(root).as_posix())
    return found


def check() -> int:
    with tempfile.TemporaryDirectory(prefix="cutpose-generate-") as tmp:
        fresh = Path(tmp)
        expected = set(generate(fresh))
        present = committed_files(HERE)
        bad = []
        for rel in sorted(expected | present):
            if rel not in present:
                bad.append(f"{rel}: missing from models/")
            elif rel not in expected:
                bad.append(f"{rel}: not produced by the generator")
            elif (HERE / rel).read_bytes() != (fresh / rel).read_bytes():
                bad.append(f"{rel}: differs from a fresh generation")
    if bad:
        print("models/generate.py --check: committed models are stale; run `python models/generate.py`:")
        for line in bad:
            print("  " + line)
        return 1
    print(f"models/generate.py --check: {len(expected)} files identical")
    return 0


# --------------------------------------------------------------------------------------
# FLOPs and bench models
# --------------------------------------------------------------------------------------


def count_flops(model: onnx.ModelProto) -> int:
    """2·MACs of the Conv, ConvTranspose and MatMul nodes at batch 1 (elementwise ops,
    softmax, pooling not counted, as thop/Ultralytics do)."""
    inferred = onnx.shape_inference.infer_shapes(model, strict_mode=True)
    shapes = {}
    for vi in list(inferred.graph.input) + list(inferred.graph.value_info) + list(inferred.graph.output):
        shapes[vi.name] = [d.dim_value if d.HasField("dim_value") else 1
                           for d in vi.type.tensor_type.shape.dim]
    weights = {t.name: list(t.dims) for t in model.graph.initializer}
    macs = 0
    for n in model.graph.node:
        if n.op_type == "Conv":
            _, cin_g, kh, kw = weights[n.input[1]]
            macs += math.prod(shapes[n.output[0]]) * cin_g * kh * kw
        elif n.op_type == "ConvTranspose":
            _, cout, kh, kw = weights[n.input[1]]
            macs += math.prod(shapes[n.input[0]]) * cout * kh * kw
        elif n.op_type == "MatMul":
            macs += math.prod(shapes[n.output[0]]) * shapes[n.input[0]][-1]
    return 2 * macs


BENCH_MANIFEST = """\
# cutpose bench model repository: realistic-size random graphs (python models/generate.py --bench)
# Not committed. yolov8n-like.onnx: {det_gflops:.2f} GFLOPs at 640x640; simcc-like.onnx:
# {kpt_gflops:.2f} GFLOPs at 256x192 (2·MACs, batch 1).
[[models]]
name = "yolov8n-like"
role = "detector"
format = "yolov8"
file = "yolov8n-like.onnx"
classes = ["tomato"]

[[models]]
name = "yolov8n-like-4"
role = "detector"
format = "yolov8"
file = "yolov8n-like-4.onnx"
classes = ["tomato"]

[[models]]
name = "simcc-like"
role = "keypoints"
format = "simcc"
file = "simcc-like.onnx"
keypoints = ["branch_point", "abscission", "calyx", "fruit_center"]

# yolov8n-like-4 (four planted boxes whatever the image) so that `cutpose score` and
# scripts/bench_score have the same four crops per frame to run through simcc-like.
[pipelines.tomato]
detector = "yolov8n-like-4"
keypoints = "simcc-like"
"""


# Four well-separated tomatoes for the request benchmark: input pixels of a 640x480 frame
# letterboxed into 640x640 (r = 1, 80 px of padding on top), (stride, gx, gy) anchor cells.
BENCH_FOUR_BOXES = [(f"T{i}", 16, (cx // 16), 20, (float(cx), 320.0, 80.0, 160.0), 0.9, 0)
                    for i, cx in enumerate((120, 264, 408, 552))]


def build_bench_four(name: str, seed: int) -> onnx.ModelProto:
    """The YOLOv8n-like detector with its output overlaid by four planted boxes: the whole
    network still runs (its output is scaled by 1e-6, not dropped, so no optimiser can
    remove it), but exactly four boxes pass conf 0.25, so the request benchmark has four
    targets whatever the image."""
    m = build_yolov8_family(name, seed, "detect", h=640, w=640, widths=(16, 32, 64, 128, 256),
                            head=64, depth=2, extra=BENCH_DET_EXTRA, neck=True, cls_bias=BENCH_DET_CLS_BIAS,
                            description="Ultralytics YOLOv8n-like detect model, four planted boxes "
                                        "(cutpose bench)")
    for node in m.graph.node:
        for i, o in enumerate(node.output):
            if o == "output0":
                node.output[i] = "raw_output0"
    planted = planted_rows(640, 640, 1, BENCH_FOUR_BOXES)
    scale = onnx.helper.make_tensor("raw_scale", onnx.TensorProto.FLOAT, [], [1e-6])
    plant = onnx.numpy_helper.from_array(planted, "planted_rows")
    m.graph.initializer.extend([scale, plant])
    m.graph.node.extend([
        onnx.helper.make_node("Mul", ["raw_output0", "raw_scale"], ["scaled_output0"]),
        onnx.helper.make_node("Add", ["scaled_output0", "planted_rows"], ["output0"]),
    ])
    return m


def bench_models():
    return [
        ("yolov8n-like-4.onnx", lambda: build_bench_four("yolov8n-like-4", 301)),
        ("yolov8n-like.onnx", lambda: build_yolov8_family(
            "yolov8n-like", 301, "detect", h=640, w=640, widths=(16, 32, 64, 128, 256),
            head=64, depth=2, extra=BENCH_DET_EXTRA, neck=True, cls_bias=BENCH_DET_CLS_BIAS,
            description="Ultralytics YOLOv8n-like detect model (cutpose bench, random weights)")),
        ("simcc-like.onnx", lambda: build_simcc(
            "simcc-like", 302, widths=BENCH_KPT_WIDTHS, extra=BENCH_KPT_EXTRA, hidden=256, mlp=1)),
    ]


BENCH_DET_EXTRA = (0, 1, 2, 2, 2)  # extra 3×3 Conv+SiLU per backbone stage
# The deep random stack gives nearly constant class logits (about -0.4 ± 0.15); this prior
# puts a few hundred of the 8400 anchors of a noise image over conf 0.25, so NMS has work.
BENCH_DET_CLS_BIAS = -1.0
BENCH_KPT_WIDTHS = (32, 64, 128, 256, 512)
BENCH_KPT_EXTRA = 1


def bench(out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    flops = {}
    for rel, build in bench_models():
        m = build()
        flops[rel] = count_flops(m)
        (out / rel).write_bytes(serialize(m))
        size = (out / rel).stat().st_size
        print(f"{out / rel}: {flops[rel] / 1e9:.2f} GFLOPs (2·MACs, batch 1), "
              f"{size / 1e6:.1f} MB")
    (out / "manifest.toml").write_text(BENCH_MANIFEST.format(
        det_gflops=flops["yolov8n-like.onnx"] / 1e9, kpt_gflops=flops["simcc-like.onnx"] / 1e9))
    print(f"{out / 'manifest.toml'}: pipeline 'tomato' = yolov8n-like-4 + simcc-like")
    return 0


# --------------------------------------------------------------------------------------
# Self-test (onnxruntime on the committed files)
# --------------------------------------------------------------------------------------

ULTRALYTICS_KEYS = ["description", "author", "version", "stride", "task", "head", "batch",
                    "imgsz", "names", "args", "channels", "end2end"]
ROLES = {"detector", "keypoints", "instance_segmenter", "semantic_segmenter", "color_classifier"}
FORMATS = {"yolov8", "yolov5", "yolo-end2end", "yolov8-seg", "yolov8-pose", "rtmdet", "simcc",
           "semantic", "linear-svm"}


class SelfTest:
    def __init__(self, root: Path):
        import onnxruntime as ort

        self.ort = ort
        self.root = root
        self.failures: list[str] = []
        self.checks = 0
        self.rs = np.random.RandomState(12345)

    def expect(self, ok, what: str):
        self.checks += 1
        if not ok:
            self.failures.append(what)
            print("  FAIL " + what)

    def session(self, rel: str):
        opts = self.ort.SessionOptions()
        opts.intra_op_num_threads = 1
        return self.ort.InferenceSession(str(self.root / rel), opts, providers=["CPUExecutionProvider"])

    def images(self, batch: int, h: int, w: int, kind: str = "ultralytics") -> np.ndarray:
        """Two different seeded images per call: uniform noise and blocky noise."""
        noise = self.rs.random_sample((batch, 3, h, w))
        blocks = np.repeat(np.repeat(self.rs.random_sample((batch, 3, h // 16, w // 16)), 16, 2), 16, 3)
        x = np.where(np.arange(batch)[:, None, None, None] % 2 == 0, noise, blocks)
        if kind == "imagenet":
            x = (x * 255.0 - np.array(IMAGENET_MEAN)[:, None, None]) / np.array(IMAGENET_STD)[:, None, None]
        return x.astype(np.float32)

    def run(self, rel: str, x: np.ndarray):
        s = self.session(rel)
        return s, s.run(None, {s.get_inputs()[0].name: x})

    def io(self, rel: str, s, inputs, outputs):
        got_in = [(i.name, i.type, i.shape) for i in s.get_inputs()]
        got_out = [(o.name, o.type, o.shape) for o in s.get_outputs()]
        self.expect(got_in == inputs, f"{rel}: inputs {got_in} != {inputs}")
        self.expect(got_out == outputs, f"{rel}: outputs {got_out} != {outputs}")

    def header(self, rel: str, metadata: dict[str, str] | None):
        m = onnx.load(str(self.root / rel))
        self.expect(m.producer_name == PRODUCER_NAME, f"{rel}: producer_name {m.producer_name!r}")
        self.expect(m.ir_version == IR_VERSION, f"{rel}: ir_version {m.ir_version}")
        self.expect([(o.domain, o.version) for o in m.opset_import] == [("", OPSET)],
                    f"{rel}: opset {m.opset_import}")
        props = {p.key: p.value for p in m.metadata_props}
        if metadata is None:
            self.expect(props == {}, f"{rel}: unexpected metadata {props}")
        else:
            for key, value in metadata.items():
                self.expect(props.get(key) == value, f"{rel}: metadata {key}={props.get(key)!r}, want {value!r}")
            self.expect(set(props) == set(metadata), f"{rel}: metadata keys {sorted(props)}")
        size = (self.root / rel).stat().st_size
        self.expect(size < 1_000_000, f"{rel}: {size} bytes, over 1 MB")
        return size

    def batch_consistent(self, rel: str, x: np.ndarray, outs):
        """Each image's result does not depend on the other images of the batch."""
        _, single = self.run(rel, x[1:2])
        for o_b, o_1 in zip(outs, single):
            self.expect(np.allclose(o_b[1:2], o_1, rtol=1e-4, atol=1e-3),
                        f"{rel}: batch item 1 differs from the same image run alone")

    # -- tiny --------------------------------------------------------------------------

    def tiny(self):
        md_common = dict(author="Ultralytics", version=ULTRALYTICS_VERSION, stride="32", batch="1",
                         imgsz="[320, 320]", names="{0: 'tomato'}", channels="3",
                         args="{'batch': 1, 'half': False, 'dynamic': True, 'simplify': False, "
                              "'nms': None, 'opset': 17}")
        ft = "tensor(float)"
        img = ("images", ft, ["batch", 3, 320, 320])
        x = self.images(2, 320, 320)

        def md(task, head, e2e="False", **extra):
            return dict(md_common, task=task, head=head, end2end=e2e, **extra)

        # yolov8 detect / seg / pose
        for rel, task, head, ch, extra in [
            ("tiny/tomato-yolov8.onnx", "detect", "Detect", 5, {}),
            ("tiny/tomato-seg.onnx", "segment", "Segment", 37, {}),
            ("tiny/tomato-pose.onnx", "pose", "Pose", 17, {"kpt_shape": "[4, 3]"}),
        ]:
            want = md(task, head, **extra)
            m = onnx.load(str(self.root / rel))
            want["description"] = {p.key: p.value for p in m.metadata_props}.get("description", "")
            self.expect(want["description"].startswith("Ultralytics "), f"{rel}: description")
            size = self.header(rel, want)
            s, outs = self.run(rel, x)
            outputs = [("output0", ft, ["batch", ch, 2100])]
            if task == "segment":
                outputs.append(("output1", ft, ["batch", 32, 80, 80]))
            self.io(rel, s, [img], outputs)
            o = outs[0]
            self.expect(o.shape == (2, ch, 2100) and np.isfinite(o).all(), f"{rel}: output0 {o.shape}")
            self.expect((o[:, 2:4] >= 0).all(), f"{rel}: negative w/h")
            self.expect(((o[:, 4] >= 0) & (o[:, 4] <= 1)).all(), f"{rel}: scores outside [0, 1]")
            if task == "segment":
                self.expect(outs[1].shape == (2, 32, 80, 80), f"{rel}: protos {outs[1].shape}")
            if task == "pose":
                v = o[:, 5 + 2::3]
                self.expect(((v >= 0) & (v <= 1)).all(), f"{rel}: visibility outside [0, 1]")
            self.batch_consistent(rel, x, outs)
            print(f"  ok {rel} ({size} B): output0 {list(o.shape)}, anchors over conf 0.25 per "
                  f"image {(o[:, 4] > 0.25).sum(axis=1).tolist()}")

        # yolov5 (static batch 1)
        rel = "tiny/tomato-yolov5.onnx"
        size = self.header(rel, {"stride": "32", "names": "{0: 'tomato'}"})
        s, outs = self.run(rel, x[:1])
        self.io(rel, s, [("images", ft, [1, 3, 320, 320])], [("output0", ft, [1, 6300, 6])])
        o = outs[0]
        self.expect(o.shape == (1, 6300, 6) and np.isfinite(o).all(), f"{rel}: {o.shape}")
        self.expect(((o[..., 4:] >= 0) & (o[..., 4:] <= 1)).all(), f"{rel}: obj/cls outside [0, 1]")
        self.expect((o[..., 2:4] >= 0).all(), f"{rel}: negative w/h")
        conf = o[0, :, 4] * o[0, :, 5]
        print(f"  ok {rel} ({size} B): output0 {list(o.shape)}, rows with obj·cls over 0.25: "
              f"{int((conf > 0.25).sum())}")

        # end2end
        rel = "tiny/tomato-end2end.onnx"
        m = onnx.load(str(self.root / rel))
        want = md("detect", "Detect", e2e="True",
                  description={p.key: p.value for p in m.metadata_props}.get("description", ""))
        size = self.header(rel, want)
        s, outs = self.run(rel, x)
        self.io(rel, s, [img], [("output0", ft, ["batch", 300, 6])])
        o = outs[0]
        self.expect(o.shape == (2, 300, 6) and np.isfinite(o).all(), f"{rel}: {o.shape}")
        self.expect((o[..., 2] >= o[..., 0]).all() and (o[..., 3] >= o[..., 1]).all(), f"{rel}: x2<x1")
        self.expect((np.diff(o[..., 4], axis=1) <= 0).all(), f"{rel}: scores not sorted")
        self.expect((o[..., 5] == 0).all(), f"{rel}: class not 0")
        self.batch_consistent(rel, x, outs)
        print(f"  ok {rel} ({size} B): output0 {list(o.shape)}, rows over 0.25 "
              f"{(o[..., 4] > 0.25).sum(axis=1).tolist()}")

        # rtmdet
        rel = "tiny/tomato-rtmdet.onnx"
        size = self.header(rel, None)
        xm = self.images(2, 320, 320)
        s, outs = self.run(rel, xm)
        # The file declares the N axis symbolic ("num_dets", like mmdeploy); onnxruntime's
        # shape inference resolves it to the TopK size and reports 100.
        declared = [[d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim]
                    for o in onnx.load(str(self.root / rel)).graph.output]
        self.expect(declared == [["batch", "num_dets", 5], ["batch", "num_dets"]], f"{rel}: declared {declared}")
        self.io(rel, s, [("input", ft, ["batch", 3, 320, 320])],
                [("dets", ft, ["batch", 100, 5]), ("labels", "tensor(int64)", ["batch", 100])])
        dets, labels = outs
        self.expect(dets.shape == (2, 100, 5) and labels.shape == (2, 100), f"{rel}: {dets.shape} {labels.shape}")
        self.expect(labels.dtype == np.int64 and (labels == 0).all(), f"{rel}: labels")
        self.expect((dets[..., :4] >= 0).all() and (dets[..., :4] <= 320).all(), f"{rel}: boxes outside image")
        self.expect((dets[..., 2] >= dets[..., 0]).all() and (dets[..., 3] >= dets[..., 1]).all(), f"{rel}: x2<x1")
        self.batch_consistent(rel, xm, outs)
        print(f"  ok {rel} ({size} B): dets {list(dets.shape)}, labels {list(labels.shape)} int64, "
              f"over 0.25 {(dets[..., 4] > 0.25).sum(axis=1).tolist()}")

        # simcc
        rel = "tiny/pedicel-simcc.onnx"
        size = self.header(rel, None)
        xs = self.images(2, 256, 192, "imagenet")
        s, outs = self.run(rel, xs)
        self.io(rel, s, [("input", ft, ["batch", 3, 256, 192])],
                [("simcc_x", ft, ["batch", 4, 384]), ("simcc_y", ft, ["batch", 4, 512])])
        self.expect(outs[0].shape == (2, 4, 384) and outs[1].shape == (2, 4, 512), f"{rel}: shapes")
        self.batch_consistent(rel, xs, outs)
        print(f"  ok {rel} ({size} B): simcc_x {list(outs[0].shape)}, simcc_y {list(outs[1].shape)}")

        # semantic
        rel = "tiny/grape-stem-semantic.onnx"
        size = self.header(rel, None)
        xs = self.images(2, 128, 128, "imagenet")
        s, outs = self.run(rel, xs)
        self.io(rel, s, [("input", ft, ["batch", 3, 128, 128])], [("logits", ft, ["batch", 4, 32, 32])])
        self.expect(outs[0].shape == (2, 4, 32, 32), f"{rel}: shape")
        self.batch_consistent(rel, xs, outs)
        print(f"  ok {rel} ({size} B): logits {list(outs[0].shape)}")

    # -- planted -----------------------------------------------------------------------

    def planted(self):
        t = json.loads((self.root / "planted/truth.json").read_text())
        self.expect(t == json.loads(json.dumps(truth())), "planted/truth.json differs from the generator's")
        ft = "tensor(float)"
        for key in ("tomato-yolov8", "grape-yolov8", "tomato-pose", "apple-yolov8"):
            e = t["models"][key]
            rel = e["file"]
            pose = e["format"] == "yolov8-pose"
            m = onnx.load(str(self.root / rel))
            props = {p.key: p.value for p in m.metadata_props}
            want = dict(description=props.get("description", ""), author="Ultralytics",
                        version=ULTRALYTICS_VERSION, stride="32", task="pose" if pose else "detect",
                        head="Pose" if pose else "Detect", batch="1", imgsz="[320, 320]",
                        names=names_literal(e["classes"]), channels="3", end2end="False",
                        args="{'batch': 1, 'half': False, 'dynamic': True, 'simplify': False, "
                             "'nms': None, 'opset': 17}")
            if pose:
                want["kpt_shape"] = "[4, 3]"
            size = self.header(rel, want)
            x = self.images(2, 320, 320)
            s, (o,) = self.run(rel, x)
            ch = 5 + (12 if pose else 0)
            self.io(rel, s, [("images", ft, ["batch", 3, 320, 320])], [("output0", ft, ["batch", ch, 2100])])
            self.expect(o.shape == (2, ch, e["num_anchors"]), f"{rel}: {o.shape}")
            self.expect(np.array_equal(o[0], o[1]), f"{rel}: batch rows differ")
            _, (o2,) = self.run(rel, self.images(1, 320, 320) * 0.5 + 0.25)
            self.expect(np.array_equal(o[:1], o2), f"{rel}: output depends on the input")
            rows = o[0].T  # [N, C]
            planted = {b["anchor"] for b in e["boxes"]}
            bg = np.array([i not in planted for i in range(rows.shape[0])])
            self.expect((rows[bg, 4] == np.float32(e["background"]["score"])).all(), f"{rel}: background scores")
            for b in e["boxes"]:
                r = rows[b["anchor"]]
                self.expect(np.array_equal(r[:4], np.float32(b["cxcywh"])), f"{rel}: box {b['id']} {r[:4]}")
                self.expect(r[4] == np.float32(b["score"]), f"{rel}: score {b['id']} {r[4]}")
                for kp in b.get("keypoints", []):
                    got = r[5 + 3 * kp["index"]: 8 + 3 * kp["index"]]
                    self.expect(np.array_equal(got, np.float32(kp["xy"] + [kp["visibility"]])),
                                f"{rel}: keypoint {kp['name']} {got}")
            kept = reference_nms(rows[:, :4], rows[:, 4], e["expected_after_nms"]["conf"],
                                 e["expected_after_nms"]["iou"])
            want_kept = [d["xyxy"] + [d["score"]] for d in e["expected_after_nms"]["detections"]]
            self.expect(np.allclose(np.array(kept, dtype=np.float32).reshape(-1, 5),
                                    np.array(want_kept, dtype=np.float32).reshape(-1, 5)),
                        f"{rel}: NMS keeps {kept}, want {want_kept}")
            print(f"  ok {rel} ({size} B): {len(e['boxes'])} planted boxes, NMS(conf 0.25, IoU 0.7) keeps "
                  f"{[d['id'] for d in e['expected_after_nms']['detections']]}")

        # simcc
        e = t["models"]["pedicel-simcc"]
        rel = e["file"]
        size = self.header(rel, None)
        x = self.images(2, 256, 192, "imagenet")
        s, (lx, ly) = self.run(rel, x)
        self.io(rel, s, [("input", ft, ["batch", 3, 256, 192])],
                [("simcc_x", ft, ["batch", 4, 384]), ("simcc_y", ft, ["batch", 4, 512])])
        self.expect(np.array_equal(lx[0], lx[1]) and np.array_equal(ly[0], ly[1]), f"{rel}: batch rows differ")
        _, (lx2, _) = self.run(rel, x[:1] * 0.1)
        self.expect(np.array_equal(lx[:1], lx2), f"{rel}: output depends on the input")
        for kp in e["keypoints"]:
            j = kp["index"]
            bx, by = int(np.argmax(lx[0, j])), int(np.argmax(ly[0, j]))
            xy = [bx / e["split_ratio"], by / e["split_ratio"]]
            score = min(float(lx[0, j].max()), float(ly[0, j].max()))
            self.expect((bx, by) == (kp["bin_x"], kp["bin_y"]) and xy == kp["xy"],
                        f"{rel}: keypoint {kp['name']} decodes to bins {(bx, by)}")
            self.expect(score == f32(kp["peak"]), f"{rel}: keypoint {kp['name']} score {score}")
            n_nonzero = int((lx[0, j] != 0).sum()), int((ly[0, j] != 0).sum())
            self.expect(n_nonzero == (1 + 2 * len(e["neighbours"]),) * 2, f"{rel}: nonzero bins {n_nonzero}")
        print(f"  ok {rel} ({size} B): 4 keypoints decode to "
              f"{[kp['xy'] for kp in e['keypoints']]} (crop px)")

        # semantic
        for key in ("grape-stem-semantic", "apple-branch-semantic"):
            self.planted_semantic(t["models"][key], ft)
        self.planted_row(t["models"]["row-seg-semantic"], ft)

    def planted_semantic(self, e: dict, ft: str):
        rel = e["file"]
        size = self.header(rel, None)
        rgb = np.zeros((128, 128, 3), dtype=np.float64)
        cols = [c["rgb"] for c in e["classes"]]
        rgb[:64, :64], rgb[:64, 64:], rgb[64:, :64], rgb[64:, 64:] = cols
        noisy = np.clip(rgb + self.rs.uniform(-20, 20, rgb.shape), 0, 255)
        # A finer pattern: 4×4 pixel tiles of random classes.
        tiles = self.rs.randint(0, 4, size=(32, 32))
        fine = np.array(cols, dtype=np.float64)[np.repeat(np.repeat(tiles, 4, 0), 4, 1)]
        mean, std = np.array(e["normalisation"]["mean"]), np.array(e["normalisation"]["std"])
        batch = np.stack([((im - mean) / std).transpose(2, 0, 1) for im in (rgb, noisy, fine)]).astype(np.float32)
        s, (logits,) = self.run(rel, batch)
        self.io(rel, s, [("input", ft, ["batch", 3, 128, 128])], [("logits", ft, ["batch", 4, 32, 32])])
        quad = np.zeros((32, 32), dtype=np.int64)
        quad[:16, 16:], quad[16:, :16], quad[16:, 16:] = 1, 2, 3
        am = logits.argmax(axis=1)
        self.expect((am[0] == quad).all(), f"{rel}: quadrant image misclassified")
        self.expect((am[1] == quad).all(), f"{rel}: noisy quadrant image misclassified")
        self.expect((am[2] == tiles).all(), f"{rel}: tile image misclassified")
        print(f"  ok {rel} ({size} B): colour quadrants, noisy quadrants and 4×4 tiles classified right")

    def planted_row(self, e: dict, ft: str):
        """The row segmenter: four vertical bands of the example colours."""
        rel = e["file"]
        size = self.header(rel, None)
        h, w = e["input_size"]
        rgb = np.zeros((h, w, 3), dtype=np.float64)
        for i, c in enumerate(e["classes"]):
            rgb[:, i * w // 4:(i + 1) * w // 4] = c["example_rgb"]
        mean, std = np.array(IMAGENET_MEAN), np.array(IMAGENET_STD)
        batch = ((rgb - mean) / std).transpose(2, 0, 1)[None].astype(np.float32)
        s, (logits,) = self.run(rel, batch)
        self.io(rel, s, [("input", ft, ["batch", 3, h, w])], [("logits", ft, ["batch", 4, h, w])])
        am = logits.argmax(axis=1)[0]
        want = np.repeat(np.arange(4), w // 4)[None].repeat(h, 0)
        self.expect((am == want).all(), f"{rel}: colour bands misclassified")
        pix = np.array(e["classes"][1]["example_rgb"], dtype=np.float64)
        rule = 0.1 * (np.array(e["classes"][1]["a"]) @ pix + e["classes"][1]["b"])
        self.expect(abs(float(logits[0, 1, 0, w // 4]) - rule) < 1e-3, f"{rel}: fruit logit {logits[0, 1, 0, w // 4]}")
        print(f"  ok {rel} ({size} B): background, fruit and both ribbon colours classified right")

    # -- manifest ----------------------------------------------------------------------

    def manifest(self):
        rel = "manifest.toml"
        m = tomllib.loads((self.root / rel).read_text())
        names = [e["name"] for e in m["models"]]
        self.expect(len(names) == len(set(names)), f"{rel}: duplicate names")
        listed = set()
        for e in m["models"]:
            self.expect(e.get("role") in ROLES, f"{rel}: {e['name']}: role {e.get('role')}")
            self.expect(e.get("format") in FORMATS, f"{rel}: {e['name']}: format {e.get('format')}")
            self.expect((self.root / e["file"]).is_file(), f"{rel}: {e['name']}: no file {e['file']}")
            listed.add(e["file"])
        every = {p for p in committed_files(self.root) if p.endswith(".onnx")}
        self.expect(every <= listed, f"{rel}: not listed: {sorted(every - listed)}")
        for pname, p in m.get("pipelines", {}).items():
            for stage, model in p.items():
                self.expect(model in names, f"{rel}: pipeline {pname}.{stage} names unknown model {model}")
        print(f"  ok {rel}: {len(names)} models, pipelines {sorted(m.get('pipelines', {}))}")

    # -- classifier (P4) ------------------------------------------------------------------

    def classifier(self):
        svm = json.loads((self.root / CLASSIFIER).read_text())
        self.expect(svm.get("kind") == "linear-svm" and svm.get("features") == "rgb", f"{CLASSIFIER}: kind")
        w, b = svm["weights"], svm["bias"]

        def tomato(rgb) -> bool:
            return sum(wk * v / 255.0 for wk, v in zip(w, rgb)) + b > 0.0

        rows = (self.root / CLASSIFIER_SAMPLES).read_text().splitlines()[1:]
        samples = [(int(r), int(g), int(bl), label == "tomato") for r, g, bl, label in (x.split(",") for x in rows)]
        right = sum(1 for s in samples if tomato(s[:3]) == s[3])
        self.expect(right >= 0.98 * len(samples), f"{CLASSIFIER}: {right}/{len(samples)} samples right")
        for shade in (0.55, 1.0):
            self.expect(tomato([c * shade for c in TRUSS_FRUIT]), f"{CLASSIFIER}: fruit at shade {shade}")
            for other in (TRUSS_STEM, TRUSS_LEAF, TRUSS_WALL):
                self.expect(not tomato([c * shade for c in other]), f"{CLASSIFIER}: {other} at shade {shade}")
        print(f"  ok {CLASSIFIER}: {right}/{len(samples)} samples right, palette separated")

    def all(self) -> int:
        print("tiny/")
        self.tiny()
        print("planted/")
        self.planted()
        print("classifier/")
        self.classifier()
        print("manifest")
        self.manifest()
        if self.failures:
            print(f"models/generate.py --selftest: {len(self.failures)} of {self.checks} checks failed")
            return 1
        print(f"models/generate.py --selftest: all {self.checks} checks passed")
        return 0


def reference_nms(boxes_cxcywh: np.ndarray, scores: np.ndarray, conf: float, iou_thr: float):
    """Greedy single-class NMS; returns [[x1, y1, x2, y2, score], ...] of the kept boxes."""
    order = [i for i in np.argsort(-scores, kind="stable") if scores[i] >= conf]
    kept = []
    for i in order:
        b = xyxy([float(v) for v in boxes_cxcywh[i]])
        if all(iou(b, k[:4]) <= iou_thr for k in kept):
            kept.append(b + [float(scores[i])])
    return kept


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true", help="compare committed files with a fresh generation")
    mode.add_argument("--selftest", action="store_true", help="run the committed files through onnxruntime")
    mode.add_argument("--bench", action="store_true", help="write realistic-size graphs (not committed)")
    ap.add_argument("--out", type=Path, default=HERE / "bench", help="folder for --bench (default models/bench)")
    args = ap.parse_args(argv)
    if args.check:
        return check()
    if args.selftest:
        return SelfTest(HERE).all()
    if args.bench:
        return bench(args.out)
    for rel in generate(HERE):
        print(f"wrote models/{rel} ({(HERE / rel).stat().st_size} B)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
