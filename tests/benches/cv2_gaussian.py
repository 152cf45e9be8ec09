#!/usr/bin/env python3
"""Our fast detail filter beside OpenCV's GaussianBlur, at the same size and σ.

A benchmark script, not a test. It runs `fvv bench filters --json` for the
default recursive filter (`fast`) on the sample's exact albedo atlas, reads
the label map that run wrote (labels_<size>.raw, one byte per texel), and
times OpenCV doing the same job on the same labels:

- cv2 masked: what `split_detail` computes. Per material, GaussianBlur of
  the 4-channel float32 image (I·M, M) over the material's bounding box
  (BORDER_CONSTANT, i.e. zero outside, as ours), then base = (I·M)/M and
  detail = I − base on the material's texels. Same work, same output: this
  is the fair comparison.
- cv2 plain: one GaussianBlur of the whole 3-channel image, no mask. Not the
  same job (materials mix, as in our FFT filter); a lower bound.

OpenCV's kernel for float images is cut at ±4σ, so its cost grows with σ;
ours is recursive (Deriche, 4th order) and does not. Both use every core
(rayon and cv2's pool; cv2.getNumThreads() is printed). The image values do
not change either side's cost, so OpenCV gets a random image.

Setup, outside the repository:
    python3 -m venv /tmp/cvenv
    /tmp/cvenv/bin/pip install opencv-python-headless numpy
Run:
    cargo build --release
    /tmp/cvenv/bin/python tests/benches/cv2_gaussian.py [--size 1024] [--sigmas 2,8,32]
or, with a report written earlier by `fvv bench filters --methods fast --out DIR`:
    /tmp/cvenv/bin/python tests/benches/cv2_gaussian.py --from DIR
"""

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np


def run_ours(fvv, size, sigmas, runs, out):
    cmd = [
        str(fvv), "bench", "filters", "--json", "--methods", "fast",
        "--sizes", str(size), "--sigmas", ",".join(str(s) for s in sigmas),
        "--runs", str(runs), "--out", str(out),
    ]
    print("running:", " ".join(cmd), file=sys.stderr)
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    (Path(out) / "ours.json").write_text(done.stdout)
    return json.loads(done.stdout)


def boxes(labels):
    """Per material id, the bounding box (y0, y1, x0, x1)."""
    out = {}
    for m in np.unique(labels):
        if m == 0:
            continue
        ys, xs = np.nonzero(labels == m)
        out[int(m)] = (ys.min(), ys.max() + 1, xs.min(), xs.max() + 1)
    return out


def cv2_masked(image, labels, bb, sigma):
    """The mask-normalised split of ours, done with cv2.GaussianBlur."""
    detail = np.zeros_like(image)
    for m, (y0, y1, x0, x1) in bb.items():
        lab = labels[y0:y1, x0:x1]
        mask = (lab == m).astype(np.float32)
        img = image[y0:y1, x0:x1]
        src = np.concatenate([img * mask[..., None], mask[..., None]], axis=2)
        low = cv2.GaussianBlur(src, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
        sel = mask > 0
        base = low[..., :3][sel] / low[..., 3][sel][:, None]
        detail[y0:y1, x0:x1][sel] = img[sel] - base
    return detail


def median_ms(f, runs):
    f()  # warm-up
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        f()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fvv", default="target/release/fvv", help="the fvv binary")
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--sigmas", default="2,4,8,16,32")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", default="out/bench-cv2", help="folder for our run's files")
    ap.add_argument("--from", dest="src", help="read report.json and labels from this folder instead of running fvv")
    ap.add_argument("--json", dest="json_out", help="also write the rows to this JSON file")
    a = ap.parse_args()
    sigmas = [float(s) for s in a.sigmas.split(",")]
    if a.src:
        report = json.loads((Path(a.src) / "report.json").read_text())
        folder = Path(a.src)
    else:
        report = run_ours(a.fvv, a.size, sigmas, a.runs, a.out)
        folder = Path(a.out)
    size_report = next(s for s in report["sizes"] if a.src is None or s["size"] == a.size)
    size = size_report["size"]
    ours = {r["sigma"]: r["ms"] for r in size_report["rows"] if r["method"] == "fast" and r["ms"]}
    labels = np.fromfile(folder / f"labels_{size}.raw", dtype=np.uint8).reshape(size, size)
    bb = boxes(labels)
    rng = np.random.default_rng(1)
    image = rng.random((size, size, 3), dtype=np.float32)
    image[labels == 0] = 0
    print(f"{size}², {len(bb)} materials, ours on {report['threads']} threads, "
          f"cv2 {cv2.__version__} on {cv2.getNumThreads()} threads, median of {a.runs} runs\n")
    print("| σ | ours ms | cv2 masked ms | ours / cv2 masked | cv2 plain ms | ours / cv2 plain |")
    print("|---|---|---|---|---|---|")
    rows = []
    for s in sigmas:
        if s not in ours:
            continue
        masked = median_ms(lambda: cv2_masked(image, labels, bb, s), a.runs)
        plain = median_ms(lambda: cv2.GaussianBlur(image, (0, 0), s), a.runs)
        print(f"| {s:g} | {ours[s]:.1f} | {masked:.1f} | {ours[s] / masked:.2f}× | {plain:.1f} | {ours[s] / plain:.2f}× |")
        rows.append({"sigma": s, "ours_ms": ours[s], "cv2_masked_ms": masked, "cv2_plain_ms": plain,
                     "time_ratio": ours[s] / masked})
    if a.json_out:
        Path(a.json_out).write_text(json.dumps(
            {"opencv": cv2.__version__, "threads": cv2.getNumThreads(), "runs": a.runs, "size": size, "rows": rows},
            indent=2))


if __name__ == "__main__":
    main()
