"""Baselines for phase estimation, the estimators labs use: online and causal, the heel-strike
timer, an EKF on (phase, phase rate) with learned measurement models and an adaptive-frequency
Hopf oscillator; offline (non-causal), the Hilbert transform.

- :class:`HeelStrikeTimer` (:func:`heel_strike_timer`, :func:`timer_init`, :func:`timer_update`,
  :func:`timer_phases`): time since the last heel strike over the mean of the last ``k`` stride
  durations, heel strikes from a causal :class:`OnsetDetector`; :func:`gait_event_timer`, the
  same restarted at every gait event (both feet's contacts and foot-offs) at its learnt phase.
- :class:`PhaseEKF` (:func:`phase_ekf`, :func:`ekf_init`, :func:`ekf_update`, :func:`ekf_phases`):
  an extended Kalman filter on ``(phi, omega)``, each sensor read through its mean training stride.

- :class:`AdaptiveHopf`, :func:`adaptive_hopf_init`, :func:`adaptive_hopf_update`: the adaptive
  frequency oscillator of Righetti, Buchli & Ijspeert (2006, Physica D 216:269-281), driven
  directly by one normalised sensor signal, as Heliot & Espiau's remark on injecting sensor
  signals into a Hopf oscillator suggests; one sample per update, jittable and vmappable.
- :func:`hilbert_phase`: the phase of the analytic signal, the offline reference the paper's
  introduction sets aside for online use.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike

from ..oscillators import HopfParams, hopf
from ..simulate import rk4_step
from .fusion import _GAIT_OMEGA, _param, _wrap_2pi

__all__ = [
    "AdaptiveHopf",
    "EKFState",
    "HeelStrikeTimer",
    "OnsetDetector",
    "OnsetState",
    "PhaseEKF",
    "TimerState",
    "adaptive_hopf_init",
    "adaptive_hopf_phases",
    "adaptive_hopf_update",
    "ekf_init",
    "ekf_phases",
    "ekf_update",
    "gait_event_timer",
    "heel_strike_timer",
    "hilbert_phase",
    "onset_detector",
    "onset_init",
    "onset_update",
    "phase_ekf",
    "timer_init",
    "timer_phases",
    "timer_update",
]


class AdaptiveHopf(eqx.Module):
    """Adaptive-frequency Hopf oscillator, Righetti, Buchli & Ijspeert (2006):

    ``x' = gamma (mu - r^2) x - omega y + eps F(t)``, ``y' = gamma (mu - r^2) y + omega x``,
    ``omega' = -eps F(t) y / r``,

    driven by a sensor signal ``F`` normalised to zero mean and unit standard deviation (from
    training). Driven by a periodic ``F`` the oscillator's ``omega`` converges to a frequency
    component of ``F`` (their "dynamic Hebbian learning"), and its phase ``atan2(y, x)`` locks to it.

    Defaults, for gait: ``omega0 = 2 pi / 1.1`` rad/s (a 1.1 s stride); ``mu = 1`` (radius 1, the
    scale of a unit-std signal); ``gamma = 10``: the radius relaxes at ``2 gamma mu = 20`` /s, fast
    against the stride; ``eps = 1``: a cadence 30 % off ``omega0`` is learnt to within 2 % in about
    10 s of a unit-std sinusoidal drive (20 s at amplitude 1), ``omega`` then rippling by about 2 %
    at twice the drive's frequency (a larger ``eps`` learns faster and ripples more).

    Each sample interval is integrated with ``substeps`` RK4 steps, the signal held at the
    sample's value (so the drive leads by half a sample, ``omega dt / 2`` of phase); stability and
    accuracy need ``dt / substeps`` well below ``2.78 / (2 gamma mu)`` and ``1 / omega``.
    """

    gamma: Array
    mu: Array
    eps: Array
    omega0: Array
    substeps: int = eqx.field(static=True)

    def __init__(self, *, gamma=10.0, mu=1.0, eps=1.0, omega0=_GAIT_OMEGA, substeps: int = 2):
        self.gamma = _param("AdaptiveHopf", "gamma", gamma)
        self.mu = _param("AdaptiveHopf", "mu", mu)
        self.eps = _param("AdaptiveHopf", "eps", eps)
        self.omega0 = _param("AdaptiveHopf", "omega0", omega0)
        if not isinstance(substeps, int | np.integer) or substeps < 1:
            raise ValueError(f"AdaptiveHopf: substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = int(substeps)


def adaptive_hopf_init(params: AdaptiveHopf, phase0: ArrayLike = 0.0) -> Array:
    """The state ``(x, y, omega)`` on the cycle (radius ``sqrt(mu)``) at phase ``phase0`` (rad),
    with ``omega = omega0``."""
    phase0 = jnp.asarray(phase0, jnp.result_type(phase0, float))
    radius = jnp.sqrt(jnp.asarray(params.mu, phase0.dtype))
    return jnp.stack([radius * jnp.cos(phase0), radius * jnp.sin(phase0), jnp.asarray(params.omega0, phase0.dtype)])


def _adaptive_field(t, state, args):
    gamma, mu, eps, drive = args
    xy, omega = state[:2], state[2]
    r2 = jnp.sum(xy**2)
    r = jnp.sqrt(jnp.where(r2 > 0, r2, 1))  # y / r is 0 at the origin, not NaN
    dxy = hopf(t, xy, HopfParams(gamma, mu, omega), jnp.stack([eps * drive, jnp.zeros_like(drive)]))
    return jnp.concatenate([dxy, (-eps * drive * xy[1] / r)[None]])


def adaptive_hopf_update(params: AdaptiveHopf, state: Array, dt: ArrayLike, signal: ArrayLike) -> tuple[Array, Array]:
    """One sample: integrate the oscillator over ``dt`` seconds driven by the (normalised) sample
    ``signal`` (``F = 0`` where it is NaN); return ``(state, phi)`` with ``phi = atan2(y, x)`` in
    ``[0, 2 pi)``."""
    dtype = state.dtype
    signal = jnp.asarray(signal, dtype)
    drive = jnp.where(jnp.isfinite(signal), signal, 0)
    args = tuple(jnp.asarray(p, dtype) for p in (params.gamma, params.mu, params.eps)) + (drive,)
    h = jnp.asarray(dt, dtype) / params.substeps
    state = lax.fori_loop(0, params.substeps, lambda _, y: rk4_step(_adaptive_field, 0.0, y, h, args), state)
    return state, _wrap_2pi(jnp.arctan2(state[1], state[0]))


@eqx.filter_jit
def adaptive_hopf_phases(params: AdaptiveHopf, t: ArrayLike, signals: ArrayLike) -> Array:
    """The oscillator run over a recording, one per column of ``signals`` (``(T, S)``, normalised,
    NaN where missing) at times ``t`` (``(T,)`` s), each started on its cycle at phase 0: the
    phases ``(T, S)`` (rad, ``[0, 2 pi)``) of :func:`adaptive_hopf_update` sample by sample."""
    t = jnp.asarray(t)
    dt = jnp.diff(t, prepend=t[:1])

    def lane(signal):
        def step(state, inputs):
            return adaptive_hopf_update(params, state, *inputs)

        return lax.scan(step, adaptive_hopf_init(params), (dt, signal))[1]

    return jax.vmap(lane, in_axes=1, out_axes=1)(jnp.asarray(signals))


def hilbert_phase(signal: ArrayLike) -> np.ndarray:
    """Phase (rad, ``[0, 2 pi)``) of the analytic signal of ``signal`` ``(N,)`` with its mean
    removed: ``x + i H[x]`` by FFT, the spectrum's negative frequencies zeroed and its positive
    ones doubled (as ``scipy.signal.hilbert``). NaN samples are linearly interpolated first (held
    at the ends). Offline only: every output depends on the whole record, and the ends suffer from
    the FFT's periodic wrap-around."""
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"hilbert_phase: signal must be 1-D with at least 2 samples, got shape {x.shape}")
    finite = np.isfinite(x)
    if not finite.any():
        raise ValueError("hilbert_phase: signal is all NaN")
    index = np.arange(x.size)
    x = np.interp(index, index[finite], x[finite])
    n = x.size
    gain = np.zeros(n)
    gain[0] = 1
    gain[1 : (n + 1) // 2] = 2
    if n % 2 == 0:
        gain[n // 2] = 1
    analytic = np.fft.ifft(np.fft.fft(x - x.mean()) * gain)
    phase = np.mod(np.angle(analytic), 2 * np.pi)
    return np.where(phase >= 2 * np.pi, 0.0, phase)


# ---------------------------------------------------------------------------------------------------
# Online heel-strike detection and the heel-strike timer


class OnsetDetector(eqx.Module):
    """A causal onset detector: an event where the signal rises through ``onset`` after it was
    below ``rearm`` (< ``onset``) since the previous event, and at least ``min_interval_s`` after
    it; the event's time is interpolated linearly between the two samples around the crossing.
    It is :func:`cpgjax.gait.detect_heel_strikes` without its look-ahead (the minimum stance),
    which an online detector cannot have. Learn the levels from training data with
    :func:`onset_detector`."""

    onset: Array
    rearm: Array
    min_interval_s: Array


class OnsetState(NamedTuple):
    """:class:`OnsetDetector`'s state: the previous sample ``y`` and its time ``t``, whether the
    detector is ``armed`` and the time of the last event ``last`` (``-inf`` before the first)."""

    t: Array
    y: Array
    armed: Array
    last: Array


def onset_detector(signal, *, threshold: float = 0.1, min_interval_s: float = 0.5) -> OnsetDetector:
    """The levels of :func:`cpgjax.gait.detect_heel_strikes` learnt from a training ``signal``
    (``(T,)``, NaN allowed): with ``lo``, ``hi`` its 5th and 95th percentiles, onset at
    ``lo + threshold (hi - lo)``, re-arm at half of that. ValueError if the signal does not vary."""
    x = np.asarray(signal, float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        raise ValueError(f"onset_detector: the signal has {x.size} finite samples, need at least 2")
    lo, hi = np.percentile(x, [5, 95])
    if not hi > lo:
        raise ValueError(f"onset_detector: the signal does not vary (5th and 95th percentiles both {lo:g})")
    if not 0 < threshold < 1 or not min_interval_s >= 0:
        raise ValueError(
            f"onset_detector: threshold must lie in (0, 1), min_interval_s >= 0; got {threshold}, {min_interval_s}"
        )
    return OnsetDetector(
        onset=jnp.asarray(lo + threshold * (hi - lo)),
        rearm=jnp.asarray(lo + 0.5 * threshold * (hi - lo)),
        min_interval_s=jnp.asarray(float(min_interval_s)),
    )


def onset_init(detector: OnsetDetector, t0, y0) -> OnsetState:
    """The state before the sample ``y0`` at ``t0`` (s) has been seen (NaN: missing)."""
    dtype = jnp.result_type(t0, float)
    t0, y0 = jnp.asarray(t0, dtype), jnp.asarray(y0, dtype)
    return OnsetState(t=t0, y=y0, armed=jnp.isfinite(y0) & (y0 < detector.rearm), last=jnp.asarray(-jnp.inf, dtype))


def onset_update(detector: OnsetDetector, state: OnsetState, t, y) -> tuple[OnsetState, Array, Array]:
    """One sample ``y`` at ``t``: ``(state, fired, when)``, ``fired`` True where an event was
    detected between the previous sample and this one, ``when`` its interpolated time (s). A
    missing sample (NaN) neither fires nor re-arms."""
    dtype = state.y.dtype
    t, y = jnp.asarray(t, dtype), jnp.asarray(y, dtype)
    valid = jnp.isfinite(y)
    onset = jnp.asarray(detector.onset, dtype)
    crossing = valid & jnp.isfinite(state.y) & (state.y < onset) & (y >= onset)
    step = jnp.where(crossing, y - state.y, 1)
    when = state.t + (onset - state.y) / step * (t - state.t)
    fired = crossing & state.armed & (when - state.last >= detector.min_interval_s)
    armed = jnp.where(fired, False, state.armed | (valid & (y < detector.rearm)))
    new = OnsetState(
        t=jnp.where(valid, t, state.t),
        y=jnp.where(valid, y, state.y),
        armed=armed,
        last=jnp.where(fired, when, state.last),
    )
    return new, fired, jnp.where(fired, when, state.last)


class HeelStrikeTimer(eqx.Module):
    """The heel-strike timer most exoskeletons ship: the phase is the time since the last detected
    heel strike over the mean of the last ``k`` stride durations, ``2 pi (t - t_last) / T_mean``,
    held at ``2 pi * 0.999`` once a stride runs over (a missed heel strike); a stride enters the
    mean only if it lies within ``[0.5, 2]`` of the current mean (a missed or doubled strike would
    halve or double it). ``period_s`` seeds the mean (the training strides'), so it runs from the
    first detected heel strike on; before it the phase is NaN. Heel strikes come from an
    :class:`OnsetDetector` on one signal (a foot's force, a gyroscope channel).

    With more gait events (:func:`gait_event_timer`: both feet's contacts and foot-offs), the
    timer restarts at every one: ``phase_e + 2 pi (t - t_e) / T_mean`` from the latest event
    ``e``, ``phase_e`` its phase learnt on training data, held once a stride has passed since it;
    the strides are still timed by the first event (the reference foot's heel strikes). (Holding
    at the next event's phase instead does worse on real walks: an event lost with its foot's
    sensor then stops the phase for most of a stride.) ``detector`` is a bank with leading axis ``E``
    (one per event), ``phase`` ``(E,)`` rad."""

    detector: OnsetDetector
    phase: Array
    period_s: Array
    k: int = eqx.field(static=True)


class TimerState(NamedTuple):
    onset: OnsetState  # per event, leading axis E
    durations: Array  # (k,) the last k accepted stride durations (s), oldest first


def timer_init(timer: HeelStrikeTimer, t0, y0) -> TimerState:
    """The state before the samples ``y0`` ``(E,)`` of the events' signals at ``t0`` (s)."""
    onset = jax.vmap(onset_init, in_axes=(0, None, 0))(timer.detector, t0, y0)
    return TimerState(onset=onset, durations=jnp.full(timer.k, timer.period_s, onset.y.dtype))


def timer_update(timer: HeelStrikeTimer, state: TimerState, t, y) -> tuple[TimerState, Array]:
    """One sample ``y`` ``(E,)`` of the events' signals at ``t`` (s): ``(state, phase)``, the
    phase in ``[0, 2 pi)`` rad (NaN before the first event)."""
    previous = state.onset.last[0]
    onset, fired, last = jax.vmap(onset_update, in_axes=(0, 0, None, 0))(timer.detector, state.onset, t, y)
    mean = jnp.mean(state.durations)
    duration = last[0] - previous
    accept = fired[0] & jnp.isfinite(previous) & (duration > 0.5 * mean) & (duration < 2 * mean)
    durations = jnp.where(accept, jnp.concatenate([state.durations[1:], duration[None]]), state.durations)
    latest = jnp.argmax(last)
    since = jnp.asarray(t, last.dtype) - last[latest]
    fraction = jnp.clip(since / jnp.mean(durations), 0.0, 0.999)
    phase = jnp.mod(timer.phase[latest] + 2 * jnp.pi * fraction, 2 * jnp.pi)
    return TimerState(onset=onset, durations=durations), jnp.where(jnp.isfinite(last[latest]), phase, jnp.nan)


def _check_timer(period_s: float, k: int, name: str) -> None:
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"{name}: k must be an integer >= 1, got {k!r}")
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"{name}: period_s must be > 0 seconds, got {period_s}")


def _timer(bank: OnsetDetector, phases, period_s: float, k: int) -> HeelStrikeTimer:
    bank = jax.tree.map(lambda a: jnp.asarray(a, float), bank)
    return HeelStrikeTimer(detector=bank, phase=jnp.asarray(phases, float), period_s=jnp.asarray(float(period_s)), k=k)


def heel_strike_timer(
    signal_train, period_s: float, *, k: int = 3, threshold: float = 0.1, min_interval_s: float = 0.5
):
    """A :class:`HeelStrikeTimer` on a signal whose onsets are heel strikes, its detector learnt
    from the training part ``signal_train`` (:func:`onset_detector`) and its stride mean seeded
    with the training strides' median ``period_s``. ``k = 3`` strides: long enough to average the
    stride-to-stride jitter (2-3 % in healthy adults), short enough to follow a change of pace
    within a few strides."""
    _check_timer(period_s, k, "heel_strike_timer")
    detector = onset_detector(signal_train, threshold=threshold, min_interval_s=min_interval_s)
    return _timer(jax.tree.map(lambda a: a[None], detector), [0.0], period_s, k)


def gait_event_timer(detectors: OnsetDetector, phases, period_s: float, *, k: int = 3) -> HeelStrikeTimer:
    """The timer restarted at every gait event: ``detectors`` a bank (leading axis ``E``, the
    reference foot's heel strikes first), ``phases`` ``(E,)`` the events' phases (rad); e.g. a
    trained :class:`~cpgjax.phase.PhaseEstimator`'s ``strike`` and ``strike_offset``, read with
    :meth:`~cpgjax.phase.PhaseEstimator.event_signals`."""
    _check_timer(period_s, k, "gait_event_timer")
    n = np.shape(phases)[0] if np.ndim(phases) == 1 else 0
    if n == 0 or np.shape(detectors.onset) != (n,):
        raise ValueError(
            f"gait_event_timer: need a detector bank and phases of one length E >= 1, got "
            f"{np.shape(detectors.onset)} and {np.shape(phases)}"
        )
    return _timer(detectors, phases, period_s, k)


@eqx.filter_jit
def timer_phases(timer: HeelStrikeTimer, t, signals) -> Array:
    """:func:`timer_update` over a recording: ``t`` ``(T,)`` s, ``signals`` ``(T, E)`` (or ``(T,)``
    for one event); phases ``(T,)``."""
    t = jnp.asarray(t)
    signals = jnp.asarray(signals, jnp.result_type(float)).reshape(t.shape[0], -1)
    state = timer_init(timer, t[0], signals[0] * jnp.nan)
    return lax.scan(lambda s, ts: timer_update(timer, s, *ts), state, (t, signals))[1]


# ---------------------------------------------------------------------------------------------------
# EKF on (phase, phase rate) with learned measurement models


class PhaseEKF(eqx.Module):
    """An extended Kalman filter on ``(phi, omega)`` with a learned measurement model per sensor,
    in the style of the prosthesis and exoskeleton literature (e.g. Thatte, Shah & Geyer 2019,
    Kang et al. 2022): ``phi' = omega``, ``omega' = w`` (white noise of intensity ``q_omega``,
    rad^2/s^3) and phase diffusion ``q_phase`` (rad^2/s); sensor ``k`` reads
    ``y_k = h_k(phi) + v_k`` with ``h_k`` the mean training stride as a Fourier series
    (``coef`` ``(S, 2H + 1)``: ``a_0, a_1..a_H, b_1..b_H`` in units of the sensor's training SD,
    ``center``, ``scale`` ``(S,)``) and ``v_k`` of variance ``r`` ``(S,)`` (the strides' variance
    about the mean, in the same units).

    Each sample: predict over ``dt``; correct with each present sensor in turn (the scalar
    updates of a diagonal ``R``, ``H = [h_k'(phi), 0]``, Joseph form), an innovation beyond
    ``gate`` standard deviations skipped (a spike, a clipped or a dead channel); ``omega`` held
    within ``[0.5, 2] omega0``. Started at the phase whose template values fit the first sample
    best (a grid of 64), ``omega0``, and ``P0 = diag(p0_phase, (0.2 omega0)^2)``."""

    coef: Array
    center: Array
    scale: Array
    r: Array
    omega0: Array
    q_omega: Array
    q_phase: Array
    gate: Array
    p0_phase: Array


def _fourier(coef, phi):
    """``h(phi)`` and ``h'(phi)`` per sensor: ``coef`` ``(S, 2H + 1)``, ``phi`` scalar."""
    n = (coef.shape[-1] - 1) // 2
    h = jnp.arange(1, n + 1, dtype=coef.dtype)
    c, s = jnp.cos(h * phi), jnp.sin(h * phi)
    a, b = coef[:, 1 : n + 1], coef[:, n + 1 :]
    return coef[:, 0] + a @ c + b @ s, (b * h[None, :]) @ c - (a * h[None, :]) @ s


def phase_ekf(
    templates,
    spread,
    period_s: float,
    *,
    harmonics: int = 8,
    q_omega: float = 0.3,
    q_phase: float = 0.02,
    gate: float = 5.0,
) -> PhaseEKF:
    """A :class:`PhaseEKF` from training templates: ``templates`` and ``spread`` ``(S, M)`` the
    mean and SD of each sensor's strides on ``M`` uniform phases from heel strike
    (:func:`cpgjax.phase.cycle_templates`), ``period_s`` the median stride. ``harmonics = 8``:
    a force or gyroscope stride needs about that many to follow its heel-strike edge (the
    residual of 8 is < 5 % of the template's SD on the gaitpdb forces). ``q_omega = 0.3``
    (as :class:`~cpgjax.phase.fusion.KalmanFusion`'s default: ``omega`` moves by 10 % of a
    walking cadence in one stride); ``q_phase = 0.02`` rad^2/s: the phase may step by
    ``sqrt(0.02 * 1.1) = 0.15`` rad (2.4 %) per stride beyond the rate, the stride-to-stride
    variation of where the sensors' features fall."""
    templates, spread = np.atleast_2d(np.asarray(templates, float)), np.atleast_2d(np.asarray(spread, float))
    if templates.shape != spread.shape or templates.shape[1] < 2 * harmonics + 1:
        raise ValueError(
            f"phase_ekf: templates {templates.shape} and spread {spread.shape} must be (S, M), M >= {2 * harmonics + 1}"
        )
    if not (np.all(np.isfinite(templates)) and np.all(np.isfinite(spread))):
        raise ValueError("phase_ekf: templates and spread must be finite")
    center = templates.mean(1)
    scale = templates.std(1)
    flat = ~(scale > 0)
    if flat.any():
        raise ValueError(f"phase_ekf: template(s) {np.flatnonzero(flat).tolist()} do not vary")
    m = templates.shape[1]
    phi = 2 * np.pi * np.arange(m) / m
    h = np.arange(1, harmonics + 1)
    design = np.column_stack([np.ones(m), np.cos(np.outer(phi, h)), np.sin(np.outer(phi, h))])
    normal = (templates - center[:, None]) / scale[:, None]
    coef = np.linalg.lstsq(design, normal.T, rcond=None)[0].T  # (S, 2H + 1)
    residual = normal - coef @ design.T
    r = np.mean((spread / scale[:, None]) ** 2, 1) + np.mean(residual**2, 1) + 1e-4
    omega0 = 2 * np.pi / period_s
    return PhaseEKF(
        coef=jnp.asarray(coef),
        center=jnp.asarray(center),
        scale=jnp.asarray(scale),
        r=jnp.asarray(r),
        omega0=jnp.asarray(omega0),
        q_omega=jnp.asarray(q_omega),
        q_phase=jnp.asarray(q_phase),
        gate=jnp.asarray(gate),
        p0_phase=jnp.asarray((np.pi / 4) ** 2),
    )


class EKFState(NamedTuple):
    x: Array  # (phi, omega)
    P: Array  # (2, 2)


def ekf_init(ekf: PhaseEKF, sample) -> EKFState:
    """The state at the first sample ``(S,)`` (NaN: missing)."""
    dtype = jnp.result_type(sample, float)
    y = (jnp.asarray(sample, dtype) - ekf.center) / ekf.scale
    present = jnp.isfinite(y)
    grid = jnp.arange(64, dtype=dtype) * (2 * jnp.pi / 64)
    cost = jax.vmap(
        lambda p: jnp.sum(
            jnp.where(present, (jnp.where(present, y, 0) - _fourier(ekf.coef.astype(dtype), p)[0]) ** 2 / ekf.r, 0)
        )
    )(grid)
    phi = grid[jnp.argmin(cost)]
    omega0 = jnp.asarray(ekf.omega0, dtype)
    return EKFState(
        x=jnp.stack([phi, omega0]), P=jnp.diag(jnp.stack([jnp.asarray(ekf.p0_phase, dtype), (0.2 * omega0) ** 2]))
    )


def ekf_update(ekf: PhaseEKF, state: EKFState, dt, sample) -> tuple[EKFState, Array]:
    """One sample ``(S,)`` after ``dt`` s: ``(state, phase)``, the phase in ``[0, 2 pi)``."""
    dtype = state.x.dtype
    dt = jnp.asarray(dt, dtype)
    F = jnp.array([[1, dt], [0, 1]], dtype)
    Q = jnp.asarray(ekf.q_omega, dtype) * jnp.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]], dtype)
    Q = Q + jnp.array([[1, 0], [0, 0]], dtype) * jnp.asarray(ekf.q_phase, dtype) * dt
    x, P = F @ state.x, F @ state.P @ F.T + Q
    y = (jnp.asarray(sample, dtype) - ekf.center.astype(dtype)) / ekf.scale.astype(dtype)
    present = jnp.isfinite(y)
    y = jnp.where(present, y, 0)
    coef = ekf.coef.astype(dtype)

    def scalar(carry, k):
        x, P = carry
        value, slope = _fourier(coef, x[0])
        hk = jnp.stack([slope[k], jnp.zeros((), dtype)])
        innovation = y[k] - value[k]
        s = hk @ P @ hk + ekf.r[k]
        use = present[k] & (innovation**2 <= ekf.gate**2 * s)
        gain = jnp.where(use, P @ hk / s, 0)
        I_KH = jnp.eye(2, dtype=dtype) - jnp.outer(gain, hk)
        return (x + gain * innovation, I_KH @ P @ I_KH.T + ekf.r[k] * jnp.outer(gain, gain)), None

    (x, P), _ = lax.scan(scalar, (x, P), jnp.arange(y.shape[0]))
    omega0 = jnp.asarray(ekf.omega0, dtype)
    x = jnp.stack([_wrap_2pi(x[0]), jnp.clip(x[1], 0.5 * omega0, 2 * omega0)])
    return EKFState(x, P), x[0]


@eqx.filter_jit
def ekf_phases(ekf: PhaseEKF, t, samples) -> Array:
    """:func:`ekf_update` over a recording: ``t`` ``(T,)`` s, ``samples`` ``(T, S)``; phases ``(T,)``."""
    t = jnp.asarray(t)
    samples = jnp.asarray(samples, jnp.result_type(float))
    dt = jnp.diff(t, prepend=t[:1])
    state = ekf_init(ekf, samples[0])
    return lax.scan(lambda s, ts: ekf_update(ekf, s, *ts), state, (dt, samples))[1]
