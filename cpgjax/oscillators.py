"""Single-oscillator vector fields.

Every field has the diffrax signature ``f(t, y, params) -> dy/dt`` with a state of shape
``(2,)`` (position and velocity for the second-order oscillators, Cartesian ``(x, y)`` for Hopf)
or ``(1,)`` (the phase oscillator). Parameters are :class:`equinox.Module` pytrees, so the fields
jit, vmap and differentiate with respect to both state and parameters.

Pina Filho & Dutra eqs. (1)-(4) use degrees in the paper's examples; the fields are unit-agnostic
(``x`` and ``x0`` share a unit, ``p`` is in 1/unit^2, ``q`` in s^2/unit^2).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

__all__ = [
    "AsymmetricVdPParams",
    "HopfParams",
    "HybridParams",
    "PhaseParams",
    "RayleighParams",
    "VanDerPolParams",
    "asymmetric_van_der_pol",
    "hopf",
    "hybrid",
    "hybrid_acceleration",
    "phase_oscillator",
    "rayleigh",
    "van_der_pol",
]


def hybrid_acceleration(x, v, eps, p, delta, q, Omega, x0):
    """Acceleration of the hybrid van der Pol-Rayleigh oscillator, Pina Filho & Dutra eq. (3).

    ``x'' = eps (1 - p (x - x0)^2) x' + delta (1 - q x'^2) x' - Omega^2 (x - x0)``.
    With ``delta = 0`` it is van der Pol (eq. 1), with ``eps = 0`` Rayleigh (eq. 2). All arguments
    broadcast, so the same function serves one oscillator and a network of them.
    """
    dx = x - x0
    return eps * (1.0 - p * dx**2) * v + delta * (1.0 - q * v**2) * v - Omega**2 * dx


class HybridParams(eqx.Module):
    """Parameters of the hybrid oscillator, Pina Filho & Dutra eq. (3); eps, p, delta, q >= 0."""

    eps: ArrayLike = 1.0
    p: ArrayLike = 1.0
    delta: ArrayLike = 1.0
    q: ArrayLike = 1.0
    Omega: ArrayLike = 1.0
    x0: ArrayLike = 0.0


class VanDerPolParams(eqx.Module):
    """Parameters of the van der Pol oscillator, Pina Filho & Dutra eq. (1); eps, p >= 0."""

    eps: ArrayLike = 1.0
    p: ArrayLike = 1.0
    Omega: ArrayLike = 1.0
    x0: ArrayLike = 0.0


class RayleighParams(eqx.Module):
    """Parameters of the Rayleigh oscillator, Pina Filho & Dutra eq. (2); delta, q >= 0."""

    delta: ArrayLike = 1.0
    q: ArrayLike = 1.0
    Omega: ArrayLike = 1.0
    x0: ArrayLike = 0.0


def hybrid(t, y: Array, params: HybridParams) -> Array:
    """Hybrid van der Pol-Rayleigh oscillator as a first-order system, Pina Filho & Dutra eq. (4)."""
    x, v = y[0], y[1]
    a = hybrid_acceleration(x, v, params.eps, params.p, params.delta, params.q, params.Omega, params.x0)
    return jnp.stack([v, a])


def van_der_pol(t, y: Array, params: VanDerPolParams) -> Array:
    """Van der Pol oscillator, Pina Filho & Dutra eq. (1): ``x'' - eps (1 - p (x-x0)^2) x' + Omega^2 (x-x0) = 0``."""
    x, v = y[0], y[1]
    a = hybrid_acceleration(x, v, params.eps, params.p, 0.0, 0.0, params.Omega, params.x0)
    return jnp.stack([v, a])


def rayleigh(t, y: Array, params: RayleighParams) -> Array:
    """Rayleigh oscillator, Pina Filho & Dutra eq. (2): ``x'' - delta (1 - q x'^2) x' + Omega^2 (x-x0) = 0``."""
    x, v = y[0], y[1]
    a = hybrid_acceleration(x, v, 0.0, 0.0, params.delta, params.q, params.Omega, params.x0)
    return jnp.stack([v, a])


class AsymmetricVdPParams(eqx.Module):
    """Parameters of the asymmetric van der Pol oscillator, Heliot & Espiau eq. (2).

    ``mu > 0`` sets the damping, ``b`` the asymmetry of the cycle and ``omega0`` (rad/s) the
    frequency of the linear part.
    """

    mu: ArrayLike = 1.0
    b: ArrayLike = 0.0
    omega0: ArrayLike = 1.0


def asymmetric_van_der_pol(t, y: Array, params: AsymmetricVdPParams) -> Array:
    """Heliot & Espiau eq. (2): ``x'' - mu (1 - b x - x^2) x' + omega0^2 x = 0``."""
    x, v = y[0], y[1]
    a = params.mu * (1.0 - params.b * x - x**2) * v - params.omega0**2 * x
    return jnp.stack([v, a])


class HopfParams(eqx.Module):
    """Parameters of the Hopf oscillator, Heliot & Espiau eq. (8).

    In that notation ``mu`` is the *squared* radius of the limit cycle (``r^2 -> mu``), ``gamma``
    the rate of attraction to it and ``omega`` (rad/s) its angular frequency.
    """

    gamma: ArrayLike = 1.0
    mu: ArrayLike = 1.0
    omega: ArrayLike = 1.0


def hopf(t, y: Array, params: HopfParams, forcing: ArrayLike | None = None) -> Array:
    """Hopf oscillator, Heliot & Espiau eq. (8), with the forcing ``(C_forc, S_forc)`` of eq. (9).

    ``forcing`` is an array of shape ``(2,)`` added to ``(x', y')``; eq. (10) builds it from
    phase estimates as ``sum_k c_k (cos phi_k, sin phi_k)``.
    """
    x, v = y[0], y[1]
    g = params.gamma * (params.mu - (x**2 + v**2))
    dy = jnp.stack([g * x - params.omega * v, g * v + params.omega * x])
    if forcing is not None:
        dy = dy + jnp.asarray(forcing, dtype=dy.dtype)
    return dy


class PhaseParams(eqx.Module):
    """Parameters of the phase oscillator, Heliot & Espiau eq. (1): ``omega`` in rad/s."""

    omega: ArrayLike = 1.0


def phase_oscillator(t, y: Array, params: PhaseParams, drive: ArrayLike = 0.0) -> Array:
    """Phase oscillator ``phi' = omega + drive`` (Heliot & Espiau eq. 1 when ``drive = 0``).

    ``y`` has shape ``(1,)`` and holds the phase in radians; ``drive`` is an optional coupling or
    correction input in rad/s.
    """
    return jnp.broadcast_to(params.omega + jnp.asarray(drive), y.shape).astype(y.dtype)
