#!/usr/bin/env python3
"""Label propagation against two OpenCV baselines on the same top layers and the same scores.

A benchmark script, not a test. For each scene it runs

    fvv propagate <scene> --keyframe 0=<scene's labels_uv frame 0>
        --top-out DIR/top --out DIR/ours --score --preset fast

whose JSON is our score (saved as DIR/ours.json, with the copy and
hard-warp baselines beside it), then two baselines on the very top layers
that propagation ran on (DIR/top/frame_NNNN.png: RGBA8, camera map in
alpha, 0 = no data), as 8-bit grey (Rec. 709 luma of the sRGB bytes, as
our flow reads them; 0 where alpha is 0):

  direct   cv2.DISOpticalFlow (MEDIUM) from each frame straight to frame 0,
           frame 0's labels carried by a nearest-neighbour warp;
  chained  the same flow from each frame to the one before, the previous
           frame's label probabilities (one-hot at frame 0) carried by a
           bilinear warp, not re-binarised; the labels are their argmax.

In both, a texel of the charts (frame 0's ground truth labels != 0: the
charts are the same in every frame) whose warp lands outside them takes
the label of the nearest labelled texel (cv2.distanceTransformWithLabels);
texels outside the charts stay 0. The labels go to DIR/<name>/ as 8-bit
grey PNGs and are scored by `fvv score`, the scoring `fvv propagate
--score` uses. One table: per sequence, ours, copy, hard warp (from our
JSON), OpenCV direct and chained: last-frame mIoU / boundary F / mean mIoU,
and ours less the best baseline.

Setup, outside the repository (as for scripts/opencv_dis.py):
    python3 -m venv /tmp/cvenv
    /tmp/cvenv/bin/pip install opencv-python-headless numpy
Run:
    cargo build --release
    /tmp/cvenv/bin/python scripts/opencv_propagate.py ../shared/data/faerie-proxy \\
        --fvv target/release/fvv --out out/opencv-propagate
"""

import argparse
import json
import shutil
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import cv2
import numpy as np

METHODS = [
    ("ours", "ours"),
    ("copy", "copy"),
    ("hard_warp", "hard warp"),
    ("opencv_direct", "OpenCV direct"),
    ("opencv_chained", "OpenCV chained"),
]
BASELINES = [m for m, _ in METHODS if m != "ours"]


