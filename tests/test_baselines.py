"""Baselines: the adaptive-frequency Hopf oscillator learns a drive's frequency (Righetti, Buchli &
Ijspeert 2006); the Hilbert phase equals scipy's and a cosine's closed form; the online onset
detector finds the offline detector's heel strikes; the heel-strike timer's phase and the
gait-event timer's are their closed forms; the EKF locks onto a sensor's phase."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal

from cpgjax.gait import detect_heel_strikes
from cpgjax.phase.baselines import (
    AdaptiveHopf,
    adaptive_hopf_init,
    adaptive_hopf_phases,
    adaptive_hopf_update,
    ekf_phases,
    gait_event_timer,
    heel_strike_timer,
    hilbert_phase,
    onset_detector,
    onset_init,
    onset_update,
    phase_ekf,
    timer_phases,
)
from cpgjax.phase.metrics import circular_rms_pct, phase_error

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


def _load(t, events, stance=0.6):
    """A foot's load: 1 over the first ``stance`` of every stride from each event, else 0, with a
    linear rise over 2 samples' time (so the 10 % crossing is 0.1 of the rise after the event)."""
    load = np.zeros_like(t)
    dt = t[1] - t[0]
    for a, b in zip(events[:-1], events[1:], strict=True):
        inside = (t >= a) & (t < a + stance * (b - a))
        load[inside] = np.clip((t[inside] - a) / (2 * dt), 0, 1)
    return load


def test_onset_detector_finds_the_offline_heel_strikes():
    """On a noisy foot load with strides of 1.0-1.4 s the online detector fires within one sample
    of every heel strike that the offline detector (with its look-ahead) finds, and nowhere else."""
    rng = np.random.default_rng(1)
    t = np.arange(0, 40, 0.01)
    events = np.cumsum(rng.uniform(1.0, 1.4, 40)) - 0.5
    load = 700 * _load(t, events) + rng.normal(0, 10, t.size)
    offline = detect_heel_strikes(t, load, threshold=0.1, min_stance_s=0.2)
    det = onset_detector(load, threshold=0.1, min_interval_s=0.5)
    step = jax.jit(lambda s, t, y: onset_update(det, s, t, y))
    state, found = onset_init(det, t[0], np.nan), []
    for ti, y in zip(t, load, strict=True):
        state, fired, when = step(state, ti, y)
        if fired:
            found.append(float(when))
    found = np.asarray(found)
    assert offline.size >= 25 and found.size == offline.size
    np.testing.assert_allclose(found, offline, atol=0.011)


def test_heel_strike_timer_is_time_over_the_mean_stride(x64):
    """Strides of 1.0, 1.1, 1.2, ... s: after each heel strike the phase is 2 pi (t - t_last)
    divided by the mean of the last 3 strides (the seed 1.1 s standing in before), held at 0.999
    of the cycle; before the first heel strike NaN."""
    dt = 0.001
    t = np.arange(0, 9.0, dt)
    events = np.cumsum([0.3, 1.0, 1.1, 1.2, 1.0, 1.3, 1.1])
    load = _load(t, np.append(events, 20.0))
    timer = heel_strike_timer(load, 1.1, k=3)
    phase = np.asarray(timer_phases(timer, t, load))
    strike = events + 0.1 * 2 * dt  # the 10 % crossing of the rise
    durations = [1.1, 1.1, 1.1]
    expected = np.full(t.size, np.nan)
    for i, e in enumerate(strike):
        if i:
            durations = durations[1:] + [strike[i] - strike[i - 1]]
        end = strike[i + 1] if i + 1 < strike.size else t[-1] + 1
        inside = (t >= e + dt) & (t < end)
        expected[inside] = 2 * np.pi * np.minimum((t[inside] - e) / np.mean(durations), 0.999)
    known = np.isfinite(expected)
    assert np.all(np.isnan(phase[t < strike[0]]))
    np.testing.assert_allclose(phase[known], expected[known], atol=1e-6)


def test_heel_strike_timer_ignores_a_missed_strike_in_its_mean(x64):
    """A missed heel strike gives a 2.3 s 'stride': the phase holds at 0.999 of the cycle and the
    stride stays out of the mean (the next stride's phase uses 1.1 s again)."""
    dt = 0.001
    t = np.arange(0, 8.0, dt)
    events = np.array([0.5, 1.6, 2.7, 5.0, 6.1])  # one missed near 3.85
    load = _load(t, np.append(events, 20.0))
    phase = np.asarray(timer_phases(heel_strike_timer(load, 1.1), t, load))
    assert np.allclose(phase[(t > 3.9) & (t < 4.99)], 2 * np.pi * 0.999)
    after = (t > 5.1) & (t < 6.0)
    np.testing.assert_allclose(phase[after], 2 * np.pi * (t[after] - 5.0 - 0.0002) / 1.1, atol=1e-6)


