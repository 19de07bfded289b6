"""Coupled networks of hybrid van der Pol-Rayleigh oscillators, Pina Filho & Dutra eqs. (5), (11).

A network state has shape ``(2, n)``: row 0 holds the angles ``theta_i``, row 1 the angular
velocities ``theta_i'``. Oscillator ``i`` obeys (eq. 11, with the same-frequency coupling of eq. 5)::

    theta_i'' = eps_i (1 - p_i x_i^2) theta_i' + delta_i (1 - q_i theta_i'^2) theta_i'
                - Omega_i^2 x_i
                + sum_j c_velocity[i, j] (theta_i' - theta_j')
                + sum_j c_product[i, j] theta_j' x_j,            x_i = theta_i - theta_i0

Zero entries of the coupling matrices are absent edges, so any coupling graph is a pair of
``(n, n)`` matrices. A :class:`SwitchedNetwork` holds two parameter sets and selects one by the
sign of a scheduling signal (the velocity or angle of one oscillator): the paper's two half-cycles
of Table 2, selected by the sign of the hip velocity.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .oscillators import hybrid_acceleration

__all__ = [
    "HybridNetwork",
    "SwitchedNetwork",
    "convert_units",
    "schedule_signal",
    "vector_field",
]

UNITS = ("deg", "rad")


class HybridNetwork(eqx.Module):
    """Parameters of ``n`` coupled hybrid oscillators (Pina Filho & Dutra eq. 11).

    Vectors have shape ``(n,)`` and coupling matrices ``(n, n)``; a batch of networks carries a
    leading batch axis on every array (``(B, n)``, ``(B, n, n)``). ``unit`` is the angle unit of
    ``offset`` and of the states the network integrates (``"deg"`` or ``"rad"``); time is in
    seconds.
    """

    eps: Array
    p: Array
    delta: Array
    q: Array
    Omega: Array
    offset: Array
    c_velocity: Array
    c_product: Array
    names: tuple[str, ...] = eqx.field(static=True)
    unit: str = eqx.field(static=True, default="deg")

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
        names = tuple(f"x{i}" for i in range(n)) if names is None else tuple(names)
        if len(names) != n:
            raise ValueError(f"HybridNetwork: {len(names)} names {names} for {n} oscillators")
        if unit not in UNITS:
            raise ValueError(f"HybridNetwork: unit must be one of {UNITS}, got {unit!r}")
        for key, value in {**vectors, **matrices}.items():
            setattr(self, key, value)
        self.names = names
        self.unit = unit

    @property
    def n(self) -> int:
        """Number of oscillators."""
        return len(self.names)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Leading batch shape of the parameter arrays (``()`` for a single network)."""
        return self.eps.shape[:-1]


class SwitchedNetwork(eqx.Module):
    """Two parameter sets of one network, selected by the sign of a scheduling signal.

    ``negative`` is active while the signal is below zero, ``positive`` while it is at or above
    zero. The signal is the ``signal`` (``"velocity"`` or ``"angle"``) of oscillator
    ``signal_index``. For the paper's CPG the signal is the hip velocity: the first half-cycle of
    Table 2 (``0 < omega t <= pi``, hip velocity negative) is ``negative``.
    """

    negative: HybridNetwork
    positive: HybridNetwork
    signal_index: int = eqx.field(static=True)
    signal: str = eqx.field(static=True, default="velocity")

    def __check_init__(self):
        a, b = self.negative, self.positive
        if (a.names, a.unit) != (b.names, b.unit):
            raise ValueError(
                "SwitchedNetwork: both parameter sets need the same names and unit, got "
                f"{a.names}/{a.unit} and {b.names}/{b.unit}"
            )
        if a.batch_shape != b.batch_shape:
            raise ValueError(f"SwitchedNetwork: batch shapes differ: {a.batch_shape} and {b.batch_shape}")
        if not 0 <= self.signal_index < a.n:
            raise ValueError(f"SwitchedNetwork: signal_index={self.signal_index} is not an oscillator of {a.names}")
        if self.signal not in ("velocity", "angle"):
            raise ValueError(f"SwitchedNetwork: signal must be 'velocity' or 'angle', got {self.signal!r}")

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
    return y[1 if network.signal == "velocity" else 0][network.signal_index]


def accelerations(net: HybridNetwork, theta, dtheta) -> tuple:
    """Eq. (11) with the coupling of eq. (5), oscillator by oscillator.

    ``theta`` and ``dtheta`` are sequences of ``n`` arrays of one shape (scalars, or one value per
    lane); ``net``'s entries ``net.eps[i]``, ``net.c_velocity[i][j]``... broadcast against them (for
    lanes-last batches they carry the lanes as their last axis). Returns the ``n`` accelerations.
    Keeping the state as rows lets XLA fuse a whole integration step into a few kernels.
    """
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
    return tuple(out)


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


def convert_units(network: HybridNetwork | SwitchedNetwork, unit: str) -> HybridNetwork | SwitchedNetwork:
    """The same network with angles in ``unit`` (``"deg"`` or ``"rad"``).

    Offsets scale with the angle unit, ``p`` and ``q`` with its inverse square and ``c_product``
    with its inverse (its term is quadratic in angles); eps, delta, Omega and ``c_velocity`` are
    unit-free. Trajectories of the converted network are those of the original in the new unit.
    """
    if unit not in UNITS:
        raise ValueError(f"convert_units: unit must be one of {UNITS}, got {unit!r}")
    if isinstance(network, SwitchedNetwork):
        return SwitchedNetwork(
            negative=convert_units(network.negative, unit),
            positive=convert_units(network.positive, unit),
            signal_index=network.signal_index,
            signal=network.signal,
        )
    if unit == network.unit:
        return network
    s = math.pi / 180.0 if unit == "rad" else 180.0 / math.pi  # new units per old unit
    return HybridNetwork(
        eps=network.eps,
        p=network.p / s**2,
        delta=network.delta,
        q=network.q / s**2,
        Omega=network.Omega,
        offset=network.offset * s,
        c_velocity=network.c_velocity,
        c_product=network.c_product / s,
        names=network.names,
        unit=unit,
    )
