"""Baselines: the adaptive-frequency Hopf oscillator learns a drive's frequency (Righetti, Buchli &
Ijspeert 2006); the Hilbert phase equals scipy's and a cosine's closed form."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

from cpgjax.phase.baselines import (
    AdaptiveHopf,
    adaptive_hopf_init,
    adaptive_hopf_phases,
    adaptive_hopf_update,
    hilbert_phase,
)

OMEGA = 2 * np.pi / 1.1


@jax.jit
def run(params, state, dts, signal):
    def step(state, sample):
        state, phase = adaptive_hopf_update(params, state, *sample)
        return state, (state, phase)

    return jax.lax.scan(step, state, (dts, signal))


def test_adaptive_hopf_learns_the_drive_frequency(x64):
    """From omega0 = 0.7 omega_d, driven by cos(omega_d t) at irregular 100 Hz samples, omega
    converges to omega_d, and the phase then locks to the drive's (constant offset)."""
    dts = np.random.default_rng(0).uniform(0.008, 0.012, 4000)
    t = np.cumsum(dts)
    params = AdaptiveHopf(omega0=0.7 * OMEGA)
    _, (states, phases) = run(params, adaptive_hopf_init(params, 1.0), dts, np.cos(OMEGA * t))
    omega = np.asarray(states[:, 2])
    late = t > 30
    np.testing.assert_allclose(omega[late].mean(), OMEGA, rtol=0.01)
    assert np.abs(omega[late] / OMEGA - 1).max() < 0.03
    offset = np.angle(np.exp(1j * (np.asarray(phases) - OMEGA * t)))[late]
    assert np.ptp(offset) < 0.2
    assert np.all((np.asarray(phases) >= 0) & (np.asarray(phases) < 2 * np.pi))


def test_adaptive_hopf_nan_signal_is_no_drive(x64):
    """NaN samples drive nothing: a NaN stretch equals a zero stretch, and undriven the
    oscillator runs at omega0 on its cycle (radius sqrt(mu)) with omega constant."""
    params = AdaptiveHopf(mu=2.0)
    signal = np.cos(OMEGA * 0.01 * np.arange(1000))
    signal[200:600] = np.nan
    zeroed = np.where(np.isnan(signal), 0.0, signal)
    dts = np.full(1000, 0.01)
    state = adaptive_hopf_init(params, 0.3)
    with_nan, zero = run(params, state, dts, signal), run(params, state, dts, zeroed)
    for a, b in zip(jax.tree.leaves(with_nan), jax.tree.leaves(zero), strict=True):
        np.testing.assert_array_equal(a, b)
    assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(with_nan))

    _, (states, phases) = run(params, state, dts, np.full(1000, np.nan))
    t = 0.01 * np.arange(1, 1001)
    np.testing.assert_allclose(np.linalg.norm(states[:, :2], axis=1), np.sqrt(2.0), rtol=1e-6)  # RK4: O(h^4)
    np.testing.assert_array_equal(states[:, 2], OMEGA)
    assert (
        np.abs(np.angle(np.exp(1j * (np.asarray(phases) - 0.3 - OMEGA * t)))).max() < 1e-6
    )  # RK4: (omega h)^5 / 120 a step


def test_adaptive_hopf_jit_vmap_and_grad():
    """vmap over five streams (each with its own eps) equals a Python loop; float32 throughout;
    the final phase differentiates with respect to eps."""
    rng = np.random.default_rng(1)
    dts = rng.uniform(0.005, 0.02, (5, 300)).astype(np.float32)
    signal = np.cos(OMEGA * np.cumsum(dts, 1)) + rng.normal(0, 0.2, (5, 300))
    signal[rng.random(signal.shape) < 0.1] = np.nan
    cases = [AdaptiveHopf(eps=0.5 + 0.2 * s) for s in range(5)]
    params = jax.tree.map(lambda *leaves: jnp.stack(leaves), *cases)
    states = jax.vmap(adaptive_hopf_init)(params)
    batched = jax.vmap(run)(params, states, dts, signal)
    assert batched[1][0].dtype == jnp.float32
    for s, p in enumerate(cases):
        single = run(p, adaptive_hopf_init(p), dts[s], signal[s])
        for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(batched), strict=True):
            np.testing.assert_allclose(np.asarray(b[s]), np.asarray(a), rtol=1e-5, atol=1e-5)

    def final_omega(eps):
        p = AdaptiveHopf(eps=eps)
        return run(p, adaptive_hopf_init(p), dts[0], signal[0])[0][2]

    grad = jax.jit(jax.grad(final_omega))(1.0)
    numeric = (final_omega(1.01) - final_omega(0.99)) / 0.02
    assert np.isfinite(grad)
    np.testing.assert_allclose(grad, numeric, rtol=0.02)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gamma": 0.0}, "gamma"),
        ({"mu": -1.0}, "mu"),
        ({"eps": np.nan}, "eps"),
        ({"omega0": -1.0}, "omega0"),
        ({"substeps": 0}, "substeps"),
    ],
)
def test_adaptive_hopf_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AdaptiveHopf(**kwargs)


@pytest.mark.parametrize("n", [501, 512])
def test_hilbert_phase_equals_scipy(n):
    signal = np.random.default_rng(2).normal(size=n) + 3.0
    expected = np.mod(np.angle(scipy.signal.hilbert(signal - signal.mean())), 2 * np.pi)
    phase = hilbert_phase(signal)
    assert np.all((phase >= 0) & (phase < 2 * np.pi))
    np.testing.assert_allclose(np.exp(1j * phase), np.exp(1j * expected), atol=1e-12)


def test_hilbert_phase_of_a_cosine_is_omega_t():
    t = np.arange(1100) * 0.01  # ten whole periods of 1.1 s
    phase = hilbert_phase(2.0 + 0.5 * np.cos(OMEGA * t + 0.4))
    np.testing.assert_allclose(np.exp(1j * phase), np.exp(1j * (OMEGA * t + 0.4)), atol=1e-10)


def test_hilbert_phase_interpolates_nan():
    t = np.arange(1100) * 0.01
    signal = np.cos(OMEGA * t)
    gappy = signal.copy()
    gappy[[0, 300, 301, 302, 700]] = np.nan
    filled = signal.copy()
    filled[0] = signal[1]  # held at the end
    filled[300:303] = np.interp([300, 301, 302], [299, 303], signal[[299, 303]])
    filled[700] = (signal[699] + signal[701]) / 2
    np.testing.assert_allclose(hilbert_phase(gappy), hilbert_phase(filled), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("signal", "match"),
    [(np.full(10, np.nan), "all NaN"), (np.ones((3, 3)), "1-D"), (np.ones(1), "at least 2")],
)
def test_hilbert_phase_rejects_bad_signal(signal, match):
    with pytest.raises(ValueError, match=match):
        hilbert_phase(signal)


def test_adaptive_hopf_phases_run_the_update_over_a_recording():
    params = AdaptiveHopf(omega0=5.0)
    t = np.arange(100) * 0.01
    signals = np.stack([np.cos(5.5 * t), np.sin(4.5 * t)], -1)
    signals[50:60, 1] = np.nan
    phases = np.asarray(adaptive_hopf_phases(params, t, signals))
    update = eqx.filter_jit(adaptive_hopf_update)
    for k in range(2):
        state, expected = adaptive_hopf_init(params), []
        for i in range(t.size):
            state, phase = update(params, state, t[i] - t[max(i - 1, 0)], signals[i, k])
            expected.append(float(phase))
        np.testing.assert_allclose(phases[:, k], expected, atol=1e-5)
