"""limit_cycle: shooting, Floquet multipliers, asymptotic phase, phase response and recovery,
against closed forms (Hopf, weakly nonlinear van der Pol, Liouville's formula), finite
differences, an independent event-located solver, and Python loops."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cpgjax as cj
from cpgjax import limit_cycle as lc
from cpgjax.oscillators import HopfParams, hopf

GAMMA, MU, OMEGA = 0.5, 2.0, 1.3  # Hopf: radius sqrt(MU), period 2 pi / OMEGA
HOPF_MULTIPLIER = math.exp(-2 * GAMMA * MU * 2 * math.pi / OMEGA)  # r' = GAMMA (MU - r^2) r linearised


def _hopf():
    return lc.Field(hopf, HopfParams(gamma=GAMMA, mu=MU, omega=OMEGA))


def _oscillator(eps, delta=0.0, amplitude=2.0):
    """One oscillator designed by harmonic balance to ``amplitude`` at 1 rad/s (radians)."""
    spec = cj.DesignSpec(
        amplitude=[amplitude], offset=[0.0], eps=[eps], delta=[delta], ratio=(1,), omega=1.0, unit="rad"
    )
    return cj.design(spec)


def _linear_field(damping):
    """x'' = -damping x' - x: a spiral to the origin for damping > 0, none for damping < 0."""
    return lc.Field(lambda t, y, c: jnp.stack([y[1], -c * y[1] - y[0]]), jnp.asarray(damping))


@pytest.fixture(scope="module")
def hopf_cycle():
    with jax.enable_x64(True):
        return lc.find_limit_cycle(_hopf(), jnp.array([0.3, 0.1]), period=5.0, dtype="float64", steps_per_period=256)


def test_hopf_cycle_period_radius_and_multiplier(hopf_cycle, x64):
    c = hopf_cycle
    assert lc.CycleStatus(int(c.status)) == lc.CycleStatus.FOUND
    np.testing.assert_allclose(float(c.period), 2 * math.pi / OMEGA, rtol=1e-8)
    # phase zero: x crosses 0 downwards, i.e. (0, sqrt(mu)); every sample lies on the circle
    np.testing.assert_allclose(np.asarray(c.state), [0.0, math.sqrt(MU)], atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(c.orbit), axis=-1), math.sqrt(MU), rtol=1e-8)
    np.testing.assert_allclose(np.sort(np.abs(np.asarray(c.multipliers))), [HOPF_MULTIPLIER, 1.0], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(float(c.leading_multiplier), HOPF_MULTIPLIER, rtol=1e-6)
    assert float(c.residual) < 1e-9


@pytest.mark.parametrize("eps", [0.01, 0.03])
def test_weakly_nonlinear_van_der_pol_multiplier(eps, x64):
    # averaging: r' = eps r / 2 (1 - r^2 / 4) for p = 1, so the multiplier is exp(-2 pi eps) + O(eps^2)
    c = lc.find_limit_cycle(_oscillator(eps), jnp.array([[1.0], [0.0]]), dtype="float64", settle_periods=60)
    np.testing.assert_allclose(float(c.period), 2 * math.pi, rtol=2 * eps**2)
    np.testing.assert_allclose(math.log(float(c.leading_multiplier)), -2 * math.pi * eps, rtol=eps)
    np.testing.assert_allclose(np.max(np.asarray(c.orbit)[:, 0, 0]), 2.0, rtol=eps)


@pytest.mark.parametrize("eps, delta", [(0.5, 0.0), (0.0, 0.5), (0.4, 0.6), (1.5, 1.0)])
def test_multiplier_obeys_liouville(eps, delta, x64):
    # for a planar cycle the trivial multiplier is 1, so the other one is det(monodromy) =
    # exp(integral of the divergence over the orbit), here eps (1 - p x^2) + delta (1 - 3 q x'^2)
    net = _oscillator(eps, delta)
    c = lc.find_limit_cycle(net, jnp.array([[1.0], [0.0]]), dtype="float64", steps_per_period=512)
    x, v = np.asarray(c.orbit)[:, 0, 0], np.asarray(c.orbit)[:, 1, 0]
    p, q = float(net.p[0]), float(net.q[0])
    divergence = eps * (1 - p * x**2) + delta * (1 - 3 * q * v**2)
    exact = math.exp(np.mean(divergence) * float(c.period))  # periodic samples: spectrally accurate
    np.testing.assert_allclose(float(c.leading_multiplier), exact, rtol=1e-6, atol=1e-12)


@pytest.mark.slow  # 17 s of CPU (2-core machine, shared)
def test_batched_equals_single(x64):
    nets = [_oscillator(e, d) for e, d in [(0.1, 0.0), (0.2, 0.3), (0.0, 0.4)]]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *nets)
    y0 = jnp.array([[1.0], [0.0]])
    together = lc.find_limit_cycle(batch, jnp.broadcast_to(y0, (3, 2, 1)), dtype="float64")
    for i, net in enumerate(nets):
        alone = lc.find_limit_cycle(net, y0, dtype="float64")
        for name in ("period", "state", "orbit", "multipliers"):
            np.testing.assert_allclose(getattr(together, name)[i], getattr(alone, name), rtol=1e-9, atol=1e-10)
    # and the same under jax.vmap of the single-system call
    mapped = jax.vmap(lambda n: lc.find_limit_cycle(n, y0, dtype="float64", throw=False).period)(batch)
    np.testing.assert_allclose(mapped, together.period, rtol=1e-12)


