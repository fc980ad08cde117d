#!/usr/bin/env python3
"""Independent JAX reference of the svaf level-2 (pupil, Fraunhofer) PSF model.

Written from the documented equations (docs/physics.md#the-level-2-pupil-model and the module doc of
model/src/psf/pupil.rs), vectorised with jax.numpy, float64 throughout, gradients by jax.grad:

    s      = lambda f0 nu / p_slm                      CP1 image shift along sensor y
    A(x,y) = A_stop(r) A_cp1(|(x, y - s)|) A_view(x)   soft disks clip(1/2 + (R - d)/dx, 0, 1)
    W(x,y) = kappa (D_obj - offset - gain nu lambda/lambda_d) r^2 / 2        kappa = (f_obj/f0)^2
           - kappa (D_obj - offset) s y            defocus walk: P1's defocus is centred on CP1's image
           - (3/C0) [ (s'x - s'y)/2 (x'^2 - y'^2) - s'x^2 x' - s'y^2 y' ]
           + lambda_d sum_j c_j Z_j(x/R2, y/R2)
           + p ((cx - cx0) x + (cy - cy0) y) / f0
    (x', y') = R(-theta) (x, y), s' = R(-theta) (0, s), theta = pi/4 - psi
    E      = fft2(zero-padded A exp(i 2 pi W / lambda)), gathered at the crop's window bins
    I      = |E|^2 / (fft_n^2 sum A_stop^2)
    PSF    = sum_lambda w_lambda Wy I Wx^T          cubic-convolution (Keys) pixel integration
    m      = amplitude PSF + background
    WLS    = 1/2 sum w (m - d)^2                    Poisson NLL = sum w (m - d ln m)

Writes tests/reference/golden.json (or the path given as the first argument). The output is
deterministic: regenerating it gives a byte-identical file (tests/reference/check.sh checks this).
"""

import json
import math
import os
import platform
import sys
from pathlib import Path

# Reproducible bits across x86-64 hosts: XLA compiles for the host CPU, and its vector width (and so
# the order of its float reductions) follows the CPU's instruction set; AVX-512 and AVX2 hosts give
# last-bit differences. Cap code generation at AVX2 (every x86-64-v3 CPU) so that the golden file is
# byte-identical wherever it is regenerated. Must be set before jax is imported; only when run as the
# generator (bench_jax.py imports this module and times the host's native code).
if __name__ == "__main__" and platform.machine().lower() in ("x86_64", "amd64") and "xla_cpu_max_isa" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_max_isa=AVX2").strip()

import numpy as np  # noqa: E402
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_platforms", "cpu")
import jax.numpy as jnp  # noqa: E402

FORMAT = "svaf-jax-reference-v1"
SYSTEM_SCALARS = [
    "c0_m2",
    "focus_offset_d",
    "focus_gain_d_per_cpx",
    "plate_rotation_rad",
    "cp1_radius_m",
]
FRAME_NAMES = ["cx_px", "cy_px", "amplitude", "background"]

PROTOTYPE = {
    "wavelength_m": 530e-9,
    "relay_focal_m": 85e-3,
    "objective_focal_m": 40e-3,
    "stop_radius_m": 6.25e-3,
    "plate_aperture_radius_m": 6.25e-3,
    "c0_m2": 1.9337e-2,
    "camera_pitch_m": 3.72e-6,
    "slm_pitch_m": 3.74e-6,
}


# --------------------------------------------------------------------------------------------
# Zernike polynomials: Noll indexing, RMS-normalised over the unit disk.
# --------------------------------------------------------------------------------------------
def noll_table(jmax):
    """Map Noll index -> (n, signed m) by enumeration: orders ascending, |m| ascending within an
    order, each |m| > 0 taking two consecutive indices of which the even one is the cosine (m > 0)
    and the odd one the sine (m < 0)."""
    table = {}
    j = 1
    n = 0
    while j <= jmax:
        for m in range(n % 2, n + 1, 2):
            if m == 0:
                table[j] = (n, 0)
                j += 1
            else:
                for jj in (j, j + 1):
                    table[jj] = (n, m if jj % 2 == 0 else -m)
                j += 2
        n += 1
    return table


