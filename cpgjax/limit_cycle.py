"""Periodic orbits, Floquet multipliers, asymptotic phase and recovery from perturbations.

Every function works on a *system*: a :class:`~cpgjax.network.HybridNetwork`, a
:class:`~cpgjax.network.SwitchedNetwork`, or a :class:`Field` (any smooth autonomous field
``f(t, y, params)`` of a state ``y`` of shape ``(d,)``, e.g. the Hopf oscillator). A leading batch
axis on a system's parameter arrays makes it a batch.

The flow is the fixed-step RK4 map of :func:`cpgjax.network_step` (or :func:`cpgjax.rk4_step`) with
``steps_per_period`` steps
of ``T / steps_per_period``. It is differentiable in the initial state, the period and the
parameters, in forward and reverse mode, so that

* :func:`find_limit_cycle` shoots: a Newton solve (optimistix) for a state on a Poincare section
  and the period ``T`` with ``flow_T(y) = y``, started from a simulated guess;
* the monodromy matrix is ``jax.jacfwd`` of the flow over one period, and its eigenvalues are
  the Floquet multipliers. For a switched network the flow is not smooth at the switching
  surface, and the multipliers need the saltation matrix of each switch. The RK4 step locates
  the switch inside the step and takes the rest of it with the other parameter set, so the
  switching time is a differentiable function of the state: differentiating the discrete flow
  includes the saltation matrices (the tests check it against finite differences of the
  event-located adaptive solve);
* gradients of a multiplier with respect to parameters go through the Newton solve by implicit
  differentiation (optimistix's ``ImplicitAdjoint``).

The phase of the cycle is ``2 pi t / T`` from the state returned by :func:`find_limit_cycle` (phase
zero: the reference coordinate crossing its section value downwards). Distances are measured in
the cycle's own scale: each state component divided by its half-range on the cycle, so the
distance of a state to the cycle is a fraction of the cycle's amplitude, whatever the units.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.sharding import Mesh
from jaxtyping import Array, ArrayLike

from .network import HybridNetwork, SwitchedNetwork
from .sharding import map_batch
from .simulate import _cast, _from_rows, _lanes_last, _rows_step, _to_rows, raise_for_lanes, rk4_step

__all__ = [
    "CycleStatus",
    "Field",
    "LimitCycle",
    "LimitCycleError",
    "Perturbations",
    "Recovery",
    "asymptotic_phase",
    "find_limit_cycle",
    "phase_response",
    "perturb",
    "recovery",
]


class CycleStatus(enum.IntEnum):
    """Outcome of :func:`find_limit_cycle` for one system."""

    FOUND = 0
    NO_OSCILLATION = 1  # fewer than two section crossings in the search window, or the solve found an
    # equilibrium (an orbit spanning less than 1e-3 of the simulated guess)
    NOT_CONVERGED = 2  # the Newton solve did not converge (or gave a period <= 0)
    DIVERGED = 3  # the simulated guess or the solve turned non-finite


class LimitCycleError(RuntimeError):
    """Raised by single-system calls of :func:`find_limit_cycle` that found no cycle."""


class Field(eqx.Module):
    """A smooth autonomous vector field ``field(t, y, params)`` of a state ``y`` of shape ``(d,)``.

    The field must broadcast over trailing axes of ``y`` (``y[0]`` may be an array of lanes), as
    the fields of :mod:`cpgjax.oscillators` do. A batch of fields carries one leading axis on
    every array leaf of ``params``.
    """

    field: Callable = eqx.field(static=True)
    params: Any

    @property
    def batch_shape(self) -> tuple[int, ...]:
        shapes = [x.shape for x in jax.tree.leaves(self.params) if eqx.is_array(x)]
        return max(shapes, key=len, default=())


System = HybridNetwork | SwitchedNetwork | Field


def __getattr__(name: str):
    """The continuation of cycles (:mod:`cpgjax.continuation`, which builds on this module), read
    from here on first use, so that the two modules do not import each other at load time."""
    if name in _CONTINUATION:
        from . import continuation

        return getattr(continuation, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_CONTINUATION = ("Branch", "BranchStatus", "FoldCurve", "continue_cycle", "continue_fold", "find_hopf", "locate")


def _is_network(system) -> bool:
    return isinstance(system, (HybridNetwork, SwitchedNetwork))


def _check_system(system, name: str) -> None:
    if not isinstance(system, (HybridNetwork, SwitchedNetwork, Field)):
        raise ValueError(f"{name}: system must be a network or a Field, got {type(system).__name__}")


def _stepper(system, vector: bool) -> tuple[Callable, Callable, Callable]:
    """``(to_carry, step, from_carry)``: the RK4 step of a system on a loop carry, and the
    conversions from and to the flat state (``(d,)``, or ``(d, L)`` lanes-last). Networks carry
    their state as rows, one array per component, which XLA fuses into few kernels per step
    (stacking the rows at every step makes a long loop about 30 times slower on CPU); with
    ``vector`` as two arrays ``(n, ...)`` of angles and velocities, whose derivatives compile
    many times faster (see :func:`cpgjax.network.accelerations`)."""
    if isinstance(system, Field):
        return (lambda y: y), (lambda y, dt: rk4_step(system.field, 0.0, y, dt, system.params)), (lambda y: y)
    n = system.n

    def to_rows(y):
        y = y.reshape((2, n) + y.shape[1:])
        return (y[0], y[1]) if vector else _to_rows(y)

    def from_rows(rows):
        y = jnp.stack(rows) if vector else _from_rows(rows)
        return y.reshape((2 * n,) + y.shape[2:])

    return to_rows, (lambda rows, dt: _rows_step(system, 0.0, rows, dt)), from_rows


def _advance(system, y: Array, dt, steps: int, *, remat: bool = False, vector: bool = True) -> Array:
    """``steps`` RK4 steps of ``dt`` seconds from the flat state ``y``. With ``remat`` each step is
    rematerialised (``jax.checkpoint``): linearising the loop then stores only the states, which
    cuts the compile time of a switched network's Newton solve about fourfold on CPU. ``vector``:
    the carry layout of :func:`_stepper` (rows for long runs of many lanes)."""
    to_carry, step, from_carry = _stepper(system, vector)
    if remat:
        step = jax.checkpoint(step)
    return from_carry(jax.lax.fori_loop(0, steps, lambda _, c: step(c, dt), to_carry(y)))


def _flow(system, y: Array, period, steps: int) -> Array:
    """The RK4 flow over ``period`` seconds in ``steps`` steps: the map whose fixed point is the
    cycle and whose derivative is the monodromy matrix."""
    return _advance(system, y, period / steps, steps, remat=True)


class LimitCycle(eqx.Module):
    """A periodic orbit (or a batch of them) found by :func:`find_limit_cycle`.

    ``state`` (shape ``batch + state_shape``) is the orbit's point at phase zero, on the Poincare
    section; ``period`` is in seconds; ``orbit`` (``batch + (steps_per_period,) + state_shape``)
    holds the states at phases ``2 pi k / steps_per_period``; ``scale`` is each component's
    half-range on the orbit (the unit of distances); ``monodromy`` (``batch + (d, d)``) the
    derivative of the flow over one period at ``state`` for the flattened state, and
    ``multipliers`` (``batch + (d,)``, complex) its eigenvalues, the Floquet multipliers.
    ``residual`` is the largest scaled mismatch ``|flow_T(state) - state| / scale``. Failed lanes
    hold NaN.
    """

    state: Array
    period: Array
    orbit: Array
    scale: Array
    monodromy: Array
    multipliers: Array
    residual: Array
    status: Array

    @property
    def leading_multiplier(self) -> Array:
        """Modulus of the largest nontrivial Floquet multiplier (the one nearest 1 is dropped):
        the factor by which the slowest perturbation shrinks per period."""
        m = self.multipliers
        trivial = jnp.argmin(jnp.abs(m - 1.0), axis=-1)
        mask = jax.nn.one_hot(trivial, m.shape[-1], dtype=bool)
        return jnp.max(jnp.where(mask, -jnp.inf, jnp.abs(m)), axis=-1)

    @property
    def found(self) -> Array:
        return self.status == CycleStatus.FOUND

    def raise_for_status(self) -> LimitCycle:
        """Raise :class:`LimitCycleError` naming the first lane without a cycle; return ``self``."""
        message = "find_limit_cycle: no cycle for {where}: {name}"
        raise_for_lanes(self.status, CycleStatus.FOUND, LimitCycleError, message, "the system")
        return self


def _finite_input(m: Array) -> tuple[Array, Array]:
    """Whether the matrix ``m`` is finite, and ``m`` with zeros in its place if not: what a linear
    algebra call of a batch is given. On CUDA (JAX 0.11) cuSolver fails the whole batched call on
    one NaN, so a single diverged lane would otherwise lose every lane's result; the caller sets
    that lane's outputs to NaN."""
    finite = jnp.all(jnp.isfinite(m))
    return finite, jnp.where(finite, m, 0)


