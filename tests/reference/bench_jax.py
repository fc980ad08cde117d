#!/usr/bin/env python3
"""Time the level-2 model's loss + full gradient in JAX (jit, CPU, float64).

One PSF, 64x64 crop, 15 Zernike terms (Noll 2..16), Poisson NLL, gradient with respect to the whole
system vector and the frame vector, at pupil 128 / FFT 256 and pupil 256 / FFT 512. Prints one JSON
object per line: {"kernel": "jax_loss_grad", "size": "pupil128_fft256", "median_ms": ...}.
The Rust counterpart is the `svaf_loss_grad` kernel of `svaf-calib bench` (cli/src/cmd/bench.rs),
which times the same case; `svaf-calib bench --jax-python .venv-jax/bin/python` runs both in one
go and prints their ratio.
"""

import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import jax_reference as ref  # noqa: E402  (imports jax with float64 enabled, host-native codegen)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

# The benchmark case; `jax_case` in cli/src/cmd/bench.rs uses the same numbers.
NOLL = list(range(2, 17))
Z = [0.05 * (1 if i % 2 == 0 else -1) / (1 + 0.2 * i) for i in range(15)]
RAMP = 0.05
DEFOCUS_D = 0.1
SIZES = [(128, 256, 50), (256, 512, 20)]  # pupil_n, fft_n, timed repeats


def bench(pupil_n, fft_n, repeats, warmup=3):
    o = dict(ref.PROTOTYPE)
    sysv = ref.system_vector(o, NOLL, c0_scale=1.01, psi=0.02, r1_scale=0.97, z=Z)
    frame = dict(object_d=2.0 + ref.nominal_gain(o) * RAMP + DEFOCUS_D, ramp_cycles_per_px=RAMP, view="full")
    crop = 64
    fpv = [31.5 + 0.3, 31.5 - 0.2, 5e4, 3.0]
    model = ref.Level2(
        o,
        dict(pupil_n=pupil_n, fft_n=fft_n, crop_rows=crop, crop_cols=crop),
        dict(wavelengths_m=[530e-9], weights=[1.0]),
        NOLL,
    )
    sysv = jnp.asarray(np.array(sysv))
    fpv = jnp.asarray(np.array(fpv))
    psf = np.asarray(jax.jit(lambda s, f: model.psf(s, f, frame))(sysv, fpv))
    r = np.arange(crop, dtype=np.float64)[:, None]
    c = np.arange(crop, dtype=np.float64)[None, :]
    counts = jnp.asarray((5e4 * psf + 3.0) * (1.0 + 0.1 * np.sin(0.7 * r + 0.3 * c)))
    weights = jnp.ones((crop, crop))
    _, poisson = ref.losses(model, frame)
    for _ in range(warmup):
        jax.block_until_ready(poisson(sysv, fpv, counts, weights))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(poisson(sysv, fpv, counts, weights))
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main():
    for pupil_n, fft_n, repeats in SIZES:
        ms = bench(pupil_n, fft_n, repeats)
        print(
            json.dumps(
                {"kernel": "jax_loss_grad", "size": "pupil%d_fft%d" % (pupil_n, fft_n), "median_ms": round(ms, 4)}
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
