"""Fusion of several phase estimates into one, Heliot & Espiau section II-B.

Each of ``S`` sensors gives a phase estimate ``phi_k`` (radians) of one cyclic motion, sampled at
possibly irregular intervals ``dt`` (seconds). Two online fusers turn them into one phase:

- a Kalman filter on ``X = (phi, omega)`` (eqs. 4-7): :class:`KalmanFusion`, :func:`kalman_init`,
  :func:`kalman_update`;
- a Hopf oscillator forced by the estimates (eqs. 8-11): :class:`HopfFusion`, :func:`hopf_init`,
  :func:`hopf_update`.

Both are ``init``/``update`` pairs over an explicit state: one call per sample, pure, jittable and
vmappable over streams. A measurement is missing where ``valid`` is False or the phase is NaN;
missing measurements are dropped before any arithmetic, so nothing NaN reaches the state. Phases
are returned in ``[0, 2 pi)`` and the Kalman phase is wrapped there at every step, so float32 keeps
its precision however long the run.

The training stage of section II-B1 (``Sigma_2`` by a linear regression per cycle) is
:func:`phase_statistics`; :func:`confidence_weights`, :func:`kalman_from_statistics` and
:func:`hopf_from_statistics` turn its result into fusers.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, ArrayLike

from ..oscillators import HopfParams, hopf
from ..simulate import rk4_step

__all__ = [
    "HopfFusion",
    "KalmanFusion",
    "KalmanState",
    "PhaseStatistics",
    "confidence_weights",
    "hopf_from_statistics",
    "hopf_init",
    "hopf_update",
    "kalman_correct",
    "kalman_from_statistics",
    "kalman_init",
    "kalman_update",
    "phase_statistics",
    "reference_statistics",
]

TWO_PI = 2 * np.pi
_GAIT_OMEGA = 2 * np.pi / 1.1  # rad/s: a 1.1 s stride, adult walking at a comfortable speed


def _wrap_2pi(phase):
    """``phase mod 2 pi`` in ``[0, 2 pi)`` (``jnp.mod`` alone can round up to ``2 pi`` in float32)."""
    wrapped = jnp.mod(phase, TWO_PI)
    return jnp.where(wrapped >= TWO_PI, wrapped - TWO_PI, wrapped)


def _wrap_pi(angle):
    """``angle`` wrapped to ``(-pi, pi]``."""
    return np.pi - jnp.mod(np.pi - angle, TWO_PI)


def _param(owner: str, name: str, value, *, strict: bool = True, ndim: int | None = None) -> Array:
    """``value`` as a float array; ValueError naming it where it is not finite and > 0 (>= 0 unless
    ``strict``). Values being traced are not checked."""
    array = jnp.asarray(value, dtype=float)
    if ndim is not None and (array.ndim != ndim or array.size == 0):
        raise ValueError(f"{owner}: {name} must be a non-empty {ndim}-D array, got shape {array.shape}")
    concrete = _concrete(array)
    if concrete is not None and not np.all(np.isfinite(concrete) & ((concrete > 0) if strict else (concrete >= 0))):
        raise ValueError(f"{owner}: {name} must be finite and {'>' if strict else '>='} 0, got {concrete}")
    return array


def _concrete(array: Array) -> np.ndarray | None:
    """``array`` as numpy, or None while it is traced (its value checks then cannot run)."""
    try:
        return np.asarray(array)
    except jax.errors.TracerArrayConversionError:
        return None


def _measured(phases, valid, dtype) -> tuple[Array, Array]:
    """Phases with the missing ones (``valid`` False or NaN) set to 0, and the mask of present ones."""
    phases = jnp.asarray(phases, dtype)
    present = jnp.isfinite(phases)
    if valid is not None:
        present = present & jnp.asarray(valid, bool)
    return jnp.where(present, phases, 0), present


# ---------------------------------------------------------------------------------------------------
# Kalman fusion, eqs. (4)-(7)


class KalmanState(NamedTuple):
    """State of :func:`kalman_update`: the estimate ``x = (phi, omega)`` (rad in ``[0, 2 pi)``,
    rad/s), shape ``(2,)``, and its covariance ``P``, shape ``(2, 2)``."""

    x: Array
    P: Array


class KalmanFusion(eqx.Module):
    """Kalman filter fusing ``S`` phase estimates, Heliot & Espiau eqs. (4)-(7).

    Model (eq. 5): ``phi' = omega``, ``omega' = w(t)``, ``A = [[0, 1], [0, 0]]``, with ``w`` white
    noise of intensity ``q``; measurements ``phi_k = phi + eps_k``, ``C`` a column of ones,
    ``R = diag(sigma_k^2)``. The paper's continuous filter (eq. 6) is run as its discrete
    counterpart at each sample's own ``dt``.

    - ``sigma`` ``(S,)``: measurement standard deviations (rad), the paper's ``Sigma_2``; from
      :func:`phase_statistics`.
    - ``q`` (rad^2/s^3): the paper's ``Sigma_1``, the tuning knob: ``omega`` random-walks with
      variance ``q`` per second. The default 0.3 lets it move by ``sqrt(0.3 * 1.1) = 0.57`` rad/s
      (10 % of a walking cadence) in one 1.1 s stride, so cadence changes of +-20 % are followed
      within a few strides while sample noise is averaged over many samples. ``q = 0`` holds
      ``omega`` constant once learnt.
    - ``omega0`` (rad/s): the initial frequency, by default a 1.1 s stride.
    - ``p0_phase`` (rad^2): initial phase variance; ``pi^2 / 3`` is the variance of a phase uniform
      on the circle, i.e. the initial phase is not trusted at all.
    - ``p0_omega`` ((rad/s)^2): initial frequency variance, by default ``(0.5 omega0)^2``: the
      cadence is known to within a factor of about two.

    ``omega`` is not clamped positive: the filter is linear-Gaussian and a clamp would break the
    equivalence with the textbook filter; with gait data and a sensible ``q`` it stays near the
    cadence.
    """

    sigma: Array
    q: Array
    omega0: Array
    p0_phase: Array
    p0_omega: Array

    def __init__(self, sigma: ArrayLike, *, q=0.3, omega0=_GAIT_OMEGA, p0_phase=np.pi**2 / 3, p0_omega=None):
        self.sigma = _param("KalmanFusion", "sigma", sigma, ndim=1)
        self.q = _param("KalmanFusion", "q", q, strict=False)
        self.omega0 = _param("KalmanFusion", "omega0", omega0)
        self.p0_phase = _param("KalmanFusion", "p0_phase", p0_phase)
        self.p0_omega = _param("KalmanFusion", "p0_omega", (0.5 * self.omega0) ** 2 if p0_omega is None else p0_omega)


def kalman_init(params: KalmanFusion, phase0: ArrayLike = 0.0) -> KalmanState:
    """``X(0) = (phase0 mod 2 pi, omega0)`` (eq. 6), ``P(0) = diag(p0_phase, p0_omega)``; the dtype
    is ``phase0``'s (float32 unless x64 is on)."""
    dtype = jnp.result_type(phase0, float)
    x = jnp.stack([_wrap_2pi(jnp.asarray(phase0, dtype)), jnp.asarray(params.omega0, dtype)])
    return KalmanState(
        x, jnp.diag(jnp.stack([jnp.asarray(params.p0_phase, dtype), jnp.asarray(params.p0_omega, dtype)]))
    )


