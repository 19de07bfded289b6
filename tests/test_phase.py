"""Phase estimation (cpgjax.phase): the observer of eq. (3), isochron maps, sensor-model fits, the
online estimator's (init, update) pair and its training stage."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import cpgjax.limit_cycle as lc
from cpgjax.gait.streams import reference_phase
from cpgjax.oscillators import AsymmetricVdPParams, asymmetric_van_der_pol
from cpgjax.phase.estimator import (
    PhaseEstimator,
    cycle_starts,
    estimate,
    realtime,
    train_estimator,
)
from cpgjax.phase.observer import observer_field, observer_h, observer_init, observer_state, observer_step
from cpgjax.phase.sensor import cycle_templates, fit_sensors, isochron_map


def wrap(x):
    return np.mod(np.asarray(x) + np.pi, 2 * np.pi) - np.pi


# --- the observer -----------------------------------------------------------------------------


@settings(max_examples=12, deadline=None)
@given(
    mu=st.floats(0.1, 4.0),
    b=st.floats(-1.0, 1.0),
    omega0=st.floats(0.5, 8.0),
    gain=st.floats(0.2, 20.0),
    x0=st.floats(-3.0, 3.0),
    v0=st.floats(-3.0, 3.0),
    e0=st.floats(-5.0, 5.0),
)
def test_observer_error_decays_as_exp_minus_lambda_t(mu, b, omega0, gain, x0, v0, e0):
    """On any trajectory of eq. (2) (transients included) the velocity estimate's error is
    e(0) exp(-lambda t), here against an independent scipy solve of the system and observer."""
    p = AsymmetricVdPParams(mu=mu, b=b, omega0=omega0)

    def rhs(t, s):
        x, v, z = s
        a = mu * (1 - b * x - x * x) * v - omega0**2 * x
        return [v, a, float(observer_field(z, x, p, gain))]

    z0 = observer_init(x0, p, gain, velocity=v0 + e0)
    t1 = 4.0 / gain
    ts = np.linspace(0, t1, 9)
    sol = solve_ivp(rhs, (0, t1), [x0, v0, z0], t_eval=ts, rtol=1e-11, atol=1e-11, method="DOP853")
    x, v, z = sol.y
    with jax.enable_x64(True):
        e = np.asarray(observer_state(z, x, p, gain))[:, 1] - v
    scale = abs(e0) + 1e-9 * (1 + np.max(np.abs(sol.y)))
    np.testing.assert_allclose(e, e0 * np.exp(-gain * ts), atol=1e-6 * scale + 1e-8 * np.max(np.abs(z)))


def test_observer_paper_form_is_lambda_one():
    """lambda = 1 gives the paper's coefficients k1 = -(1 + mu), k2 = mu b / 2, k3 = mu / 3."""
    mu, b = 1.7, 0.4
    p = AsymmetricVdPParams(mu=mu, b=b, omega0=3.0)
    y = np.linspace(-2, 2, 7)
    k1, k2, k3 = -(1 + mu), mu * b / 2, mu / 3
    np.testing.assert_allclose(observer_h(y, p, 1.0), k1 * y + k2 * y**2 + k3 * y**3, rtol=1e-6)
    z = 0.3
    np.testing.assert_allclose(
        observer_field(z, y, p, 1.0), -z + (k1 - 9.0) * y + k2 * y**2 + k3 * y**3, rtol=1e-5, atol=1e-6
    )


def test_observer_step_is_exact_for_linear_input(x64):
    """For an input u linear in time the discrete step equals the exact solution of
    z' = -lambda z + u, whatever dt (including the small-step series)."""
    p = AsymmetricVdPParams(mu=0.0, b=0.0, omega0=1.0)  # h(y) = -lambda y: u = -(lambda^2 + 1) y, linear in y
    gain = 3.0
    for dt in (1e-5, 1e-3, 0.05, 2.0):
        y0, y1, z0 = 0.7, -0.4, 1.3
        c = -(gain**2 + 1.0)
        sol = solve_ivp(
            lambda t, z, y0, y1, dt, c: -gain * z + c * (y0 + (y1 - y0) * t / dt),
            (0, dt),
            [z0],
            args=(y0, y1, dt, c),
            rtol=1e-12,
            atol=1e-14,
        )
        assert float(observer_step(z0, y0, y1, dt, p, gain)) == pytest.approx(sol.y[0, -1], rel=1e-9, abs=1e-12)


