"""The online multi-sensor phase estimator: observers, isochrons and fusion as an ``(init, update)`` pair.

Heliot & Espiau, Fig. 2-3: every sensor drives the observer (eq. 3) of its fitted model (eq. 2);
the observer's state is read through the model's isochrons, ``phi_k = I_k(x_hat_k)``, shifted to
the gait's phase zero; the sensors' phases are fused by the Kalman filter (eqs. 4-7) or the
forced Hopf oscillator (eqs. 8-11).

:class:`PhaseEstimator` holds every parameter (an :class:`equinox.Module`); like an optax
transformation it has ``init(t0, sample)`` and ``update(state, t, sample)`` over an explicit
state, one multi-sensor sample (``(S,)``, in the sensors' units) per update, at any times. Both
jit (``eqx.filter_jit(est.update)``) and vmap over many streams (``jax.vmap(est.update)``);
:func:`realtime` compiles them over one flat state array for the lowest per-sample latency. A
sensor whose sample is NaN is left out while missing: its observer holds, fusion goes on with
the others (with none, the fusion predicts); a sensor back after more than ``max_gap_s``
restarts its observer and rejoins the fusion after ``warmup_s`` (three observer time constants
by default: the velocity estimate's error is then ``exp(-3)`` of its start). :func:`estimate`
runs the update over a recording.

:func:`train_estimator` is the training stage of the paper: fit the sensor models to the
training strides (:func:`cpgjax.phase.sensor.fit_sensors`), run the observers over the training
data, align each sensor's phase to the reference (heel strikes), and estimate each sensor's
phase noise by linear regression along its cycles (Sigma_2), from which the fusion is built.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array

from ..gait.streams import detect_heel_strikes, reference_phase
from .fusion import (
    HopfFusion,
    KalmanFusion,
    PhaseStatistics,
    hopf_from_statistics,
    hopf_init,
    hopf_update,
    kalman_from_statistics,
    kalman_init,
    kalman_update,
    phase_statistics,
)
from .metrics import align_offset, wrap
from .observer import observer_init, observer_state, observer_step
from .sensor import SENSOR_FIT, SensorFit, SensorModel, cycle_templates, fit_sensors

__all__ = [
    "Estimate",
    "EstimatorState",
    "PhaseEstimator",
    "Realtime",
    "Training",
    "cycle_starts",
    "estimate",
    "realtime",
    "train_estimator",
]

FUSIONS = ("kalman", "hopf")


class EstimatorState(NamedTuple):
    """The estimator's state: the time of the last update (s); per sensor ``(S,)`` the observer
    variable ``z``, the last valid normalised sample ``y``, its time ``t_valid`` and the time
    since the observer (re)started ``since``; and the fusion's state."""

    t: Array
    z: Array
    y: Array
    t_valid: Array
    since: Array
    fusion: object


class Estimate(NamedTuple):
    """One update's output: the fused gait ``phase`` (rad in ``[0, 2 pi)``, 0 = heel strike),
    the cadence ``omega`` (rad/s: the Kalman filter's estimate, or the Hopf oscillator's
    frequency), per sensor the ``phases`` ``(S,)``, whether each took part (``ready``) and the
    observers' states ``(S, 2)`` in the models' coordinates."""

    phase: Array
    omega: Array
    phases: Array
    ready: Array
    state: Array


def _circular_mean(phases, weights):
    c = jnp.sum(weights * jnp.cos(phases))
    s = jnp.sum(weights * jnp.sin(phases))
    return jnp.mod(jnp.arctan2(s, c), 2 * jnp.pi)


def _calibration_terms(phase, calibration):
    """``sum_h a_h cos(h phi) + b_h sin(h phi)`` per sensor, ``calibration`` ``(S, 2, H)``."""
    h = jnp.arange(1, calibration.shape[-1] + 1, dtype=phase.dtype)
    angle = phase[:, None] * h[None, :]
    return jnp.sum(calibration[:, 0] * jnp.cos(angle) + calibration[:, 1] * jnp.sin(angle), -1)


