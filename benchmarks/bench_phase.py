#!/usr/bin/env python
"""Benchmark: the online gait-phase estimator (Heliot & Espiau 2008) against a numpy implementation.

The estimator of :mod:`cpgjax.phase.estimator` is trained once (``train_estimator`` on a
``--train-s`` s 3-sensor ``synthetic_walk``: thigh, shank, pressure; Kalman fusion), then run per
sample: normalise each sensor, step its observer (eq. 3, exact first-order hold), read its state
through the isochron map (bilinear cos/sin table, atan2), shift to the gait's phase zero, fuse by
the Kalman filter (eqs. 5-7, sequential masked scalar updates, wrapped innovations), with the
NaN / dropout / restart / warm-up logic of ``PhaseEstimator.update``. The baseline is that
pipeline written again in numpy (float64 by default, ``--numpy-dtype``), reading the trained
estimator's parameters as numpy arrays; both run in this process (GUIDE.md section 3, habit 7).
Test streams are other ``synthetic_walk`` seeds with dropouts (a 0.05 s gap that holds, 0.5 s
and 1 s gaps that restart an observer, 0.3 s without any sensor), rounded to float32 so that both
implementations read identical numbers. Two parts (``--part latency|throughput|both``):

* **latency** (always on the CPU device): ``realtime(est)`` (one flat state array, one row
  ``[t, s1, s2, s3]`` per call) in a Python loop over a ``--latency-samples`` stream, each step's
  output read back with ``np.asarray`` (what a controller does); the first call (compile) is timed
  apart, one pass is a warm-up, then the best median per-sample time of ``--latency-repeats``
  passes. Baseline: the numpy pipeline on arrays of one stream in the same loop; ratio = numpy
  latency / cpgjax latency. For reference, the per-sample cost inside the jitted scan
  ``estimate(est, t, samples)`` over the same stream.
* **throughput** (the default device): ``jax.vmap(estimate)`` over ``--streams`` streams of
  ``--samples`` samples, each a window of one of ``--walks`` long walks at a random offset;
  samples/s = N T / warm call (``block_until_ready``), first call and best of ``--repeats`` warm
  calls timed apart. Baseline: the numpy pipeline vectorised over the first ``--numpy-streams``
  streams (arrays ``(N, S)`` per time step, a Python loop over time), per sample.

Agreement: the max wrapped |phase difference| cpgjax - numpy over every sample of the compared
streams, PASS below ``--tolerance`` rad (1e-3). Targets (reported, never asserted): latency under
20 microseconds per sample on CPU (3 sensors plus fusion); >= 1e8 samples/s for 1e4 streams on one
GPU. ``--json PATH`` writes all figures with the environment.

    python benchmarks/bench_phase.py --help
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
from common import environment, environment_line, fmt, report, time_calls, write_json  # noqa: E402

# The estimator is benchmarked as trained by default, in float32 (train_estimator follows the default float dtype).
jax.config.update("jax_enable_x64", False)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from cpgjax.gait.streams import synthetic_walk  # noqa: E402
from cpgjax.phase.estimator import estimate, inline_cpu_dispatch, realtime, train_estimator  # noqa: E402
from cpgjax.phase.fusion import KalmanFusion  # noqa: E402

SENSORS = ("thigh", "shank", "pressure")
TWO_PI = 2 * math.pi
LATENCY_TARGET_S = 20e-6  # per sample, one stream, CPU
THROUGHPUT_TARGET = 1e8  # samples/s on one GPU
THROUGHPUT_TARGET_N = 10_000  # streams
SETTLE_S = 3.0  # accuracy against the true phase is read after this long (warm-up, filter start)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--part", choices=("latency", "throughput", "both"), default="both", help="what to run")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="sample rate of every walk (Hz)")
    parser.add_argument("--train-s", type=float, default=60.0, help="length of the training walk (s)")
    parser.add_argument("--seed", type=int, default=0, help="training walk's seed; test walks use seed + 1, ...")
    parser.add_argument("--numpy-dtype", choices=("float64", "float32"), default="float64", help="numpy baseline")
    parser.add_argument("--tolerance", type=float, default=1e-3, help="PASS: max wrapped |phase difference| (rad)")
    parser.add_argument("--json", default=None, help="write all figures to this JSON file")
    lat = parser.add_argument_group("latency")
    lat.add_argument("--latency-samples", type=int, default=2000, help="samples of the one stream")
    lat.add_argument("--latency-repeats", type=int, default=5, help="timed passes after the warm-up (best is kept)")
    thr = parser.add_argument_group("throughput")
    thr.add_argument("--streams", type=int, default=THROUGHPUT_TARGET_N, help="streams N")
    thr.add_argument("--samples", type=int, default=1000, help="samples T per stream")
    thr.add_argument("--walks", type=int, default=4, help="distinct long walks the streams are cut from")
    thr.add_argument("--walk-s", type=float, default=120.0, help="length of each long walk (s)")
    thr.add_argument("--repeats", type=int, default=3, help="warm calls timed (best is kept)")
    thr.add_argument(
        "--numpy-streams",
        type=int,
        default=None,
        help="streams run by the numpy baseline (None: all of --streams, at most 10000)",
    )
    args = parser.parse_args(argv)
    for name in ("latency_samples", "latency_repeats", "samples", "walks", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.streams < 1 or (args.numpy_streams is not None and args.numpy_streams < 1):
        parser.error(f"--streams and --numpy-streams must be >= 1, got {args.streams}, {args.numpy_streams}")
    for name in ("rate_hz", "train_s", "walk_s", "tolerance"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if args.samples > args.walk_s * args.rate_hz:
        parser.error(f"--samples={args.samples} is longer than a walk ({args.walk_s:g} s at {args.rate_hz:g} Hz)")
    return args


# ---------------------------------------------------------------------------------------------
# data


def test_walk(duration_s: float, rate_hz: float, seed: int):
    """A 3-sensor synthetic walk with dropouts at fixed fractions of its length: thigh for 0.05 s
    (shorter than ``max_gap_s``: the observer holds), shank for 0.5 s and pressure for 1 s (longer:
    restart and warm-up), then all three for 0.3 s (the fusion only predicts)."""
    d = duration_s
    dropout = {
        "thigh": [(0.2 * d, 0.2 * d + 0.05), (0.85 * d, 0.85 * d + 0.3)],
        "shank": [(0.45 * d, 0.45 * d + 0.5), (0.85 * d, 0.85 * d + 0.3)],
        "pressure": [(0.7 * d, 0.7 * d + 1.0), (0.85 * d, 0.85 * d + 0.3)],
    }
    return synthetic_walk(duration_s, rate_hz=rate_hz, sensors=SENSORS, dropout=dropout, seed=seed)


def as_float32(x) -> np.ndarray:
    """``x`` rounded to float32, held as float64: the numbers both implementations read."""
    return np.asarray(x, np.float32).astype(np.float64)


def cut_streams(walks, n: int, samples: int, seed: int):
    """``n`` windows of ``samples`` samples, stream ``i`` from walk ``i mod len(walks)`` at a
    uniformly random offset, times re-based to 0: ``t (n, T)``, ``x (n, T, S)``, true phase ``(n, T)``."""
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    t = np.empty((n, samples))
    x = np.empty((n, samples, len(SENSORS)))
    true = np.empty((n, samples))
    arrays = [(w.t, w.array(SENSORS), w.true_phase) for w in walks]
    for i in range(n):
        wt, wx, wp = arrays[i % len(arrays)]
        k = int(rng.integers(0, wt.size - samples + 1))
        t[i] = wt[k : k + samples] - wt[k]
        x[i] = wx[k : k + samples]
        true[i] = wp[k : k + samples]
    return as_float32(t), as_float32(x), true


def wrapped(a) -> np.ndarray:
    """Angle differences wrapped to ``[-pi, pi)``."""
    return np.remainder(np.asarray(a, np.float64) + np.pi, TWO_PI) - np.pi


def max_abs(x) -> float:
    x = np.abs(np.asarray(x, np.float64))
    return float(np.max(x)) if x.size else 0.0


# ---------------------------------------------------------------------------------------------
# the numpy baseline: the same pipeline written again over arrays (N, S) per sample


class NumpyEstimator:
    """The trained estimator's pipeline in numpy for ``N`` streams at once (arrays ``(N, S)``).

    Per sample: ``y = (sample - offset) / scale``; the observer ``z' = -lambda z + u(t)``,
    ``u = lambda h(y) - omega0^2 y``, ``h(y) = -(lambda + mu) y + mu b y^2 / 2 + mu y^3 / 3``
    (Heliot & Espiau eq. 3), solved exactly for ``u`` linear between samples; the state
    ``(y, z - h(y))``; its phase by bilinear interpolation of the isochron table's cos/sin and
    atan2, minus ``phase_offset``, plus the training's ``calibration`` (``sum_h a_h cos(h phi)
    + b_h sin(h phi)``, where the estimator has one); the Kalman filter on ``(phi, omega)``
    (eqs. 5-7) with the covariance kept as its three entries, the exact discrete prediction and
    one Joseph-form scalar update per ready sensor, innovations wrapped. A NaN sample leaves its
    observer holding; a sensor back after more than ``max_gap_s`` restarts its observer
    (velocity estimate 0) and joins the fusion ``warmup_s`` later."""

    def __init__(self, est, dtype="float64"):
        if not isinstance(est.fusion, KalmanFusion):
            raise ValueError(f"NumpyEstimator implements the Kalman fusion, got {type(est.fusion).__name__}")
        self.dtype = np.dtype(dtype)

        def f(x):
            return np.asarray(x, self.dtype)

        s, osc, iso, kf = est.sensors, est.sensors.oscillator, est.sensors.isochron, est.fusion
        self.mu, self.b, self.omega0 = f(osc.mu), f(osc.b), f(osc.omega0)  # (S,)
        self.offset, self.scale, self.phase_offset = f(s.offset), f(s.scale), f(s.phase_offset)
        self.gain, self.warmup = f(est.gain), f(est.warmup_s)
        self.max_gap = f(est.max_gap_s)
        self.lo, self.hi, self.table = f(iso.lo), f(iso.hi), f(iso.table)  # (S, 2), (S, 2), (S, G, G, 2)
        self.r = f(kf.sigma) ** 2
        calibration = f(getattr(est, "calibration", np.zeros((self.gain.size, 2, 0))))  # (S, 2, H)
        self.cal_cos, self.cal_sin = calibration[:, 0], calibration[:, 1]
        self.harmonics = np.arange(1, calibration.shape[-1] + 1, dtype=self.dtype)
        self.q, self.omega_start, self.p0_phase, self.p0_omega = (
            f(v) for v in (kf.q, kf.omega0, kf.p0_phase, kf.p0_omega)
        )
        self.sensor = np.arange(self.gain.size)[None, :]
        # below this lambda dt the first-order-hold weight c1 is taken from its series (cancellation)
        self.small = 1e-2 if self.dtype == np.float32 else 1e-4

    def h(self, y):
        mu = self.mu
        return -(self.gain + mu) * y + mu * self.b * y**2 / 2 + mu * y**3 / 3

    def u(self, y):
        return self.gain * self.h(y) - self.omega0**2 * y

    def normalise(self, sample):
        sample = np.asarray(sample, self.dtype)
        valid = np.isfinite(sample)
        return np.where(valid, (sample - self.offset) / self.scale, 0.0), valid

    def phases(self, z, y):
        x = np.stack([y, z - self.h(y)], axis=-1)  # (N, S, 2)
        g = self.table.shape[1]
        pos = np.clip((x - self.lo) / (self.hi - self.lo) * (g - 1), 0.0, g - 1.0)
        cell = np.clip(np.floor(pos), 0, g - 2).astype(np.intp)
        fx, fy = (pos - cell)[..., 0:1], (pos - cell)[..., 1:2]
        i, j, k = cell[..., 0], cell[..., 1], self.sensor
        cs = (
            (1 - fx) * (1 - fy) * self.table[k, i, j]
            + fx * (1 - fy) * self.table[k, i + 1, j]
            + (1 - fx) * fy * self.table[k, i, j + 1]
            + fx * fy * self.table[k, i + 1, j + 1]
        )
        phase = np.remainder(np.arctan2(cs[..., 1], cs[..., 0]) - self.phase_offset, TWO_PI)
        if self.harmonics.size:  # the training's correction, a Fourier series in the phase
            angle = phase[..., None] * self.harmonics
            phase = np.remainder(
                phase + np.sum(self.cal_cos * np.cos(angle) + self.cal_sin * np.sin(angle), -1), TWO_PI
            )
        return phase

    def init(self, t0, sample) -> dict:
        """State of ``N`` streams at times ``t0`` ``(N,)`` from their first samples ``(N, S)``."""
        y, valid = self.normalise(sample)
        z = np.where(valid, self.h(y), 0.0)
        phases = self.phases(z, y)
        start = np.remainder(np.arctan2(np.sum(valid * np.sin(phases), -1), np.sum(valid * np.cos(phases), -1)), TWO_PI)
        n = start.shape[0]
        t0 = np.asarray(t0, self.dtype)
        return {
            "t": t0,
            "z": z,
            "y": y,
            "t_valid": np.where(valid, t0[:, None], -np.inf),
            "since": np.zeros_like(y),
            "phi": start,
            "omega": np.full(n, self.omega_start),
            "p00": np.full(n, self.p0_phase),
            "p01": np.zeros(n, self.dtype),
            "p11": np.full(n, self.p0_omega),
        }

    def update(self, st: dict, t, sample):
        """Take the samples ``(N, S)`` at times ``t`` ``(N,)``: the new state and
        ``(phase (N,), omega (N,), phases (N, S), ready (N, S))``."""
        t = np.asarray(t, self.dtype)
        y1, valid = self.normalise(sample)
        gap = t[:, None] - st["t_valid"]
        restart = valid & (gap > self.max_gap)
        dt_obs = np.minimum(gap, self.max_gap)
        # exact solution of z' = -lambda z + u(t), u linear from u(y0) to u(y1) over dt_obs
        s = self.gain * dt_obs
        one_minus_a = -np.expm1(-s)
        series = s < self.small
        s_safe = np.where(series, 1.0, s)
        c1 = np.where(series, dt_obs * (0.5 - s / 6 + s**2 / 24), (s_safe - one_minus_a) / (self.gain * s_safe))
        c0 = one_minus_a / self.gain - c1
        stepped = (1 - one_minus_a) * st["z"] + c0 * self.u(st["y"]) + c1 * self.u(y1)
        z = np.where(restart, self.h(y1), np.where(valid, stepped, st["z"]))
        since = np.where(restart, 0.0, np.where(valid, st["since"] + dt_obs, st["since"]))
        y = np.where(valid, y1, st["y"])
        phases = self.phases(z, y)
        ready = valid & (since >= self.warmup)

        # Kalman prediction over dt: F = [[1, dt], [0, 1]], white noise q on omega
        dt = t - st["t"]
        q = self.q
        phi = st["phi"] + dt * st["omega"]
        omega = st["omega"]
        p00 = st["p00"] + 2 * dt * st["p01"] + dt**2 * st["p11"] + q * dt**3 / 3
        p01 = st["p01"] + dt * st["p11"] + q * dt**2 / 2
        p11 = st["p11"] + q * dt
        for k in range(self.r.size):  # one scalar update per sensor (R is diagonal), Joseph form
            r = self.r[k]
            denom = p00 + r
            k0 = np.where(ready[:, k], p00 / denom, 0.0)
            k1 = np.where(ready[:, k], p01 / denom, 0.0)
            innovation = wrapped(phases[:, k] - phi).astype(self.dtype, copy=False)
            phi, omega = phi + k0 * innovation, omega + k1 * innovation
            p00, p01, p11 = (
                (1 - k0) ** 2 * p00 + r * k0**2,
                (1 - k0) * (p01 - k1 * p00) + r * k0 * k1,
                k1**2 * p00 - 2 * k1 * p01 + p11 + r * k1**2,
            )
        phi = np.remainder(phi, TWO_PI)
        new = {
            "t": t,
            "z": z,
            "y": y,
            "t_valid": np.where(valid, t[:, None], st["t_valid"]),
            "since": since,
            "phi": phi,
            "omega": omega,
            "p00": p00,
            "p01": p01,
            "p11": p11,
        }
        return new, (phi, omega, phases, ready)

    def run(self, t, samples):
        """Every sample of ``N`` recordings ``t (N, T)``, ``samples (N, T, S)`` (the first also
        initialises, as in :func:`cpgjax.phase.estimator.estimate`): phase, omega ``(N, T)``,
        phases and ready ``(N, T, S)``."""
        n, m = t.shape
        out_phase, out_omega = np.empty((n, m)), np.empty((n, m))
        out_phases, out_ready = np.empty(samples.shape), np.empty(samples.shape, bool)
        st = self.init(t[:, 0], samples[:, 0])
        for i in range(m):
            st, (phi, omega, phases, ready) = self.update(st, t[:, i], samples[:, i])
            out_phase[:, i], out_omega[:, i], out_phases[:, i], out_ready[:, i] = phi, omega, phases, ready
        return out_phase, out_omega, out_phases, out_ready


# ---------------------------------------------------------------------------------------------
# comparisons


def agreement(phase, omega, phases, ready, ref) -> dict:
    """cpgjax's outputs against the numpy baseline's ``ref = (phase, omega, phases, ready)``: max
    wrapped |fused phase difference| over all samples, max |omega difference|, how many
    (sample, sensor) readiness flags differ, and the max wrapped |per-sensor phase difference|
    over samples where both have the sensor ready (those feed the fusion) and over all samples
    (an observer just restarted can sit near its model's unstable focus, where the phase is ill
    defined)."""
    r_phase, r_omega, r_phases, r_ready = ref
    both = np.asarray(ready) & r_ready
    d_phases = np.abs(wrapped(np.asarray(phases) - r_phases))
    return {
        "phase_max_rad": max_abs(wrapped(np.asarray(phase) - r_phase)),
        "omega_max_rad_s": max_abs(np.asarray(omega, np.float64) - r_omega),
        "ready_mismatches": int(np.sum(np.asarray(ready) != r_ready)),
        "sensor_phase_max_ready_rad": max_abs(d_phases[both]),
        "sensor_phase_max_all_rad": max_abs(d_phases),
        "samples": int(np.size(r_phase)),
    }


def tracking_error(t, phase, true) -> dict:
    """RMS and max wrapped error of the fused phase against the walk's true phase after
    ``SETTLE_S`` s of each stream: the estimator being timed is doing its job."""
    late = np.asarray(t) >= SETTLE_S
    err = np.abs(wrapped(np.asarray(phase, np.float64) - true))[late]
    if not err.size:
        return {"after_s": SETTLE_S, "rms_rad": None, "max_rad": None}
    return {"after_s": SETTLE_S, "rms_rad": float(np.sqrt(np.mean(err**2))), "max_rad": max_abs(err)}


def tracking_line(tr: dict, what: str) -> str:
    if tr["rms_rad"] is None:
        return f"tracking ({what}): no sample after {SETTLE_S:g} s"
    return (
        f"tracking ({what}): cpgjax's fused phase against the true phase after {SETTLE_S:g} s: RMS"
        f" {tr['rms_rad']:.3g} rad, max {tr['max_rad']:.3g} rad"
    )


def per_sample_summary(times: np.ndarray) -> dict:
    return {
        "median_s": float(np.median(times)),
        "mean_s": float(np.mean(times)),
        "p90_s": float(np.percentile(times, 90)),
        "p99_s": float(np.percentile(times, 99)),
        "max_s": float(np.max(times)),
    }


def us(x: float) -> str:
    return f"{x * 1e6:.3g} us"


# ---------------------------------------------------------------------------------------------
# part 1: latency, one stream, CPU


def realtime_pass(rt, rows: np.ndarray):
    """One pass of a control loop over ``rows`` ``(T, 1 + S)`` float32: init from the first row,
    then one ``step`` per row (the first too, as ``estimate`` does), its output read back each
    time. Returns the per-sample times and the outputs ``(T, 2 + S)``."""
    times = np.empty(rows.shape[0])
    out = np.empty((rows.shape[0], rows.shape[1] + 1))
    flat = rt.init(rows[0, 0], rows[0, 1:])
    clock = time.perf_counter
    for i in range(rows.shape[0]):
        start = clock()
        flat, o = rt.step(flat, rows[i])
        o = np.asarray(o)
        times[i] = clock() - start
        out[i] = o
    return times, out


def numpy_pass(nest: NumpyEstimator, t: np.ndarray, x: np.ndarray):
    """The same control loop with the numpy baseline on one stream (arrays ``(1, S)``)."""
    n = t.size
    times = np.empty(n)
    phase, omega = np.empty(n), np.empty(n)
    phases, ready = np.empty(x.shape), np.empty(x.shape, bool)
    st = nest.init(t[:1], x[:1])
    clock = time.perf_counter
    for i in range(n):
        start = clock()
        st, (p, w, ps, r) = nest.update(st, t[i : i + 1], x[i : i + 1])
        phi = float(p[0])
        times[i] = clock() - start
        phase[i], omega[i], phases[i], ready[i] = phi, w[0], ps[0], r[0]
    return times, (phase, omega, phases, ready)


def best_of(passes) -> tuple[dict, list]:
    """The pass with the lowest median per-sample time, and every pass's median."""
    medians = [float(np.median(p[0])) for p in passes]
    best = int(np.argmin(medians))
    return per_sample_summary(passes[best][0]) | {"pass_medians_s": medians}, passes[best][1]