def test_observer_step_tracks_sampled_trajectories():
    """Fed samples of a trajectory at 100 Hz, the discrete observer's estimate converges to the
    true velocity (float32 step, errors of the first-order hold only)."""
    p = AsymmetricVdPParams(mu=1.0, b=0.3, omega0=6.0)
    dt = 0.01
    ts = np.arange(0, 3, dt)
    sol = solve_ivp(
        lambda t, s: np.asarray(asymmetric_van_der_pol(t, jnp.asarray(s), p)),
        (0, 3),
        [1.5, 0.0],
        t_eval=ts,
        rtol=1e-9,
        atol=1e-9,
    )
    x, v = sol.y
    gain = 6.0
    z = observer_init(x[0], p, gain, velocity=5.0)  # 5 units/s off the true velocity 0

    def step(z, ys):
        z = observer_step(z, ys[0], ys[1], dt, p, gain)
        return z, observer_state(z, ys[1], p, gain)[1]

    _, v_hat = jax.lax.scan(step, jnp.asarray(z, jnp.float32), jnp.stack([x[:-1], x[1:]], -1).astype(np.float32))
    late = ts[1:] > 1.5
    assert np.max(np.abs(np.asarray(v_hat)[late] - v[1:][late])) < 0.02 * np.ptp(v)
    assert abs(float(v_hat[0]) - v[1]) > 3.0  # it started off and converged


# --- sensor models and isochrons ----------------------------------------------------------------

TRUE = AsymmetricVdPParams(mu=4.2, b=0.3, omega0=6.0)  # mu / omega0 = 0.7 is off the start grid
PERIOD = 1.1  # s, of every known model below
# (nu = mu / omega0, b) of three known models, all off the start grid
SHAPES = [(0.7, 0.3), (0.35, -0.5), (1.6, 0.6)]


@pytest.fixture(scope="module")
def true_cycle():
    field = lc.Field(asymmetric_van_der_pol, TRUE)
    return lc.find_limit_cycle(field, jnp.asarray([2.0, 0.0]), period=1.0, steps_per_period=128)


@pytest.fixture(scope="module")
def known():
    """Three models of period PERIOD (omega0 from the shape's period at omega0 = 1), their cycles
    read out as offset + scale x from 40 samples in, and the fit of those templates (three
    sensors: the estimator tests below fit three too, and share the compiled code)."""
    nu, b = (np.array(v) for v in zip(*SHAPES, strict=True))
    unit = AsymmetricVdPParams(mu=jnp.asarray(nu), b=jnp.asarray(b), omega0=jnp.ones(3))
    y0 = jnp.asarray([[2.0, 0.0]] * 3)
    tau = np.asarray(lc.find_limit_cycle(lc.Field(asymmetric_van_der_pol, unit), y0, period=7.0).period)
    omega0 = tau / PERIOD
    params = AsymmetricVdPParams(mu=jnp.asarray(nu * omega0), b=jnp.asarray(b), omega0=jnp.asarray(omega0))
    cycle = lc.find_limit_cycle(lc.Field(asymmetric_van_der_pol, params), y0, period=PERIOD, steps_per_period=128)
    offset, scale = np.array([10.0, -3.0, 0.5]), np.array([3.0, 20.0, 0.1])
    templates = offset[:, None] + scale[:, None] * np.roll(np.asarray(cycle.orbit[:, :, 0]), 40, axis=1)
    return params, offset, scale, cycle, fit_sensors(templates, PERIOD)


def test_fit_sensors_recovers_known_models(known):
    params, offset, scale, cycle, fitted = known
    m = fitted.model
    assert np.all(fitted.converged)
    np.testing.assert_allclose(np.asarray(m.oscillator.mu), np.asarray(params.mu), rtol=0.05)
    np.testing.assert_allclose(np.asarray(m.oscillator.b), np.asarray(params.b), atol=0.03)
    np.testing.assert_allclose(np.asarray(m.oscillator.omega0), np.asarray(params.omega0), rtol=0.01)
    assert np.all(np.abs(np.asarray(m.offset) - offset) < 0.01 * scale)
    np.testing.assert_allclose(np.asarray(m.scale), scale, rtol=0.02)
    np.testing.assert_allclose(np.asarray(m.period), PERIOD, rtol=1e-3)
    span = scale * np.ptp(np.asarray(cycle.orbit[:, :, 0]), axis=1)
    assert np.all(np.asarray(m.rms) < 0.01 * span)
    assert np.all(np.asarray(m.rms) <= fitted.start_rms + 1e-6)
    # each template's phase zero is its cycle's sample 128 - 40: phase_offset = 2 pi 88 / 128
    assert np.max(np.abs(wrap(np.asarray(m.phase_offset) - 2 * np.pi * 88 / 128))) < 0.03
    assert np.all(np.abs(fitted.cycles - fitted.templates) < 0.02 * span[:, None])


def test_fit_sensors_errors():
    with pytest.raises(ValueError, match="period_s"):
        fit_sensors(np.ones((1, 64)) + np.arange(64), -1.0)
    with pytest.raises(ValueError, match=r"template\(s\) \[1\] do not vary"):
        fit_sensors(np.stack([np.sin(np.arange(64)), np.ones(64)]), 1.0)
    with pytest.raises(ValueError, match="finite"):
        fit_sensors(np.full((1, 64), np.nan), 1.0)