def _eigvals(m: Array) -> Array:
    """Eigenvalues of one square matrix ``m`` (vmap it for a batch), complex, and NaN where ``m``
    is not finite. Sizes 1 and 2 are closed forms (differentiable, every backend); larger ones go
    to ``jnp.linalg.eigvals`` through :func:`_finite_input`."""
    cplx = jnp.result_type(m.dtype, jnp.complex64)
    if m.shape[-1] == 1:
        return m[0].astype(cplx)
    if m.shape[-1] == 2:
        half_trace = 0.5 * (m[0, 0] + m[1, 1])
        discriminant = half_trace**2 - (m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0])
        root = jnp.sqrt(discriminant.astype(cplx))
        return jnp.stack([half_trace + root, half_trace - root])
    finite, m = _finite_input(m)
    return jnp.where(finite, jnp.linalg.eigvals(m), jnp.nan)


def _section_index(system, reference: int | None) -> int:
    """Flat index of the section coordinate: the angle of a network's reference oscillator, or a
    field's state component."""
    if isinstance(system, Field):
        return 0 if reference is None else int(reference)
    if reference is None:
        reference = system.signal_index if isinstance(system, SwitchedNetwork) else 0
    if not 0 <= reference < system.n:
        raise ValueError(f"find_limit_cycle: reference={reference} is not an oscillator of {system.names}")
    return int(reference)