def latency_part(est, args, nest: NumpyEstimator) -> dict:
    cpu = jax.devices("cpu")[0]
    walk = test_walk(args.latency_samples / args.rate_hz, args.rate_hz, args.seed + args.walks + 1)
    t = as_float32(walk.t[: args.latency_samples])
    x = as_float32(walk.array(SENSORS)[: args.latency_samples])
    true = walk.true_phase[: args.latency_samples]
    rows = np.concatenate([t[:, None], x], axis=1).astype(np.float32)
    print(
        f"\n== latency: one stream of {t.size} samples ({t[-1]:.1f} s at {args.rate_hz:g} Hz, seed"
        f" {args.seed + args.walks + 1}, {int(np.sum(np.isnan(x)))} NaN samples) on {cpu}"
    )
    with jax.default_device(cpu):
        est_cpu = jax.device_put(est, cpu)
        rt = realtime(est_cpu)
        start = time.perf_counter()
        flat = jax.block_until_ready(rt.init(rows[0, 0], rows[0, 1:]))
        init_first = time.perf_counter() - start
        start = time.perf_counter()
        np.asarray(rt.step(flat, rows[0])[1])
        step_first = time.perf_counter() - start
        realtime_pass(rt, rows)  # warm-up pass
        rt_best, rt_out = best_of([realtime_pass(rt, rows) for _ in range(args.latency_repeats)])

        t_dev, x_dev = (
            jax.device_put(jnp.asarray(t, jnp.float32), cpu),
            jax.device_put(jnp.asarray(x, jnp.float32), cpu),
        )
        scan_out, scan_timing = time_calls(lambda: estimate(est_cpu, t_dev, x_dev), args.latency_repeats)

    numpy_pass(nest, t, x)  # warm-up pass (numpy has nothing to compile; caches, allocator)
    np_best, np_out = best_of([numpy_pass(nest, t, x) for _ in range(args.latency_repeats)])

    scan_per_sample = scan_timing["warm_s"] / t.size
    rt_phase, rt_omega, rt_phases = rt_out[:, 0], rt_out[:, 1], rt_out[:, 2:]
    rt_ready = np.asarray(scan_out.ready)  # the realtime row carries no readiness: the scan's (same states)
    agree = agreement(rt_phase, rt_omega, rt_phases, rt_ready, np_out)
    agree_scan = agreement(scan_out.phase, scan_out.omega, scan_out.phases, scan_out.ready, np_out)
    rt_vs_scan = {
        "phase_max_rad": max_abs(wrapped(rt_phase - np.asarray(scan_out.phase))),
        "sensor_phase_max_rad": max_abs(wrapped(rt_phases - np.asarray(scan_out.phases))),
    }
    ratio = np_best["median_s"] / rt_best["median_s"]
    result = {
        "samples": int(t.size),
        "nan_samples": int(np.sum(np.isnan(x))),
        "device": str(cpu),
        "realtime": rt_best | {"init_first_call_s": init_first, "step_first_call_s": step_first},
        "realtime_step_compile_s": step_first - rt_best["median_s"],
        "scan": {k: v for k, v in scan_timing.items()} | {"per_sample_s": scan_per_sample},
        "numpy": np_best | {"dtype": str(nest.dtype)},
        "ratio_numpy_over_cpgjax": ratio,
        "agreement_realtime": agree,
        "agreement_scan": agree_scan,
        "realtime_vs_scan": rt_vs_scan,
        "tracking_cpgjax": tracking_error(t, rt_phase, true),
        "tracking_numpy": tracking_error(t, np_out[0], true),
    }

    print(f"compile: realtime init first call {init_first:.3g} s, step first call {step_first:.3g} s")
    print(f"{'per sample':<34} {'median':>10} {'mean':>10} {'p90':>10} {'p99':>10} {'max':>10}")
    for label, r in (("cpgjax realtime step + readback", rt_best), (f"numpy ({nest.dtype}) update", np_best)):
        print(
            f"{label:<34} {us(r['median_s']):>10} {us(r['mean_s']):>10} {us(r['p90_s']):>10}"
            f" {us(r['p99_s']):>10} {us(r['max_s']):>10}"
        )
    print(
        f"{'cpgjax estimate() jitted scan':<34} {us(scan_per_sample):>10}  (warm {scan_timing['warm_s']:.3g} s for"
        f" {t.size} samples, first call {scan_timing['first_s']:.3g} s, compile {scan_timing['compile_s']:.3g} s)"
    )
    print(f"ratio numpy / cpgjax realtime (medians): {fmt(ratio)}")
    print(
        f"agreement with numpy: fused phase {agree['phase_max_rad']:.3g} rad (scan {agree_scan['phase_max_rad']:.3g}),"
        f" omega {agree['omega_max_rad_s']:.3g} rad/s, sensor phases {agree['sensor_phase_max_ready_rad']:.3g} rad"
        f" where ready ({agree['sensor_phase_max_all_rad']:.3g} over all), readiness mismatches"
        f" {agree['ready_mismatches']}; realtime vs scan {rt_vs_scan['phase_max_rad']:.3g} rad"
    )
    print(tracking_line(result["tracking_cpgjax"], "one stream"))
    return result


