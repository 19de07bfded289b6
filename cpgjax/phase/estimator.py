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
phase noise (Sigma_2) against that reference (:func:`~cpgjax.phase.fusion.reference_statistics`;
the paper's regression along cycles, :func:`~cpgjax.phase.fusion.phase_statistics`, needs phases
that never step back by half a cycle, which the noisy phases of real gyroscopes do), from which
the fusion is built.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Sequence
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array

from ..errors import CpgjaxError
from ..gait.streams import detect_heel_strikes, reference_phase
from .baselines import OnsetDetector, OnsetState, onset_detector, onset_init, onset_update
from .fusion import (
    HopfFusion,
    KalmanFusion,
    PhaseStatistics,
    hopf_from_statistics,
    hopf_init,
    hopf_update,
    kalman_correct,
    kalman_from_statistics,
    kalman_init,
    kalman_update,
    reference_statistics,
)
from .metrics import align_offset, wrap
from .observer import observer_init, observer_state, observer_step
from .sensor import SENSOR_FIT, SensorFit, SensorModel, cycle_templates, fit_sensors

__all__ = [
    "Estimate",
    "EstimatorState",
    "PhaseEstimator",
    "PhaseTrainingError",
    "Realtime",
    "SensorDroppedWarning",
    "Training",
    "cycle_starts",
    "estimate",
    "inline_cpu_dispatch",
    "realtime",
    "train_estimator",
]

FUSIONS = ("kalman", "hopf")
#: a normalised sample beyond this many model units (the fitted cycles span about +-2) is taken
#: as missing: a spike or a saturated channel carries no phase, and it would overflow the
#: observer's cubic in float32
SAMPLE_CLIP = 8.0


class PhaseTrainingError(CpgjaxError):
    """Training found no usable sensor; the message says why each one failed."""