@pytest.mark.slow  # 17 s of CPU (2-core machine, shared)
def test_gradient_of_multiplier_matches_finite_differences(x64):
    def multiplier(eps):
        net = cj.HybridNetwork(
            eps=eps * jnp.ones(1),
            p=jnp.ones(1),
            delta=jnp.zeros(1),
            q=jnp.zeros(1),
            Omega=jnp.ones(1),
            offset=jnp.zeros(1),
        )
        return lc.find_limit_cycle(net, jnp.array([[2.0], [0.0]]), dtype="float64", throw=False).leading_multiplier

    eps, h = 0.2, 1e-5
    grad = float(jax.grad(multiplier)(eps))
    fd = (float(multiplier(eps + h)) - float(multiplier(eps - h))) / (2 * h)
    np.testing.assert_allclose(grad, fd, rtol=1e-5)
    # and close to the averaging estimate d/d eps exp(-2 pi eps)
    np.testing.assert_allclose(grad, -2 * math.pi * math.exp(-2 * math.pi * eps), rtol=0.05)


@pytest.mark.slow
def test_switched_cpg_multipliers_include_the_saltation(x64):
    # The monodromy matrix of the switched CPG (autodiff through the located switches of the RK4
    # map) against central differences of the event-located adaptive solve (diffrax Dopri8).
    net = cj.paper_cpg()
    c = lc.find_limit_cycle(net, cj.paper_initial_state(), dtype="float64", steps_per_period=256)
    period, state, scale = float(c.period), np.asarray(c.state).ravel(), np.asarray(c.scale).ravel()
    h = 1e-5 * scale
    starts = np.concatenate([state + np.diag(h), state - np.diag(h)]).reshape(12, 2, 3)
    ends = cj.simulate(
        net, starts, t1=period, rtol=1e-12, atol=1e-12, solver="dopri8", dtype="float64", max_steps=10**5
    )
    assert np.all(np.asarray(ends.status) == 0)
    ends = np.asarray(ends.ys[:, -1]).reshape(12, 6)
    fd = ((ends[:6] - ends[6:]) / (2 * h[:, None])).T
    np.testing.assert_allclose(np.asarray(c.monodromy), fd, rtol=0, atol=2e-3 * np.abs(fd).max())
    exact = np.sort(np.abs(np.linalg.eigvals(fd)))
    np.testing.assert_allclose(np.sort(np.abs(np.asarray(c.multipliers))), exact, atol=2e-3)
    # the check has teeth: the field jumps at the switch (hip velocity zero), so a monodromy
    # without the saltation matrices would be off by far more than the tolerance
    orbit = np.asarray(c.orbit)
    at_switch = orbit[np.argmin(np.abs(orbit[:, 1, 1]))]
    jump = cj.vector_field(0.0, at_switch, net.negative) - cj.vector_field(0.0, at_switch, net.positive)
    assert np.abs(np.asarray(jump)[1]).max() > 1.0  # deg/s^2


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_no_cycle_status_and_error():
    damped = _linear_field(0.5)
    with pytest.raises(lc.LimitCycleError, match="NO_OSCILLATION"):
        lc.find_limit_cycle(damped, jnp.array([1.0, 0.0]), period=6.0)
    out = lc.find_limit_cycle(damped, jnp.array([1.0, 0.0]), period=6.0, throw=False)
    assert lc.CycleStatus(int(out.status)) == lc.CycleStatus.NO_OSCILLATION
    assert np.isnan(float(out.period))
    # a batch: one lane without a cycle, the others found
    batch = lc.Field(_linear_field(0.0).field, jnp.array([0.5, -0.5]))
    statuses = lc.find_limit_cycle(batch, jnp.array([1.0, 0.0]), period=6.0).status
    assert lc.CycleStatus(int(statuses[0])) == lc.CycleStatus.NO_OSCILLATION
    assert lc.CycleStatus(int(statuses[1])) != lc.CycleStatus.FOUND  # growing without bound
    good = lc.find_limit_cycle(_oscillator(0.3), jnp.array([[1.0], [0.0]]))
    assert lc.CycleStatus(int(good.status)) == lc.CycleStatus.FOUND


