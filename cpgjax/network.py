"""Coupled networks of hybrid van der Pol-Rayleigh oscillators, Pina Filho & Dutra eqs. (5), (11).

A network state has shape ``(2, n)``: row 0 holds the angles ``theta_i``, row 1 the angular
velocities ``theta_i'``. Oscillator ``i`` obeys (eq. 11, with the same-frequency coupling of eq. 5)::

    theta_i'' = eps_i (1 - p_i x_i^2) theta_i' + delta_i (1 - q_i theta_i'^2) theta_i'
                - Omega_i^2 x_i
                + sum_j c_velocity[i, j] (theta_i' - theta_j')
                + sum_j c_product[i, j] theta_j' x_j
                + sum_e c_mixed[e] theta_j' x_k   (edges e = (i, j, k) of ``mixed``),
    x_i = theta_i - theta_i0

Zero entries of the coupling matrices are absent edges, so any coupling graph is a pair of
``(n, n)`` matrices. ``mixed`` extends eq. (11)'s product coupling to two different sources
``j != k``: the product of oscillators at ``n_j omega`` and ``n_k omega`` forces at
``(n_j + n_k) omega`` and ``|n_j - n_k| omega``, which locks an oscillator at three times the gait
frequency to those at one and two times it (eq. 11 alone only doubles frequencies).

A :class:`SwitchedNetwork` holds two parameter sets and selects one by the sign of a scheduling
signal (the velocity or angle of one oscillator): the paper's two half-cycles
of Table 2, selected by the sign of the hip velocity.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from .oscillators import hybrid_acceleration

__all__ = [
    "HybridNetwork",
    "SwitchedNetwork",
    "convert_units",
    "schedule_rate",
    "schedule_signal",
    "time_scale",
    "vector_field",
]

UNITS = ("deg", "rad")


class HybridNetwork(eqx.Module):
    """Parameters of ``n`` coupled hybrid oscillators (Pina Filho & Dutra eq. 11).

    Vectors have shape ``(n,)`` and coupling matrices ``(n, n)``; a batch of networks carries a
    leading batch axis on every array (``(B, n)``, ``(B, n, n)``). ``unit`` is the angle unit of
    ``offset`` and of the states the network integrates (``"deg"`` or ``"rad"``); time is in
    seconds. ``mixed`` (static) lists edges ``(i, j, k)``, each adding ``c_mixed[e] theta_j' x_k``
    to oscillator ``i``; ``c_mixed`` has shape ``(..., len(mixed))``.
    """

    eps: Array
    p: Array
    delta: Array
    q: Array
    Omega: Array
    offset: Array
    c_velocity: Array
    c_product: Array
    c_mixed: Array
    names: tuple[str, ...] = eqx.field(static=True)
    unit: str = eqx.field(static=True, default="deg")
    mixed: tuple[tuple[int, int, int], ...] = eqx.field(static=True, default=())

    def __init__(
        self,
        *,
        eps: ArrayLike,
        p: ArrayLike,
        delta: ArrayLike,
        q: ArrayLike,
        Omega: ArrayLike,
        offset: ArrayLike,
        c_velocity: ArrayLike | None = None,
        c_product: ArrayLike | None = None,
        mixed: tuple[tuple[int, int, int], ...] = (),
        c_mixed: ArrayLike | None = None,
        names: tuple[str, ...] | None = None,
        unit: str = "deg",
    ):
        vectors = {
            "eps": eps,
            "p": p,
            "delta": delta,
            "q": q,
            "Omega": Omega,
            "offset": offset,
        }
        vectors = {k: jnp.asarray(v) for k, v in vectors.items()}
        n = vectors["eps"].shape[-1] if vectors["eps"].ndim else 0
        if n == 0:
            raise ValueError(f"HybridNetwork: eps must have shape (..., n), got {vectors['eps'].shape}")
        for key, value in vectors.items():
            if value.shape != vectors["eps"].shape:
                raise ValueError(
                    f"HybridNetwork: {key} has shape {value.shape}, expected {vectors['eps'].shape} like eps"
                )
        matrix_shape = vectors["eps"].shape + (n,)
        zero = jnp.zeros(matrix_shape, vectors["eps"].dtype)
        matrices = {"c_velocity": c_velocity, "c_product": c_product}
        for key, value in matrices.items():
            value = zero if value is None else jnp.asarray(value)
            if value.shape != matrix_shape:
                raise ValueError(f"HybridNetwork: {key} has shape {value.shape}, expected {matrix_shape}")
            matrices[key] = value
        mixed = check_mixed(mixed, n, "HybridNetwork")
        c_mixed = jnp.zeros(vectors["eps"].shape[:-1] + (len(mixed),)) if c_mixed is None else jnp.asarray(c_mixed)
        if c_mixed.shape != vectors["eps"].shape[:-1] + (len(mixed),):
            raise ValueError(
                f"HybridNetwork: c_mixed has shape {c_mixed.shape}, expected"
                f" {vectors['eps'].shape[:-1] + (len(mixed),)} (one value per mixed edge)"
            )
        matrices["c_mixed"] = c_mixed
        names = tuple(f"x{i}" for i in range(n)) if names is None else tuple(names)
        if len(names) != n:
            raise ValueError(f"HybridNetwork: {len(names)} names {names} for {n} oscillators")
        if unit not in UNITS:
            raise ValueError(f"HybridNetwork: unit must be one of {UNITS}, got {unit!r}")
        for key, value in {**vectors, **matrices}.items():
            setattr(self, key, value)
        self.names = names
        self.unit = unit
        self.mixed = mixed

    @property
    def n(self) -> int:
        """Number of oscillators."""
        return len(self.names)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading batch shape of the parameter arrays (``()`` for a single network)."""
        return self.eps.shape[:-1]