def _section_value(system, k: int):
    """The value the section coordinate crosses: the reference oscillator's offset, or zero."""
    if isinstance(system, Field):
        return 0.0
    return (system.negative if isinstance(system, SwitchedNetwork) else system).offset[k]


def _states(system, y: Array, dt, n: int, vector: bool = True, unroll: int = 1, remat: bool = False) -> Array:
    """``y`` and the ``n`` RK4 states after it, shape ``(n + 1,) + y.shape`` (``unroll`` steps
    per iteration of the loop: ``jax.lax.scan``'s)."""
    to_carry, step, from_carry = _stepper(system, vector)
    if remat:
        step = jax.checkpoint(step)

    def body(c, _):
        c = step(c, dt)
        return c, from_carry(c)

    return jnp.concatenate([y[None], jax.lax.scan(body, to_carry(y), None, length=n, unroll=unroll)[1]])


def _half_range(ys: Array) -> Array:
    """Each component's half-range over the states ``ys`` (``(T, d)``), kept above 1e-6 of the
    largest (a component that barely moves must not blow up the scaled distances)."""
    span = jnp.max(ys, 0) - jnp.min(ys, 0)
    return 0.5 * jnp.maximum(span, 1e-6 * jnp.max(span) + jnp.finfo(ys.dtype).tiny)


