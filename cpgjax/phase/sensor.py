"""Sensor models: the asymmetric van der Pol oscillator fitted to a sensor's cycles, and its isochrons.

Heliot & Espiau model every cyclic sensor by eq. (2), ``x'' - mu (1 - b x - x^2) x' + omega0^2 x =
0``, fitted offline to recorded cycles, and read the phase of the observer's state through the
model's isochrons (section II-A). Here:

* :func:`cycle_templates` averages a sensor's strides, cut at the reference events (heel strikes,
  phase 0), on a uniform phase grid: the target of the fit.
* :func:`fit_sensors` fits ``(mu, b, omega0)`` and the signal's ``offset`` and ``scale``
  (``signal = offset + scale * x``) so that the model's steady-state limit cycle matches the
  template, for all sensors at once with the fitting engine (:func:`cpgjax.fit.minimise`: Adam
  through the RK4 flow, the loss phase-aligned exactly in the Fourier domain by
  :func:`cpgjax.fit.aligned_errors`, a periodicity penalty). In ``tau = omega0 t`` the cycle's
  shape depends on ``nu = mu / omega0`` and ``b`` only, so the fit is over ``(nu, b)``, the
  cycle's period in tau and the read-out, and the template's period then gives
  ``omega0 = T_tau / T`` exactly (fitting ``omega0`` with a period penalty instead made a narrow
  valley in which Adam stalled, or missed the period by up to 8 %). It starts from the best of a
  grid of shapes.
* :func:`isochron_map` computes the asymptotic phase of the fitted oscillator on a grid of its
  phase plane ``(x, x')`` (batched, :func:`cpgjax.limit_cycle.asymptotic_phase`) and
  :class:`IsochronMap` interpolates it at run time, ``phi = I(x_hat)``.

Phases: the model's phase zero is ``x`` crossing zero downwards (:func:`cpgjax.find_limit_cycle`);
``phase_offset`` is the model phase at the gait's phase zero, so that the gait phase is
``I(x_hat) - phase_offset``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..fit import FitConfig, aligned_cycles, aligned_errors, minimise
from ..limit_cycle import Field, _advance, _states, asymptotic_phase, find_limit_cycle
from ..oscillators import AsymmetricVdPParams, asymmetric_van_der_pol

__all__ = [
    "SENSOR_FIT",
    "IsochronMap",
    "SensorFit",
    "SensorModel",
    "cycle_templates",
    "fit_sensors",
    "isochron_map",
]

#: The fitting engine's settings for sensor models: two runs of ``steps``, with the periodicity
#: penalty at ``periodicity_weight`` and then 100 times that. Losses are in units of the
#: template's variance (the networks' 1e4 suits losses in deg^2).
SENSOR_FIT = FitConfig(
    samples=128, steps=400, learning_rate=0.02, abs_tol=1e-5, chunks=8, settle_periods=30, periodicity_weight=1.0
)

_SHAPE_NU = (0.2, 0.5, 1.0, 2.0, 3.0)  # mu / omega0 of the start grid
_SHAPE_B = (-0.8, -0.4, 0.0, 0.4, 0.8)
_MAX_ISOCHRON_STEPS = 1024  # per period; grid points that still diverge take a neighbour's phase
_STIFFEN = 100.0  # the second run's periodicity penalty, relative to the first
_LOSS_SETTLE = 3  # periods simulated inside the loss before the orbit that is compared
_STEP = 0.05  # log-step of the period: a unit step moves it 5 %, less than the shape variables move the shape


class IsochronMap(eqx.Module):
    """The asymptotic phase of an oscillator on a regular grid of its phase plane.

    ``lo``, ``hi`` (``(2,)``): the grid's corners in ``(x, x')``; ``table`` (``(G, G, 2)``): cosine
    and sine of the phase at the grid points (``table[i, j]`` at ``x_i``, ``x'_j``), so that
    bilinear interpolation is continuous across the wrap; ``error`` the largest distance (in the
    cycle's scale) that a grid point had left to the cycle when its phase was read.
    """

    lo: Array
    hi: Array
    table: Array
    error: Array

    def __call__(self, state: Array) -> Array:
        """Phase (radians in ``[0, 2 pi)``) at one state ``(x, x')`` (``(2,)``; vmap for more);
        points outside the grid take the phase of the nearest grid edge."""
        g = self.table.shape[0]
        u = jnp.clip((state - self.lo) / (self.hi - self.lo) * (g - 1), 0.0, g - 1.0)
        i = jnp.clip(jnp.floor(u), 0, g - 2).astype(jnp.int32)
        fx, fy = u[0] - i[0], u[1] - i[1]
        t = jax.lax.dynamic_slice(self.table, (i[0], i[1], jnp.zeros_like(i[0])), (2, 2, 2))  # one index dtype, x64 too
        value = (1 - fx) * (1 - fy) * t[0, 0] + fx * (1 - fy) * t[1, 0] + (1 - fx) * fy * t[0, 1] + fx * fy * t[1, 1]
        return jnp.mod(jnp.arctan2(value[1], value[0]), 2 * jnp.pi)


class SensorModel(eqx.Module):
    """A fitted sensor model (or a bank of them, every array with a leading sensor axis).

    ``oscillator``: eq. (2)'s ``mu``, ``b``, ``omega0`` (rad/s); ``offset`` and ``scale``: the
    signal is ``offset + scale * x`` in the sensor's unit; ``phase_offset``: the model's phase at
    the gait's phase zero (rad); ``period``: the fitted cycle's period (s); ``rms``: the RMS of
    its steady-state cycle against the template, in the sensor's unit; ``isochron``: the phase map.
    """

    oscillator: AsymmetricVdPParams
    offset: Array
    scale: Array
    phase_offset: Array
    period: Array
    rms: Array
    isochron: IsochronMap

    def normalise(self, signal):
        """The oscillator coordinate ``x = (signal - offset) / scale``."""
        return (signal - self.offset) / self.scale


@dataclasses.dataclass(frozen=True)
class SensorFit:
    """What :func:`fit_sensors` found, per sensor (leading axis ``S``): the models (a bank), the
    templates ``(S, M)`` fitted to, the models' steady-state cycles read out in the sensor's
    unit and aligned to the templates ``(S, M)``, the RMS of the start (the best cycle shape of
    the grid, affinely scaled) in the sensor's unit, the leading Floquet multipliers, and
    whether each fit converged (plateaued, on a stable cycle), ``failure`` per sensor why its model
    cannot be used (None where it can: see :func:`_model_failure`); ``orbit`` ``(S, M, 2)`` the
    cycles in the models' phase planes, from phase zero."""

    model: SensorModel
    templates: np.ndarray
    cycles: np.ndarray
    orbit: np.ndarray
    start_rms: np.ndarray
    multiplier: np.ndarray
    converged: np.ndarray
    failure: tuple = ()


def cycle_templates(t, signals, events, samples: int = 128, max_deviation: float = 0.25):
    """Mean and SD of each sensor's strides on ``samples`` uniform phases, ``(S, M)`` each.

    ``t`` (``(T,)`` s), ``signals`` (``(T, S)``, NaN where missing), ``events`` the times of
    phase zero. Strides with a missing sample, or lasting more than ``max_deviation`` away from
    the median stride, are left out. Returns ``(mean, sd, period_s, strides_used)``.
    """
    t = np.asarray(t, float)
    signals = np.asarray(signals, float).reshape(t.size, -1)
    events = np.asarray(events, float)
    events = events[(events >= t[0]) & (events <= t[-1])]
    if events.size < 3:
        raise ValueError(f"cycle_templates: need at least 3 events inside the recording, got {events.size}")
    durations = np.diff(events)
    median = float(np.median(durations))
    grid = np.arange(samples) / samples
    strides = []
    for start, end in zip(events[:-1], events[1:], strict=True):
        if abs(end - start - median) > max_deviation * median:
            continue
        inside = (t >= start) & (t <= end)
        if np.sum(inside) < 8 or np.any(~np.isfinite(signals[inside])):
            continue
        phase = (t[inside] - start) / (end - start)
        strides.append([np.interp(grid, phase, signals[inside, k]) for k in range(signals.shape[1])])
    if len(strides) < 2:
        raise ValueError(f"cycle_templates: fewer than 2 usable strides among {durations.size}")
    strides = np.asarray(strides)  # (N, S, M)
    return strides.mean(0), strides.std(0), median, len(strides)


def _field(params: AsymmetricVdPParams) -> Field:
    return Field(asymmetric_van_der_pol, params)


class _Problem(eqx.Module):
    target: Array  # (M,) the template, standardised
    state_scale: Array  # (2,) of the start's cycle, in tau = omega0 t
    stiffness: Array  # the periodicity penalty's weight relative to config.periodicity_weight


def _decode(u: dict, problem: _Problem):
    """The model in ``tau = omega0 t`` (``omega0 = 1``: the shape), its state, the cycle's period
    in tau, and the affine read-out."""
    params = AsymmetricVdPParams(mu=jnp.exp(u["log_nu"]), b=u["b"], omega0=jnp.ones_like(u["b"]))
    period = jnp.exp(_STEP * u["log_period"]) * 2 * jnp.pi
    return params, u["y0"] * problem.state_scale, period, u["offset"], jnp.exp(u["log_scale"])


def _loss(u: dict, _, problem: _Problem, config: FitConfig) -> Array:
    params, y0, period, offset, scale = _decode(u, problem)
    m = config.samples
    field = _field(params)
    # the orbit after _LOSS_SETTLE periods: these oscillators attract so fast (multipliers of
    # 1e-1 to 1e-5 per period) that it is the limit cycle, and the periodicity penalty then ties
    # the period variable to the cycle's own period
    y = _advance(field, y0, period / m, _LOSS_SETTLE * m, remat=True)
    ys = _states(field, y, period / m, m)
    mse, _ = aligned_errors((offset + scale * ys[:-1, 0])[:, None], problem.target[:, None])
    periodic = jnp.mean(((ys[-1] - y) / problem.state_scale) ** 2)
    return mse[0] + problem.stiffness * config.periodicity_weight * periodic


def _standardise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    mean, sd = x.mean(-1, keepdims=True), x.std(-1, keepdims=True)
    return (x - mean) / sd, mean[..., 0], sd[..., 0]


@functools.lru_cache(maxsize=4)
def _shape_grid(samples: int):
    """Cycles of eq. (2) at omega0 = 1 over the start grid: their states at phase zero, periods,
    scales and standardised ``x`` curves ``(K, M)``."""
    nu, b = (np.asarray(v, float).ravel() for v in np.meshgrid(_SHAPE_NU, _SHAPE_B))
    params = AsymmetricVdPParams(mu=jnp.asarray(nu), b=jnp.asarray(b), omega0=jnp.ones(nu.size))
    guess = 2 * np.pi * (1 + nu**2 / 16)
    y0 = jnp.asarray(np.stack([np.full(nu.size, 2.0), np.zeros(nu.size)], -1))
    cycle = find_limit_cycle(_field(params), y0, period=jnp.asarray(guess), steps_per_period=samples, throw=False)
    curves, _, _ = _standardise(np.asarray(cycle.orbit[:, :, 0]))
    return nu, b, cycle, curves


def fit_sensors(templates, period_s: float, config: FitConfig = SENSOR_FIT) -> SensorFit:
    """Fit eq. (2) to each template (``(S, M)``, one cycle from phase zero, sensor units) of
    period ``period_s``; returns the models with their isochron maps.

    ``phase_offset`` comes from the phase alignment of the fitted cycle to its template; the
    phase estimator's training refines it on the observer's own phases
    (:func:`cpgjax.phase.train_estimator`)."""
    templates = np.atleast_2d(np.asarray(templates, float))
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"fit_sensors: period_s must be a positive number of seconds, got {period_s}")
    if not np.all(np.isfinite(templates)) or templates.shape[1] < 16:
        raise ValueError(f"fit_sensors: templates must be finite, (S, M) with M >= 16, got shape {templates.shape}")
    flat = np.ptp(templates, axis=1) <= 1e-9 * (1 + np.abs(templates).max(axis=1))
    if np.any(flat):
        raise ValueError(f"fit_sensors: template(s) {np.flatnonzero(flat).tolist()} do not vary: nothing to fit")
    m = config.samples
    grid = np.arange(m) / m
    source = np.arange(templates.shape[1]) / templates.shape[1]
    curves = np.stack([np.interp(grid, source, row, period=1.0) for row in templates])
    target, mean, sd = _standardise(curves)
    nu, b, shapes, shape_curves = _shape_grid(m)
    errors = jax.vmap(lambda c: jax.vmap(lambda s: aligned_errors(s[:, None], c[:, None])[0][0])(shape_curves))(
        jnp.asarray(target)
    )
    errors = np.where(np.isfinite(np.asarray(errors)), np.asarray(errors), np.inf)
    best = np.argmin(errors, axis=1)  # (S,)
    x = np.asarray(shapes.orbit[:, :, 0])[best]
    x_mean, x_sd = x.mean(1), x.std(1)
    problems = _Problem(
        target=jnp.asarray(target),
        state_scale=jnp.asarray(np.asarray(shapes.scale)[best]),
        stiffness=jnp.ones(best.size),
    )
    u = {
        "log_nu": jnp.log(jnp.asarray(nu[best])),
        "b": jnp.asarray(b[best]),
        "log_period": jnp.log(jnp.asarray(np.asarray(shapes.period)[best]) / (2 * np.pi)) / _STEP,
        "y0": jnp.asarray(np.asarray(shapes.state)[best] / np.asarray(shapes.scale)[best]),
        "offset": jnp.asarray(-x_mean / x_sd),
        "log_scale": jnp.asarray(-np.log(x_sd)),
    }
    start_rms = np.sqrt(errors[np.arange(best.size), best]) * sd
    u, _, _, _ = minimise(_loss, u, None, problems, config)
    # a stiff periodicity penalty from the start stalls Adam in a narrow valley; a soft one
    # finds the shape but lets the orbit stretch off its own period: stiffen it afterwards
    stiff = dataclasses.replace(problems, stiffness=jnp.full(best.size, _STIFFEN))  # same shapes: compiled once
    u, history, _, plateau = minimise(_loss, u, None, stiff, config)
    shape, y_tau, tau_period, offset, scale = jax.vmap(_decode)(u, problems)
    omega0 = tau_period / period_s  # the time scale that gives the template's period
    params = AsymmetricVdPParams(mu=shape.mu * omega0, b=shape.b, omega0=omega0)
    y0 = y_tau * jnp.stack([jnp.ones_like(omega0), omega0], -1)
    cycle = find_limit_cycle(
        _field(params), y0, period=period_s, steps_per_period=m, settle_periods=config.settle_periods
    )
    readout = offset[:, None] + scale[:, None] * cycle.orbit[:, :, 0]
    mse, shift, aligned = aligned_cycles(readout[..., None], jnp.asarray(target)[..., None])
    multiplier = np.abs(np.asarray(cycle.leading_multiplier))
    on_period = np.abs(np.asarray(cycle.period) / period_s - 1) < 0.01
    converged = np.asarray(cycle.found) & (multiplier < 1) & on_period & plateau & np.isfinite(history[:, -1])
    failure = [_model_failure(i, cycle, multiplier, period_s, history, readout) for i in range(best.size)]
    maps = []
    for i in range(best.size):
        if failure[i] is None:
            try:
                one = isochron_map(jax.tree.map(lambda x, i=i: x[i], params), jax.tree.map(lambda x, i=i: x[i], cycle))
            except (ValueError, FloatingPointError, OverflowError) as err:
                failure[i] = f"isochron map failed ({err})"
            else:
                if np.all(np.isfinite(np.asarray(one.table))) and np.isfinite(float(one.error)):
                    maps.append(one)
                    continue
                failure[i] = "isochron map not finite"
        maps.append(None)
    filler = next((m for m in maps if m is not None), None)
    if filler is None:  # no sensor has a map: a placeholder of the right shape keeps the bank stackable
        filler = IsochronMap(
            lo=-jnp.ones(2),
            hi=jnp.ones(2),
            table=jnp.zeros((64, 64, 2)).at[..., 0].set(1.0),
            error=jnp.asarray(jnp.inf),
        )
    isochron = jax.tree.map(lambda *xs: jnp.stack(xs), *[filler if m is None else m for m in maps])
    model = SensorModel(
        oscillator=params,
        offset=jnp.asarray(mean) + jnp.asarray(sd) * offset,
        scale=scale * jnp.asarray(sd),
        phase_offset=jnp.mod(2 * jnp.pi * shift, 2 * jnp.pi),
        period=cycle.period,
        rms=jnp.sqrt(mse[:, 0]) * jnp.asarray(sd),
        isochron=isochron,
    )
    return SensorFit(
        model=model,
        templates=templates,
        cycles=np.asarray(aligned[..., 0]) * sd[:, None] + mean[:, None],
        orbit=np.asarray(cycle.orbit),
        start_rms=start_rms,
        multiplier=multiplier,
        converged=converged,
        failure=tuple(failure),
    )


def _model_failure(i, cycle, multiplier, period_s, history, readout) -> str | None:
    """Why sensor ``i``'s fitted model cannot serve an observer, or None: the checks of a model
    that trains on a real recording (a non-finite or missing cycle, an unstable one, a fit
    whose loss went non-finite)."""
    if not np.isfinite(history[i, -1]):
        return "fit diverged (non-finite loss)"
    orbit = np.asarray(cycle.orbit[i])
    if not (np.all(np.isfinite(orbit)) and np.all(np.isfinite(np.asarray(readout[i])))):
        return "non-finite cycle"
    if not np.isfinite(multiplier[i]):
        return "leading Floquet multiplier is NaN"
    if not bool(np.asarray(cycle.found)[i]):
        return "no oscillation (no limit cycle found)"
    if multiplier[i] >= 1:
        return f"leading Floquet multiplier {multiplier[i]:.3g} >= 1 (unstable cycle)"
    if np.ptp(orbit[:, 0]) <= 1e-6 * (1 + np.abs(orbit[:, 0]).max()):
        return "no oscillation (the cycle collapsed to a point)"
    off = abs(float(np.asarray(cycle.period)[i]) / period_s - 1)
    if not off < 0.05:
        return f"the model's period is {100 * off:.1f} % off the strides'"
    return None


def isochron_map(
    params: AsymmetricVdPParams, cycle, *, grid: int = 64, margin: float = 0.5, periods: int | None = None
) -> IsochronMap:
    """The asymptotic phase of eq. (2) with ``params`` (one oscillator) and its limit cycle
    ``cycle`` on a ``grid x grid`` lattice over the cycle's box widened by ``margin`` of its
    half-range on each side, all points integrated at once. ``periods`` (default: enough for
    the leading multiplier to shrink a deviation 1000-fold, 8 to 60) are simulated before
    each point is projected on the orbit."""
    if grid < 4:
        raise ValueError(f"isochron_map: grid must be >= 4, got {grid}")
    orbit = np.asarray(cycle.orbit)
    center = 0.5 * (orbit.max(0) + orbit.min(0))
    half = 0.5 * (orbit.max(0) - orbit.min(0)) * (1 + margin)
    lo, hi = center - half, center + half
    axes = [np.linspace(lo[i], hi[i], grid) for i in range(2)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    # off the cycle a large mu is stiff: take RK4 steps within its stability bound over the box
    # (|lambda dt| < 2.78 on the negative axis; 1.5 leaves room; a bound, so pessimistic), with
    # the cycle found again there
    mu, b, omega0 = (float(np.asarray(v)) for v in (params.mu, params.b, params.omega0))
    x, v = points[:, 0], points[:, 1]
    stiffness = np.max(np.abs(mu * (1 - b * x - x**2)) + np.abs(mu * (b + 2 * x) * v) + omega0**2)
    needed = min(float(cycle.period) * stiffness / 1.5, _MAX_ISOCHRON_STEPS)
    if needed > orbit.shape[0]:
        # steps from a ladder of powers of two, so that stiff sensors share compiled code
        finer = find_limit_cycle(
            _field(params),
            cycle.state,
            period=cycle.period,
            steps_per_period=orbit.shape[0] * 2 ** math.ceil(math.log2(needed / orbit.shape[0])),
            settle_periods=2,
            tol=1e-4,
            throw=False,
        )
        # where even that fails, grid points that diverge take their nearest neighbour's phase (below)
        cycle = finer if bool(finer.found) else cycle
    if periods is None:
        lead = float(np.asarray(cycle.leading_multiplier))
        if not math.isfinite(lead):
            raise ValueError(f"isochron_map: the cycle's leading multiplier is {lead}; set periods= or fix the model")
        lead = float(np.clip(abs(lead), 1e-6, 0.95))
        periods = int(np.clip(math.ceil(math.log(1e-3) / math.log(lead)), 8, 60))
    phase, distance = asymptotic_phase(_field(params), cycle, jnp.asarray(points, cycle.state.dtype), periods=periods)
    phase = np.asarray(phase, float)
    lost = ~np.isfinite(phase)  # a lane that diverged: the phase of the nearest finite grid point
    if lost.all():
        raise ValueError("isochron_map: every grid point diverged; the model is not a stable oscillator")
    if lost.any():
        near = np.argmin(np.linalg.norm((points[lost, None] - points[None, ~lost]) / half, axis=-1), axis=1)
        phase[lost] = phase[~lost][near]
    table = jnp.asarray(np.stack([np.cos(phase), np.sin(phase)], -1).reshape(grid, grid, 2), cycle.state.dtype)
    # the unstable focus inside the cycle has no phase: leave out its neighbourhood
    outside = np.linalg.norm((points - center) / (0.5 * (orbit.max(0) - orbit.min(0))), axis=1) >= 0.25
    error = jnp.max(jnp.where(jnp.asarray(outside), distance, 0.0))
    return IsochronMap(lo=jnp.asarray(lo), hi=jnp.asarray(hi), table=table, error=error)