def test_isochron_map_matches_direct_asymptotic_phase(true_cycle):
    """The interpolated map against asymptotic phase computed directly (more periods) at random
    points of the phase plane, on the cycle and off it (inside and outside)."""
    iso = isochron_map(TRUE, true_cycle, grid=96)
    rng = np.random.default_rng(1)
    orbit = np.asarray(true_cycle.orbit)
    center, half = 0.5 * (orbit.max(0) + orbit.min(0)), 0.5 * (orbit.max(0) - orbit.min(0))
    on = orbit[rng.integers(0, 128, 20)]
    angle = rng.uniform(0, 2 * np.pi, 60)
    radius = rng.uniform(0.5, 1.4, 60)
    off = center + half * radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    points = np.concatenate([on, off]).astype(np.float32)
    direct, distance = lc.asymptotic_phase(lc.Field(asymmetric_van_der_pol, TRUE), true_cycle, points, periods=40)
    assert float(np.max(distance)) < 5e-3  # the reference itself is within this of its cycle
    mapped = jax.vmap(iso)(jnp.asarray(points))
    err = np.abs(wrap(np.asarray(mapped) - np.asarray(direct)))
    assert np.max(err[:20]) < 0.02  # on the cycle
    assert np.max(err) < 0.06 and np.median(err) < 0.01
    assert float(iso.error) < 0.01
    # jits and vmaps like any function of arrays
    assert float(jax.jit(lambda p: iso(p))(jnp.asarray(points[7]))) == pytest.approx(float(mapped[7]), abs=1e-6)
    # and in float64: a vmapped lookup's slice indices share one integer dtype (a bare 0 was
    # int64 beside the int32 cell index, which the batched slice refused)
    with jax.enable_x64(True):
        wide = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), iso)
        np.testing.assert_allclose(jax.vmap(wide)(jnp.asarray(points, jnp.float64)), mapped, atol=1e-5)


# --- the online estimator -----------------------------------------------------------------------


def walk(duration, rate, *, cadence=0.9, seed=0, jitter=0.0, noise=0.02):
    """Three synthetic sensors driven by the phase 2 pi cadence t: a sine, a skewed wave and a
    square-ish wave, with noise; heel strikes at phase zero."""
    rng = np.random.default_rng(seed)
    n = int(duration * rate)
    dt = np.full(n, 1 / rate) * (1 + jitter * rng.uniform(-1, 1, n))
    t = np.concatenate([[0.0], np.cumsum(dt[:-1])])
    phi = 2 * np.pi * cadence * t
    signals = np.stack([20 * np.cos(phi), 30 * np.sin(phi + 0.4 * np.sin(phi)), np.tanh(3 * np.sin(phi - 1.0))], -1)
    signals += noise * np.ptp(signals, 0) * rng.normal(size=signals.shape)
    events = np.arange(0, duration * cadence + 1) / cadence
    return t, signals, events, np.mod(phi, 2 * np.pi)


@pytest.fixture(scope="module")
def trained():
    t, signals, events, _ = walk(30.0, 100.0)
    return train_estimator(t, signals, ("a", "b", "c"), events=events)


@pytest.mark.xdist_group("trained")  # one worker trains the estimator
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_estimator_tracks_the_phase(trained):
    est, training = trained
    assert training.strides >= 20
    assert np.all(training.fit.converged)
    t, signals, _, true = walk(20.0, 100.0, seed=1)
    out = estimate(est, t, signals)
    late = t > 3.0
    err = wrap(np.asarray(out.phase)[late] - true[late])
    assert np.sqrt(np.mean(err**2)) < 2 * np.pi * 0.02  # 2 % of the cycle
    assert np.all(np.asarray(out.ready)[late])
    assert float(np.median(np.asarray(out.omega)[late])) == pytest.approx(2 * np.pi * 0.9, rel=0.02)
    for k in range(3):
        assert np.sqrt(np.mean(wrap(np.asarray(out.phases)[late, k] - true[late]) ** 2)) < 2 * np.pi * 0.05


