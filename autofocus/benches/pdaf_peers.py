"""Peers of the PDAF real-time benchmark (`svaf-calib bench`, `svaf-calib autofocus bench`).

Usage: python pdaf_peers.py DIR
DIR holds left.npy, right.npy (float32 [rows, cols], the dual-pixel views the Rust loop
times) and params.json {"ranges_px": [..], "window_px": int, "repeats": int}. Writes
DIR/peers_timing.json with median milliseconds (one warm-up run, then `repeats` runs):

* box_sad[range]: box-filter block-matching disparity as the prototype did it in
  numpy/OpenCV: for every integer shift d in [-range, range], |L(x) - R(x + d)| with
  cv2.absdiff, a window_px x window_px cv2.boxFilter, running argmin (np.minimum, np.copyto);
  output the per-pixel disparity of the lowest cost. Cost grows linearly with the range.
* box_gradient: the one-step gradient (1-D Lucas-Kanade) form with the same box window:
  d = -box(Ix (R - L)) / box(Ix^2), Ix the Sobel x-derivative of the mean view; no search,
  so valid only within about a pixel of focus.
* dis[preset]: OpenCV DIS optical flow (cv2.DISOpticalFlow) from the left to the right view,
  both scaled to 8 bit (DIS takes CV_8UC1), presets FAST and MEDIUM.

Also records cv2.__version__, numpy.__version__ and cv2.getNumThreads().
"""
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np


def median_ms(f, repeats):
    f()
    t = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        f()
        t.append((time.perf_counter() - t0) * 1e3)
    t.sort()
    return t[len(t) // 2]


def box_sad(left, right, rng, win):
    h, w = left.shape
    rp = cv2.copyMakeBorder(right, 0, 0, rng, rng, cv2.BORDER_REPLICATE)
    best = np.full((h, w), np.inf, np.float32)
    disp = np.zeros((h, w), np.int16)
    diff = np.empty((h, w), np.float32)
    cost = np.empty((h, w), np.float32)
    for d in range(-rng, rng + 1):
        # |L(x) - R(x + d)|, edge columns replicated.
        cv2.absdiff(left, rp[:, rng + d:rng + d + w], diff)
        cv2.boxFilter(diff, -1, (win, win), cost, normalize=True,
                      borderType=cv2.BORDER_REPLICATE)
        better = cost < best
        np.copyto(disp, np.int16(d), where=better)
        np.minimum(best, cost, out=best)
    return disp


def box_gradient(left, right, win):
    # One-step 1-D Lucas-Kanade: d = -box(Ix (R - L)) / box(Ix^2), Ix of the mean view.
    m = 0.5 * (left + right)
    ix = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    it = right - left
    num = cv2.boxFilter(ix * it, -1, (win, win), borderType=cv2.BORDER_REPLICATE)
    den = cv2.boxFilter(ix * ix, -1, (win, win), borderType=cv2.BORDER_REPLICATE)
    return -num / (den + 1e-12)


def main():
    d = Path(sys.argv[1])
    p = json.loads((d / "params.json").read_text())
    left = np.load(d / "left.npy").astype(np.float32)
    right = np.load(d / "right.npy").astype(np.float32)
    reps = int(p.get("repeats", 15))
    win = int(p.get("window_px", 15))
    out = {
        "cv2": cv2.__version__,
        "numpy": np.__version__,
        "threads": cv2.getNumThreads(),
        "size": [int(left.shape[1]), int(left.shape[0])],
        "window_px": win,
        "repeats": reps,
        "box_sad_ms": {},
        "dis_ms": {},
    }
    out["box_gradient_ms"] = median_ms(lambda: box_gradient(left, right, win), reps)
    for rng in p["ranges_px"]:
        out["box_sad_ms"][str(rng)] = median_ms(lambda: box_sad(left, right, int(rng), win), reps)
    scale = 255.0 / max(float(left.max()), float(right.max()), 1e-12)
    l8 = np.clip(left * scale, 0, 255).astype(np.uint8)
    r8 = np.clip(right * scale, 0, 255).astype(np.uint8)
    for name, preset in [("fast", cv2.DISOPTICAL_FLOW_PRESET_FAST),
                         ("medium", cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)]:
        dis = cv2.DISOpticalFlow_create(preset)
        out["dis_ms"][name] = median_ms(lambda: dis.calc(l8, r8, None), reps)
    (d / "peers_timing.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