def test_isochrons_match_hopf_closed_form(hopf_cycle, x64):
    # the Hopf field's isochrons are rays: phase = atan2(y, x) - pi / 2 (phase zero at (0, sqrt(mu)))
    points = np.random.default_rng(0).uniform(-3, 3, (400, 2))
    phase, left = lc.asymptotic_phase(_hopf(), hopf_cycle, points, periods=10)
    exact = np.mod(np.arctan2(points[:, 1], points[:, 0]) - np.pi / 2, 2 * np.pi)
    assert np.max(np.abs(np.angle(np.exp(1j * (np.asarray(phase) - exact))))) < 1e-6
    assert np.max(np.asarray(left)) < 1e-3
    # batched against one by one
    for k in range(3):
        single, _ = lc.asymptotic_phase(_hopf(), hopf_cycle, points[k : k + 1], periods=10)
        np.testing.assert_allclose(single[0], phase[k], rtol=1e-12)


@pytest.mark.parametrize("kick", [(0.1, 0.0), (0.0, -0.3)])
def test_phase_response_matches_hopf_closed_form(hopf_cycle, kick, x64):
    phase, shift = lc.phase_response(_hopf(), hopf_cycle, jnp.asarray(kick))
    theta = np.asarray(phase) + np.pi / 2
    r = math.sqrt(MU)
    exact = np.arctan2(r * np.sin(theta) + kick[1], r * np.cos(theta) + kick[0]) - theta
    np.testing.assert_allclose(np.asarray(shift), np.angle(np.exp(1j * exact)), atol=1e-6)