def kalman_update(
    params: KalmanFusion, state: KalmanState, dt: ArrayLike, phases: ArrayLike, valid: ArrayLike | None = None
) -> tuple[KalmanState, Array]:
    """One sample of the Kalman fusion (eqs. 5-7): predict over ``dt`` seconds, correct with the
    present ones of the ``S`` phases (rad, any range), return ``(state, phi)`` with the posterior
    phase ``phi`` in ``[0, 2 pi)`` (eq. 7).

    Prediction: the exact discretisation of eq. (5) with white noise on ``omega``,
    ``F = [[1, dt], [0, 1]]``, ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``. Correction: as ``R`` is
    diagonal, the joint update equals ``S`` scalar updates in turn, each skipped where its sensor
    is missing (``valid[k]`` False or ``phases[k]`` NaN; ``valid=None``: all present, bar NaN);
    innovations are wrapped to ``(-pi, pi]`` so phases crossing ``2 pi`` need no unwrapping, and the
    covariance uses the Joseph form, which keeps it positive definite in float32. With no
    sensor present the step is a pure prediction.
    """
    dtype = state.x.dtype
    dt = jnp.asarray(dt, dtype)
    q = jnp.asarray(params.q, dtype)
    (phase, omega), P = state
    # F X and F P F^T + Q written out: a 2x2 product is a separate call on the CPU, a dozen of
    # them more than doubled the per-sample latency
    x = jnp.stack([phase + dt * omega, omega])
    p01 = P[0, 1] + dt * P[1, 1] + q * dt**2 / 2
    P = jnp.array(
        [
            [P[0, 0] + 2 * dt * P[0, 1] + dt**2 * P[1, 1] + q * dt**3 / 3, p01],
            [p01, P[1, 1] + q * dt],
        ]
    )
    z, present = _measured(phases, valid, dtype)
    r = jnp.asarray(params.sigma, dtype) ** 2
    for k in range(z.shape[0]):
        x, P = _measure(x, P, z[k], r[k], present[k])
    x = x.at[0].set(_wrap_2pi(x[0]))
    return KalmanState(x, P), x[0]