def check_mixed(mixed, n: int, name: str) -> tuple[tuple[int, int, int], ...]:
    """Validate the mixed-product edges ``(i, j, k)`` (term ``c theta_j' x_k`` in oscillator i)."""
    edges = tuple(tuple(int(v) for v in edge) for edge in mixed)
    for edge in edges:
        if len(edge) != 3 or not all(0 <= v < n for v in edge):
            raise ValueError(f"{name}: mixed edge {edge} must be three oscillator indices in [0, {n})")
        if edge[1] == edge[2]:
            raise ValueError(f"{name}: mixed edge {edge} has j == k; that term is c_product[{edge[0]}, {edge[1]}]")
    if len(set(edges)) != len(edges):
        raise ValueError(f"{name}: mixed edges {edges} repeat an edge")
    return edges


class SwitchedNetwork(eqx.Module):
    """Two parameter sets of one network, selected by the sign of a scheduling signal.

    ``negative`` is active while the signal is below zero, ``positive`` while it is at or above
    zero. The signal is the ``signal`` (``"velocity"`` or ``"angle"``) of oscillator
    ``signal_index``. For the paper's CPG the signal is the hip velocity: the first half-cycle of
    Table 2 (``0 < omega t <= pi``, hip velocity negative) is ``negative``.

    ``switch_phase`` (radians, one value per network, default 0) moves the switches along the
    cycle of a velocity signal: the signal becomes
    ``cos(phi) theta_s' + sin(phi) Omega_s (theta_s - theta_s0)`` (``Omega_s`` and ``theta_s0`` of
    the ``negative`` set), a line through the centre of the oscillator's phase plane turned by
    ``phi``. On a cycle ``theta_s = theta_s0 + A cos(omega t)`` with ``Omega_s = omega`` it is
    ``-A omega sin(omega t - phi)``: both switches come ``phi / omega`` seconds later.
    """

    negative: HybridNetwork
    positive: HybridNetwork
    signal_index: int = eqx.field(static=True)
    signal: str = eqx.field(static=True, default="velocity")
    switch_phase: Array = eqx.field(default=None, converter=lambda x: x if x is None else jnp.asarray(x, float))

    def __check_init__(self):
        a, b = self.negative, self.positive
        if (a.names, a.unit, a.mixed) != (b.names, b.unit, b.mixed):
            raise ValueError(
                "SwitchedNetwork: both parameter sets need the same names, unit and mixed edges, got "
                f"{a.names}/{a.unit}/{a.mixed} and {b.names}/{b.unit}/{b.mixed}"
            )
        if a.batch_shape != b.batch_shape:
            raise ValueError(f"SwitchedNetwork: batch shapes differ: {a.batch_shape} and {b.batch_shape}")
        if not 0 <= self.signal_index < a.n:
            raise ValueError(f"SwitchedNetwork: signal_index={self.signal_index} is not an oscillator of {a.names}")
        if self.signal not in ("velocity", "angle"):
            raise ValueError(f"SwitchedNetwork: signal must be 'velocity' or 'angle', got {self.signal!r}")
        if self.switch_phase is not None and self.signal != "velocity":
            raise ValueError("SwitchedNetwork: switch_phase needs signal='velocity'")

    @property
    def names(self) -> tuple[str, ...]:
        return self.negative.names

    @property
    def unit(self) -> str:
        return self.negative.unit

    @property
    def n(self) -> int:
        return self.negative.n

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.negative.batch_shape

    def select(self, mode: ArrayLike) -> HybridNetwork:
        """The active parameter set: ``positive`` where ``mode`` is true, else ``negative``."""
        mode = jnp.asarray(mode)

        def pick(a, b):
            # mode is a scalar, or one flag per lane of lanes-last parameters (trailing axis)
            return jnp.where(jnp.expand_dims(mode, tuple(range(a.ndim - mode.ndim))), b, a)

        return jax.tree.map(pick, self.negative, self.positive)