def test_recovery_time_matches_hopf_closed_form(hopf_cycle, x64):
    # radial kicks: r^2(t) = mu / (1 + (mu / r0^2 - 1) exp(-2 gamma mu t)), scaled distance |r - sqrt(mu)| / sqrt(mu)
    r0 = math.sqrt(MU) * np.array([0.5, 0.8, 1.3, 1.6])
    angle = np.array([0.3, 2.0, 4.0, 5.5])
    starts = np.stack([r0 * np.cos(angle), r0 * np.sin(angle)], -1)
    tol, checks = 0.02, 32
    out = lc.recovery(_hopf(), hopf_cycle, starts, periods=10, tol=tol, checks_per_period=checks)
    period = 2 * math.pi / OMEGA
    for i, r in enumerate(r0):
        target = math.sqrt(MU) * (1 - tol if r < math.sqrt(MU) else 1 + tol)
        t = -math.log((MU / target**2 - 1) / (MU / r**2 - 1)) / (2 * GAMMA * MU)
        # measured on the check grid: the first check after the exact crossing
        assert t / period <= float(out.time_periods[i]) <= t / period + 1 / checks + 1e-9
    assert np.all(np.asarray(out.recovered))
    # radial kicks do not shift the phase of a Hopf oscillator
    np.testing.assert_allclose(np.asarray(out.phase), np.mod(angle - np.pi / 2, 2 * np.pi), atol=1e-6)


def test_perturbations_and_recovery_of_a_network():
    net = _oscillator(0.3, 0.3)
    c = lc.find_limit_cycle(net, jnp.array([[1.0], [0.0]]))
    draw = lc.perturb(c, jax.random.PRNGKey(0), 256, magnitude=(0.1, 0.3))
    assert draw.state.shape == (256, 2, 1)
    assert np.all((np.asarray(draw.magnitude) >= 0.1) & (np.asarray(draw.magnitude) <= 0.3))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(draw.direction), axis=-1), 1.0, rtol=1e-5)
    angles_only = lc.perturb(c, jax.random.PRNGKey(0), 16, components=[0])
    assert np.all(np.asarray(angles_only.direction)[:, 1] == 0)
    out = lc.recovery(net, c, draw.state, phase0=draw.phase, periods=20, keep_distance=True)
    assert out.distance.shape == (20 * 16 + 1, 256)
    # the first distance is at most the drawn magnitude (the orbit point is within it)
    assert np.all(np.asarray(out.distance[0]) <= np.asarray(draw.magnitude) * (1 + 1e-5))
    assert np.all(np.asarray(out.recovered))
    # the median is set by the leading multiplier: log(magnitude / tol) / -log(multiplier), within a period
    predicted = np.log(np.median(np.asarray(draw.magnitude)) / 0.02) / -np.log(float(c.leading_multiplier))
    assert abs(float(np.median(np.asarray(out.time_periods))) - predicted) < 1.0
    assert np.all(np.abs(np.asarray(out.phase_shift)) <= np.pi)
    # under jit, the same numbers
    jitted = jax.jit(lambda y: lc.recovery(net, c, y, phase0=draw.phase, periods=20).time_periods)(draw.state)
    np.testing.assert_allclose(jitted, out.time_periods)


def test_bad_input_is_named():
    net = _oscillator(0.3)
    with pytest.raises(ValueError, match="y0 has shape"):
        lc.find_limit_cycle(net, jnp.zeros((2, 2)))
    with pytest.raises(ValueError, match="period guess"):
        lc.find_limit_cycle(_hopf(), jnp.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="steps_per_period"):
        lc.find_limit_cycle(net, jnp.array([[1.0], [0.0]]), steps_per_period=4)
    with pytest.raises(ValueError, match="period guesses must be > 0"):
        lc.find_limit_cycle(net, jnp.array([[1.0], [0.0]]), period=-1.0)
    with pytest.raises(ValueError, match="period has shape"):
        lc.find_limit_cycle(net, jnp.array([[1.0], [0.0]]), period=jnp.ones(3))
    with pytest.raises(ValueError, match="reference=5"):
        lc.find_limit_cycle(net, jnp.array([[1.0], [0.0]]), reference=5)
    c = lc.find_limit_cycle(net, jnp.array([[1.0], [0.0]]))
    with pytest.raises(ValueError, match="checks_per_period=3"):
        lc.recovery(net, c, c.orbit[:2], checks_per_period=3)
    with pytest.raises(ValueError, match="states have shape"):
        lc.recovery(net, c, jnp.zeros((4, 2, 2)))
    with pytest.raises(ValueError, match="magnitude"):
        lc.perturb(c, jax.random.PRNGKey(0), 4, magnitude=(0.5, 0.1))
    with pytest.raises(ValueError, match="components"):
        lc.perturb(c, jax.random.PRNGKey(0), 4, components=[7])
    with pytest.raises(ValueError, match="kick has shape"):
        lc.phase_response(net, c, jnp.zeros(3))
    failed = lc.find_limit_cycle(_linear_field(0.5), jnp.array([1.0, 0.0]), period=6.0, throw=False)
    with pytest.raises(ValueError, match="cycle was not found"):
        lc.recovery(_linear_field(0.5), failed, jnp.zeros((1, 2)))