class SensorDroppedWarning(UserWarning):
    """A sensor failed a check of the training stage and was left out of the estimator."""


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
    strike: OnsetState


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
    against the reference. ``H = 0`` is the paper's read-out.

    Gait events (``E`` of them, none by default): ``strike`` a bank of
    :class:`~cpgjax.phase.baselines.OnsetDetector` (leading axis ``E``), each reading sensor
    ``strike_channel[e]`` times ``strike_sign[e]`` (+1: a load's onset, a foot contact; -1: its
    offset, a foot-off). Each detection is a phase measurement of the Kalman fusion,
    ``strike_offset[e]`` (rad) at the detected instant with SD ``strike_sigma[e]``."""

    sensors: SensorModel
    gain: Array
    warmup_s: Array
    max_gap_s: Array
    fusion: KalmanFusion | HopfFusion
    calibration: Array
    names: tuple[str, ...] = eqx.field(static=True)
    strike: OnsetDetector | None = None
    strike_offset: Array | float = 0.0
    strike_sigma: Array | float = 1.0
    strike_channel: tuple[int, ...] = eqx.field(static=True, default=())
    strike_sign: tuple[float, ...] = eqx.field(static=True, default=())

    def _sensor_phases(self, z, y):
        x_hat = observer_state(z, y, self.sensors.oscillator, self.gain)
        iso = jax.vmap(lambda m, s: m(s))(self.sensors.isochron, x_hat)
        phase = jnp.mod(iso - self.sensors.phase_offset, 2 * jnp.pi)
        return jnp.mod(phase + _calibration_terms(phase, self.calibration), 2 * jnp.pi), x_hat

    def _sample(self, sample):
        sample = jnp.asarray(sample, self.gain.dtype)
        if sample.shape != self.gain.shape:
            raise ValueError(f"PhaseEstimator: a sample has shape {sample.shape}; expected ({len(self.names)},)")
        y = self.sensors.normalise(jnp.where(jnp.isfinite(sample), sample, self.sensors.offset))
        valid = jnp.isfinite(sample) & (jnp.abs(y) <= SAMPLE_CLIP)
        return jnp.where(valid, y, 0.0), valid

    def with_events(self, keep) -> PhaseEstimator:
        """This estimator with only the gait events ``keep`` (indices into its events, in the order
        of ``Training.strike``); ``()``: none."""
        keep = tuple(int(k) for k in keep)
        if any(not 0 <= k < len(self.strike_channel) for k in keep):
            raise ValueError(f"with_events: {keep} are not all indices of the {len(self.strike_channel)} gait events")
        if not keep:
            return dataclasses.replace(self, strike=None, strike_channel=(), strike_sign=())
        index = np.asarray(keep)
        return dataclasses.replace(
            self,
            strike=jax.tree.map(lambda a: a[index], self.strike),
            strike_offset=self.strike_offset[index],
            strike_sigma=self.strike_sigma[index],
            strike_channel=tuple(self.strike_channel[k] for k in keep),
            strike_sign=tuple(self.strike_sign[k] for k in keep),
        )

    def event_signals(self, samples):
        """The gait-event detectors' inputs ``(..., E)`` of samples ``(..., S)``: each event's
        channel times its sign (+1: a load onset, -1: a load offset)."""
        samples = jnp.asarray(samples, self.gain.dtype)
        return jnp.stack(
            [sign * samples[..., k] for k, sign in zip(self.strike_channel, self.strike_sign, strict=True)], -1
        )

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
        if self.strike is None:  # a placeholder state of a detector that never fires
            dtype = self.gain.dtype
            idle = OnsetDetector(*(jnp.asarray(v, dtype) for v in (jnp.inf, -jnp.inf, 1.0)))
            strike = onset_init(idle, t0, jnp.nan)
        else:
            strike = jax.vmap(onset_init, in_axes=(0, None, 0))(self.strike, t0, self.event_signals(sample))
        return EstimatorState(
            t=t0,
            z=z,
            y=jnp.where(valid, y, 0.0),
            t_valid=t_valid,
            since=jnp.zeros_like(y),
            fusion=fusion,
            strike=strike,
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
        broken = ~jnp.isfinite(z)  # never expected with clipped samples; restart rather than carry NaN
        restart = restart | broken
        z = jnp.where(broken, observer_init(y_new, osc, self.gain), z)
        since = jnp.where(restart, 0.0, jnp.where(valid, state.since + jnp.minimum(gap, self.max_gap_s), state.since))
        y = jnp.where(valid, y_new, state.y)
        phases, x_hat = self._sensor_phases(z, y)
        ready = valid & (since >= self.warmup_s)
        dt = t - state.t
        if self.strike is None:
            strike, fired, when = state.strike, jnp.zeros(0, bool), jnp.zeros(0, dt.dtype)
        else:
            detect = jax.vmap(onset_update, in_axes=(0, 0, None, 0))
            strike, fired, when = detect(self.strike, state.strike, t, self.event_signals(sample))
        if isinstance(self.fusion, KalmanFusion):
            fusion, phase = kalman_update(self.fusion, state.fusion, dt, phases, ready)
            # a gait event is a phase measurement: its learnt phase at the (interpolated) instant
            # it was detected, carried to now at the filter's rate; one scalar update per event
            # (a selection of the fired one, with a cumsum or where-chains, ran 3-4x slower on
            # the CPU for 3-5 events)
            offset = jnp.asarray(self.strike_offset, dt.dtype)
            variances = jnp.asarray(self.strike_sigma, dt.dtype) ** 2
            for e in range(fired.shape[0]):
                event_phase = offset[e] + fusion.x[1] * (t - when[e])
                fusion, phase = kalman_correct(fusion, event_phase, variances[e], fired[e])
            omega = fusion.x[1]
        else:
            fusion, phase = hopf_update(self.fusion, state.fusion, dt, phases, ready)
            omega = jnp.asarray(self.fusion.omega, phase.dtype)
        new = EstimatorState(
            t=t, z=z, y=y, t_valid=jnp.where(valid, t, state.t_valid), since=since, fusion=fusion, strike=strike
        )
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
    CPU from 30 to 12 microseconds; ``benchmarks/bench_phase.py`` has today's figure)."""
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


def inline_cpu_dispatch() -> bool:
    """Run this process's CPU computations inline, on the calling thread (JAX's
    ``jax_cpu_enable_async_dispatch`` off), as a control loop that sends one sample per call and
    reads the phase back wants: with asynchronous dispatch each call hands its computation to a
    worker thread, and on a 2-core CPU the four gait events' update took 34-38 us per sample
    against 11-12 us inline (``benchmarks/bench_phase_real.py``). The CPU client reads the setting
    when it is created, so call it before the first JAX computation; returns whether it took
    effect (False once the CPU backend runs, as in a test session)."""
    from jax._src import xla_bridge  # JAX has no public test for a backend that already runs

    if xla_bridge.backends_are_initialized():
        return not jax.config.read("jax_cpu_enable_async_dispatch")
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    return True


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
    """What :func:`train_estimator` learnt: the sensor fits (of the sensors kept), the reference
    events, the training phases ``(T, S)`` (aligned to the events; NaN where a sensor was not
    ready), the :class:`~cpgjax.phase.fusion.PhaseStatistics` of their errors against the reference
    (Sigma_2), the median stride period (s), the strides averaged into the templates, and
    ``status``: for every sensor given, ``"ok"`` or ``"dropped: <reason>"`` (the kept ones are the
    estimator's ``names``); ``strike``: for each gait event (a strike sensor's edge) its learnt
    offset and sigma (rad) and its online detections on the training part, or None."""

    fit: SensorFit
    events: np.ndarray
    phases: np.ndarray
    statistics: PhaseStatistics
    period_s: float
    strides: int
    status: dict = dataclasses.field(default_factory=dict)
    strike: dict | None = None