class PhaseEstimator(eqx.Module):
    """Sensor models (a bank, leading axis ``S``), observer gains ``gain`` (``(S,)``, rad/s),
    ``warmup_s`` (``(S,)``), ``max_gap_s``, the fusion (:class:`KalmanFusion` or
    :class:`HopfFusion`), the phase ``calibration`` ``(S, 2, H)`` and the sensors' ``names``.

    A sensor's phase is ``phi = I(x_hat) - phase_offset`` (Heliot & Espiau), plus, beyond the
    paper, ``sum_h a_h cos(h phi) + b_h sin(h phi)``: the isochron phase of a model whose cycle
    is not the signal's exact waveform runs unevenly along the stride (faster in some parts,
    slower in others, the same in every stride); the training stage fits that correction
    against the reference. ``H = 0`` is the paper's read-out."""

    sensors: SensorModel
    gain: Array
    warmup_s: Array
    max_gap_s: Array
    fusion: KalmanFusion | HopfFusion
    calibration: Array
    names: tuple[str, ...] = eqx.field(static=True)

    def _sensor_phases(self, z, y):
        x_hat = observer_state(z, y, self.sensors.oscillator, self.gain)
        iso = jax.vmap(lambda m, s: m(s))(self.sensors.isochron, x_hat)
        phase = jnp.mod(iso - self.sensors.phase_offset, 2 * jnp.pi)
        return jnp.mod(phase + _calibration_terms(phase, self.calibration), 2 * jnp.pi), x_hat

    def _sample(self, sample):
        sample = jnp.asarray(sample, self.gain.dtype)
        if sample.shape != self.gain.shape:
            raise ValueError(f"PhaseEstimator: a sample has shape {sample.shape}; expected ({len(self.names)},)")
        valid = jnp.isfinite(sample)
        return self.sensors.normalise(jnp.where(valid, sample, self.sensors.offset)), valid

    def init(self, t0, sample) -> EstimatorState:
        """The state at time ``t0`` (s) from the first sample ``(S,)`` (NaN: missing)."""
        y, valid = self._sample(sample)
        t0 = jnp.asarray(t0, self.gain.dtype)
        z = jnp.where(valid, observer_init(y, self.sensors.oscillator, self.gain), 0.0)
        phases, _ = self._sensor_phases(z, y)
        start = _circular_mean(phases, valid.astype(y.dtype))
        fusion = (
            kalman_init(self.fusion, start) if isinstance(self.fusion, KalmanFusion) else hopf_init(self.fusion, start)
        )
        t_valid = jnp.where(valid, t0, -jnp.inf)
        return EstimatorState(
            t=t0, z=z, y=jnp.where(valid, y, 0.0), t_valid=t_valid, since=jnp.zeros_like(y), fusion=fusion
        )

    def update(self, state: EstimatorState, t, sample) -> tuple[EstimatorState, Estimate]:
        """Take the sample ``(S,)`` at time ``t`` (s, not before ``state.t``)."""
        y_new, valid = self._sample(sample)
        t = jnp.asarray(t, self.gain.dtype)
        gap = t - state.t_valid
        restart = valid & (gap > self.max_gap_s)
        osc = self.sensors.oscillator
        stepped = observer_step(state.z, state.y, y_new, jnp.minimum(gap, self.max_gap_s), osc, self.gain)
        z = jnp.where(restart, observer_init(y_new, osc, self.gain), jnp.where(valid, stepped, state.z))
        since = jnp.where(restart, 0.0, jnp.where(valid, state.since + jnp.minimum(gap, self.max_gap_s), state.since))
        y = jnp.where(valid, y_new, state.y)
        phases, x_hat = self._sensor_phases(z, y)
        ready = valid & (since >= self.warmup_s)
        dt = t - state.t
        if isinstance(self.fusion, KalmanFusion):
            fusion, phase = kalman_update(self.fusion, state.fusion, dt, phases, ready)
            omega = fusion.x[1]
        else:
            fusion, phase = hopf_update(self.fusion, state.fusion, dt, phases, ready)
            omega = jnp.asarray(self.fusion.omega, phase.dtype)
        new = EstimatorState(t=t, z=z, y=y, t_valid=jnp.where(valid, t, state.t_valid), since=since, fusion=fusion)
        return new, Estimate(phase=phase, omega=omega, phases=phases, ready=ready, state=x_hat)