def schedule_signal(network: SwitchedNetwork, y) -> Array:
    """The scheduling signal of a switched network at state ``y``: an array ``(2, n, ...)`` or
    the rows ``(thetas, dthetas)`` of the fixed-step integrator."""
    i = network.signal_index
    if network.signal == "angle":
        return y[0][i]
    if network.switch_phase is None:
        return y[1][i]
    phi, ref = network.switch_phase, network.negative
    return jnp.cos(phi) * y[1][i] + jnp.sin(phi) * ref.Omega[i] * (y[0][i] - ref.offset[i])


def schedule_rate(network: SwitchedNetwork, dy) -> Array:
    """The rate of change of the scheduling signal for a state derivative ``dy`` (same layouts as
    :func:`schedule_signal`): the signal is affine in the state, so this is its linear part."""
    i = network.signal_index
    if network.signal == "angle":
        return dy[0][i]
    if network.switch_phase is None:
        return dy[1][i]
    phi = network.switch_phase
    return jnp.cos(phi) * dy[1][i] + jnp.sin(phi) * network.negative.Omega[i] * dy[0][i]


def accelerations(net: HybridNetwork, theta, dtheta):
    """Eq. (11) with the coupling of eq. (5).

    Two layouts. Rows: ``theta`` and ``dtheta`` are sequences of ``n`` arrays of one shape
    (scalars, or one value per lane), ``net``'s entries ``net.eps[i]``, ``net.c_velocity[i][j]``...
    broadcast against them (for lanes-last batches they carry the lanes as their last axis), and
    the ``n`` accelerations come back as a tuple, oscillator by oscillator: XLA fuses a whole
    integration step of rows into a few kernels, the fastest layout for long runs. Vectors:
    ``theta`` and ``dtheta`` are arrays ``(n, ...)`` and so is the result; a handful of array
    operations whatever ``n``, which keeps the derivative of a long loop quick to compile (the
    fitting engine's layout).
    """
    if not isinstance(theta, (tuple, list)):
        return _accelerations_vector(net, theta, dtheta)
    n = len(theta)
    x = [theta[j] - net.offset[j] for j in range(n)]
    out = []
    for i in range(n):
        a = hybrid_acceleration(
            theta[i], dtheta[i], net.eps[i], net.p[i], net.delta[i], net.q[i], net.Omega[i], net.offset[i]
        )
        for j in range(n):
            if j != i:  # eq. (5): c_ij (theta_i' - theta_j'); eq. (11): c_ij theta_j' (theta_j - theta_j0)
                a = a + net.c_velocity[i][j] * (dtheta[i] - dtheta[j])
            a = a + net.c_product[i][j] * dtheta[j] * x[j]
        out.append(a)
    for e, (i, j, k) in enumerate(net.mixed):
        out[i] = out[i] + net.c_mixed[e] * dtheta[j] * x[k]
    return tuple(out)


