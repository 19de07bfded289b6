"""Kinematics of the paper's planar biped (Pina Filho & Dutra, section 2 and Fig. 10).

Two identical legs (femur and tibia 0.37 m, foot 0.11 m) hang from one hip point. The CPG gives
the hip angle ``theta9`` as the angle between the two thighs and the knee angles ``theta3`` (leg
A, flexion positive) and ``theta12`` (leg B, flexion negative). With an upright trunk each thigh
makes half the hip angle with the vertical: leg A at ``-theta9 / 2`` and leg B at ``+theta9 / 2``
(angles positive forward). In the first half of Table 2 (hip velocity negative) leg A swings
forward with the large knee flexion (up to 61 deg) while leg B supports with the small one (up to
23 deg); in the second half the roles swap. The foot is rigid and perpendicular to the shank.

Coordinates are metres in the sagittal plane: ``x`` forward, ``z`` up.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

__all__ = ["FEMUR_M", "FOOT_M", "TIBIA_M", "BipedPose", "pose", "step_length", "walk"]

FEMUR_M = 0.37
TIBIA_M = 0.37
FOOT_M = 0.11


class BipedPose(eqx.Module):
    """Joint positions ``(..., 2)`` (x, z) in metres: ``hip`` and, per leg ``a``/``b``, knee,
    ankle and toe."""

    hip: Array
    knee_a: Array
    ankle_a: Array
    toe_a: Array
    knee_b: Array
    ankle_b: Array
    toe_b: Array


def _direction(angle: Array) -> Array:
    """Unit vector pointing down a segment at ``angle`` (rad) from the vertical, forward positive."""
    return jnp.stack([jnp.sin(angle), -jnp.cos(angle)], axis=-1)


def _leg(hip: Array, thigh: Array, flexion: Array, femur, tibia, foot) -> tuple[Array, Array, Array]:
    knee = hip + femur * _direction(thigh)
    shank = thigh - flexion
    ankle = knee + tibia * _direction(shank)
    toe = ankle + foot * jnp.stack([jnp.cos(shank), jnp.sin(shank)], axis=-1)
    return knee, ankle, toe


def pose(
    theta_deg: ArrayLike,
    hip: ArrayLike = (0.0, 0.0),
    *,
    femur: float = FEMUR_M,
    tibia: float = TIBIA_M,
    foot: float = FOOT_M,
) -> BipedPose:
    """The biped's joint positions for CPG angles ``(theta3, theta9, theta12)`` in degrees.

    ``theta_deg`` has shape ``(..., 3)``; ``hip`` (m) broadcasts against its batch shape.
    """
    theta = jnp.deg2rad(jnp.asarray(theta_deg))
    hip = jnp.broadcast_to(jnp.asarray(hip, theta.dtype), theta.shape[:-1] + (2,))
    half = theta[..., 1] / 2
    knee_a, ankle_a, toe_a = _leg(hip, -half, theta[..., 0], femur, tibia, foot)
    knee_b, ankle_b, toe_b = _leg(hip, half, -theta[..., 2], femur, tibia, foot)
    return BipedPose(hip, knee_a, ankle_a, toe_a, knee_b, ankle_b, toe_b)


def step_length(theta_deg: ArrayLike, **lengths) -> Array:
    """Horizontal distance (m) between the two ankles, at the double support of the angles given
    (the hip extremes of the cycle): the step length of Fig. 10."""
    p = pose(theta_deg, **lengths)
    return jnp.abs(p.ankle_a[..., 0] - p.ankle_b[..., 0])


def walk(theta_deg: ArrayLike, hip_velocity: ArrayLike, **lengths) -> BipedPose:
    """Poses of a walk over a trajectory of CPG angles ``(T, 3)`` (degrees).

    The stance leg's ankle stays on the ground (``z = 0``): leg B while the hip velocity is
    negative (first half of Table 2), leg A otherwise. When the stance leg changes, the new stance
    ankle stays where the swing ankle landed, so the figure advances one step length per half
    cycle.
    """
    theta = jnp.asarray(theta_deg)
    local = pose(theta, **lengths)  # hip at the origin
    b_stance = jnp.asarray(hip_velocity) < 0
    b_before = jnp.concatenate([b_stance[:1], b_stance[:-1]])
    horizontal = jnp.asarray([1.0, 0.0], theta.dtype)

    def advance(foothold, frame):
        ankle_a, ankle_b, ankle_a_before, ankle_b_before, b_now, b_prev = frame
        # at a change of stance the landing (previous swing) ankle becomes the new foothold
        swing_prev = jnp.where(b_prev, ankle_a_before, ankle_b_before)
        stance_prev = jnp.where(b_prev, ankle_b_before, ankle_a_before)
        foothold = jnp.where(b_now != b_prev, foothold + (swing_prev - stance_prev) * horizontal, foothold)
        hip = foothold - jnp.where(b_now, ankle_b, ankle_a)
        return foothold, hip

    shifted = [jnp.concatenate([a[:1], a[:-1]]) for a in (local.ankle_a, local.ankle_b)]
    frames = (local.ankle_a, local.ankle_b, *shifted, b_stance, b_before)
    _, hips = jax.lax.scan(advance, jnp.zeros(2, theta.dtype), frames)
    return jax.tree.map(lambda x: x + hips, local)