def _measure(x, P, z, r, use):
    """The scalar update with ``H = [1, 0]`` of the phase measurement ``z`` (rad) of variance
    ``r`` where ``use``: gain ``K = P[:, 0] / (P[0, 0] + r)``, innovation wrapped to
    ``(-pi, pi]``, covariance in the Joseph form ``(I - K H) P (I - K H)^T + r K K^T``, written out
    entry by entry (see :func:`kalman_update`)."""
    k0, k1 = jnp.where(use, P[:, 0] / (P[0, 0] + r), 0)
    x = x + jnp.stack([k0, k1]) * jnp.where(use, _wrap_pi(z - x[0]), 0)
    a = 1 - k0  # I - K H = [[a, 0], [-k1, 1]]
    p00 = a * a * P[0, 0] + r * k0 * k0
    p01 = a * (P[0, 1] - k1 * P[0, 0]) + r * k0 * k1
    p11 = k1 * k1 * P[0, 0] - 2 * k1 * P[0, 1] + P[1, 1] + r * k1 * k1
    return x, jnp.array([[p00, p01], [p01, p11]])


def kalman_correct(
    state: KalmanState, phase: ArrayLike, variance: ArrayLike, use: ArrayLike
) -> tuple[KalmanState, Array]:
    """One more scalar phase measurement ``phase`` (rad) of variance ``variance`` (rad^2) applied
    to the posterior where ``use`` is True (a heel strike: a phase known at one instant); the
    innovation wrapped to ``(-pi, pi]``, the Joseph form as in :func:`kalman_update`. Returns
    ``(state, phi)``."""
    x, P = state
    dtype = x.dtype
    x, P = _measure(x, P, jnp.asarray(phase, dtype), jnp.asarray(variance, dtype), jnp.asarray(use, bool))
    x = x.at[0].set(_wrap_2pi(x[0]))
    return KalmanState(x, P), x[0]


# ---------------------------------------------------------------------------------------------------
# Hopf fusion, eqs. (8)-(11)