MIN_FINITE_FRACTION = 0.5  # a sensor missing more than half of its training samples is dropped


def _drop(status: dict, name: str, reason: str) -> None:
    status[name] = f"dropped: {reason}"
    warnings.warn(f"phase training: sensor {name!r} dropped: {reason}", SensorDroppedWarning, stacklevel=3)


def _no_sensor_left(status: dict) -> PhaseTrainingError:
    why = "; ".join(f"{name}: {reason.removeprefix('dropped: ')}" for name, reason in status.items())
    return PhaseTrainingError(f"phase training: no usable sensor ({why})")


def _subset(tree, keep):
    """The sensors ``keep`` (indices) of a bank (every array with a leading sensor axis)."""
    index = np.asarray(keep, int)
    return jax.tree.map(lambda x: x[index], tree)


def _phase_zero(t, signals, names, status) -> np.ndarray:
    """Phase-zero events without given ones: :func:`cycle_starts` of the first usable sensor."""
    reasons = []
    for k, name in enumerate(names):
        if status[name] != "ok":
            continue
        try:
            return cycle_starts(t, signals[:, k])
        except ValueError as err:
            reasons.append(f"{name}: {err}")
    raise PhaseTrainingError(f"phase training: no events given and none found ({'; '.join(reasons) or 'no sensor'})")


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
    strike_sensors: Sequence[str] = (),
    config=SENSOR_FIT,
) -> tuple[PhaseEstimator, Training]:
    """Train a :class:`PhaseEstimator` on a recording: times ``(T,)`` s, ``signals`` ``(T, S)``
    (NaN where missing), sensor ``names``. ``events``: heel strikes of the reference leg (phase
    0); without them phase zero is where the first usable sensor rises through the middle of its
    range (:func:`cycle_starts`). ``fusion``: ``"kalman"`` or ``"hopf"``; ``gain_per_omega``: each
    observer's gain ``lambda`` in units of its model's ``omega0``; ``q``: the Kalman filter's
    process noise (Sigma_1, rad^2/s^3; default of :func:`kalman_from_statistics`);
    ``calibration_harmonics``: harmonics of each sensor's phase correction (0: the paper's plain
    isochron phase; see :class:`PhaseEstimator`), fitted by least squares to the reference
    phase over the training samples. ``strike_sensors``: sensors (of ``names``) that are a
    foot's load, whose onsets are its contacts (heel strikes) and offsets its foot-offs: each
    edge is detected online (:class:`~cpgjax.phase.baselines.OnsetDetector`, :data:`EDGES`) and
    every detection is a phase measurement for the Kalman fusion, its phase at the event and its
    SD learnt from the training part (the Hopf fusion ignores them).

    Every sensor is checked and one that fails is dropped with a :class:`SensorDroppedWarning`
    naming it and the reason (``Training.status``): more than half its samples missing, a
    constant signal, fewer than 2 usable strides, a model fit that diverged or has no stable
    finite cycle (:attr:`SensorFit.failure`), an isochron map that failed, or no phase
    statistics. With none left it raises :class:`PhaseTrainingError` saying why each failed."""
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
    if isinstance(strike_sensors, str):
        raise ValueError(f"train_estimator: strike_sensors must be a sequence of sensor names, got {strike_sensors!r}")
    strike_sensors = tuple(strike_sensors)
    unknown = [name for name in strike_sensors if name not in names]
    if unknown:
        raise ValueError(f"train_estimator: strike_sensors {unknown} are not among the sensors {names}")
    if t.size < 16 or not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise PhaseTrainingError(f"phase training: need >= 16 strictly increasing finite sample times, got {t.size}")
    status = {}
    for k, name in enumerate(names):
        x = signals[:, k]
        finite = np.isfinite(x)
        if finite.mean() < MIN_FINITE_FRACTION:
            _drop(status, name, f"{100 * (1 - finite.mean()):.0f} % of its training samples are missing")
        elif np.ptp(x[finite]) <= 1e-9 * (1 + np.abs(x[finite]).max()):
            _drop(status, name, f"constant signal ({x[finite][0]:g})")
        elif np.subtract(*np.percentile(x[finite], [95, 5])) <= 1e-9 * (1 + np.abs(x[finite]).max()):
            _drop(status, name, "a dead channel (constant over 90 % of its samples)")
        else:
            status[name] = "ok"
    if not any(v == "ok" for v in status.values()):
        raise _no_sensor_left(status)
    events = _phase_zero(t, signals, names, status) if events is None else np.asarray(events, float)
    events = events[np.isfinite(events)]
    templates, spreads, period, strides = {}, {}, math.nan, 0
    for k, name in enumerate(names):
        if status[name] != "ok":
            continue
        try:
            mean, sd, period, used = cycle_templates(t, signals[:, k : k + 1], events, samples=config.samples)
        except ValueError as err:
            _drop(status, name, str(err))
            continue
        if not np.ptp(mean[0]) > 1e-9 * (1 + np.abs(mean[0]).max()):
            _drop(status, name, "its mean stride is flat (no cycle to model)")
            continue
        templates[name], spreads[name] = mean[0], sd[0]
        strides = max(strides, used)
    if not templates:
        raise _no_sensor_left(status)
    kept = [k for k, name in enumerate(names) if name in templates]
    sensor_fit = fit_sensors(np.stack([templates[names[k]] for k in kept]), period, config)
    ok = []
    for j, k in enumerate(kept):
        if sensor_fit.failure and sensor_fit.failure[j] is not None:
            _drop(status, names[k], sensor_fit.failure[j])
        else:
            ok.append(j)
    if not ok:
        raise _no_sensor_left(status)
    sensor_fit, kept = _subset_fit(sensor_fit, ok), [kept[j] for j in ok]
    est, phases, stats, strike = _calibrated(
        t, signals, names, kept, events, sensor_fit, period, status, gain_per_omega, max_gap_s,
        calibration_harmonics, strike_sensors,
    )  # fmt: skip
    kept_names = est.names
    sensor_fit = _subset_fit(sensor_fit, [kept.index(names.index(n)) for n in kept_names])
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
        status=status,
        strike=strike,
    )
    return est, training