def read_label_png(path):
    """Palette indices (or grey values) of an 8-bit-or-less indexed or grey
    PNG, as fvv's read_label_png reads them; OpenCV would expand a palette
    to colours."""
    raw = Path(path).read_bytes()
    if raw[:8] != b"\x89PNG\r\n\x1a\n":
        sys.exit(f"{path}: not a PNG")
    pos, idat, hdr = 8, [], None
    while pos < len(raw):
        (n,) = struct.unpack(">I", raw[pos : pos + 4])
        kind, body = raw[pos + 4 : pos + 8], raw[pos + 8 : pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    w, h, depth, colour, _, _, interlace = hdr
    if colour not in (0, 3) or depth > 8 or interlace:
        sys.exit(f"{path}: not an indexed or grey PNG of at most 8 bits, not interlaced")
    data = zlib.decompress(b"".join(idat))
    stride = (w * depth + 7) // 8
    rows = np.zeros((h, stride), np.uint8)
    prev = np.zeros(stride, np.int32)
    for y in range(h):
        f = data[y * (stride + 1)]
        line = np.frombuffer(data, np.uint8, stride, y * (stride + 1) + 1).astype(np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 0xFF
        else:
            # Sub, Average and Paeth depend on the byte to the left: one at a time.
            cur = np.zeros(stride, np.int32)
            for x in range(stride):
                a = cur[x - 1] if x else 0
                b = prev[x]
                c = prev[x - 1] if x else 0
                if f == 1:
                    p = a
                elif f == 3:
                    p = (a + b) >> 1
                elif f == 4:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                else:
                    sys.exit(f"{path}: unknown PNG filter {f}")
                cur[x] = (line[x] + p) & 0xFF
        rows[y] = cur
        prev = cur
    if depth == 8:
        return rows[:, :w].copy()
    per = 8 // depth
    bits = np.unpackbits(rows, axis=1).reshape(h, stride * per, depth)
    ids = (bits * (1 << np.arange(depth - 1, -1, -1))).sum(axis=2).astype(np.uint8)
    return ids[:, :w].copy()


def write_labels(path, ids):
    # 8-bit grey: fvv's read_label_png takes grey values as ids.
    if not cv2.imwrite(str(path), ids.astype(np.uint8)):
        sys.exit(f"cannot write {path}")


def read_top(path):
    """8-bit grey (Rec. 709 luma of the sRGB bytes, as fvv's flow reads
    them) and the mask of texels with data (alpha > 0)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 3 or img.shape[2] != 4:
        sys.exit(f"{path}: expected an RGBA top layer")
    b, g, r, a = (img[..., k].astype(np.float32) for k in range(4))
    valid = a > 0
    grey = np.where(valid, 0.2126 * r + 0.7152 * g + 0.0722 * b, 0.0)
    return np.clip(np.rint(grey), 0, 255).astype(np.uint8), valid


def fill_outside(labels, charts):
    """Chart texels still 0 take the nearest labelled texel's label; texels
    outside the charts are 0."""
    labels = np.where(charts, labels, 0).astype(np.uint8)
    holes = charts & (labels == 0)
    if holes.any() and (labels != 0).any():
        # Zero pixels of the input are the labelled texels; every other
        # texel learns the index of its nearest one.
        src = np.where(labels != 0, 0, 255).astype(np.uint8)
        _, nearest = cv2.distanceTransformWithLabels(
            src, cv2.DIST_L2, cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL
        )
        ys, xs = np.nonzero(labels != 0)
        # Labels are numbered 1.. in the scan order of the zero pixels.
        lut = np.zeros(len(ys) + 1, np.uint8)
        lut[1:] = labels[ys, xs]
        labels = np.where(holes, lut[nearest], labels)
    return labels.astype(np.uint8)


def warp_grid(flow):
    h, w = flow.shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return gx + flow[..., 0], gy + flow[..., 1]


def direct(greys, key, charts, dis):
    """Each frame's labels: frame 0's, warped along the flow from that frame to frame 0."""
    out = [key.copy()]
    for g in greys[1:]:
        # calc(a, b) gives, per texel of a, where it is in b: a(x) ≈ b(x + flow).
        mx, my = warp_grid(dis.calc(g, greys[0], None))
        warped = cv2.remap(key, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out.append(fill_outside(warped, charts))
    return out


def chained(greys, key, charts, dis):
    """Frame to frame: the previous probabilities warped bilinearly, argmax."""
    ids = np.unique(key)  # includes 0: "no surface" is a class the warp can land on
    probs = np.stack([(key == i).astype(np.float32) for i in ids], axis=-1)
    out = [key.copy()]
    for prev_g, g in zip(greys, greys[1:]):
        mx, my = warp_grid(dis.calc(g, prev_g, None))
        warped = np.stack(
            [
                cv2.remap(probs[..., k], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                for k in range(len(ids))
            ],
            axis=-1,
        )
        labels = fill_outside(ids[np.argmax(warped, axis=-1)], charts)
        # Carry the soft state; where it fell outside the charts (or off the
        # map) restart from the filled label, outside the charts from 0.
        total = warped.sum(axis=-1, keepdims=True)
        lost = (ids[np.argmax(warped, axis=-1)] == 0) | (total[..., 0] < 1e-6) | ~charts
        onehot = (labels[..., None] == ids).astype(np.float32)
        probs = np.where(lost[..., None], onehot, warped / np.maximum(total, 1e-6))
        out.append(labels)
    return out


def run_fvv(fvv, args):
    r = subprocess.run([fvv, *args], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"fvv {' '.join(args[:2])} failed:\n{r.stderr}")
    return r.stdout


def labels_path(scene, frame):
    scene_json = json.loads((scene / "scene.json").read_text())
    template = scene_json.get("labels_uv")
    if not template:
        sys.exit(f"{scene}: no labels_uv to start from and score against")
    return scene / template.replace("{frame:04}", f"{frame:04}").replace("{frame}", str(frame))


def short(scores):
    last = scores["last_frame"]
    return {
        "last_frame_miou": last["miou"],
        "last_frame_boundary_f": last["boundary_f"],
        "mean_miou": scores["mean"]["miou"],
    }


def one_scene(scene, fvv, out, preset, threads):
    out.mkdir(parents=True, exist_ok=True)
    for sub in ("top", "ours", "opencv_direct", "opencv_chained"):
        shutil.rmtree(out / sub, ignore_errors=True)
    key_png = labels_path(scene, 0)
    t = time.perf_counter()
    ours_json = run_fvv(
        fvv,
        [
            "propagate", str(scene), "--keyframe", f"0={key_png}",
            "--top-out", str(out / "top"), "--out", str(out / "ours"),
            "--score", "--preset", preset,
        ],
    )
    ours_s = time.perf_counter() - t
    (out / "ours.json").write_text(ours_json)
    ours = json.loads(ours_json)
    frames = ours["frames"]

    key = read_label_png(key_png)
    charts = key != 0
    greys = []
    for f in range(frames):
        g, _ = read_top(out / "top" / f"frame_{f:04}.png")
        if g.shape != key.shape:
            sys.exit(f"top layer {f} is {g.shape}, the labels {key.shape}")
        greys.append(g)

    cv2.setNumThreads(threads)
    result = {
        "scene": str(scene),
        "frames": frames,
        "preset": preset,
        "methods": {m: short(ours[m]) for m in ("ours", "copy", "hard_warp")},
        "ms_per_frame": {"ours": ours["ms_per_frame"]},
        "fvv_propagate_s": ours_s,
    }
    for name, fn in (("opencv_direct", direct), ("opencv_chained", chained)):
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        t = time.perf_counter()
        labels = fn(greys, key, charts, dis)
        result["ms_per_frame"][name] = (time.perf_counter() - t) * 1e3 / max(frames, 1)
        d = out / name
        d.mkdir(parents=True, exist_ok=True)
        for f, l in enumerate(labels):
            write_labels(d / f"frame_{f:04}.png", l)
        scored = json.loads(run_fvv(fvv, ["score", str(scene), "--labels", str(d), "--json"]))
        (out / f"{name}.json").write_text(json.dumps(scored, indent=2))
        result["methods"][name] = short(scored["scores"])

    best = max(BASELINES, key=lambda m: result["methods"][m]["last_frame_miou"])
    o, b = result["methods"]["ours"], result["methods"][best]
    result["best_baseline"] = best
    result["ours_minus_best_baseline"] = {k: o[k] - b[k] for k in o}
    (out / "opencv_propagate.json").write_text(json.dumps(result, indent=2))
    return result


def find_fvv(given):
    if given:
        return given
    for c in ("target/release/fvv", "target/debug/fvv"):
        if Path(c).is_file():
            return c
    return shutil.which("fvv") or sys.exit("no fvv binary: build it or pass --fvv")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenes", nargs="+", type=Path, help="scene folders (with labels_uv)")
    ap.add_argument("--fvv", help="the fvv binary (default target/release/fvv, target/debug/fvv, PATH)")
    ap.add_argument("--out", type=Path, default=Path("out/opencv-propagate"), help="one folder per scene in it")
    ap.add_argument("--preset", default="fast", help="our preset (default fast)")
    ap.add_argument("--threads", type=int, default=2, help="cv2.setNumThreads (default 2)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args()
    fvv = find_fvv(args.fvv)

    results = []
    for scene in args.scenes:
        scene = scene.resolve() if scene.is_dir() else scene.parent.resolve()
        out = args.out / scene.name if len(args.scenes) > 1 else args.out
        print(f"{scene.name} ...", file=sys.stderr)
        results.append(one_scene(scene, fvv, out, args.preset, args.threads))

    if args.json:
        print(json.dumps({"opencv": cv2.__version__, "sequences": results}, indent=2))
        return
    print(
        f"Last-frame mIoU / last-frame boundary F / mean mIoU; ours: fvv propagate --preset {args.preset}, "
        f"OpenCV {cv2.__version__} DIS MEDIUM\n"
    )
    head = " | ".join(label for _, label in METHODS)
    print(f"| sequence | frames | {head} | ours − best baseline (last mIoU) |")
    print("|---|---|" + "---|" * len(METHODS) + "---|")
    for r in results:
        cells = []
        for m, _ in METHODS:
            s = r["methods"][m]
            cells.append(f"{s['last_frame_miou']:.4f} / {s['last_frame_boundary_f']:.4f} / {s['mean_miou']:.4f}")
        d = r["ours_minus_best_baseline"]["last_frame_miou"]
        label = dict(METHODS)[r["best_baseline"]]
        print(f"| {Path(r['scene']).name} | {r['frames']} | {' | '.join(cells)} | {d:+.4f} ({label}) |")
    print("\nms/frame: " + "; ".join(
        f"{Path(r['scene']).name}: " + ", ".join(f"{k} {v:.1f}" for k, v in r["ms_per_frame"].items())
        for r in results
    ))


if __name__ == "__main__":
    main()