def _find_one(
    system, y0: Array, period_guess, *, steps: int, settle: int, search: int, k: int, tol: float, max_newton: int
):
    d = y0.size
    dtype = y0.dtype
    value = jnp.asarray(_section_value(system, k), dtype)
    dt = period_guess / steps
    y = _advance(system, y0.reshape(-1), dt, settle * steps)
    ys = _states(system, y, dt, search * steps)
    s = ys[:, k] - value
    down = (s[:-1] > 0) & (s[1:] <= 0)
    frac = s[:-1] / jnp.where(down, s[:-1] - s[1:], 1.0)
    index = jnp.arange(s.size - 1)
    last = jnp.max(jnp.where(down, index, -1))
    second = jnp.max(jnp.where(down & (index < last), index, -1))
    t_cross = (index + frac) * dt
    guess_period = t_cross[last] - t_cross[second]
    guess_state = ys[last] + frac[last] * (ys[last + 1] - ys[last])
    scale = jax.lax.stop_gradient(_half_range(ys))
    crossings = jnp.sum(down)

    free = np.array([i for i in range(d) if i != k])

    def unpack(z):
        state = jnp.zeros(d, dtype).at[free].set(z[:-1] * scale[free]).at[k].set(value)
        return state, z[-1] * period_guess

    def residual(z, system):
        state, period = unpack(z)
        return (_flow(system, state, period, steps) - state) / scale

    z0 = jnp.concatenate([guess_state[free] / scale[free], guess_period[None] / period_guess])
    z0 = jax.lax.stop_gradient(jnp.where(jnp.isfinite(z0), z0, 0.0))
    sol = optx.root_find(residual, optx.Newton(rtol=tol, atol=tol), z0, args=system, max_steps=max_newton, throw=False)
    state, period = unpack(sol.value)
    around = _states(system, state, period / steps, steps)  # the orbit, and flow_T(state) last
    orbit = around[:-1]
    mismatch = jnp.max(jnp.abs((around[-1] - state) / scale))
    monodromy = jax.jacfwd(lambda y: _flow(system, y, period, steps))(state)
    orbit_scale = _half_range(orbit)
    finite = jnp.all(jnp.isfinite(ys)) & jnp.all(jnp.isfinite(orbit)) & jnp.all(jnp.isfinite(monodromy))
    # an equilibrium is a fixed point of every flow_T: Newton may land there from a spiral
    oscillates = (crossings >= 2) & (jnp.max(orbit_scale) > 1e-3 * jnp.max(scale))
    converged = (sol.result == optx.RESULTS.successful) & (period > 0) & (mismatch < 1e3 * tol)
    status = jnp.where(
        ~finite,
        CycleStatus.DIVERGED,
        jnp.where(
            ~oscillates, CycleStatus.NO_OSCILLATION, jnp.where(converged, CycleStatus.FOUND, CycleStatus.NOT_CONVERGED)
        ),
    ).astype(jnp.int32)
    ok = status == CycleStatus.FOUND

    def masked(x):
        return jnp.where(ok, x, jnp.nan)

    shape = y0.shape
    return LimitCycle(
        state=masked(state).reshape(shape),
        period=masked(period),
        orbit=masked(orbit).reshape((steps,) + shape),
        scale=masked(orbit_scale).reshape(shape),
        monodromy=masked(monodromy),
        multipliers=masked(_eigvals(monodromy)),
        residual=masked(mismatch),
        status=status,
    )


def _batch_axes(system, y0: Array, state_ndim: int, name: str) -> tuple[int | None, int | None, int | None]:
    system_batch = system.batch_shape
    if len(system_batch) > 1:
        raise ValueError(f"{name}: systems take one batch axis, got batch shape {system_batch}")
    states_batched = y0.ndim == state_ndim + 1
    if y0.ndim not in (state_ndim, state_ndim + 1):
        raise ValueError(f"{name}: y0 has shape {y0.shape}; expected a state of {state_ndim} dims or a batch of them")
    if states_batched and system_batch and y0.shape[0] != system_batch[0]:
        raise ValueError(f"{name}: {y0.shape[0]} states for a batch of {system_batch[0]} systems")
    lanes = y0.shape[0] if states_batched else system_batch[0] if system_batch else None
    return (0 if system_batch else None), (0 if states_batched else None), lanes


def _state_ndim(system) -> int:
    return 2 if _is_network(system) else 1


@eqx.filter_jit
def _find(system, y0, period_guess, config: tuple, axes: tuple, mesh: Mesh | None):
    fn = lambda s, y, T: _find_one(s, y, T, **dict(config))  # noqa: E731
    if axes == (None, None):
        if mesh is not None:
            raise ValueError("find_limit_cycle: a mesh splits a batch; got one system and one state")
        return fn(system, y0, period_guess)
    # batched systems map every array leaf with a batch axis (a Field's scalars are shared)
    system_axes = jax.tree.map(lambda x: 0 if eqx.is_array(x) and x.ndim else None, system)
    in_axes = (system_axes if axes[0] is not None else None, axes[1], 0 if jnp.ndim(period_guess) else None)
    lanes = eqx.filter_vmap(fn, in_axes=in_axes)
    return map_batch(lanes, mesh, system, y0, period_guess, in_axes=(axes[0], axes[1], in_axes[2]))