@eqx.filter_jit
def _run(estimator: PhaseEstimator, t: Array, samples: Array) -> Estimate:
    state = estimator.init(t[0], samples[0])
    _, out = jax.lax.scan(lambda s, ts: estimator.update(s, *ts), state, (t, samples))
    return out


def estimate(estimator: PhaseEstimator, t, samples) -> Estimate:
    """Run the online estimator over a recording: times ``(T,)`` s, samples ``(T, S)``; the
    first sample also initialises it. Every field of the returned :class:`Estimate` has a
    leading time axis. Vmap it for many recordings of one length."""
    t = jnp.asarray(t, estimator.gain.dtype)
    samples = jnp.asarray(samples, estimator.gain.dtype)
    if t.ndim != 1 or samples.shape != (t.shape[0], len(estimator.names)):
        raise ValueError(
            f"estimate: t has shape {t.shape}, samples {samples.shape}; expected (T,) and (T, {len(estimator.names)})"
        )
    return _run(estimator, t, samples)


class Realtime(NamedTuple):
    """The estimator compiled for a control loop (:func:`realtime`): ``init(t0, sample)`` returns
    the state as one flat array; ``step(state, row)`` takes ``row = [t, sample_1, ..., sample_S]``
    and returns the new state and ``[phase, omega, phase_1, ..., phase_S]``."""

    init: Callable
    step: Callable


def realtime(estimator: PhaseEstimator) -> Realtime:
    """:meth:`PhaseEstimator.init` and :meth:`PhaseEstimator.update` jitted over one flat state
    array and one input row: a call's dispatch cost grows with its number of array arguments
    and results, and the state has a dozen (a flat state cut the per-sample latency on a 2-core
    CPU from 30 to 12 microseconds)."""
    n = len(estimator.names)
    dtype = estimator.gain.dtype
    _, unravel = ravel_pytree(estimator.init(0.0, jnp.zeros(n, dtype)))

    @jax.jit
    def init(t0, sample):
        return ravel_pytree(estimator.init(t0, sample))[0]

    @jax.jit
    def step(flat, row):
        state, out = estimator.update(unravel(flat), row[0], row[1:])
        return ravel_pytree(state)[0], jnp.concatenate([out.phase[None], out.omega[None], out.phases])

    return Realtime(init=init, step=step)


def cycle_starts(t, signal, smooth_s: float = 0.1) -> np.ndarray:
    """Phase zero of streams without heel-strike events: where ``signal`` (``(T,)``, NaN allowed,
    interpolated over) rises through the middle of its range after a moving average over
    ``smooth_s``, by :func:`cpgjax.gait.detect_heel_strikes` (onset half-way between its 5th and
    95th percentiles, re-arm a quarter of the way), at sub-sample precision."""
    t = np.asarray(t, float)
    x = np.asarray(signal, float)
    good = np.isfinite(x)
    if good.sum() < 16:
        raise ValueError(f"cycle_starts: fewer than 16 valid samples ({good.sum()})")
    x = np.interp(t, t[good], x[good])
    width = max(1, int(round(smooth_s / np.median(np.diff(t)))))
    times = detect_heel_strikes(t, np.convolve(x, np.ones(width) / width, mode="same"), threshold=0.5, min_stance_s=0)
    if times.size < 3:
        raise ValueError(f"cycle_starts: found {times.size} cycles; need at least 3")
    return times


@dataclasses.dataclass(frozen=True)
class Training:
    """What :func:`train_estimator` learnt: the sensor fits, the reference events, the training
    phases ``(T, S)`` (aligned to the events; NaN where a sensor was not ready), the
    :class:`~cpgjax.phase.fusion.PhaseStatistics` of their regression along cycles (Sigma_2),
    the median stride period (s) and the strides averaged into the templates."""

    fit: SensorFit
    events: np.ndarray
    phases: np.ndarray
    statistics: PhaseStatistics
    period_s: float
    strides: int