def radial_terms(n, m_abs):
    """R_n^m(rho) = sum_k c_k rho^(n - 2k), with exact integer c_k from the factorial formula."""
    out = []
    for k in range((n - m_abs) // 2 + 1):
        num = (-1) ** k * math.factorial(n - k)
        den = (
            math.factorial(k)
            * math.factorial((n + m_abs) // 2 - k)
            * math.factorial((n - m_abs) // 2 - k)
        )
        assert num % den == 0
        out.append((num // den, n - 2 * k))
    return out


def zernike(j, x, y):
    """Z_j at unit-disk coordinates (numpy arrays; x = columns, y = rows)."""
    n, m = noll_table(j)[j]
    rho = np.sqrt(x * x + y * y)
    th = np.arctan2(y, x)
    r = sum(float(c) * rho**p for c, p in radial_terms(n, abs(m)))
    if m == 0:
        return math.sqrt(n + 1) * r
    norm = math.sqrt(2 * (n + 1))
    return norm * r * (np.cos(m * th) if m > 0 else np.sin(-m * th))


# --------------------------------------------------------------------------------------------
# Pixel integration: cubic-convolution (Keys, a = -1/2) interpolant of the fine samples
# integrated over each pixel.
# --------------------------------------------------------------------------------------------
KEYS_A = -0.5


def keys_antiderivative(t):
    """Integral from -inf to t of Keys' cubic convolution kernel (a = -1/2)."""
    a = KEYS_A
    t = np.asarray(t, dtype=np.float64)
    x = np.abs(t)
    inner = (a + 2.0) * x**4 / 4.0 - (a + 3.0) * x**3 / 3.0 + x

    def f(s):
        return a * s**4 / 4.0 - 5.0 * a * s**3 / 3.0 + 4.0 * a * s * s - 4.0 * a * s

    outer = (a + 2.0) / 4.0 - (a + 3.0) / 3.0 + 1.0 + f(x) - f(1.0)
    half = np.where(x >= 2.0, 0.5, np.where(x <= 1.0, inner, outer))
    return np.where(t >= 0.0, 0.5 + half, 0.5 - half)


def pixel_weights(n_px, pitch, du, fft_n):
    """Dense weight matrix (n_px x n_k) and the DFT bins of its fine samples.

    Pixel m spans [c_m - p/2, c_m + p/2], c_m = (m - (n_px - 1)/2) p; the fine sample k sits at
    u = k du. Weight = K(b - k) - K(a - k) (K: Keys antiderivative) with a, b the pixel edges in fine units."""
    centre = (n_px - 1) / 2.0
    c = (np.arange(n_px, dtype=np.float64) - centre) * pitch
    a = (c - 0.5 * pitch) / du
    b = (c + 0.5 * pitch) / du
    k_lo = int(math.floor(a.min())) - 2
    k_hi = int(math.ceil(b.max())) + 2
    if not (k_lo > -(fft_n // 2) and k_hi < fft_n // 2):
        raise ValueError("crop does not fit the DFT field of view")
    k = np.arange(k_lo, k_hi + 1, dtype=np.int64)
    kf = k.astype(np.float64)
    w = keys_antiderivative(b[:, None] - kf[None, :]) - keys_antiderivative(a[:, None] - kf[None, :])
    return w, np.mod(k, fft_n)


def soft_disk(d, radius, dx):
    return jnp.clip(0.5 + (radius - d) / dx, 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
class Level2:
    def __init__(self, optics, sampling, spectrum, noll):
        self.o = optics
        self.n = n = sampling["pupil_n"]
        self.N = N = sampling["fft_n"]
        self.rows = sampling["crop_rows"]
        self.cols = sampling["crop_cols"]
        assert N >= 2 * n
        r2 = optics["stop_radius_m"]
        self.dx = dx = 2.0 * r2 / n
        coord = (np.arange(n, dtype=np.float64) - (n - 1) / 2.0) * dx
        X, Y = np.meshgrid(coord, coord)  # X[iy, ix] = coord[ix]: x follows columns
        self.X, self.Y = X, Y
        self.R2sq = X * X + Y * Y
        self.a_stop = np.clip(0.5 + (r2 - np.sqrt(self.R2sq)) / dx, 0.0, 1.0)
        self.norm = 1.0 / (N * N * float(np.sum(self.a_stop**2)))
        if noll:
            self.basis = np.stack([zernike(j, X / r2, Y / r2) for j in noll])
        else:
            self.basis = np.zeros((0, n, n))
        self.noll = list(noll)
        wl = [float(v) for v in spectrum["wavelengths_m"]]
        wt = [float(v) for v in spectrum["weights"]]
        total = sum(wt)
        self.bands = []
        for lam, w in zip(wl, wt):
            du = lam * optics["relay_focal_m"] / (N * dx)
            wy, by = pixel_weights(self.rows, optics["camera_pitch_m"], du, N)
            wx, bx = pixel_weights(self.cols, optics["camera_pitch_m"], du, N)
            self.bands.append(dict(lam=lam, weight=w / total, wy=wy, wx=wx, by=by, bx=bx))

    def _band_pupil(self, band, sysv, fpv, frame):
        o = self.o
        lam = band["lam"]
        lam_d = o["wavelength_m"]
        f0 = o["relay_focal_m"]
        p = o["camera_pitch_m"]
        X, Y = self.X, self.Y
        c0, off, gain, psi, r1 = sysv[0], sysv[1], sysv[2], sysv[3], sysv[4]
        z = sysv[5:]
        cx, cy = fpv[0], fpv[1]
        nu = frame["ramp_cycles_per_px"]
        s = lam * f0 * nu / o["slm_pitch_m"]
        # Amplitude: stop, shifted CP1 image, dual-pixel half.
        a_cp1 = soft_disk(np.sqrt(X * X + (Y - s) ** 2), r1, self.dx)
        view = frame["view"]
        if view == "full":
            a_view = 1.0
        elif view == "left":
            a_view = np.clip(0.5 - X / self.dx, 0.0, 1.0)
        elif view == "right":
            a_view = np.clip(0.5 + X / self.dx, 0.0, 1.0)
        else:
            raise ValueError(view)
        amp = self.a_stop * a_view * a_cp1
        # Path.
        kappa = (o["objective_focal_m"] / f0) ** 2
        d_focus = off + gain * nu * lam / lam_d
        w_def = 0.5 * kappa * (frame["object_d"] - d_focus) * self.R2sq
        w_walk = -kappa * (frame["object_d"] - off) * s * Y
        theta = jnp.pi / 4.0 - psi
        ct, st = jnp.cos(theta), jnp.sin(theta)
        xp = ct * X + st * Y
        yp = -st * X + ct * Y
        spx, spy = st * s, ct * s
        w_rot = -(3.0 / c0) * (0.5 * (spx - spy) * (xp * xp - yp * yp) - spx * spx * xp - spy * spy * yp)
        w_z = lam_d * jnp.tensordot(z, self.basis, axes=1)
        cx0 = (self.cols - 1) / 2.0
        cy0 = (self.rows - 1) / 2.0
        w_c = p * ((cx - cx0) * X + (cy - cy0) * Y) / f0
        path = w_def + w_walk + w_rot + w_z + w_c
        return amp, path

    def psf(self, sysv, fpv, frame):
        out = jnp.zeros((self.rows, self.cols))
        n, N = self.n, self.N
        for band in self.bands:
            amp, path = self._band_pupil(band, sysv, fpv, frame)
            pupil = amp * jnp.exp(1j * (2.0 * jnp.pi / band["lam"]) * path)
            padded = jnp.pad(pupil, ((0, N - n), (0, N - n)))
            field = jnp.fft.fft2(padded)
            field = jnp.take(jnp.take(field, band["by"], axis=0), band["bx"], axis=1)
            inten = (field.real**2 + field.imag**2) * self.norm
            out = out + band["weight"] * (band["wy"] @ inten @ band["wx"].T)
        return out

    def max_landing_px(self, sysv, fpv, frame):
        """Largest ray landing distance from the crop centre, sensor px (for choosing cases)."""
        worst = 0.0
        for band in self.bands:
            amp, path = self._band_pupil(band, sysv, fpv, frame)
            amp = np.asarray(amp)
            ph = np.asarray(path) * 2 * np.pi / band["lam"]
            fov_px = band["lam"] * self.o["relay_focal_m"] / self.dx / self.o["camera_pitch_m"]
            ok = amp > 0
            gx = np.abs(np.diff(ph, axis=1))[ok[:, 1:] & ok[:, :-1]]
            gy = np.abs(np.diff(ph, axis=0))[ok[1:, :] & ok[:-1, :]]
            step = max(gx.max(initial=0.0), gy.max(initial=0.0))
            worst = max(worst, step / (2 * np.pi) * fov_px)
        return worst


def losses(model, frame):
    def model_counts(sysv, fpv):
        return fpv[2] * model.psf(sysv, fpv, frame) + fpv[3]

    def wls(sysv, fpv, counts, w):
        r = model_counts(sysv, fpv) - counts
        return 0.5 * jnp.sum(w * r * r)

    def poisson(sysv, fpv, counts, w):
        m = model_counts(sysv, fpv)
        return jnp.sum(w * (m - counts * jnp.log(m)))

    return (
        jax.jit(jax.value_and_grad(wls, argnums=(0, 1))),
        jax.jit(jax.value_and_grad(poisson, argnums=(0, 1))),
    )


# --------------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------------
def nominal_gain(o):
    m = o["relay_focal_m"] / o["objective_focal_m"]
    return m * m * 3.0 * math.sqrt(2.0) * o["wavelength_m"] * o["relay_focal_m"] / (o["c0_m2"] * o["slm_pitch_m"])


def system_vector(o, noll, c0_scale=1.0, offset=2.0, gain_scale=1.0, psi=0.0, r1_scale=1.0, z=None):
    z = [0.0] * len(noll) if z is None else list(z)
    assert len(z) == len(noll)
    return [
        o["c0_m2"] * c0_scale,
        offset,
        nominal_gain(o) * gain_scale,
        psi,
        o["plate_aperture_radius_m"] * r1_scale,
    ] + z


def case_list():
    o = dict(PROTOTYPE)
    cases = []

    def add(name, description, sampling, spectrum, noll, sysv, frame, fpv, perturb):
        cases.append(
            dict(
                name=name,
                description=description,
                optics=o,
                sampling=dict(zip(["pupil_n", "fft_n", "crop_rows", "crop_cols"], sampling)),
                spectrum=dict(wavelengths_m=spectrum[0], weights=spectrum[1]),
                noll=noll,
                system=sysv,
                frame=frame,
                frame_params=fpv,
                perturb=perturb,
            )
        )

    mono = ([530e-9], [1.0])
    noll6 = [4, 5, 6, 7, 8, 11]
    gain = nominal_gain(o)

    sysv = system_vector(o, noll6, r1_scale=0.97)
    add(
        "in_focus",
        "rest state (no ramp), object at the focus, no aberrations; CP1 slightly smaller than the stop",
        (32, 64, 16, 16), mono, noll6, sysv,
        dict(object_d=2.0, ramp_cycles_per_px=0.0, view="full"),
        [7.5 + 0.23, 7.5 - 0.17, 5e4, 3.0],
        dict(dz=[0.05, -0.03, 0.02, 0.0, 0.04, -0.02], dcx=0.3, dcy=-0.2, damp=0.9, dbg=1.0, dobj=0.02),
    )

    sysv = system_vector(o, noll6, c0_scale=1.02, gain_scale=0.99, r1_scale=1.0,
                         z=[0.05, -0.04, 0.03, 0.02, -0.02, 0.03])
    add(
        "defocused",
        "object 0.25 D behind the focus with a small ramp and mild aberrations",
        (64, 128, 24, 24), mono, noll6, sysv,
        dict(object_d=2.0 + gain * 0.99 * 0.04 + 0.25, ramp_cycles_per_px=0.04, view="full"),
        [11.5 - 0.31, 11.5 + 0.42, 8e4, 2.5],
        dict(dz=[-0.05, 0.02, 0.0, 0.03, 0.01, 0.0], dcx=-0.25, dcy=0.3, damp=1.1, dbg=-0.5, dobj=-0.04),
    )

    noll15 = list(range(2, 17))
    z15 = [0.45, -0.35, 0.5, -0.4, 0.3, 0.25, -0.2, 0.15, -0.15, 0.12, 0.1, -0.1, 0.08, -0.06, 0.05]
    sysv = system_vector(o, noll15, c0_scale=0.98, gain_scale=1.01, psi=0.02, r1_scale=0.93, z=z15)
    add(
        "strongly_aberrated",
        "15 Zernike terms (Noll 2..16) up to 0.5 waves, CP1 aperture 7 % smaller, slight ramp",
        (64, 128, 24, 24), mono, noll15, sysv,
        dict(object_d=2.0 + gain * 1.01 * (-0.03) + 0.05, ramp_cycles_per_px=-0.03, view="full"),
        [11.5 + 0.12, 11.5 - 0.08, 6e4, 4.0],
        dict(dz=[0.02 * ((-1) ** i) for i in range(15)], dcx=0.2, dcy=0.25, damp=0.95, dbg=0.7, dobj=0.03),
    )

    sysv = system_vector(o, noll6, c0_scale=1.05, gain_scale=0.97, psi=0.06, r1_scale=0.96,
                         z=[0.02, 0.03, -0.02, 0.0, 0.01, 0.02])
    add(
        "off_diagonal_ramp",
        "plates rotated 0.06 rad off the 45 degree mount with a 0.1 cycle/px ramp: astigmatism, "
        "ramp tilt and a clipped aperture",
        (48, 96, 20, 20), mono, noll6, sysv,
        dict(object_d=2.0 + gain * 0.97 * 0.1 + 0.05, ramp_cycles_per_px=0.1, view="full"),
        [9.5 - 0.4, 9.5 - 0.6, 7e4, 3.5],
        dict(dz=[0.0, 0.03, 0.02, -0.02, 0.0, 0.01], dcx=0.2, dcy=-0.3, damp=1.05, dbg=0.5, dobj=-0.05),
    )

    for view, dcx in (("left", 0.35), ("right", -0.35)):
        sysv = system_vector(o, noll6, c0_scale=1.01, psi=-0.03, r1_scale=0.98,
                             z=[0.03, -0.02, 0.02, 0.01, 0.0, -0.02])
        add(
            "dual_pixel_" + view,
            "dual-pixel %s half pupil, object 0.2 D in front of the focus, 0.05 cycle/px ramp" % view,
            (48, 96, 20, 20), mono, noll6, sysv,
            dict(object_d=2.0 + gain * 0.05 - 0.2, ramp_cycles_per_px=0.05, view=view),
            [9.5 + 0.15, 9.5 + 0.05, 4e4, 2.0],
            dict(dz=[0.02, 0.0, -0.01, 0.02, 0.01, 0.0], dcx=dcx, dcy=0.1, damp=0.9, dbg=0.8, dobj=0.04),
        )

    sysv = system_vector(o, noll6, c0_scale=0.97, gain_scale=1.02, psi=0.04, r1_scale=0.95,
                         z=[0.1, -0.1, 0.05, 0.1, 0.0, 0.05])
    add(
        "polychromatic",
        "480/530/600 nm with weights 3:5:2 (normalised by the model), ramp 0.06 cycle/px",
        (48, 96, 20, 20), ([480e-9, 530e-9, 600e-9], [3.0, 5.0, 2.0]), noll6, sysv,
        dict(object_d=2.1 + gain * 1.02 * 0.06, ramp_cycles_per_px=0.06, view="full"),
        [9.5 - 0.2, 9.5 + 0.6, 1e4, 2.0],
        dict(dz=[-0.03, 0.02, 0.01, 0.0, 0.02, -0.01], dcx=-0.15, dcy=0.2, damp=1.1, dbg=-0.3, dobj=0.03),
    )
    return cases


def make_data(model, case):
    """Deterministic synthetic data: the model at perturbed parameters times a smooth pattern."""
    pt = case["perturb"]
    sysv = np.array(case["system"], dtype=np.float64)
    sysv[5:] += np.array(pt["dz"], dtype=np.float64)
    fpv = np.array(case["frame_params"], dtype=np.float64)
    fpv += np.array([pt["dcx"], pt["dcy"], 0.0, pt["dbg"]])
    fpv[2] *= pt["damp"]
    frame = dict(case["frame"])
    frame["object_d"] = frame["object_d"] + pt["dobj"]
    psf = np.asarray(jax.jit(lambda s, f: model.psf(s, f, frame))(jnp.asarray(sysv), jnp.asarray(fpv)))
    r = np.arange(model.rows, dtype=np.float64)[:, None]
    c = np.arange(model.cols, dtype=np.float64)[None, :]
    pattern = 1.0 + 0.15 * np.sin(0.7 * r + 0.3 * c + 0.5) * np.cos(0.45 * c - 0.2 * r)
    counts = (fpv[2] * psf + fpv[3]) * pattern
    w_wls = 1.0 / (counts + 1.0)
    w_poisson = np.where(np.sin(1.3 * r * model.cols + 2.1 * c) > -0.8, 1.0, 0.0)
    return counts, w_wls, w_poisson


def flat(a):
    return [float(v) for v in np.asarray(a, dtype=np.float64).ravel()]


def run_case(case):
    model = Level2(case["optics"], case["sampling"], case["spectrum"], case["noll"])
    frame = case["frame"]
    sysv = jnp.asarray(np.array(case["system"], dtype=np.float64))
    fpv = jnp.asarray(np.array(case["frame_params"], dtype=np.float64))
    land = model.max_landing_px(sysv, fpv, frame)
    counts, w_wls, w_poisson = make_data(model, case)
    psf = jax.jit(lambda s, f: model.psf(s, f, frame))(sysv, fpv)
    wls, poisson = losses(model, frame)
    outputs = {"psf": flat(psf)}
    for key, fn, w in (("wls", wls, w_wls), ("poisson", poisson, w_poisson)):
        val, (gs, gf) = fn(sysv, fpv, jnp.asarray(counts), jnp.asarray(w))
        outputs[key] = {"loss": float(val), "grad_system": flat(gs), "grad_frame": flat(gf)}
    names = SYSTEM_SCALARS + ["zernike[%d]" % j for j in case["noll"]]
    return {
        "name": case["name"],
        "description": case["description"],
        "optics": case["optics"],
        "sampling": case["sampling"],
        "spectrum": case["spectrum"],
        "noll": case["noll"],
        "system_names": names,
        "system": [float(v) for v in case["system"]],
        "frame": case["frame"],
        "frame_param_names": FRAME_NAMES,
        "frame_params": [float(v) for v in case["frame_params"]],
        "data": {"counts": flat(counts), "weights_wls": flat(w_wls), "weights_poisson": flat(w_poisson)},
        "outputs": outputs,
        "max_ray_landing_px": float(land),
    }


def main(argv):
    out = Path(argv[1]) if len(argv) > 1 else Path(__file__).with_name("golden.json")
    doc = {
        "format": FORMAT,
        "generator": "tests/reference/jax_reference.py",
        "versions": {"jax": jax.__version__, "numpy": np.__version__},
        "xla_cpu_max_isa": "AVX2 on x86-64 (see the top of the script)",
        "psf_layout": "row-major crop_rows x crop_cols",
        "cases": [run_case(c) for c in case_list()],
    }
    text = json.dumps(doc, sort_keys=True, indent=1, allow_nan=False) + "\n"
    out.write_text(text)
    print("wrote %s (%d bytes, %d cases)" % (out, len(text), len(doc["cases"])), file=sys.stderr)
    for c in doc["cases"]:
        print("  %-20s max ray landing %.1f px, psf sum %.6f" % (c["name"], c["max_ray_landing_px"], sum(c["outputs"]["psf"])), file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv)