def find_limit_cycle(
    system: System,
    y0: ArrayLike,
    *,
    period: ArrayLike | None = None,
    steps_per_period: int = 128,
    settle_periods: int = 30,
    reference: int | None = None,
    tol: float | None = None,
    max_newton: int = 40,
    dtype: str = "float32",
    throw: bool | None = None,
    mesh: Mesh | None = None,
) -> LimitCycle:
    """The periodic orbit that the flow from ``y0`` settles on, by shooting.

    Integrates ``settle_periods`` guessed periods from ``y0``, then four more, and takes the last
    two downward crossings of the Poincare section as the guess of the period and of the state
    at phase zero; a Newton solve (optimistix) then finds the state on the section and the period
    ``T`` with ``flow_T(state) = state`` (the section coordinate is held fixed, so the unknowns
    are the other ``d - 1`` components and ``T``).

    Args:
        system: a network or a :class:`Field`; a leading batch axis on its parameters is a batch.
        y0: a state (``(2, n)`` for networks, ``(d,)`` for fields) or a batch of them.
        period: the guessed period in seconds (a scalar or one per lane). Default for networks:
            ``2 pi / Omega`` of the reference oscillator; required for fields.
        steps_per_period: RK4 steps per period of the flow (and samples of ``orbit``).
        reference: the section. Networks: the oscillator whose angle crosses its offset
            downwards at phase zero (default: the switching oscillator of a switched network,
            else oscillator 0); away from the switching surface, so that the flow is smooth at
            the section. Fields: the state component crossing zero downwards (default 0).
        tol: Newton tolerance on the scaled unknowns (default 1e-10 in float64, 1e-5 in float32;
            float32 networks of a dozen oscillators may need 1e-4, as :mod:`cpgjax.fit` uses).
        dtype: ``"float32"`` or ``"float64"`` (needs ``jax_enable_x64``).
        throw: raise :class:`LimitCycleError` if no cycle is found. Default: raise for a single
            system, return per-lane :class:`CycleStatus` for a batch.
        mesh: split a batch over this mesh's devices (:func:`cpgjax.sharding.batch_mesh`).
    """
    _check_system(system, "find_limit_cycle")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"find_limit_cycle: dtype must be 'float32' or 'float64', got {dtype!r}")
    if dtype == "float64" and not jax.config.read("jax_enable_x64"):
        raise ValueError("find_limit_cycle: dtype='float64' needs jax.config.update('jax_enable_x64', True)")
    for key, value, low in (
        ("steps_per_period", steps_per_period, 8),
        ("settle_periods", settle_periods, 0),
        ("max_newton", max_newton, 1),
    ):
        if int(value) != value or value < low:
            raise ValueError(f"find_limit_cycle: {key} must be an integer >= {low}, got {value}")
    y0 = jnp.asarray(y0, dtype)
    state_ndim = _state_ndim(system)
    if _is_network(system) and y0.shape[-2:] != (2, system.n):
        raise ValueError(f"find_limit_cycle: y0 has shape {y0.shape}; expected (2, {system.n}) or (B, 2, {system.n})")
    axes = _batch_axes(system, y0, state_ndim, "find_limit_cycle")
    k = _section_index(system, reference)
    d = int(np.prod(y0.shape[-state_ndim:]))
    if not 0 <= k < d:
        raise ValueError(f"find_limit_cycle: reference={reference} is not a component of a state of size {d}")
    if period is None:
        if not _is_network(system):
            raise ValueError("find_limit_cycle: a Field needs a period guess, got period=None")
        nets = (system.negative, system.positive) if isinstance(system, SwitchedNetwork) else (system,)
        period = 2 * math.pi / (sum(net.Omega[..., k] for net in nets) / len(nets))
    period = jnp.asarray(period, dtype)
    if period.shape not in ((), (axes[2],)):
        raise ValueError(
            f"find_limit_cycle: period has shape {period.shape}; expected () or ({axes[2]},), one per lane"
        )
    if not isinstance(period, jax.core.Tracer) and not np.all(np.asarray(period) > 0):
        raise ValueError(f"find_limit_cycle: period guesses must be > 0 s, got {period}")
    tol = (1e-10 if dtype == "float64" else 1e-5) if tol is None else float(tol)
    config = (
        ("steps", int(steps_per_period)),
        ("settle", int(settle_periods)),
        ("search", 4),
        ("k", k),
        ("tol", tol),
        ("max_newton", int(max_newton)),
    )
    cycle = _find(_cast(system, dtype), y0, period, config, axes[:2], mesh)
    if throw if throw is not None else axes[2] is None:
        cycle.raise_for_status()
    return cycle