class HopfFusion(eqx.Module):
    """A Hopf oscillator forced by ``S`` phase estimates, Heliot & Espiau eqs. (8)-(11).

    ``x' = gamma (mu - r^2) x - omega y + C``, ``y' = gamma (mu - r^2) y + omega x + S_f`` with
    ``C = sum_k c_k cos(phi_k)``, ``S_f = sum_k c_k sin(phi_k)`` (eqs. 9-10); ``mu`` is the *squared*
    radius of the unforced cycle. The confidences ``weights`` ``(S,)`` (>= 0, not all zero; e.g.
    :func:`confidence_weights`) are renormalised at each sample over the sensors present, so
    ``sum c_k = 1`` (eq. 10) holds whatever is missing; with none present the oscillator runs free.

    **Lock range.** In polar form, ``r' = gamma (mu - r^2) r + cos(phi_f - theta)`` and
    ``theta' = omega + sin(phi_f - theta) / r`` for a forcing of phase ``phi_f`` and amplitude 1.
    Near the cycle (``r ~ sqrt(mu)``) a forcing at ``omega + d_omega`` is followed with the steady
    lag ``asin(d_omega sqrt(mu))``, and not locked at all for ``|d_omega| > 1 / sqrt(mu)``; the
    phase error relaxes at the rate ``cos(lag) / sqrt(mu)`` (1/s; its inverse is the smoothing
    time constant).
    Exactly, the forced steady state has ``sin(lag) = d_omega r`` with ``r`` solving
    ``gamma (r^2 - mu) r = cos(lag)``: ``r`` exceeds ``sqrt(mu)`` by about
    ``1 / (2 gamma mu^1.5)`` relatively.

    Defaults, for human gait: ``omega = 2 pi / 1.1`` rad/s (a 1.1 s stride); ``mu = 0.04``
    (radius 0.2): lock range 5 rad/s, so cadence changes of +-20 % (+-1.1 rad/s) lock, and the
    phase error relaxes in about 0.2 s; ``gamma = 500``: radial relaxation rate
    ``2 gamma mu = 40`` /s, eight times faster than the phase, with the forced radius about 10 %
    above ``sqrt(mu)``, so a 20 % mismatch gives a steady lag of 0.255 rad (0.231 by the formula
    above).

    **Stability.** Each sample interval is integrated with ``substeps`` RK4 steps of
    ``h = dt / substeps`` (the forcing held as :func:`hopf_update` says). Near the cycle the stiffest
    eigenvalue is about ``-2 gamma mu`` (``-2.7 gamma mu`` on the forced cycle with the defaults),
    and RK4 is stable for ``h |lambda| < 2.78`` and accurate for ``h |lambda| < 1`` and
    ``omega h << 1``. With the defaults (``substeps = 2``) the forced radius is within 0.1 % for
    ``dt`` up to 0.05 s (20 Hz) and 10 % off at 0.1 s (10 Hz); slower samples need more substeps.
    """

    gamma: Array
    mu: Array
    omega: Array
    weights: Array
    substeps: int = eqx.field(static=True)

    def __init__(self, weights: ArrayLike, *, gamma=500.0, mu=0.04, omega=_GAIT_OMEGA, substeps: int = 2):
        self.weights = _param("HopfFusion", "weights", weights, strict=False, ndim=1)
        concrete = _concrete(self.weights)
        if concrete is not None and not concrete.sum() > 0:
            raise ValueError(f"HopfFusion: weights must not all be 0, got {concrete}")
        self.gamma = _param("HopfFusion", "gamma", gamma)
        self.mu = _param("HopfFusion", "mu", mu)
        self.omega = _param("HopfFusion", "omega", omega)
        if not isinstance(substeps, int | np.integer) or substeps < 1:
            raise ValueError(f"HopfFusion: substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = int(substeps)


def hopf_init(params: HopfFusion, phase0: ArrayLike = 0.0) -> Array:
    """The state ``(x, y)`` on the unforced cycle at phase ``phase0`` (rad): radius ``sqrt(mu)``."""
    phase0 = jnp.asarray(phase0, jnp.result_type(phase0, float))
    return jnp.sqrt(jnp.asarray(params.mu, phase0.dtype)) * jnp.stack([jnp.cos(phase0), jnp.sin(phase0)])


def _forced_hopf(t, state, args):
    """Eq. (9) at ``t`` seconds into a sample interval ending at ``t_end``, with the sample's
    forcing vector turned back by ``omega (t_end - t)``: held in the frame rotating at ``omega``."""
    params, forcing, t_end = args
    cos, sin = jnp.cos(params.omega * (t - t_end)), jnp.sin(params.omega * (t - t_end))
    turned = jnp.stack([cos * forcing[0] - sin * forcing[1], sin * forcing[0] + cos * forcing[1]])
    return hopf(t, state, params, turned)


def hopf_update(
    params: HopfFusion, state: Array, dt: ArrayLike, phases: ArrayLike, valid: ArrayLike | None = None
) -> tuple[Array, Array]:
    """One sample of the Hopf fusion: integrate eq. (9) over ``dt`` seconds with the forcing of
    eq. (10) from the present ones of the ``S`` phases (rad; missing: ``valid[k]`` False or NaN,
    ``valid=None``: all present, bar NaN), and return ``(state, phi)`` with the oscillator's phase
    ``phi = atan2(y, x)`` (eq. 11) in ``[0, 2 pi)``.

    The phases are those measured at the end of the interval. Over the interval the forcing is
    held at their value in the frame rotating at ``omega`` (each ``phi_k`` taken to advance at
    ``omega`` up to the sample): a plain hold of the end value would lead the forcing by half a
    sample, ``omega dt / 2`` (0.03 rad at 100 Hz) of steady phase error; this hold has none at
    ``omega`` and ``d_omega dt / 2`` at a mismatch ``d_omega``."""
    dtype = state.dtype
    z, present = _measured(phases, valid, dtype)
    c = jnp.where(present, jnp.asarray(params.weights, dtype), 0)
    total = jnp.sum(c)
    c = c / jnp.where(total > 0, total, 1)
    forcing = jnp.stack([jnp.sum(c * jnp.cos(z)), jnp.sum(c * jnp.sin(z))])
    field_params = HopfParams(*(jnp.asarray(p, dtype) for p in (params.gamma, params.mu, params.omega)))
    dt = jnp.asarray(dt, dtype)
    h = dt / params.substeps
    state = lax.fori_loop(
        0, params.substeps, lambda i, y: rk4_step(_forced_hopf, i * h, y, h, (field_params, forcing, dt)), state
    )
    return state, _wrap_2pi(jnp.arctan2(state[1], state[0]))


# ---------------------------------------------------------------------------------------------------
# Training statistics, section II-B1


@dataclasses.dataclass(frozen=True)
class PhaseStatistics:
    """Per-sensor statistics of phase estimates over a training recording (:func:`phase_statistics`):
    ``sigma`` ``(S,)`` the residual standard deviation about a straight line per cycle (rad, the
    paper's ``Sigma_2``), ``omega`` ``(S,)`` the median slope (rad/s), ``cycles`` ``(S,)`` how many
    cycles were fitted; ``correlation_s`` ``(S,)`` the residuals' correlation time (s, see
    ``_correlation_time``) and ``dt_s`` the median sample interval (s)."""

    sigma: np.ndarray
    omega: np.ndarray
    cycles: np.ndarray
    correlation_s: np.ndarray | None = None
    dt_s: float | None = None


def phase_statistics(t: ArrayLike, phases: ArrayLike, *, min_samples: int = 10) -> PhaseStatistics:
    """Confidence of each sensor's phase estimate by linear regression per cycle (section II-B1:
    "a single linear regression on each time-indexed record along a cycle").

    ``t`` ``(N,)``: strictly increasing times (s); ``phases`` ``(N,)`` or ``(N, S)``: phase
    estimates (rad, any range; NaN where missing), expected to advance (``omega > 0``). For each
    sensor the finite samples are unwrapped (so gaps must be shorter than half a cycle), taken
    relative to the first, and cut into cycles where the running maximum of the phase passes a
    multiple of ``2 pi`` (so cycles are contiguous in time however noisy the phase). Each complete
    cycle with at least ``min_samples`` samples gets a least-squares line ``phi = a + omega t``;
    the residuals of all of them are pooled into ``sigma``, their RMS with the two fitted
    parameters per cycle taken off the count (the unbiased estimate of the noise variance).
    Offline numpy, not jitted. ValueError naming the sensor where it has no
    usable cycle.
    """
    t = np.asarray(t, dtype=float)
    phases = np.asarray(phases, dtype=float)
    phases = phases[:, None] if phases.ndim == 1 else phases
    if t.ndim != 1 or phases.ndim != 2 or phases.shape[0] != t.size:
        raise ValueError(f"phase_statistics: t must be (N,), phases (N,) or (N, S), got {t.shape} and {phases.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise ValueError("phase_statistics: t must be finite and strictly increasing")
    if not isinstance(min_samples, int | np.integer) or min_samples < 3:
        raise ValueError(f"phase_statistics: min_samples must be an integer >= 3, got {min_samples!r}")
    columns = [_sensor_statistics(t, phases[:, k], min_samples, k) for k in range(phases.shape[1])]
    sigma, omega, cycles, correlation = (np.array(column) for column in zip(*columns, strict=True))
    return PhaseStatistics(sigma, omega, cycles, correlation_s=correlation, dt_s=float(np.median(np.diff(t))))


def _sensor_statistics(t: np.ndarray, phase: np.ndarray, min_samples: int, k: int) -> tuple[float, float, int]:
    keep = np.isfinite(phase)
    t, u = t[keep], np.unwrap(phase[keep])
    cycle = np.floor(np.maximum.accumulate(u - u[0]) / TWO_PI).astype(int) if u.size else np.zeros(0, int)
    residuals, slopes = [], []
    for c in range(cycle[-1] if cycle.size else 0):  # the last cycle is unfinished
        select = cycle == c
        if select.sum() >= min_samples:
            tc = t[select] - t[select].mean()
            slope = np.dot(tc, u[select]) / np.dot(tc, tc)
            residual = u[select] - u[select].mean() - slope * tc
            residuals.append(residual)
            slopes.append(slope)
    if not slopes:
        raise ValueError(f"phase_statistics: sensor {k} has no complete cycle with >= {min_samples} finite samples")
    tau = _correlation_time(residuals, float(np.median(np.diff(t))))
    residuals = np.concatenate(residuals)
    sigma = np.sqrt(np.sum(residuals**2) / (residuals.size - 2 * len(slopes)))
    return float(sigma), float(np.median(slopes)), len(slopes), tau


def _correlation_time(residuals: list[np.ndarray], dt: float) -> float:
    """``dt (1/2 + sum_{k >= 1} rho_k)`` (s), the residuals' autocorrelation ``rho`` (pooled over the
    cycles, each cycle's lagged products within it) summed while it stays above the white-noise
    bound ``2 / sqrt(n)``: ``dt / 2`` for white noise, and for AR(1) noise of coefficient ``a``
    ``dt (1 + a) / (2 (1 - a))`` (less the small bias of each cycle's line fit), so that
    ``2 tau / dt`` is the ratio of the noise's low-frequency power to white noise's of the same
    variance."""
    lags = min(r.size for r in residuals)
    products = np.zeros(lags)
    for r in residuals:
        products += np.correlate(r, r, "full")[r.size - 1 : r.size - 1 + lags]
    if not products[0] > 0:
        return 0.5 * dt
    ac = products / products[0]
    below = np.flatnonzero(ac[1:] <= 2 / np.sqrt(sum(r.size for r in residuals)))
    end = below[0] + 1 if below.size else ac.size
    return (float(np.sum(ac[1:end])) + 0.5) * dt


def reference_statistics(t: ArrayLike, phases: ArrayLike, reference: ArrayLike, omega: float, *, min_samples: int = 10):
    """Each sensor's phase noise against a known reference phase (the training part's heel strikes):
    ``sigma`` the RMS of ``wrap(phi_k - reference)`` (rad, at least 1e-3), ``omega`` the given
    cadence (rad/s) for every sensor, ``cycles`` the reference's strides covered, and
    ``correlation_s`` the errors' correlation time (over their runs of consecutive samples, each
    with its mean removed). Where a reference exists this replaces :func:`phase_statistics`'s
    regression along cycles, which unwraps each sensor's phase and miscounts cycles once the
    phase steps back by more than half a cycle (the gaitmap gyroscopes). ValueError naming the
    sensor where it has fewer than ``min_samples`` samples with both phases finite."""
    t = np.asarray(t, dtype=float)
    phases = np.asarray(phases, dtype=float)
    phases = phases[:, None] if phases.ndim == 1 else phases
    reference = np.asarray(reference, dtype=float)
    if t.ndim != 1 or phases.shape[0] != t.size or reference.shape != t.shape:
        raise ValueError(
            f"reference_statistics: t, phases, reference must be (N,), (N, S), (N,); got {t.shape}, "
            f"{phases.shape}, {reference.shape}"
        )
    if not (np.isfinite(omega) and omega > 0):
        raise ValueError(f"reference_statistics: omega must be > 0 rad/s, got {omega}")
    dt = float(np.median(np.diff(t)))
    sigma, tau = [], []
    for k in range(phases.shape[1]):
        err = np.pi - np.mod(np.pi - (phases[:, k] - reference), TWO_PI)
        ok = np.isfinite(err)
        if ok.sum() < min_samples:
            raise ValueError(
                f"reference_statistics: sensor {k} has {ok.sum()} samples with a phase, need {min_samples}"
            )
        sigma.append(max(float(np.sqrt(np.mean(err[ok] ** 2))), 1e-3))
        index = np.flatnonzero(ok)
        runs = [err[r] - err[r].mean() for r in np.split(index, np.flatnonzero(np.diff(index) > 1) + 1)]
        runs = [r for r in runs if r.size >= min_samples]
        tau.append(_correlation_time(runs, dt) if runs else 0.5 * dt)
    span = np.isfinite(reference)
    cycles = int(np.floor(omega * (t[span][-1] - t[span][0]) / TWO_PI)) if span.any() else 0
    n = phases.shape[1]
    return PhaseStatistics(
        sigma=np.array(sigma),
        omega=np.full(n, float(omega)),
        cycles=np.full(n, cycles),
        correlation_s=np.array(tau),
        dt_s=dt,
    )


def confidence_weights(sigma: ArrayLike) -> np.ndarray:
    """Forcing weights ``c_k`` of eq. (10) from the sensors' standard deviations ``sigma`` ``(S,)``:
    proportional to ``1 / sigma_k^2`` (inverse variance, as a Kalman filter would weigh them),
    summing to 1."""
    sigma = np.asarray(sigma, dtype=float)
    bad = ~(np.isfinite(sigma) & (sigma > 0))
    if sigma.ndim != 1 or sigma.size == 0 or bad.any():
        raise ValueError(
            f"confidence_weights: sigma must be a non-empty 1-D array, finite and > 0, got {sigma}"
            f" (bad at {np.flatnonzero(bad).tolist()})"
        )
    inverse = 1 / sigma**2
    return inverse / inverse.sum()


#: the trained Kalman fusion's process noise (rad^2/s^3): of 0.03, 0.1, 0.3, 1, 3 and 10, the one
#: with the smallest mean fused RMS error on the training parts (first 30 %) of the five PhysioNet
#: insole walks, 2.47 % of the stride against 2.58 % for 0.3 (their test parts played no part)
TRAINED_Q = 0.1


def kalman_from_statistics(stats: PhaseStatistics, *, q=TRAINED_Q, colored: bool = True) -> KalmanFusion:
    """A :class:`KalmanFusion` with ``sigma`` from ``stats``, ``omega0`` the median of its
    per-sensor frequencies (robust to one outlying sensor among three or more) and process noise
    ``q`` (:data:`TRAINED_Q` by default: ``omega`` moves by ``sqrt(0.1 * 1.1) = 0.33`` rad/s in a
    1.1 s stride, enough for the 1.3-1.6x strides of a turn, since each heel strike and every
    sensor sample also corrects the phase).

    ``colored``: a sensor's phase error is not white; it is correlated over ``tau``
    (``stats.correlation_s``, about 0.1 s on real forces: a tenth of a stride), so ``n`` samples
    within ``tau`` carry the information of about one, and a filter that takes them as
    independent trusts the sensors ``2 tau / dt`` times too much. The measurement SD is then
    ``sigma sqrt(max(1, 2 tau / dt))``, the white noise of the same low-frequency power (for an
    exponential autocorrelation, exactly). ``colored=False``: the paper's ``Sigma_2`` as it is."""
    sigma = np.asarray(stats.sigma, float)
    if colored and stats.correlation_s is not None and stats.dt_s:
        sigma = sigma * np.sqrt(np.maximum(1.0, 2 * np.asarray(stats.correlation_s) / stats.dt_s))
    return KalmanFusion(sigma, q=q, omega0=float(np.median(stats.omega)))


def hopf_from_statistics(stats: PhaseStatistics, *, gamma=500.0, mu=0.04, substeps: int = 2) -> HopfFusion:
    """A :class:`HopfFusion` with :func:`confidence_weights` of ``stats.sigma`` and ``omega`` the
    median of its per-sensor frequencies."""
    return HopfFusion(
        confidence_weights(stats.sigma), gamma=gamma, mu=mu, omega=float(np.median(stats.omega)), substeps=substeps
    )