def _accelerations_vector(net: HybridNetwork, theta: Array, dtheta: Array) -> Array:
    n = theta.shape[0]
    x = theta - net.offset
    off = jnp.reshape(1.0 - jnp.eye(n, dtype=theta.dtype), (n, n) + (1,) * (theta.ndim - 1))
    cv = net.c_velocity * off
    a = hybrid_acceleration(theta, dtheta, net.eps, net.p, net.delta, net.q, net.Omega, net.offset)
    a = a + jnp.sum(cv, 1) * dtheta - jnp.einsum("ij...,j...->i...", cv, dtheta)
    a = a + jnp.einsum("ij...,j...->i...", net.c_product, dtheta * x)
    if net.mixed:
        i, j, k = (np.asarray(v) for v in zip(*net.mixed, strict=True))
        a = a.at[i].add(net.c_mixed * dtheta[j] * x[k])
    return a


def vector_field(t, y: Array, network: HybridNetwork | SwitchedNetwork) -> Array:
    """Right-hand side ``dy/dt`` of a network at state ``y`` of shape ``(2, n)``.

    Diffrax signature: ``diffrax.ODETerm(vector_field)`` with ``args=network``. For a switched
    network this is the discontinuous field (the parameter set follows the sign of the signal at
    ``y``); :func:`cpgjax.simulate` integrates it with event location at the switches.
    """
    if isinstance(network, SwitchedNetwork):
        network = network.select(schedule_signal(network, y) >= 0)
    n = y.shape[1]
    acc = accelerations(network, [y[0, i] for i in range(n)], [y[1, i] for i in range(n)])
    return jnp.stack([y[1], jnp.stack(acc)])


def _rescale(network, scales: dict, **static):
    """``network`` with each field of ``scales`` multiplied by its factor (in both parameter sets
    of a switched network) and the static fields of ``static`` replaced."""
    if isinstance(network, SwitchedNetwork):
        halves = {h: _rescale(getattr(network, h), scales, **static) for h in ("negative", "positive")}
        return dataclasses.replace(network, **halves)
    return dataclasses.replace(network, **{k: getattr(network, k) * f for k, f in scales.items()}, **static)


def convert_units(network: HybridNetwork | SwitchedNetwork, unit: str) -> HybridNetwork | SwitchedNetwork:
    """The same network with angles in ``unit`` (``"deg"`` or ``"rad"``).

    Offsets scale with the angle unit, ``p`` and ``q`` with its inverse square and ``c_product``
    and ``c_mixed`` with its inverse (their terms are quadratic in angles); eps, delta, Omega and
    ``c_velocity`` are unit-free. Trajectories of the converted network are those of the original
    in the new unit.
    """
    if unit not in UNITS:
        raise ValueError(f"convert_units: unit must be one of {UNITS}, got {unit!r}")
    if unit == network.unit:
        return network
    s = math.pi / 180.0 if unit == "rad" else 180.0 / math.pi  # new units per old unit
    scales = {"p": s**-2, "q": s**-2, "offset": s, "c_product": 1 / s, "c_mixed": 1 / s}
    return _rescale(network, scales, unit=unit)


def time_scale(network: HybridNetwork | SwitchedNetwork, factor: ArrayLike) -> HybridNetwork | SwitchedNetwork:
    """The network whose trajectories are ``theta(factor * t)``: the same cycle ``factor`` times
    faster (a new gait frequency with unchanged waveform).

    Exact for eq. (11): eps, delta, Omega and the couplings are rates and scale with ``factor``;
    ``q`` multiplies a squared velocity and scales with ``factor ** -2``; p, offsets and the
    switch phase are unchanged. States scale accordingly: angles stay, velocities scale by
    ``factor``. ``factor`` may carry the network's batch shape (one factor per network).
    """
    if not isinstance(factor, jax.core.Tracer) and not np.all(np.asarray(factor) > 0):
        raise ValueError(f"time_scale: factor must be > 0, got {factor}")
    s = jnp.asarray(factor)
    v, m = s[..., None], s[..., None, None]  # against (..., n) vectors and (..., n, n) matrices
    scales = {"eps": v, "delta": v, "q": v**-2, "Omega": v, "c_velocity": m, "c_product": m, "c_mixed": v}
    return _rescale(network, scales)