class Recovery(eqx.Module):
    """How perturbed states return to a limit cycle (:func:`recovery`), one entry per lane.

    ``time_periods``: the time, in periods of the cycle, after which the distance to the orbit
    stays within ``tol`` (NaN if it never does within the run; 0 if it starts within);
    ``phase``: the asymptotic phase of the start (radians in ``[0, 2 pi)``); ``phase_shift``:
    ``phase - phase0`` wrapped to ``(-pi, pi]`` (NaN without ``phase0``); ``final_distance``: the
    distance to the orbit at the end of the run, in units of the cycle's scale; ``distance``: the
    distance at every check, ``(checks + 1, lanes)``, if kept; ``ok``: the lane stayed finite.
    """

    time_periods: Array
    recovered: Array
    phase: Array
    phase_shift: Array
    final_distance: Array
    distance: Array | None
    ok: Array


class Perturbations(eqx.Module):
    """Perturbed states drawn by :func:`perturb`: ``state`` (``(m,) + state_shape``) is the orbit
    point at ``phase`` (radians, on the orbit's sample grid) plus ``magnitude`` times the unit
    ``direction`` (flattened, ``(m, d)``) in the cycle's scale."""

    state: Array
    phase: Array
    direction: Array
    magnitude: Array


def perturb(
    cycle: LimitCycle,
    key: Array,
    num: int,
    *,
    magnitude: tuple[float, float] = (0.05, 0.5),
    components: ArrayLike | None = None,
) -> Perturbations:
    """An ensemble of ``num`` perturbations of one cycle, sampled over the phase of the cycle
    (uniform over its samples), the direction (uniform on the unit sphere of the scaled state,
    restricted to the flat ``components`` if given, e.g. the angles only) and the magnitude
    (uniform in ``magnitude``, in fractions of the cycle's scale)."""
    if cycle.status.ndim:
        raise ValueError(f"perturb: needs one cycle, got a batch of shape {cycle.status.shape}")
    low, high = (float(m) for m in magnitude)
    if not 0 <= low <= high:
        raise ValueError(f"perturb: magnitude must be (low, high) with 0 <= low <= high, got {magnitude}")
    steps = cycle.orbit.shape[0]
    shape = cycle.state.shape
    d = int(np.prod(shape))
    mask = np.ones(d, bool)
    if components is not None:
        mask = np.zeros(d, bool)
        index = np.asarray(components, int).reshape(-1)
        if index.size == 0 or np.any((index < 0) | (index >= d)):
            raise ValueError(f"perturb: components must be flat indices in [0, {d}), got {components}")
        mask[index] = True
    k_phase, k_dir, k_mag = jax.random.split(key, 3)
    j = jax.random.randint(k_phase, (num,), 0, steps)
    direction = jax.random.normal(k_dir, (num, d), cycle.state.dtype) * mask[None]
    direction = direction / jnp.linalg.norm(direction, axis=-1, keepdims=True)
    size = jax.random.uniform(k_mag, (num,), cycle.state.dtype, low, high)
    base = cycle.orbit.reshape(steps, d)[j]
    state = base + size[:, None] * direction * cycle.scale.reshape(1, d)
    return Perturbations(
        state=state.reshape((num,) + shape),
        phase=2 * jnp.pi * j.astype(state.dtype) / steps,
        direction=direction,
        magnitude=size,
    )


def _project(orbit: Array, scale: Array, y: Array) -> tuple[Array, Array]:
    """Scaled distance from lanes ``y`` (``(d, L)``) to the orbit (``orbit`` ``(N, d, L | 1)``,
    ``scale`` ``(d, L | 1)``) and the phase (radians) of the closest point: the nearest sample,
    refined on the two chords next to it (the polygon through the samples is within
    ``pi^2 / (2 N^2)`` of a circular cycle of radius 1)."""
    steps = orbit.shape[0]
    j = jnp.argmin(jnp.sum(((y[None] - orbit) / scale[None]) ** 2, axis=1), axis=0)
    lanes = jnp.arange(y.shape[-1]) if orbit.shape[-1] > 1 else jnp.zeros(y.shape[-1], int)

    def sample(index):
        return orbit[index % steps, :, lanes].T / scale  # (d, L)

    p = y / scale
    best_d, best_phase = None, None
    for a in (j - 1, j):
        o_a, o_b = sample(a), sample(a + 1)
        chord = o_b - o_a
        u = jnp.clip(jnp.sum((p - o_a) * chord, 0) / jnp.maximum(jnp.sum(chord**2, 0), 1e-30), 0.0, 1.0)
        dist = jnp.sqrt(jnp.sum((p - o_a - u[None] * chord) ** 2, 0))
        phase = 2 * jnp.pi * jnp.mod(a + u, steps) / steps
        if best_d is None:
            best_d, best_phase = dist, phase
        else:
            better = dist < best_d
            best_d, best_phase = jnp.where(better, dist, best_d), jnp.where(better, phase, best_phase)
    return best_d, best_phase