# ---------------------------------------------------------------------------------------------
# part 2: throughput, many streams


@eqx.filter_jit
def batch_estimate(est, t, samples):
    """:func:`estimate` vmapped over streams: ``t (N, T)``, ``samples (N, T, S)``."""
    return jax.vmap(estimate, in_axes=(None, 0, 0))(est, t, samples)


def throughput_part(est, args, nest: NumpyEstimator) -> dict:
    n = args.streams
    n_np = min(n, args.numpy_streams if args.numpy_streams is not None else 10_000)
    seeds = [args.seed + 1 + k for k in range(args.walks)]
    start = time.perf_counter()
    walks = [test_walk(args.walk_s, args.rate_hz, s) for s in seeds]
    t, x, true = cut_streams(walks, n, args.samples, args.seed)
    build_s = time.perf_counter() - start
    print(
        f"\n== throughput: N = {n} streams x T = {args.samples} samples ({args.samples / args.rate_hz:g} s at"
        f" {args.rate_hz:g} Hz), windows at random offsets of {args.walks} walks of {args.walk_s:g} s (seeds"
        f" {seeds[0]}..{seeds[-1]}, with dropouts; {np.mean(np.isnan(x).any(axis=(1, 2))):.0%} of the streams have"
        f" missing samples), built in {build_s:.2f} s; on {jax.devices()[0]}"
    )
    t_dev, x_dev = jnp.asarray(t, jnp.float32), jnp.asarray(x, jnp.float32)  # transfers outside the timed calls
    jax.block_until_ready((t_dev, x_dev))
    out, timing = time_calls(lambda: batch_estimate(est, t_dev, x_dev), args.repeats)
    rate = n * args.samples / timing["warm_s"]
    phase = np.asarray(out.phase)

    start = time.perf_counter()
    ref = nest.run(t[:n_np], x[:n_np])
    np_s = time.perf_counter() - start
    np_rate = n_np * args.samples / np_s
    agree = agreement(out.phase[:n_np], out.omega[:n_np], out.phases[:n_np], out.ready[:n_np], ref)
    result = {
        "streams": n,
        "samples_per_stream": args.samples,
        "walk_seeds": seeds,
        "streams_with_missing": int(np.sum(np.isnan(x).any(axis=(1, 2)))),
        "build_s": build_s,
        "cpgjax": timing | {"samples_per_s": rate, "per_sample_s": 1 / rate},
        "numpy": {
            "streams": n_np,
            "dtype": str(nest.dtype),
            "total_s": np_s,
            "samples_per_s": np_rate,
            "per_sample_s": 1 / np_rate,
        },
        "ratio_cpgjax_over_numpy": rate / np_rate,
        "agreement": agree,
        "tracking_cpgjax": tracking_error(t, phase, true),
    }
    print(f"{'':<26} {'streams':>8} {'first s':>9} {'warm s':>9} {'compile s':>9} {'samples/s':>10} {'per sample':>11}")
    print(
        f"{'cpgjax vmap(estimate)':<26} {n:>8} {timing['first_s']:>9.3g} {timing['warm_s']:>9.3g}"
        f" {timing['compile_s']:>9.3g} {fmt(rate):>10} {us(1 / rate):>11}"
    )
    print(
        f"{f'numpy ({nest.dtype}) over streams':<26} {n_np:>8} {'':>9} {np_s:>9.3g} {'':>9} {fmt(np_rate):>10}"
        f" {us(1 / np_rate):>11}"
    )
    print(f"ratio cpgjax / numpy samples/s: {fmt(rate / np_rate)}")
    print(
        f"agreement with numpy on {n_np} streams: fused phase {agree['phase_max_rad']:.3g} rad, omega"
        f" {agree['omega_max_rad_s']:.3g} rad/s, sensor phases {agree['sensor_phase_max_ready_rad']:.3g} rad where"
        f" ready ({agree['sensor_phase_max_all_rad']:.3g} over all), readiness mismatches {agree['ready_mismatches']}"
    )
    print(tracking_line(result["tracking_cpgjax"], f"all {n} streams"))
    return result