def train_estimator(
    t,
    signals,
    names,
    *,
    events=None,
    fusion: str = "kalman",
    gain_per_omega: float = 1.0,
    q: float | None = None,
    max_gap_s: float = 0.1,
    calibration_harmonics: int = 3,
    config=SENSOR_FIT,
) -> tuple[PhaseEstimator, Training]:
    """Train a :class:`PhaseEstimator` on a recording: times ``(T,)`` s, ``signals`` ``(T, S)``
    (NaN where missing), sensor ``names``. ``events``: heel strikes of the reference leg (phase
    0); without them phase zero is where the first sensor rises through the middle of its range
    (:func:`cycle_starts`). ``fusion``: ``"kalman"`` or ``"hopf"``; ``gain_per_omega``: each
    observer's gain ``lambda`` in units of its model's ``omega0``; ``q``: the Kalman filter's
    process noise (Sigma_1, rad^2/s^3; default of :func:`kalman_from_statistics`);
    ``calibration_harmonics``: harmonics of each sensor's phase correction (0: the paper's plain
    isochron phase; see :class:`PhaseEstimator`), fitted by least squares to the reference
    phase over the training samples."""
    if fusion not in FUSIONS:
        raise ValueError(f"train_estimator: fusion must be one of {FUSIONS}, got {fusion!r}")
    if not (math.isfinite(gain_per_omega) and gain_per_omega > 0):
        raise ValueError(f"train_estimator: gain_per_omega must be > 0, got {gain_per_omega}")
    if (
        isinstance(calibration_harmonics, bool)
        or not isinstance(calibration_harmonics, int)
        or calibration_harmonics < 0
    ):
        raise ValueError(
            f"train_estimator: calibration_harmonics must be an integer >= 0, got {calibration_harmonics!r}"
        )
    t = np.asarray(t, float)
    signals = np.asarray(signals, float).reshape(t.size, -1)
    names = tuple(names)
    if len(names) != signals.shape[1]:
        raise ValueError(f"train_estimator: {len(names)} names for {signals.shape[1]} signals")
    events = cycle_starts(t, signals[:, 0]) if events is None else np.asarray(events, float)
    templates, _, period, strides = cycle_templates(t, signals, events, samples=config.samples)
    sensor_fit = fit_sensors(templates, period, config)
    gain = gain_per_omega * sensor_fit.model.oscillator.omega0
    provisional = KalmanFusion(sigma=jnp.ones(len(names)), q=1.0, omega0=2 * np.pi / period)
    est = PhaseEstimator(
        sensors=sensor_fit.model,
        gain=gain,
        warmup_s=3.0 / gain,
        max_gap_s=jnp.asarray(max_gap_s, gain.dtype),
        fusion=provisional,
        calibration=jnp.zeros((len(names), 2, calibration_harmonics), gain.dtype),  # shaped as the final one
        names=names,
    )
    out = estimate(est, t, signals)
    reference = reference_phase(t, events)
    raw = np.asarray(out.phases, float)
    use = np.asarray(out.ready) & np.isfinite(reference)[:, None] & np.isfinite(raw)
    shift = np.zeros(len(names))
    calibration = np.zeros((len(names), 2, calibration_harmonics))
    for k in range(len(names)):
        phi, ref = raw[use[:, k], k], reference[use[:, k]]
        shift[k] = align_offset(phi, ref)
        phi = np.mod(phi - shift[k], 2 * np.pi)
        h = np.arange(1, calibration_harmonics + 1)
        design = np.column_stack([np.ones_like(phi), np.cos(np.outer(phi, h)), np.sin(np.outer(phi, h))])
        coef = np.linalg.lstsq(design, wrap(ref - phi), rcond=None)[0]
        shift[k] -= coef[0]
        calibration[k] = coef[1:].reshape(2, calibration_harmonics)
    sensors = dataclasses.replace(
        sensor_fit.model, phase_offset=jnp.mod(sensor_fit.model.phase_offset + shift, 2 * np.pi)
    )
    est = dataclasses.replace(est, sensors=sensors, calibration=jnp.asarray(calibration, gain.dtype))
    phases = np.where(np.asarray(out.ready), np.asarray(estimate(est, t, signals).phases, float), np.nan)
    stats = phase_statistics(t, phases)
    if fusion == "hopf":
        fused = hopf_from_statistics(stats)
    else:
        fused = kalman_from_statistics(stats) if q is None else kalman_from_statistics(stats, q=q)
    est = dataclasses.replace(est, fusion=fused)
    training = Training(
        fit=sensor_fit,
        events=events,
        phases=phases,
        statistics=stats,
        period_s=period,
        strides=strides,
    )
    return est, training