def test_gait_event_timer_restarts_at_each_event(x64):
    """Two feet, the left's contacts half a stride after the right's; strides of 1 s, then a 1.5 s
    one (a turn). After each contact the phase is its event's (0 or pi) plus 2 pi (t - t_event)
    over the mean stride; over the long stride it is nearer the truth than the heel-strike
    timer's (RMS 14 % of the stride against 19 % by the closed forms)."""
    dt = 0.001
    t = np.arange(0, 7.0, dt)
    right = np.array([0.3, 1.3, 2.3, 3.8, 4.8, 5.8])
    left = right[:-1] + 0.5 * np.diff(right)
    loads = [_load(t, np.append(right, 20.0), stance=0.4), _load(t, np.append(left, 20.0), stance=0.4)]
    bank = jax.tree.map(lambda *a: jnp.stack(a), *(onset_detector(x, min_interval_s=0.5) for x in loads))
    timer = gait_event_timer(bank, np.array([0.0, np.pi]), 1.0)
    phase = np.asarray(timer_phases(timer, t, np.stack(loads, -1)))
    onset = 0.1 * 2 * dt  # the 10 % crossing of the rise
    inside = (t > left[2] + dt) & (t < right[3])
    expected = np.mod(np.pi + 2 * np.pi * (t[inside] - left[2] - onset), 2 * np.pi)
    np.testing.assert_allclose(phase[inside], expected, atol=1e-6)
    after = (t > right[1] + dt) & (t < left[1])
    np.testing.assert_allclose(phase[after], 2 * np.pi * (t[after] - right[1] - onset), atol=1e-6)
    long = (t > right[2] + dt) & (t < right[3])
    truth = 2 * np.pi * (t[long] - right[2]) / 1.5
    plain = np.asarray(timer_phases(heel_strike_timer(loads[0], 1.0), t, loads[0]))[long]
    events_rms, plain_rms = (circular_rms_pct(phase_error(p, truth)) for p in (phase[long], plain))
    assert events_rms == pytest.approx(14.4, abs=0.5) and plain_rms == pytest.approx(19.2, abs=0.5)
    assert np.all(np.isnan(phase[t < right[0]]))


def test_ekf_locks_onto_the_sensors_phase():
    """Two sensors that are known functions of the phase (a cosine and a skewed wave), with noise,
    at a cadence 10 % off the trained one: from a wrong start the EKF's phase error falls below
    1 % of the cycle after 5 s, and a NaN stretch of one sensor changes nothing much."""
    rng = np.random.default_rng(0)
    t = np.arange(0, 30, 0.01)
    omega = 1.1 * OMEGA
    phi = np.mod(omega * t + 1.0, 2 * np.pi)
    grid = 2 * np.pi * np.arange(128) / 128
    shape = [np.cos, lambda p: np.sin(p) + 0.5 * np.sin(2 * p + 0.3)]
    templates = np.stack([f(grid) for f in shape])
    ekf = phase_ekf(templates, np.full_like(templates, 0.05), 1.1)
    samples = np.stack([f(phi) for f in shape], -1) + rng.normal(0, 0.05, (t.size, 2))
    estimate = np.asarray(ekf_phases(ekf, t, samples))
    late = t > 5
    assert circular_rms_pct(phase_error(estimate, phi)[late]) < 1.0
    samples[1000:1500, 0] = np.nan
    gappy = np.asarray(ekf_phases(ekf, t, samples))
    assert np.all(np.isfinite(gappy)) and circular_rms_pct(phase_error(gappy, phi)[late]) < 1.5


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: onset_detector(np.ones(10)), "does not vary"),
        (lambda: onset_detector(np.arange(10.0), threshold=1.5), "threshold"),
        (lambda: heel_strike_timer(np.arange(10.0), 0.0), "period_s"),
        (lambda: heel_strike_timer(np.arange(10.0), 1.0, k=0), "k must be"),
        (lambda: gait_event_timer(onset_detector(np.arange(10.0)), [0.0], 1.0), "of one length E >= 1"),
        (lambda: phase_ekf(np.ones((1, 64)), np.ones((1, 64)), 1.0), "do not vary"),
        (lambda: phase_ekf(np.ones((1, 8)), np.ones((1, 8)), 1.0), "M >= 17"),
    ],
)
def test_timer_and_ekf_reject_bad_settings(call, match):
    with pytest.raises(ValueError, match=match):
        call()
