"""The reduced-order observer of the asymmetric van der Pol oscillator, Heliot & Espiau eq. (3).

The sensor model is eq. (2), ``x'' - mu (1 - b x - x^2) x' + omega0^2 x = 0``, with the measured
(normalised) signal ``y = x``. Its damping term is a time derivative:
``mu (1 - b y - y^2) y' = d/dt H(y)`` with ``H(y) = mu (y - b y^2 / 2 - y^3 / 3)``, so the velocity
``x2 = x'`` obeys ``x2' = d/dt H(y) - omega0^2 y``. For any gain ``lambda > 0`` let

    h(y)   = -lambda y - H(y) = -(lambda + mu) y + mu b y^2 / 2 + mu y^3 / 3
    z'     = -lambda z + lambda h(y) - omega0^2 y
    x2_hat = z - h(y).

Then ``x2_hat' = -lambda z + lambda h - omega0^2 y - h'(y) x2`` with ``-h'(y) = lambda + H'(y)``,
and ``H'(y) x2 - omega0^2 y = x2'``, so the error ``e = x2_hat - x2`` obeys exactly

    e' = -lambda (z - h(y)) + lambda x2 = -lambda e,

on *any* trajectory ``y(t)`` of eq. (2) and whatever the start: ``e(t) = e(0) exp(-lambda t)``.
The paper's form is ``lambda = 1``: ``k1 = -(1 + mu)``, ``k2 = mu b / 2``, ``k3 = mu / 3``.

Online, ``y`` comes as samples at possibly irregular times. Between two samples the input
``u(t) = lambda h(y(t)) - omega0^2 y(t)`` is taken linear (first-order hold), and the linear
equation ``z' = -lambda z + u`` is then solved exactly over the interval (:func:`observer_step`):
stable for every step size, and exact in the limit of dense samples.
"""

from __future__ import annotations

import jax.numpy as jnp

from ..oscillators import AsymmetricVdPParams

__all__ = ["observer_field", "observer_init", "observer_state", "observer_step", "observer_h"]


def observer_h(y, params: AsymmetricVdPParams, gain):
    """``h(y) = -(lambda + mu) y + mu b y^2 / 2 + mu y^3 / 3`` (Heliot & Espiau eq. 3 for
    ``lambda = gain``)."""
    mu = params.mu
    return -(gain + mu) * y + mu * params.b * y**2 / 2 + mu * y**3 / 3


def observer_field(z, y, params: AsymmetricVdPParams, gain):
    """``z' = -lambda z + lambda h(y) - omega0^2 y``: eq. (3) with gain ``lambda``."""
    return -gain * z + gain * observer_h(y, params, gain) - params.omega0**2 * y


def observer_state(z, y, params: AsymmetricVdPParams, gain):
    """The estimated state ``(x1_hat, x2_hat) = (y, z - h(y))``, stacked on a new last axis."""
    return jnp.stack([y, z - observer_h(y, params, gain)], axis=-1)


def observer_init(y, params: AsymmetricVdPParams, gain, velocity=0.0):
    """The observer variable ``z`` whose estimate is ``(y, velocity)``: ``z = velocity + h(y)``."""
    return velocity + observer_h(y, params, gain)


def observer_step(z, y0, y1, dt, params: AsymmetricVdPParams, gain):
    """``z`` after ``dt`` seconds, from the samples ``y0`` (at the start) and ``y1`` (at the end):
    the exact solution of ``z' = -lambda z + u(t)`` for ``u`` linear between its values at the
    two samples. With ``a = exp(-lambda dt)``,

        z1 = a z0 + c0 u0 + c1 u1,   c1 = (lambda dt - (1 - a)) / (lambda^2 dt),
        c0 = (1 - a) / lambda - c1,

    with series for ``c1`` where ``lambda dt < 1e-2`` (its numerator cancels in float32).
    Every argument broadcasts, so one call steps a bank of observers."""
    u0 = gain * observer_h(y0, params, gain) - params.omega0**2 * y0
    u1 = gain * observer_h(y1, params, gain) - params.omega0**2 * y1
    s = gain * dt
    one_minus_a = -jnp.expm1(-s)
    small = s < 1e-2
    s_safe = jnp.where(small, 1.0, s)
    c1 = jnp.where(small, dt * (0.5 - s / 6 + s**2 / 24), (s_safe - one_minus_a) / (gain * s_safe))
    c0 = one_minus_a / gain - c1
    return (1 - one_minus_a) * z + c0 * u0 + c1 * u1