def _subset_fit(fit: SensorFit, keep) -> SensorFit:
    keep = list(keep)
    return SensorFit(
        model=_subset(fit.model, keep),
        templates=fit.templates[keep],
        cycles=fit.cycles[keep],
        orbit=fit.orbit[keep],
        start_rms=fit.start_rms[keep],
        multiplier=fit.multiplier[keep],
        converged=fit.converged[keep],
        failure=tuple(fit.failure[j] for j in keep) if fit.failure else (),
    )


def _calibrated(
    t, signals, names, kept, events, sensor_fit, period, status, gain_per_omega, max_gap_s, harmonics, strike_sensors
):
    """The observers run over the training data, each sensor's phase aligned and calibrated to
    the reference, its statistics; sensors without any dropped. Returns the estimator (kept
    sensors only), the training phases, the statistics and the heel-strike sensor's learnt terms."""
    while True:
        sub = [names[k] for k in kept]
        x = signals[:, kept]
        model = sensor_fit.model
        gain = gain_per_omega * model.oscillator.omega0
        est = PhaseEstimator(
            sensors=model,
            gain=gain,
            warmup_s=3.0 / gain,
            max_gap_s=jnp.asarray(max_gap_s, gain.dtype),
            fusion=KalmanFusion(sigma=jnp.ones(len(sub)), q=1.0, omega0=2 * np.pi / period),
            calibration=jnp.zeros((len(sub), 2, harmonics), gain.dtype),  # shaped as the final one
            names=tuple(sub),
        )
        out = estimate(est, t, x)
        reference = reference_phase(t, events)
        raw = np.asarray(out.phases, float)
        use = np.asarray(out.ready) & np.isfinite(reference)[:, None] & np.isfinite(raw)
        shift = np.zeros(len(sub))
        calibration = np.zeros((len(sub), 2, harmonics))
        failed = {}
        for k in range(len(sub)):
            phi, ref = raw[use[:, k], k], reference[use[:, k]]
            if phi.size < 4 * (2 * harmonics + 1):
                failed[k] = f"its observer gave {phi.size} usable phases on the training part"
                continue
            shift[k] = align_offset(phi, ref)
            phi = np.mod(phi - shift[k], 2 * np.pi)
            h = np.arange(1, harmonics + 1)
            design = np.column_stack([np.ones_like(phi), np.cos(np.outer(phi, h)), np.sin(np.outer(phi, h))])
            coef = np.linalg.lstsq(design, wrap(ref - phi), rcond=None)[0]
            if not np.all(np.isfinite(coef)):
                failed[k] = "its phase calibration is not finite"
                continue
            shift[k] -= coef[0]
            calibration[k] = coef[1:].reshape(2, harmonics)
        if not failed:
            sensors = dataclasses.replace(model, phase_offset=jnp.mod(model.phase_offset + shift, 2 * np.pi))
            est = dataclasses.replace(est, sensors=sensors, calibration=jnp.asarray(calibration, gain.dtype))
            phases = np.where(np.asarray(out.ready), np.asarray(estimate(est, t, x).phases, float), np.nan)
            for k in range(len(sub)):
                try:
                    reference_statistics(t, phases[:, k], reference, 2 * np.pi / period)
                except ValueError as err:
                    failed[k] = str(err).replace("sensor 0", "it")
                    continue
            if not failed:
                stats = reference_statistics(t, phases, reference, 2 * np.pi / period)
                bad = ~(np.isfinite(stats.sigma) & (stats.sigma > 0))
                failed = {int(k): f"its phase noise is {stats.sigma[k]}" for k in np.flatnonzero(bad)}
            if not failed:
                break
        for k, reason in failed.items():
            _drop(status, sub[k], reason)
        keep = [j for j in range(len(sub)) if j not in failed]
        if not keep:
            raise _no_sensor_left(status)
        sensor_fit = _subset_fit(sensor_fit, keep)
        kept = [kept[j] for j in keep]
    strike = None
    channels = [sub.index(name) for name in strike_sensors if name in sub]
    if channels:
        est, strike = _with_strikes(est, t, x, events, period, channels)
    return est, phases, stats, strike