def test_recovery_integrates_in_the_cycles_dtype(x64):
    net = _oscillator(0.3)  # float64 parameters under x64
    c = lc.find_limit_cycle(net, jnp.array([[1.0], [0.0]]))  # a float32 cycle
    out = lc.recovery(net, c, c.orbit[:4] * 1.1, periods=10)
    assert out.time_periods.dtype == jnp.float32 and np.all(np.asarray(out.recovered))


def test_batch_of_fields_with_shared_scalars(x64):
    # omega per lane, gamma and mu shared; one period guess per lane
    batch = lc.Field(hopf, HopfParams(gamma=GAMMA, mu=MU, omega=jnp.array([1.0, 2.0, 3.0])))
    c = lc.find_limit_cycle(batch, jnp.array([0.3, 0.1]), period=jnp.array([6.0, 3.0, 2.0]), dtype="float64")
    np.testing.assert_allclose(np.asarray(c.period), 2 * np.pi / np.array([1.0, 2.0, 3.0]), rtol=1e-6)  # RK4, 128 steps
    np.testing.assert_allclose(
        c.leading_multiplier, np.exp(-2 * GAMMA * MU * 2 * np.pi / np.array([1, 2, 3])), rtol=1e-5
    )


def _batch_failing_eigvals(m):
    """``jnp.linalg.eigvals`` as cuSolver's ``geev`` behaves on CUDA (JAX 0.11): one non-finite
    matrix fails the whole batched call (a vmapped callback sees the whole batch)."""

    def host(a):
        if not np.all(np.isfinite(a)):
            raise RuntimeError("geev: a non-finite matrix in the batch")
        return np.linalg.eigvals(a).astype(np.result_type(a.dtype, np.complex64))

    dtype = jnp.result_type(m.dtype, jnp.complex64)
    return jax.pure_callback(host, jax.ShapeDtypeStruct(m.shape[:-1], dtype), m, vmap_method="expand_dims")


def test_a_diverged_lane_does_not_fail_the_batch_s_multipliers(monkeypatch):
    # a Hopf cycle in (x, y) beside z' = a z: the lane with a > 0 overflows, and its monodromy
    # matrix with it; the others' multipliers must still come back (on the GPU they did not)
    def field(t, y, a):
        r2 = y[0] ** 2 + y[1] ** 2
        return jnp.stack([y[0] - y[1] - r2 * y[0], y[0] + y[1] - r2 * y[1], a * y[2]])

    monkeypatch.setattr(jnp.linalg, "eigvals", _batch_failing_eigvals)
    batch = lc.Field(field, jnp.array([-1.0, 4.0, -0.5]))
    c = lc.find_limit_cycle(batch, jnp.array([0.5, 0.0, 0.1]), period=6.0)
    status = [lc.CycleStatus(int(s)) for s in c.status]
    assert status[0] == status[2] == lc.CycleStatus.FOUND and status[1] != lc.CycleStatus.FOUND
    assert np.all(np.isnan(np.asarray(c.multipliers[1])))
    for lane, a in ((0, -1.0), (2, -0.5)):  # multipliers 1, exp(-4 pi) (radial), exp(2 pi a) (z)
        got = np.sort(np.abs(np.asarray(c.multipliers[lane])))
        np.testing.assert_allclose(got, np.sort([1.0, math.exp(-4 * math.pi), math.exp(2 * math.pi * a)]), atol=2e-4)