def _lanes(system, batched: bool):
    if isinstance(system, Field):
        return system  # its params broadcast against lanes-last states as they are
    return _lanes_last(system, batched)


def _evolve(system, cycle: LimitCycle, y0: Array, phase0, *, periods: int, checks: int, tol: float, keep: bool):
    lanes = y0.shape[0]
    d = int(np.prod(y0.shape[1:]))
    batched = bool(cycle.period.ndim)
    steps = cycle.orbit.shape[1 if batched else 0]
    orbit = cycle.orbit.reshape((-1, steps, d) if batched else (1, steps, d))
    orbit = jnp.moveaxis(orbit, 0, -1)  # (N, d, L | 1)
    scale = jnp.moveaxis(cycle.scale.reshape(-1, d), 0, -1)  # (d, L | 1)
    dt = cycle.period / steps
    system = _lanes(system, batched)
    y = jnp.moveaxis(y0.reshape(lanes, d), 0, -1)
    per_check = steps // checks

    def check(carry, i):
        y, last_out, alive = carry
        y = _advance(system, y, dt, per_check, vector=False)
        alive = alive & jnp.all(jnp.isfinite(y), axis=0)
        dist, _ = _project(orbit, scale, y)
        last_out = jnp.where(dist > tol, i, last_out)
        return (y, last_out, alive), dist if keep else None

    dist0, _ = _project(orbit, scale, y)
    carry = (y, jnp.where(dist0 > tol, 0, -1), jnp.all(jnp.isfinite(y), axis=0))
    (y, last_out, alive), dists = jax.lax.scan(check, carry, jnp.arange(1, periods * checks + 1))
    final_distance, phase = _project(orbit, scale, y)
    recovered = alive & (last_out < periods * checks)
    time = jnp.where(recovered, (last_out + 1).astype(y.dtype) / checks, jnp.nan)
    shift = jnp.mod(phase - phase0 + jnp.pi, 2 * jnp.pi) - jnp.pi
    shift = jnp.where(shift == -jnp.pi, jnp.pi, shift)
    nan = jnp.where(alive, 0.0, jnp.nan)
    return Recovery(
        time_periods=time,
        recovered=recovered,
        phase=phase + nan,
        phase_shift=shift + nan,
        final_distance=final_distance + nan,
        distance=jnp.concatenate([dist0[None], dists]) if keep else None,
        ok=alive,
    )


@eqx.filter_jit
def _recover(system, cycle: LimitCycle, y0: Array, phase0, settings: tuple, mesh: Mesh | None):
    """:func:`_evolve` on one device, or with its lanes split over ``mesh``."""
    if mesh is None:
        return _evolve(system, cycle, y0, phase0, **dict(settings))

    def lanes_first(system, cycle, y0, phase0):  # map_batch splits leading axes; distance has lanes last
        result = _evolve(system, cycle, y0, phase0, **dict(settings))
        return result if result.distance is None else eqx.tree_at(lambda r: r.distance, result, result.distance.T)

    per_lane = 0 if cycle.period.ndim else None  # a batch of systems and cycles, one per lane
    result = map_batch(lanes_first, mesh, system, cycle, y0, phase0, in_axes=(per_lane, per_lane, 0, 0))
    return result if result.distance is None else eqx.tree_at(lambda r: r.distance, result, result.distance.T)


def _check_lanes(system, cycle: LimitCycle, y0: Array, name: str) -> Array:
    _check_system(system, name)
    shape = cycle.state.shape[cycle.period.ndim :]
    y0 = jnp.asarray(y0, cycle.state.dtype)
    if y0.shape[1:] != shape:
        raise ValueError(f"{name}: states have shape {y0.shape}; expected (lanes,) + {shape}")
    if cycle.period.ndim and cycle.period.shape[0] != y0.shape[0]:
        raise ValueError(f"{name}: a batch of {cycle.period.shape[0]} cycles for {y0.shape[0]} states")
    if system.batch_shape != cycle.period.shape:
        raise ValueError(f"{name}: system batch {system.batch_shape} differs from cycle batch {cycle.period.shape}")
    if not isinstance(cycle.status, jax.core.Tracer) and not np.all(np.asarray(cycle.status) == CycleStatus.FOUND):
        raise ValueError(f"{name}: the cycle was not found (status {np.asarray(cycle.status)})")
    return y0


