#!/usr/bin/env python3
"""OpenCV's DIS optical flow beside ours on the pair `fvv bench flow` wrote.

A benchmark script, not a test. It reads a.png, b.png (8-bit gray: the very
values our flow ran on), mask.png, truth.flo and report.json from the bench
folder, runs cv2.DISOpticalFlow at the ULTRAFAST, FAST and MEDIUM presets,
times the median of several runs with cv2.setNumThreads(2), scores the
endpoint error over the same mask, and prints one table with our numbers
from report.json beside OpenCV's. It also rescores our .flo files, which
checks that they read back as written.

Setup, outside the repository:
    python3 -m venv /tmp/cvenv
    /tmp/cvenv/bin/pip install opencv-python-headless numpy
Run:
    cargo run --release -- bench flow            # writes out/bench-flow
    /tmp/cvenv/bin/python scripts/opencv_dis.py out/bench-flow
"""

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

PRESETS = [
    ("ultrafast", cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST),
    ("fast", cv2.DISOPTICAL_FLOW_PRESET_FAST),
    ("medium", cv2.DISOPTICAL_FLOW_PRESET_MEDIUM),
]


def read_flo(path):
    """Middlebury .flo: float 202021.25, i32 width, i32 height, f32 (u, v)."""
    raw = path.read_bytes()
    magic = np.frombuffer(raw, "<f4", 1, 0)[0]
    if magic != np.float32(202021.25):
        sys.exit(f"{path}: not a .flo file (magic {magic})")
    w, h = (int(v) for v in np.frombuffer(raw, "<i4", 2, 4))
    flow = np.frombuffer(raw, "<f4", w * h * 2, 12).reshape(h, w, 2)
    # OpenCV reads the same file; use it when it can, to check the format.
    cv = cv2.readOpticalFlow(str(path)) if hasattr(cv2, "readOpticalFlow") else None
    if cv is not None and cv.size and not np.array_equal(cv, flow):
        sys.exit(f"{path}: cv2.readOpticalFlow disagrees with the reader here")
    return flow


def score(flow, truth, mask):
    """Mean endpoint error and share of texels off by more than 1, over mask."""
    err = np.hypot(*(flow - truth)[mask].T.astype(np.float64))
    return float(err.mean()), float((err > 1.0).mean())


def read_gray(path):
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        sys.exit(f"cannot read {path}")
    if img.ndim == 3:
        # The bench writes gray; an RGB file is converted as OpenCV usually is.
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        sys.exit(f"{path}: expected 8-bit, got {img.dtype}")
    return img


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir", nargs="?", default="out/bench-flow", type=Path)
    ap.add_argument("--runs", type=int, default=None, help="timed runs (default: as report.json)")
    ap.add_argument("--threads", type=int, default=2, help="cv2.setNumThreads (default 2)")
    args = ap.parse_args()
    d = args.dir

    report = json.loads((d / "report.json").read_text())
    ours = {r["preset"]: r for r in report["presets"]}
    runs = args.runs or report["runs"]
    a, b = read_gray(d / "a.png"), read_gray(d / "b.png")
    mask = read_gray(d / "mask.png") > 127
    truth = read_flo(d / "truth.flo")
    if truth.shape[:2] != a.shape or b.shape != a.shape or mask.shape != a.shape:
        sys.exit("image, mask and truth sizes differ")

    cv2.setNumThreads(args.threads)
    rows = []
    for name, preset in PRESETS:
        dis = cv2.DISOpticalFlow_create(preset)
        flow = dis.calc(a, b, None)  # warm-up, not timed
        ms = []
        for _ in range(runs):
            t = time.perf_counter()
            dis.calc(a, b, None)
            ms.append((time.perf_counter() - t) * 1e3)
        cv_epe, cv_over = score(flow, truth, mask)
        o = ours.get(name)
        if o is not None:
            # Our EPE recomputed from our .flo: must match report.json.
            re_epe, _ = score(read_flo(d / o["flo"]), truth, mask)
            if abs(re_epe - o["epe_mean"]) > 1e-4 * max(1.0, o["epe_mean"]):
                sys.exit(f"{o['flo']}: EPE {re_epe} here, {o['epe_mean']} in report.json")
        rows.append((name, o, statistics.median(ms), cv_epe, cv_over))

    print(
        f"DIS at {a.shape[1]}x{a.shape[0]}, {int(mask.sum())} texels scored, median of {runs} runs; "
        f"ours on {report['threads']} threads, OpenCV {cv2.__version__} on {args.threads}\n"
    )
    print("| preset | ours ms | OpenCV ms | time ratio | ours EPE | OpenCV EPE | EPE ratio | ours >1 | OpenCV >1 |")
    print("|---|---|---|---|---|---|---|---|---|")
    out = []
    for name, o, cv_ms, cv_epe, cv_over in rows:
        if o is None:
            print(f"| {name} | – | {cv_ms:.1f} | – | – | {cv_epe:.3f} | – | – | {100 * cv_over:.1f}% |")
            continue
        print(
            f"| {name} | {o['ms_median']:.1f} | {cv_ms:.1f} | {o['ms_median'] / cv_ms:.2f} "
            f"| {o['epe_mean']:.3f} | {cv_epe:.3f} | {o['epe_mean'] / cv_epe:.2f} "
            f"| {100 * o['share_epe_over_1']:.1f}% | {100 * cv_over:.1f}% |"
        )
        out.append(
            {
                "preset": name,
                "ours_ms": o["ms_median"],
                "opencv_ms": cv_ms,
                "time_ratio": o["ms_median"] / cv_ms,
                "ours_epe": o["epe_mean"],
                "opencv_epe": cv_epe,
                "epe_ratio": o["epe_mean"] / cv_epe,
                "ours_share_epe_over_1": o["share_epe_over_1"],
                "opencv_share_epe_over_1": cv_over,
            }
        )
    print("\nratios are ours / OpenCV: below 1 means ours is faster or more accurate")
    (d / "opencv.json").write_text(
        json.dumps({"opencv": cv2.__version__, "threads": args.threads, "runs": runs, "presets": out}, indent=2)
    )


if __name__ == "__main__":
    main()