#: each strike sensor's gait events: (name, sign, threshold of :func:`onset_detector`): the load's
#: onset (a foot contact: rising through 10 % of its range) and its offset (a foot-off: falling
#: through 10 % of it, an onset of the negated signal at 90 % of its range)
EDGES = (("onset", 1.0, 0.1), ("offset", -1.0, 0.9))


def _with_strikes(est: PhaseEstimator, t, x, events, period, channels):
    """The gait-event sensors: for each channel in ``channels``, an online detector of its load's
    onsets and one of its offsets (:data:`EDGES`), their levels learnt on the training signal; each
    event's ``strike_offset`` is the circular mean of the reference phase at its online detections
    on the training part, ``strike_sigma`` their SD (at least one sample's share of the stride;
    pi, a weak measurement, with fewer than 3 detections)."""
    dtype = est.gain.dtype
    kinds = [(channel, edge, sign, threshold) for channel in channels for edge, sign, threshold in EDGES]
    detectors = [
        onset_detector(sign * x[:, channel], threshold=threshold, min_interval_s=0.5 * period)
        for channel, _, sign, threshold in kinds
    ]
    est = dataclasses.replace(
        est,
        strike=jax.tree.map(lambda *a: jnp.asarray(np.stack(a), dtype), *detectors),
        strike_channel=tuple(k[0] for k in kinds),
        strike_sign=tuple(k[2] for k in kinds),
    )
    # every event's online detections over the training part, in one scan
    signals = est.event_signals(x)
    state = jax.vmap(onset_init, in_axes=(0, None, 0))(est.strike, t[0], jnp.full(len(kinds), jnp.nan, dtype))
    detect = jax.vmap(onset_update, in_axes=(0, 0, None, 0))

    def step(s, ty):
        s, f, w = detect(est.strike, s, *ty)
        return s, (f, w)

    _, (fired, when) = jax.lax.scan(step, state, (jnp.asarray(t, dtype), signals))
    fired, when = np.asarray(fired), np.asarray(when, float)
    floor = 2 * np.pi * float(np.median(np.diff(t))) / period
    offsets, sigmas, learnt = [], [], []
    for e, (channel, edge, _, _) in enumerate(kinds):
        detections = when[fired[:, e], e]
        ref = reference_phase(detections, events) if detections.size else np.zeros(0)
        ref = ref[np.isfinite(ref)]
        if ref.size >= 3:
            offset = float(np.angle(np.mean(np.exp(1j * ref))))
            sigma = max(float(np.sqrt(np.mean(wrap(ref - offset) ** 2))), floor)
        else:
            offset, sigma = 0.0, np.pi  # too few detections to learn from: a weak measurement
        offsets.append(offset)
        sigmas.append(sigma)
        learnt.append(
            {"sensor": est.names[channel], "edge": edge, "offset_rad": offset, "sigma_rad": sigma,
             "detections": int(ref.size)}
        )  # fmt: skip
    est = dataclasses.replace(est, strike_offset=jnp.asarray(offsets, dtype), strike_sigma=jnp.asarray(sigmas, dtype))
    return est, learnt
