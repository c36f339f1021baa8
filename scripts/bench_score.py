#!/usr/bin/env python3
"""`cutpose score` against a plain Python loop over the same folder and models.

    python scripts/bench_score.py loop DIR --models models/bench --out OUT
        the Python loop alone: one JSON line per frame in OUT/frames.jsonl
    python scripts/bench_score.py make-frames DIR --frames 64
        writes DIR/fNNN.png + fNNN_depth.png + camera.json from examples/frame/
    python scripts/bench_score.py compare [--frames 64] [--repeats 3]
        both, side by side, on one folder (scripts/bench_score runs this)

The loop does, frame by frame, the steps `cutpose score` does for the tomato pipeline:
read the PNG colour image and 16-bit depth; Ultralytics letterbox (bilinear resize, pad
114); detector; per-class NMS (conf 0.25, IoU 0.7, max 300); RTMPose crops (centre, box ×
1.25 with the aspect fixed to 192/256, affine warp, bilinear, black border); one SimCC
run over all crops of the frame; argmax decode (score = min of the two maxima); depth at
each keypoint by the median of a 5×5 window widened to 9×9, 13×13, … (with the
behind-the-fruit guard); pedicel frame and cut pose; one JSON line per frame.

It is what one would write in Python, not a port of cutpose's internals: OpenCV for PNG
decoding, resize and warpAffine (C code, like cutpose's Rust), numpy for the rest,
onnxruntime for the models. Both sides use the same ONNX Runtime settings: the default
intra-op thread count (one per core), intra-op spinning off
(`session.intra_op.allow_spinning = 0`, cutpose's default), sequential execution, all
graph optimisations. cutpose additionally decodes frames on other threads while the
models run and keeps one frame in flight per core (its default for `score` on a CPU: one
one-thread session per model and core, batches of one frame); `--batch 8` (the previous
default) and one two-thread session per model with two frames in flight (`--workers 1
--batches-in-flight 2`) are measured too. The loop runs one frame at a time, as a plain
loop does. Peak RSS is each process's `ru_maxrss`. The run also measures ONNX Runtime
alone on the same two graphs (scripts/bench_load.py's ceiling: one frame's runs back to
back, no pre- or post-processing), so that every figure can be read against what the
hardware allows.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

try:
    import cv2
except ImportError:  # pragma: no cover - scripts/bench_score installs it
    sys.exit("bench_score.py needs OpenCV: .venv/bin/pip install -r scripts/bench-requirements.txt")

ROOT = Path(__file__).resolve().parent.parent

CONF, IOU, MAX_DET = 0.25, 0.7, 300
KEYPOINT_THRESHOLD = 0.3
CROP_PADDING = 1.25
SIMCC_SPLIT = 2.0
BEHIND_FRUIT_M = 0.08
DEPTH_RANGE_M = (0.05, 10.0)
MEAN = np.array([123.675, 116.28, 103.53], np.float32)
STD = np.array([58.395, 57.12, 57.375], np.float32)


# ----------------------------------------------------------------------------------------
# The loop
# ----------------------------------------------------------------------------------------

def session(path: Path, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads  # 0: ONNX Runtime's default, one per core
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def load_models(repo: Path, threads: int):
    manifest = tomllib.loads((repo / "manifest.toml").read_text())
    pipe = manifest["pipelines"]["tomato"]
    by_name = {m["name"]: m for m in manifest["models"]}
    det, kpt = by_name[pipe["detector"]], by_name[pipe["keypoints"]]
    return (session(repo / det["file"], threads), det.get("classes", ["class0"]),
            session(repo / kpt["file"], threads), kpt.get("keypoints", []))


def letterbox(rgb: np.ndarray, in_h: int, in_w: int):
    h, w = rgb.shape[:2]
    r = min(in_h / h, in_w / w)
    new_w, new_h = round(w * r), round(h * r)
    dw, dh = (in_w - new_w) / 2, (in_h - new_h) / 2
    img = rgb if (new_w, new_h) == (w, h) else cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    top, bottom = round(dh - 0.1), round(dh + 0.1)
    left, right = round(dw - 0.1), round(dw + 0.1)
    img = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    blob = np.ascontiguousarray(img.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0
    return blob, r, left, top


def nms(boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray) -> list[int]:
    """Greedy per-class NMS by descending score."""
    keep: list[int] = []
    for i in np.argsort(-scores, kind="stable"):
        if len(keep) >= MAX_DET:
            break
        if keep:
            k = np.array(keep)
            same = classes[k] == classes[i]
            xx1 = np.maximum(boxes[k, 0], boxes[i, 0])
            yy1 = np.maximum(boxes[k, 1], boxes[i, 1])
            xx2 = np.minimum(boxes[k, 2], boxes[i, 2])
            yy2 = np.minimum(boxes[k, 3], boxes[i, 3])
            inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
            area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
            iou = inter / np.maximum(area(boxes[k]) + area(boxes[i]) - inter, 1e-12)
            if np.any(same & (iou > IOU)):
                continue
        keep.append(int(i))
    return keep


def detect(sess, rgb: np.ndarray):
    shape = sess.get_inputs()[0].shape
    in_h, in_w = int(shape[2]), int(shape[3])
    blob, r, left, top = letterbox(rgb, in_h, in_w)
    out = sess.run(None, {sess.get_inputs()[0].name: blob})[0][0].T  # [N, 4 + nc]
    cls_scores = out[:, 4:]
    classes = cls_scores.argmax(1)
    scores = cls_scores[np.arange(len(out)), classes]
    m = scores > CONF
    xywh, scores, classes = out[m, :4], scores[m], classes[m]
    boxes = np.concatenate([xywh[:, :2] - xywh[:, 2:] / 2, xywh[:, :2] + xywh[:, 2:] / 2], 1)
    keep = nms(boxes, scores, classes)
    h, w = rgb.shape[:2]
    boxes = boxes[keep]
    boxes[:, [0, 2]] = np.clip((boxes[:, [0, 2]] - left) / r, 0, w)
    boxes[:, [1, 3]] = np.clip((boxes[:, [1, 3]] - top) / r, 0, h)
    return boxes, scores[keep], classes[keep]


def crop(rgb: np.ndarray, box: np.ndarray, in_h: int, in_w: int):
    x1, y1, x2, y2 = (float(v) for v in box)
    aspect = in_w / in_h
    w, h = (x2 - x1) * CROP_PADDING, (y2 - y1) * CROP_PADDING
    if w > aspect * h:
        h = w / aspect
    else:
        w = aspect * h
    center, scale = ((x1 + x2) / 2, (y1 + y2) / 2), (max(w, 1e-6), max(h, 1e-6))
    sx, sy = scale[0] / in_w, scale[1] / in_h
    ox, oy = center[0] - scale[0] / 2, center[1] - scale[1] / 2
    m = np.array([[1 / sx, 0, -ox / sx], [0, 1 / sy, -oy / sy]], np.float64)
    patch = cv2.warpAffine(rgb, m, (in_w, in_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=(0, 0, 0))
    return ((patch.astype(np.float32) - MEAN) / STD).transpose(2, 0, 1), center, scale


def keypoints(sess, rgb: np.ndarray, boxes: np.ndarray):
    if len(boxes) == 0:
        return []
    shape = sess.get_inputs()[0].shape
    in_h, in_w = int(shape[2]), int(shape[3])
    crops = [crop(rgb, b, in_h, in_w) for b in boxes]
    batch = np.stack([c[0] for c in crops]).astype(np.float32)
    simcc_x, simcc_y = sess.run(["simcc_x", "simcc_y"], {sess.get_inputs()[0].name: batch})
    ix, iy = simcc_x.argmax(2), simcc_y.argmax(2)
    score = np.minimum(simcc_x.max(2), simcc_y.max(2))
    out = []
    for n, (_, center, scale) in enumerate(crops):
        x, y = ix[n] / SIMCC_SPLIT, iy[n] / SIMCC_SPLIT
        u = x / in_w * scale[0] + center[0] - scale[0] / 2
        v = y / in_h * scale[1] + center[1] - scale[1] / 2
        s = np.where(np.isfinite(score[n]) & (score[n] > 0), score[n], 0.0)
        out.append(np.stack([u, v, s], 1))
    return out


def sample_depth(depth_m: np.ndarray, u: float, v: float, reference_m: float | None):
    """Median (lower middle) of valid depths in a 5×5 window, widened while it holds < 3."""
    h, w = depth_m.shape
    u, v = round(u), round(v)
    half = 2
    while half <= 10:
        win = depth_m[max(v - half, 0):max(v + half + 1, 0), max(u - half, 0):max(u + half + 1, 0)].ravel()
        ok = (win >= DEPTH_RANGE_M[0]) & (win <= DEPTH_RANGE_M[1])
        if reference_m is not None:
            ok &= win <= reference_m + BEHIND_FRUIT_M
        vals = win[ok]
        if len(vals) >= 3:
            return float(np.partition(vals, (len(vals) - 1) // 2)[(len(vals) - 1) // 2])
        half += 2
    return None


def cut_pose(a: np.ndarray, c: np.ndarray):
    """SPEC P1 steps 4–6: Y = (A − C)/|A − C|, X = Y × ẑ normalised, Z = X × Y."""
    y = a - c
    length = float(np.linalg.norm(y))
    if length == 0:
        return None, "abscission and calyx coincide"
    y = y / length
    x = np.cross(y, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        return None, "pedicel parallel to the optical axis"
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    r = np.stack([x, y, z], 1)
    o = c + 0.5 * (a - c)
    # Rotation matrix → quaternion [x, y, z, w] (Shepperd, the largest-diagonal branch).
    t = np.trace(r)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2
        q = [0.0] * 4
        q[i], q[j], q[k] = 0.25 * s, (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
        q[3] = (r[k, j] - r[j, k]) / s
    return {
        "position": o.tolist(), "quaternion": q, "rotation": r.tolist(), "direction": y.tolist(),
        "yaw_deg": math.degrees(math.atan2(-y[0], -y[1])),
        "pitch_deg": math.degrees(math.asin(max(-1.0, min(1.0, -y[2])))),
        "method": "keypoints-sample", "pedicel_length_m": length,
    }, None


def targets_of(frame, det, class_names, kpt, kp_names):
    rgb, depth_m, cam = frame
    boxes, scores, classes = detect(det, rgb)
    kps = keypoints(kpt, rgb, boxes)
    out = []
    for b, s, k, pts in zip(boxes, scores, classes, kps):
        t = {"class": class_names[int(k)] if int(k) < len(class_names) else f"class{int(k)}",
             "class_id": int(k), "score": float(s), "bbox": [float(v) for v in b],
             "keypoints": [{"name": kp_names[i] if i < len(kp_names) else f"kp{i}", "uv": [float(p[0]), float(p[1])],
                            "score": float(p[2]), "xyz": None} for i, p in enumerate(pts)],
             "cut_pose": None, "reason": None}
        out.append(t)
        if depth_m is None or cam is None:
            t["reason"] = "no depth in the request: 2D results only"
            continue
        ka, kc, kf = t["keypoints"][1], t["keypoints"][2], t["keypoints"][3]
        low = [n for n, kp in (("abscission", ka), ("calyx", kc)) if kp["score"] < KEYPOINT_THRESHOLD]
        if low:
            t["reason"] = f"keypoint '{low[0]}' score under threshold {KEYPOINT_THRESHOLD}"
            continue
        ref = sample_depth(depth_m, *kf["uv"], None)
        for kp in t["keypoints"]:
            if kp["score"] >= KEYPOINT_THRESHOLD:
                z = sample_depth(depth_m, *kp["uv"], ref)
                if z is not None:
                    u, v = kp["uv"]
                    kp["xyz"] = [(u - cam["cx"]) * z / cam["fx"], (v - cam["cy"]) * z / cam["fy"], z]
        if ka["xyz"] is None or kc["xyz"] is None:
            t["reason"] = "no valid depth near keypoint '{}'".format("abscission" if ka["xyz"] is None else "calyx")
            continue
        t["cut_pose"], t["reason"] = cut_pose(np.array(ka["xyz"]), np.array(kc["xyz"]))
    return out


def discover(src: Path):
    rgbs = sorted(p for p in src.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")
                  and not p.stem.endswith("_depth"))
    return [(p, p.with_name(p.stem + "_depth.png")) for p in rgbs]


def read_frame(rgb_path: Path, depth_path: Path, cam):
    bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"cannot decode {rgb_path}")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    depth_m = None
    if depth_path.is_file() and cam is not None:
        raw = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.dtype != np.uint16:
            raise ValueError(f"{depth_path}: depth must be a 16-bit PNG")
        depth_m = raw.astype(np.float32) * np.float32(cam.get("depth_scale", 0.001))
    return rgb, depth_m, cam


def loop(src: Path, repo: Path, out: Path, threads: int) -> dict:
    started = time.perf_counter()
    det, class_names, kpt, kp_names = load_models(repo, threads)
    # Warm-up, as cutpose does before scoring.
    d_in, k_in = det.get_inputs()[0], kpt.get_inputs()[0]
    det.run(None, {d_in.name: np.zeros([1, 3, int(d_in.shape[2]), int(d_in.shape[3])], np.float32)})
    kpt.run(None, {k_in.name: np.zeros([1, 3, int(k_in.shape[2]), int(k_in.shape[3])], np.float32)})
    loaded = time.perf_counter()
    cam_path = src / "camera.json"
    cam = json.loads(cam_path.read_text()) if cam_path.is_file() else None
    out.mkdir(parents=True, exist_ok=True)
    frames = discover(src)
    n_targets = 0
    with open(out / "frames.jsonl", "w") as journal:
        for rgb_path, depth_path in frames:
            rec = {"frame": rgb_path.name, "rgb": str(rgb_path),
                   "depth": str(depth_path) if depth_path.is_file() else None}
            try:
                frame = read_frame(rgb_path, depth_path, cam)
                targets = targets_of(frame, det, class_names, kpt, kp_names)
                n_targets += len(targets)
                rec.update(width=frame[0].shape[1], height=frame[0].shape[0], targets=targets, error=None)
            except ValueError as e:
                rec.update(width=0, height=0, targets=[], error=str(e))
            journal.write(json.dumps(rec) + "\n")
            journal.flush()
    done = time.perf_counter()
    return {"frames": len(frames), "targets": n_targets, "load_s": loaded - started, "loop_s": done - loaded}


# ----------------------------------------------------------------------------------------
# Frames and the comparison
# ----------------------------------------------------------------------------------------

def make_frames(dst: Path, n: int) -> None:
    """`n` copies of examples/frame/, each shifted by a few pixels and a little brighter or
    darker, so no two frames are byte-identical."""
    ex = ROOT / "examples" / "frame"
    rgb = cv2.imread(str(ex / "rgb.png"), cv2.IMREAD_COLOR)
    depth = cv2.imread(str(ex / "depth.png"), cv2.IMREAD_UNCHANGED)
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy(ex / "camera.json", dst / "camera.json")
    for i in range(n):
        dx, dy = (i % 7) - 3, (i % 5) - 2
        m = np.array([[1, 0, dx], [0, 1, dy]], np.float64)
        shifted = cv2.warpAffine(rgb, m, (rgb.shape[1], rgb.shape[0]), borderMode=cv2.BORDER_REPLICATE)
        shifted = np.clip(shifted.astype(np.int16) + (i % 9) - 4, 0, 255).astype(np.uint8)
        d = cv2.warpAffine(depth, m, (depth.shape[1], depth.shape[0]), flags=cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_REPLICATE)
        cv2.imwrite(str(dst / f"f{i:03d}.png"), shifted)
        cv2.imwrite(str(dst / f"f{i:03d}_depth.png"), d)


def timed(cmd: list[str], env=None) -> tuple[float, str, float]:
    """Wall seconds, stdout and peak resident memory (MB, the child's ru_maxrss) of `cmd`."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, env=env)
        _, status, usage = os.wait4(p.pid, 0)  # reaped here, with its rusage
        wall = time.perf_counter() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout = out.read()
        if p.returncode != 0:
            sys.exit(f"{' '.join(cmd)} failed ({p.returncode}):\n{stdout}\n{err.read()}")
    return wall, stdout, usage.ru_maxrss / 1024


# cutpose runs of each round: key, extra flags. The first is the default; "fixed" re-runs it
# on the finished folder (load, warm-up, outputs, no frames).
CUTPOSE_RUNS = (
    ("cutpose", []),
    ("cutpose_b8", ["--batch", "8"]),
    ("cutpose_4", ["--batches-in-flight", "4"]),
    ("cutpose_shared", ["--workers", "1", "--batches-in-flight", "2"]),
)


def compare(args) -> int:
    binary = ROOT / "target" / "release" / "cutpose"
    if not binary.is_file():
        sys.exit(f"{binary} missing: cargo build --release --bin cutpose")
    work = Path(tempfile.mkdtemp(prefix="cutpose-bench-score-"))
    try:
        src = work / "frames"
        make_frames(src, args.frames)
        env = dict(os.environ, CUTPOSE_LOG="warn")
        keys = [k for k, _ in CUTPOSE_RUNS] + ["cutpose_fixed", "python", "python_loop"]
        runs: dict[str, list[float]] = {k: [] for k in keys}
        rss: dict[str, list[float]] = {k: [] for k in keys}
        alone: dict[str, list[float]] = {"wide_fps": [], "narrow_fps": []}
        for rep in range(args.repeats):
            # In a child process: a child's ru_maxrss starts at its parent's resident size,
            # so this process must not hold sessions of its own.
            _, stdout, _ = timed([sys.executable, str(ROOT / "scripts" / "bench_load.py"), "ceiling",
                                  "--seconds", str(args.ceiling_s), "--models", str(args.models)])
            for k, v in json.loads(stdout.strip().splitlines()[-1]).items():
                if k in alone:
                    alone[k].append(v)
            for key, flags in CUTPOSE_RUNS:
                out = work / f"{key}-{rep}"
                cmd = [str(binary), "score", str(src), "--models", str(args.models), "--out", str(out), *flags]
                wall, _, peak = timed(cmd, env)
                runs[key].append(wall)
                rss[key].append(peak)
                if key == "cutpose":
                    fixed, _, _ = timed(cmd, env)
                    runs["cutpose_fixed"].append(fixed)
            out = work / f"python-{rep}"
            wall, stdout, peak = timed([sys.executable, __file__, "loop", str(src), "--models", str(args.models),
                                        "--out", str(out), "--json"])
            runs["python"].append(wall)
            rss["python"].append(peak)
            runs["python_loop"].append(json.loads(stdout.strip().splitlines()[-1])["loop_s"])
        check_same_targets(work / "cutpose-0" / "frames.jsonl", work / "python-0" / "frames.jsonl")
        n = args.frames
        print(f"{n} frames 640x480, models {args.models}, {args.repeats} runs of each, interleaved; load average "
              f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        labels = {
            "cutpose": "cutpose score (default)",
            "cutpose_b8": "cutpose score --batch 8",
            "cutpose_4": "cutpose score --batches-in-flight 4",
            "cutpose_shared": "cutpose score --workers 1 --b.-in-flight 2",
        }
        # On a shared machine the best run is the one least disturbed; the median says how
        # disturbed the runs were. Both are printed.
        for label, pick in (("best", min), ("median", statistics.median)):
            t = {k: pick(v) for k, v in runs.items()}
            fixed = t["cutpose_fixed"]
            rows = [(labels[k], n / t[k], n / max(t[k] - fixed, 1e-9), statistics.median(rss[k])) for k, _ in CUTPOSE_RUNS]
            rows.append(("Python loop (onnxruntime + numpy + cv2)", n / t["python"], n / t["python_loop"],
                         statistics.median(rss["python"])))
            print(f"{label + ' of ' + str(args.repeats):44}{'end to end':>14}{'steady state':>16}{'peak RSS':>12}")
            for name, e2e, steady, mb in rows:
                print(f"  {name:42}{e2e:>10.2f} im/s{steady:>12.2f} im/s{mb:>9.0f} MB")
            py = rows[-1]
            print("  ratio to Python: " + "; ".join(
                f"{name}: {e2e / py[1]:.2f}x end to end, {steady / py[2]:.2f}x steady" for name, e2e, steady, _ in rows[:-1]))
        wide, narrow = (statistics.median(alone[k]) for k in ("wide_fps", "narrow_fps"))
        t = {k: statistics.median(v) for k, v in runs.items()}
        print(f"ONNX Runtime alone, same graphs, median of {args.repeats}: one 2-thread session per model "
              f"{wide:.2f} frames/s, two 1-thread sessions per model side by side {narrow:.2f} frames/s (the ceiling)")
        print("  steady state / ceiling: " + "; ".join(
            [f"{labels[k]}: {n / max(t[k] - t['cutpose_fixed'], 1e-9) / narrow:.2f}" for k, _ in CUTPOSE_RUNS]
            + [f"Python loop: {n / t['python_loop'] / narrow:.2f}"]))
        # Each round runs cutpose and the loop back to back, so they share most of the
        # disturbance: the per-round ratio is steadier than a ratio of two summaries.
        for key, _ in CUTPOSE_RUNS:
            paired = [p / c for p, c in zip(runs["python"], runs[key])]
            print(f"per-round ratio {labels[key]} / Python, end to end: median {statistics.median(paired):.2f}x "
                  f"(rounds {', '.join(f'{r:.2f}' for r in paired)})")
        print("end to end: frames / process wall time (start, model load, warm-up, scoring, outputs);")
        print("steady state: cutpose frames / (wall - wall of a re-run on the finished folder, which loads "
              "and warms up the models and scores nothing); Python frames / its loop time")
        print("peak RSS: the process's ru_maxrss, median over the rounds")
        print("raw seconds: " + json.dumps({k: [round(x, 3) for x in v] for k, v in runs.items()}))
        print("raw peak RSS MB: " + json.dumps({k: [round(x) for x in v] for k, v in rss.items() if v}))
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"kept {work}")
    return 0


def check_same_targets(a: Path, b: Path) -> None:
    """Both journals hold the same frames and, per frame, boxes within a pixel."""
    load = lambda p: {r["frame"]: r for r in map(json.loads, p.read_text().splitlines())}
    ra, rb = load(a), load(b)
    if ra.keys() != rb.keys():
        sys.exit(f"frames differ: {sorted(ra.keys() ^ rb.keys())[:5]}")
    for k in ra:
        ta, tb = ra[k]["targets"], rb[k]["targets"]
        boxes = lambda ts: sorted(tuple(round(v) for v in t["bbox"]) for t in ts)
        if len(ta) != len(tb) or any(abs(x - y) > 1 for p, q in zip(boxes(ta), boxes(tb)) for x, y in zip(p, q)):
            sys.exit(f"{k}: cutpose and the Python loop disagree:\n{boxes(ta)}\n{boxes(tb)}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    lp = sub.add_parser("loop", help="run the Python loop on a folder")
    lp.add_argument("src", type=Path)
    lp.add_argument("--models", type=Path, default=ROOT / "models" / "bench")
    lp.add_argument("--out", type=Path, required=True)
    lp.add_argument("--threads", type=int, default=0, help="intra-op threads (0: ONNX Runtime's default)")
    lp.add_argument("--json", action="store_true", help="print the timings as JSON")
    mk = sub.add_parser("make-frames", help="write a folder of bench frames")
    mk.add_argument("dst", type=Path)
    mk.add_argument("--frames", type=int, default=64)
    cp = sub.add_parser("compare", help="cutpose score and the Python loop side by side")
    cp.add_argument("--frames", type=int, default=64)
    cp.add_argument("--repeats", type=int, default=5)
    cp.add_argument("--ceiling-s", type=float, default=4.0, help="seconds of each ONNX Runtime-alone figure per round")
    cp.add_argument("--models", type=Path, default=ROOT / "models" / "bench")
    cp.add_argument("--keep", action="store_true", help="keep the frames and outputs")
    args = ap.parse_args(argv)
    if args.cmd == "loop":
        r = loop(args.src, args.models, args.out, args.threads)
        if args.json:
            print(json.dumps(r))
        else:
            print(f"{r['frames']} frames, {r['targets']} targets: load {r['load_s']:.2f}s, loop {r['loop_s']:.2f}s "
                  f"({r['frames'] / max(r['loop_s'], 1e-9):.1f} images/s)")
        return 0
    if args.cmd == "make-frames":
        make_frames(args.dst, args.frames)
        return 0
    return compare(args)


if __name__ == "__main__":
    sys.exit(main())