@pytest.mark.xdist_group("trained")  # one worker trains the estimator
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_estimator_online_updates_equal_the_recording_run_and_vmap(trained):
    est, _ = trained
    t, signals, _, _ = walk(3.0, 100.0, seed=2)
    whole = estimate(est, t, signals)
    update = eqx.filter_jit(est.update)
    state = est.init(t[0], signals[0])
    phases = []
    for ti, si in zip(t, signals, strict=True):
        state, out = update(state, ti, si)
        phases.append(float(out.phase))
    np.testing.assert_allclose(phases, np.asarray(whole.phase), atol=1e-4)
    rt = realtime(est)  # the flat-state form gives the same numbers
    flat = rt.init(t[0], signals[0])
    for i in range(len(t)):
        flat, row = rt.step(flat, np.concatenate([[t[i]], signals[i]]))
        if i in (0, 50, len(t) - 1):
            assert float(row[0]) == pytest.approx(phases[i], abs=1e-4)
            np.testing.assert_allclose(np.asarray(row[2:]), np.asarray(whole.phases[i]), atol=1e-4)
    streams = [walk(3.0, 100.0, seed=s) for s in (3, 4, 5)]
    ts = jnp.asarray(np.stack([s[0] for s in streams]))
    xs = jnp.asarray(np.stack([s[1] for s in streams]))
    batched = jax.vmap(lambda t, x: estimate(est, t, x).phase)(ts, xs)
    for i, s in enumerate(streams):
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(estimate(est, s[0], s[1]).phase), atol=1e-4)


@pytest.mark.xdist_group("trained")  # one worker trains the estimator
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_estimator_irregular_sampling_and_dropouts(trained):
    est, _ = trained
    t, signals, _, true = walk(20.0, 100.0, seed=6, jitter=0.5)
    signals = signals.copy()
    gone = (t > 8) & (t < 12)
    signals[gone, 0] = np.nan  # sensor a drops out for 4 s
    signals[t > 15, :] = np.nan  # then all of them
    out = estimate(est, t, signals)
    for field in out:
        assert np.all(np.isfinite(np.asarray(field)))
    ready = np.asarray(out.ready)
    assert not ready[gone, 0].any() and ready[gone, 1:].all()
    back = (t > 12 + 3.0 / float(est.gain[0]) + 0.05) & (t < 15)
    assert ready[back, 0].all()  # restarted, warmed up, back in the fusion
    err = wrap(np.asarray(out.phase) - true)
    assert np.sqrt(np.mean(err[(t > 3) & (t < 15)] ** 2)) < 2 * np.pi * 0.03
    # with every sensor gone the fusion predicts at its cadence: no jump, slow drift
    assert np.max(np.abs(err[(t > 15) & (t < 16)])) < 2 * np.pi * 0.05


@pytest.mark.xdist_group("trained")  # the same shapes as `trained`: its compiled fits
def test_training_without_events_uses_the_first_sensor():
    t, signals, events, true = walk(30.0, 100.0, seed=7)
    starts = cycle_starts(t, signals[:, 0])
    # sensor a is 20 cos(phi): it crosses its median upwards at phi = 3 pi / 2
    assert np.max(np.abs(wrap(2 * np.pi * 0.9 * starts - 1.5 * np.pi))) < 0.1
    est, training = train_estimator(t, signals, ("a", "b", "c"), fusion="hopf")
    out = estimate(est, t, signals)
    late = t > 5
    err = wrap(np.asarray(out.phase)[late] - (true[late] - 1.5 * np.pi))
    assert np.sqrt(np.mean(err**2)) < 2 * np.pi * 0.03


def test_reference_phase_and_templates():
    t = np.linspace(0, 3, 301)
    ref = reference_phase(t, [0.5, 1.5, 2.5])
    assert np.isnan(ref[t < 0.5]).all() and np.isnan(ref[t > 2.5]).all()
    assert ref[t == 1.0][0] == pytest.approx(np.pi)
    signal = np.sin(2 * np.pi * t)[:, None]
    mean, sd, period, n = cycle_templates(t, signal, [0.0, 1.0, 2.0, 3.0], samples=32)
    assert period == pytest.approx(1.0) and n == 3
    np.testing.assert_allclose(mean[0], np.sin(2 * np.pi * np.arange(32) / 32), atol=2e-3)
    with pytest.raises(ValueError, match="at least 3 events"):
        cycle_templates(t, signal, [0.0, 1.0])


@pytest.mark.xdist_group("trained")  # one worker trains the estimator
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_estimator_errors(trained):
    est, _ = trained
    with pytest.raises(ValueError, match=r"shape \(2,\); expected \(3,\)"):
        est.init(0.0, np.zeros(2))
    with pytest.raises(ValueError, match="fusion must be one of"):
        train_estimator(np.arange(10.0), np.zeros((10, 1)), ("a",), fusion="median")
    with pytest.raises(ValueError, match="gain_per_omega"):
        train_estimator(np.arange(10.0), np.zeros((10, 1)), ("a",), gain_per_omega=-1)
    with pytest.raises(ValueError, match="2 names for 1 signals"):
        train_estimator(np.arange(10.0), np.zeros((10, 1)), ("a", "b"))
    with pytest.raises(ValueError, match="estimate: t has shape"):
        estimate(est, np.arange(5.0), np.zeros((5, 2)))
    assert isinstance(est, PhaseEstimator)
    assert math.isfinite(float(est.warmup_s[0]))