# ---------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    inline_cpu_dispatch()  # CPU computations inline, as in a control loop (before any computation)
    args = parse_args(argv)
    env = environment(numpy_dtype=args.numpy_dtype, jax_enable_x64=bool(jax.config.jax_enable_x64))
    print(environment_line(env))
    platform = env["platform"]

    start = time.perf_counter()
    train = synthetic_walk(args.train_s, rate_hz=args.rate_hz, sensors=SENSORS, seed=args.seed)
    est, training = train_estimator(train.t, train.array(SENSORS), SENSORS, events=train.events)
    train_s = time.perf_counter() - start
    nest = NumpyEstimator(est, args.numpy_dtype)
    print(
        f"trained on synthetic_walk({args.train_s:g} s, {args.rate_hz:g} Hz, seed {args.seed}) in {train_s:.1f} s:"
        f" {training.strides} strides, converged {np.asarray(training.fit.converged).tolist()},"
        f" sigma {np.round(np.asarray(est.fusion.sigma, float), 3).tolist()} rad,"
        f" gain {np.round(np.asarray(est.gain, float), 3).tolist()} rad/s,"
        f" estimator dtype {est.gain.dtype}"
    )

    figures = {
        "environment": env,
        "settings": {k: v for k, v in vars(args).items() if k != "json"},
        "training": {
            "train_s": train_s,
            "strides": training.strides,
            "converged": np.asarray(training.fit.converged).tolist(),
            "sigma_rad": np.asarray(est.fusion.sigma).tolist(),
            "period_s": training.period_s,
            "estimator_dtype": str(est.gain.dtype),
        },
    }
    if args.part in ("latency", "both"):
        figures["latency"] = latency_part(est, args, nest)
    if args.part in ("throughput", "both"):
        figures["throughput"] = throughput_part(est, args, nest)

    print()
    targets = []
    if "latency" in figures:
        lat = figures["latency"]["realtime"]["median_s"]
        targets.append(
            {
                "target": f"latency < {LATENCY_TARGET_S * 1e6:g} us per sample, one stream of {len(SENSORS)} sensors"
                " on CPU",
                "verdict": "MET" if lat < LATENCY_TARGET_S else "MISSED",
                "value": f"median {us(lat)}",
            }
        )
    if "throughput" in figures:
        thr = figures["throughput"]
        if platform != "gpu":
            verdict, detail = (
                "NOT CHECKED",
                f"GPU target, platform is {platform} ({fmt(thr['cpgjax']['samples_per_s'])})",
            )
        elif thr["streams"] < THROUGHPUT_TARGET_N:
            verdict, detail = "NOT CHECKED", f"N = {thr['streams']} < {THROUGHPUT_TARGET_N}"
        else:
            ok = thr["cpgjax"]["samples_per_s"] >= THROUGHPUT_TARGET
            verdict, detail = (
                ("MET" if ok else "MISSED"),
                f"{fmt(thr['cpgjax']['samples_per_s'])} at N = {thr['streams']}",
            )
        targets.append(
            {
                "target": f"throughput >= {THROUGHPUT_TARGET:g} samples/s at N >= {THROUGHPUT_TARGET_N} streams on GPU",
                "verdict": verdict,
                "value": detail,
            }
        )
    compared = [figures["latency"][k] for k in ("agreement_realtime", "agreement_scan") if "latency" in figures]
    compared += [figures["throughput"]["agreement"]] if "throughput" in figures else []
    worst = max(c["phase_max_rad"] for c in compared)
    targets.append(
        {
            "target": f"fused phase within {args.tolerance:g} rad of the numpy ({args.numpy_dtype}) baseline",
            "verdict": "PASS" if worst < args.tolerance else "FAIL",
            "value": f"max {worst:.3g} rad",
        }
    )
    report(env, targets)
    figures["targets"] = targets
    if args.json:
        write_json(args.json, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