def recovery(
    system: System,
    cycle: LimitCycle,
    y0: ArrayLike,
    *,
    phase0: ArrayLike | None = None,
    periods: int = 40,
    tol: float = 0.02,
    checks_per_period: int = 16,
    keep_distance: bool = False,
    mesh: Mesh | None = None,
) -> Recovery:
    """Integrate perturbed states ``y0`` (``(lanes,) + state_shape``) for ``periods`` periods of
    the cycle and measure their return: the distance to the orbit (to the polygon through its
    samples, in the cycle's scale) every ``1 / checks_per_period`` of a period, the time after which it
    stays within ``tol``, and the asymptotic phase (and its shift from ``phase0``, the phase at
    which each perturbation was applied, e.g. :attr:`Perturbations.phase`).

    ``system`` and ``cycle`` are one system and its cycle, or batches whose lanes match ``y0``
    one to one. The flow is the cycle's own RK4 map (``steps_per_period`` steps of ``T / steps``),
    so the orbit samples are exactly invariant under it. Lanes run on the minor axis, as in
    :func:`cpgjax.simulate`'s ``rk4`` path. With ``mesh`` (:func:`cpgjax.sharding.batch_mesh`),
    the lanes are split over its devices.
    """
    y0 = _check_lanes(system, cycle, y0, "recovery")
    system = _cast(system, y0.dtype)  # integrate in the cycle's dtype, whatever the system's
    steps = cycle.orbit.shape[cycle.period.ndim]
    if int(periods) != periods or periods < 1:
        raise ValueError(f"recovery: periods must be a positive integer, got {periods}")
    if checks_per_period < 1 or steps % checks_per_period:
        raise ValueError(f"recovery: checks_per_period={checks_per_period} must divide steps_per_period={steps}")
    if not tol > 0:
        raise ValueError(f"recovery: tol must be > 0, got {tol}")
    phase0 = jnp.full(y0.shape[:1], jnp.nan, y0.dtype) if phase0 is None else jnp.asarray(phase0, y0.dtype)
    settings = (
        ("periods", int(periods)),
        ("checks", int(checks_per_period)),
        ("tol", float(tol)),
        ("keep", keep_distance),
    )
    return _recover(system, cycle, y0, phase0, settings, mesh)


def asymptotic_phase(system: System, cycle: LimitCycle, y: ArrayLike, *, periods: int = 20) -> tuple[Array, Array]:
    """Asymptotic phase (radians in ``[0, 2 pi)``) of states ``y`` (``(lanes,) + state_shape``):
    the phase of the cycle point that each converges to. Integrates whole periods and projects
    the end state on the orbit; also returns that end state's remaining distance to the orbit,
    which bounds the phase error (raise ``periods`` where it is not small). The level sets of
    the phase over a grid are the isochrons."""
    out = recovery(system, cycle, y, periods=periods, checks_per_period=1)
    return out.phase, out.final_distance


def phase_response(system: System, cycle: LimitCycle, kick: ArrayLike, *, periods: int = 20) -> tuple[Array, Array]:
    """Phase response by direct perturbation: the state ``kick`` (``state_shape``, in the
    system's units) is added at each orbit sample, and the asymptotic phase shift (radians in
    ``(-pi, pi]``) is measured. Returns ``(phase, shift)``, both ``(steps_per_period,)``; the
    infinitesimal phase response curve is ``shift / |kick|`` for small kicks."""
    if cycle.status.ndim:
        raise ValueError(f"phase_response: needs one cycle, got a batch of shape {cycle.status.shape}")
    kick = jnp.asarray(kick, cycle.state.dtype)
    if kick.shape != cycle.state.shape:
        raise ValueError(f"phase_response: kick has shape {kick.shape}; expected {cycle.state.shape}")
    steps = cycle.orbit.shape[0]
    phase = 2 * jnp.pi * jnp.arange(steps, dtype=kick.dtype) / steps
    out = recovery(system, cycle, cycle.orbit + kick[None], phase0=phase, periods=periods, checks_per_period=1)
    return phase, out.phase_shift
