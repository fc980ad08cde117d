"""Time scikit-image's SLIC on the benchmark image written by the `slic_bench` example.

Usage (after `cargo run --release -p svaf-autofocus --example slic_bench -- write`):
    /tmp/skenv/bin/python autofocus/benches/slic_skimage.py /tmp/svaf_slic
Writes DIR/skimage_labels.npy and DIR/skimage_timing.json; the example then reads both and
computes boundary recall of both segmentations with the same Rust code.
"""
import json
import sys
import time

import numpy as np
import skimage
from skimage.io import imread
from skimage.segmentation import slic

d = sys.argv[1] if len(sys.argv) > 1 else "/tmp/svaf_slic"
params = json.load(open(f"{d}/params.json"))
img = imread(f"{d}/input.png")[..., :3]
times = []
labels = None
for _ in range(params.get("repeats", 3)):
    t0 = time.perf_counter()
    labels = slic(
        img,
        n_segments=params["n_segments"],
        compactness=params["compactness"],
        max_num_iter=params["max_iter"],
        enforce_connectivity=True,
        start_label=0,
    )
    times.append((time.perf_counter() - t0) * 1e3)
np.save(f"{d}/skimage_labels.npy", labels.astype(np.uint32))
out = {
    "skimage_version": skimage.__version__,
    "shape": list(img.shape),
    "times_ms": times,
    "median_ms": float(np.median(times)),
    "n_labels": int(labels.max() + 1),
}
json.dump(out, open(f"{d}/skimage_timing.json", "w"), indent=1)
print(json.dumps(out))
