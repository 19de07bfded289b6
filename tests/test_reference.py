"""Phase-indexed reference trajectories (cpgjax.gait.reference): the series, its derivatives, time scaling."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import data_dir

from cpgjax.gait import GaitCycle, GaitDataError, load_winter, normative_gait
from cpgjax.gait.normative import FIT_TOLERANCE_DEG
from cpgjax.gait.reference import PhaseTrajectory

TWO_PI = 2 * np.pi
JOINTS = ("hip", "knee", "ankle")


@pytest.mark.parametrize("cadence", ["slow", "natural", "fast"])
def test_angles_reproduce_normative_samples(cadence):
    traj = PhaseTrajectory.from_normative(cadence)
    assert traj.joints == JOINTS and traj.unit == "deg" and traj.harmonics == normative_gait(cadence).meta["harmonics"]
    cycle = normative_gait(cadence, n=100)
    angles = np.asarray(traj.angles(TWO_PI * np.arange(100) / 100))  # phase 2 pi k / 100 is k %
    np.testing.assert_allclose(angles, cycle.array(JOINTS), atol=2e-4)  # float32 of the same series


@pytest.mark.parametrize("cadence", ["slow", "natural", "fast"])
def test_angles_match_winter_tables_within_the_fit_tolerance(cadence):
    table = load_winter(data_dir("winter1991"), cadence=cadence)  # percent 0, 2, ..., 98
    angles = np.asarray(PhaseTrajectory.from_normative(cadence).angles(TWO_PI * table.percent / 100))
    assert np.max(np.abs(angles - table.array(JOINTS))) <= FIT_TOLERANCE_DEG + 1e-3


def test_velocity_and_acceleration_equal_finite_differences(x64):
    traj = PhaseTrajectory.from_normative("natural")
    phase = np.linspace(0, TWO_PI, 37)
    h, omega = 1e-5, 5.5
    fd = (np.asarray(traj.angles(phase + h)) - np.asarray(traj.angles(phase - h))) / (2 * h)
    np.testing.assert_allclose(np.asarray(traj.velocities(phase, omega)), fd * omega, rtol=1e-7, atol=1e-6)
    fd2 = (
        np.asarray(traj.angles(phase + 1e-4))
        - 2 * np.asarray(traj.angles(phase))
        + np.asarray(traj.angles(phase - 1e-4))
    ) / 1e-8
    np.testing.assert_allclose(np.asarray(traj.accelerations(phase, omega)), fd2 * omega**2, rtol=1e-5, atol=1e-3)


def test_time_derivatives_under_a_varying_frequency(x64):
    """phi = w t + c sin t: d/dt angles = velocities(phi, phi'), d2/dt2 angles = accelerations(phi, phi', phi'')."""
    traj = PhaseTrajectory.from_normative("fast")
    w, c = 6.0, 0.8

    def theta(t):
        return traj.angles(w * t + c * jnp.sin(t))

    t = np.array([0.0, 0.7, 3.1])
    phi, omega, omega_dot = w * t + c * np.sin(t), w + c * np.cos(t), -c * np.sin(t)
    np.testing.assert_allclose(jax.jit(jax.vmap(jax.jacfwd(theta)))(t), traj.velocities(phi, omega), rtol=1e-10)
    second = jax.jit(jax.vmap(jax.jacfwd(jax.jacfwd(theta))))(t)
    np.testing.assert_allclose(second, traj.accelerations(phi, omega, omega_dot), rtol=1e-9, atol=1e-9)


def test_time_scaling_same_curve_in_phase_periods_2pi_over_omega(x64):
    """Driving with phi = omega t at the natural and fast stride frequencies (0.875 and 1.025 strides/s)."""
    traj = PhaseTrajectory.from_normative("natural")
    s = np.linspace(0, 3 * TWO_PI, 3001)  # three cycles in phase
    curves = []
    for omega in (TWO_PI * 0.875, TWO_PI * 1.025):
        t = s / omega  # the same phases, reached at times scaled by 1 / omega
        knee = np.asarray(traj.angles(omega * t))[:, 1]
        curves.append(knee)
        dt = t[1] - t[0]
        peaks = t[1:-1][(knee[1:-1] > knee[:-2]) & (knee[1:-1] >= knee[2:]) & (knee[1:-1] > 50)]
        np.testing.assert_allclose(np.diff(peaks), TWO_PI / omega, atol=dt)
        velocity = np.asarray(traj.velocities(omega * t, omega))[:, 1]
        np.testing.assert_allclose(velocity[1:-1], np.gradient(knee, t)[1:-1], atol=0.2)  # O(dt^2)
    np.testing.assert_allclose(curves[0], curves[1], atol=1e-9)
    v1, v2 = (np.asarray(traj.velocities(s, omega)) for omega in (1.0, 2.5))
    np.testing.assert_allclose(v2, 2.5 * v1, rtol=1e-12)  # velocities scale with omega


def test_jit_vmap_grad():
    traj = PhaseTrajectory.from_normative("natural")
    phase = jnp.linspace(0.0, TWO_PI, 50)
    omega = jnp.linspace(4.0, 7.0, 50)
    velocities = traj.velocities(phase, omega)
    np.testing.assert_allclose(jax.jit(PhaseTrajectory.angles)(traj, phase), traj.angles(phase), atol=1e-4)
    one = jax.jit(PhaseTrajectory.velocities)
    loop = np.stack([np.asarray(one(traj, p, w)) for p, w in zip(phase[:5], omega[:5], strict=True)])
    np.testing.assert_allclose(loop, velocities[:5], rtol=1e-5, atol=1e-3)
    vmapped = jax.jit(jax.vmap(PhaseTrajectory.velocities, in_axes=(None, 0, 0)))(traj, phase, omega)
    np.testing.assert_allclose(vmapped, velocities, rtol=1e-5, atol=1e-3)
    jacobian = jax.jit(jax.vmap(jax.jacrev(PhaseTrajectory.angles, argnums=1), in_axes=(None, 0)))(traj, phase)
    np.testing.assert_allclose(jacobian * omega[:, None], velocities, rtol=1e-4, atol=1e-2)  # reverse mode, (50, J)
    # a batch of trajectories (slow, natural, fast) vmapped as one pytree, and a gradient in the coefficients
    cadences = ("slow", "natural", "fast")
    batch = jax.tree.map(lambda *x: jnp.stack(x), *[PhaseTrajectory.from_normative(c) for c in cadences])
    angles = jax.jit(jax.vmap(PhaseTrajectory.angles, in_axes=(0, None)))(batch, phase)
    assert angles.shape == (3, 50, 3)
    np.testing.assert_allclose(angles[2], PhaseTrajectory.from_normative("fast").angles(phase), atol=1e-4)
    g = eqx.filter_jit(eqx.filter_grad(lambda tr: tr.angles(0.0)[1]))(traj)
    np.testing.assert_allclose(g.a[:, 1], np.ones(traj.harmonics))  # d knee(0) / d a_k,knee = cos(0) = 1
    assert float(jnp.sum(jnp.abs(g.b))) == 0.0


def test_shapes_and_radians():
    traj = PhaseTrajectory.from_normative("natural", joints=("knee",))

    def shape(f, *args):
        return jax.eval_shape(f, *args).shape

    assert shape(traj.angles, 0.3) == (1,)
    assert shape(traj.angles, jnp.zeros((4, 5))) == (4, 5, 1)
    assert shape(traj.velocities, jnp.zeros((4, 5)), 6.0) == (4, 5, 1)
    assert shape(traj.accelerations, jnp.zeros(7), jnp.ones(7), 0.5) == (7, 1)
    rad = traj.to_radians()
    assert rad.unit == "rad" and rad.to_radians() is rad
    phase = jnp.linspace(0.0, TWO_PI, 50)
    np.testing.assert_allclose(rad.angles(phase), np.deg2rad(traj.angles(phase)), rtol=1e-5, atol=1e-7)


def test_from_cycle_exact_for_band_limited_curves_on_any_grid():
    angles = jax.jit(PhaseTrajectory.angles)
    phase = jnp.linspace(0.0, TWO_PI, 50)
    x = np.linspace(0, TWO_PI, 40, endpoint=False)
    uniform = GaitCycle(
        "band", 100 * x / TWO_PI, {"knee": 25 - 20 * np.cos(2 * x - 0.5) + 8 * np.sin(x)}, None, None, ""
    )
    traj = PhaseTrajectory.from_cycle(uniform)
    assert traj.harmonics == 19 and traj.joints == ("knee",)
    expected = 25 - 20 * np.cos(2 * phase - 0.5) + 8 * np.sin(phase)
    np.testing.assert_allclose(angles(traj, phase)[:, 0], expected, atol=1e-4)
    percent = np.sort(np.random.default_rng(0).uniform(0, 100, 400))  # irregular: resampled first
    irregular = GaitCycle("irr", percent, {"hip": 10 + 20 * np.cos(TWO_PI * percent / 100)}, None, None, "")
    traj = PhaseTrajectory.from_cycle(irregular, harmonics=3)
    np.testing.assert_allclose(angles(traj, phase)[:, 0], 10 + 20 * np.cos(phase), atol=0.05)


def test_errors():
    with pytest.raises(GaitDataError, match="cadence must be one of"):
        PhaseTrajectory.from_normative("brisk")
    with pytest.raises(GaitDataError, match="unknown joint.*'elbow'"):
        PhaseTrajectory.from_normative(joints=("hip", "elbow"))
    with pytest.raises(ValueError, match=r"harmonics must be an integer in \[0, M // 2\]"):
        PhaseTrajectory.from_cycle(normative_gait(), harmonics=80)
    with pytest.raises(ValueError, match="a0, a, b must have shapes"):
        PhaseTrajectory(np.zeros(2), np.zeros((3, 2)), np.zeros((4, 2)), ("hip", "knee"))
    with pytest.raises(ValueError, match="1 joint names for 2 joints"):
        PhaseTrajectory(np.zeros(2), np.zeros((3, 2)), np.zeros((3, 2)), ("hip",))
    with pytest.raises(ValueError, match="unit must be 'deg' or 'rad'"):
        PhaseTrajectory(np.zeros(1), np.zeros((3, 1)), np.zeros((3, 1)), ("hip",), "grad")
