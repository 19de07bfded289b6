"""Reference joint trajectories indexed by gait phase: the online time scaling of Heliot & Espiau (Fig. 7).

An estimated gait phase ``phi`` (radians, 0 = heel strike of the reference leg, ``2 pi`` = the next)
drives a robot's joint references. A :class:`PhaseTrajectory` holds them as Fourier series in the
phase,

    theta_j(phi) = a0_j + sum_{k=1..H} a_kj cos(k phi) + b_kj sin(k phi),

(the same series as :func:`cpgjax.gait.normative.fourier_series` with ``p = 100 phi / (2 pi)``), so
the references' time derivatives follow from the chain rule with ``omega = dphi/dt`` (rad/s):
``theta_dot = theta'(phi) omega`` and ``theta_ddot = theta''(phi) omega^2 + theta'(phi) omega_dot``,
with the analytic derivatives of the series. Walking faster is a larger ``omega``: the same curve in
phase, period ``2 pi / omega``.

The methods are ``jax.numpy`` and jit, vmap and differentiate; a trajectory is an
``equinox.Module`` (its coefficients are leaves, the joint names and unit static).
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .loaders import JOINTS, GaitCycle, is_uniform

__all__ = ["PhaseTrajectory"]


def _lift(x: jax.Array, ndim: int) -> jax.Array:
    """``x`` with ``ndim`` leading axes of length 1 (explicit broadcasting, for rank-promotion='raise')."""
    return jnp.reshape(x, (1,) * ndim + x.shape)


class PhaseTrajectory(eqx.Module):
    """Joint trajectories as Fourier series in the gait phase.

    Attributes:
        a0: ``(J,)`` mean angle of each joint.
        a: ``(H, J)`` cosine coefficients of harmonics 1..H.
        b: ``(H, J)`` sine coefficients.
        joints: the ``J`` joint names (static).
        unit: ``"deg"`` or ``"rad"``, the unit of the angles (static).
    """

    a0: jax.Array = eqx.field(converter=jnp.asarray)
    a: jax.Array = eqx.field(converter=jnp.asarray)
    b: jax.Array = eqx.field(converter=jnp.asarray)
    joints: tuple[str, ...] = eqx.field(static=True, converter=tuple)
    unit: str = eqx.field(static=True, default="deg")

    def __check_init__(self):
        if self.a.ndim != 2 or self.b.shape != self.a.shape or self.a0.shape != self.a.shape[1:]:
            raise ValueError(
                f"PhaseTrajectory: a0, a, b must have shapes (J,), (H, J), (H, J), "
                f"got {self.a0.shape}, {self.a.shape}, {self.b.shape}"
            )
        if len(self.joints) != self.a.shape[1]:
            raise ValueError(f"PhaseTrajectory: {len(self.joints)} joint names for {self.a.shape[1]} joints")
        if self.unit not in ("deg", "rad"):
            raise ValueError(f"PhaseTrajectory: unit must be 'deg' or 'rad', got {self.unit!r}")

    @classmethod
    def from_cycle(
        cls, cycle: GaitCycle, harmonics: int | None = None, joints: Sequence[str] | None = None
    ) -> PhaseTrajectory:
        """The least-squares Fourier series with ``harmonics`` terms of ``cycle``'s joint angles (degrees).

        ``cycle``'s phase 0 % (heel strike) becomes ``phi = 0``. A grid other than ``100 * arange(M)
        / M`` is first resampled onto it (:meth:`GaitCycle.resample`). ``harmonics`` defaults to
        ``(M - 1) // 2``, all the harmonics ``M`` samples resolve; ``joints`` to all of the cycle's.
        """
        from .normative import fourier_coefficients  # imported here: see cpgjax.gait's lazy normative

        joints = cycle.joints if joints is None else (joints,) if isinstance(joints, str) else tuple(joints)
        m = cycle.percent.size
        if not (is_uniform(cycle.percent) and cycle.percent[0] == 0):
            cycle = cycle.resample(m)
        a0, a, b = fourier_coefficients(cycle.array(joints), (m - 1) // 2 if harmonics is None else harmonics)
        return cls(a0, a, b, joints, "deg")

    @classmethod
    def from_normative(cls, cadence: str = "natural", joints: Sequence[str] = JOINTS) -> PhaseTrajectory:
        """Winter's normative mean curves at ``cadence`` (degrees), the embedded series exactly (its harmonics)."""
        from .normative import normative_gait

        cycle = normative_gait(cadence)
        return cls.from_cycle(cycle, harmonics=cycle.meta["harmonics"], joints=joints)

    @property
    def harmonics(self) -> int:
        """``H``, the number of harmonics."""
        return self.a.shape[0]

    def to_radians(self) -> PhaseTrajectory:
        """The same trajectory with angles in radians (itself if it already is)."""
        if self.unit == "rad":
            return self
        scale = np.pi / 180.0
        return PhaseTrajectory(self.a0 * scale, self.a * scale, self.b * scale, self.joints, "rad")

    def _derivative(self, phase: jax.Array, order: int) -> jax.Array:
        """``d^order theta / d phi^order`` at ``phase`` (shape ``(...)``), shape ``(..., J)``.

        ``d^n/dphi^n cos(k phi) = k^n cos(k phi + n pi / 2)``, and likewise for the sine.
        """
        k = _lift(jnp.arange(1, self.harmonics + 1, dtype=jnp.result_type(phase, self.a)), phase.ndim)
        kx = phase[..., None] * k + order * jnp.pi / 2
        scale = k**order
        out = (jnp.cos(kx) * scale) @ self.a + (jnp.sin(kx) * scale) @ self.b
        return out + _lift(self.a0, phase.ndim) if order == 0 else out

    def angles(self, phase) -> jax.Array:
        """Joint angles ``(..., J)`` in :attr:`unit` at ``phase`` (rad, any shape ``(...)``)."""
        return self._derivative(jnp.asarray(phase), 0)

    def velocities(self, phase, omega) -> jax.Array:
        """Joint velocities ``(..., J)`` in :attr:`unit`/s: ``d theta / d phi * omega``.

        ``phase`` in rad and ``omega = dphi/dt`` in rad/s broadcast together (``omega`` may be a scalar).
        """
        phase, omega = jnp.broadcast_arrays(jnp.asarray(phase), jnp.asarray(omega))
        return self._derivative(phase, 1) * omega[..., None]

    def accelerations(self, phase, omega, omega_dot=0.0) -> jax.Array:
        """Joint accelerations ``(..., J)`` in :attr:`unit`/s^2: ``theta'' omega^2 + theta' omega_dot``.

        ``phase`` (rad), ``omega`` (rad/s) and ``omega_dot`` (rad/s^2) broadcast together.
        """
        phase, omega, omega_dot = jnp.broadcast_arrays(jnp.asarray(phase), jnp.asarray(omega), jnp.asarray(omega_dot))
        return self._derivative(phase, 2) * (omega**2)[..., None] + self._derivative(phase, 1) * omega_dot[..., None]
