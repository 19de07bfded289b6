"""simulate(): solvers, switching, batching, per-lane status, dtypes, jit/grad and bad input."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cpgjax as cj
from cpgjax.simulate import Status

T = 2 * math.pi  # one hip cycle of the preset at omega = 1 rad/s


@pytest.fixture(scope="module")
def net():
    return cj.paper_cpg()


@pytest.fixture(scope="module")
def cycle_states(net):
    """200 states of the preset's steady-state cycle, (200, 2, 3)."""
    run = cj.simulate(net, cj.paper_initial_state(), t1=30 * T, ts=np.linspace(29 * T, 30 * T, 200, endpoint=False))
    return np.asarray(run.ys)


def _linear(n=2, eps=0.3):
    """A network of uncoupled oscillators without nonlinearity: x'' = (eps + delta) x' - x."""
    z = jnp.zeros(n)
    return cj.HybridNetwork(eps=jnp.full(n, eps), p=z, delta=z, q=z, Omega=jnp.ones(n), offset=z)


def test_linear_network_matches_closed_form(x64):
    # x'' - 2 a x' + x = 0 with a = eps / 2: x = exp(a t) (cos(w t) - (a / w) sin(w t)) from x = 1, x' = 0
    a, w = 0.15, math.sqrt(1 - 0.15**2)
    ts = np.linspace(0, 10, 41)
    run = cj.simulate(_linear(1), np.array([[1.0], [0.0]]), t1=10.0, ts=ts, rtol=1e-10, atol=1e-10, dtype="float64")
    exact = np.exp(a * ts) * (np.cos(w * ts) - (a / w) * np.sin(w * ts))
    assert np.max(np.abs(np.asarray(run.theta[:, 0]) - exact)) < 1e-7


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_adaptive_switched_batch_of_10000_all_succeed(net, cycle_states):
    """The issue's robustness requirement: 10,000 states drawn around the cycle, adaptive steps."""
    rng = np.random.default_rng(1)
    y0 = cycle_states[rng.integers(0, 200, 10_000)]
    y0 = y0 * (1 + 0.1 * rng.standard_normal(y0.shape)) + rng.normal(0.0, 2.0, y0.shape)
    run = cj.simulate(net, y0, t1=4 * T)
    assert run.status.shape == (10_000,)
    assert np.all(np.asarray(run.status) == Status.SUCCESS)
    assert np.all(np.isfinite(np.asarray(run.ys)))
    # two switches per hip cycle: the event location neither misses nor repeats them
    switches = np.asarray(run.num_switches)
    assert 6 <= switches.min() and switches.max() <= 10


def test_event_located_switching_matches_dense_fixed_steps(x64, net):
    """The adaptive hybrid-system solve and the fixed-step RK4 with located switches are two
    independent treatments of the discontinuity; both converge to the same trajectory."""
    ts = np.linspace(0, 5 * T, 21)
    adaptive = cj.simulate(net, cj.paper_initial_state(), t1=5 * T, ts=ts, rtol=1e-11, atol=1e-11, dtype="float64")
    fixed = cj.simulate(net, cj.paper_initial_state(), t1=5 * T, ts=ts, solver="rk4", dt0=T / 1600, dtype="float64")
    assert np.max(np.abs(np.asarray(adaptive.theta) - np.asarray(fixed.theta))) < 1e-6


@pytest.mark.slow  # 43 s of CPU with the module fixtures (2-core machine, shared)
def test_rk4_switched_is_fourth_order(x64, net, cycle_states):
    """Locating the switch keeps RK4 fourth order; stepping across the discontinuity would not."""
    y0 = cycle_states[37]
    ts = np.linspace(0, 4 * T, 9)
    ref = cj.simulate(net, y0, t1=4 * T, ts=ts, solver="dopri8", rtol=1e-12, atol=1e-12, dtype="float64")
    errors = []
    for per_cycle in (100, 200, 400):
        run = cj.simulate(net, y0, t1=4 * T, ts=ts, solver="rk4", dt0=T / per_cycle, dtype="float64")
        errors.append(np.max(np.abs(np.asarray(run.theta) - np.asarray(ref.theta))))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(ratios > 10), (errors, ratios)  # 16 for a fourth-order method
    assert errors[0] < 0.01  # degrees, at 100 steps per hip cycle


def test_naive_rk4_across_the_switch_is_worse(x64, net, cycle_states):
    """The reason for the located switch: a plain RK4 step of the discontinuous field."""
    y0 = jnp.asarray(cycle_states[37])
    dt, n = T / 100, 400
    ref = cj.simulate(net, y0, t1=n * dt, solver="dopri8", rtol=1e-12, atol=1e-12, dtype="float64")
    naive, _ = jax.lax.scan(lambda y, i: (cj.rk4_step(cj.vector_field, i * dt, y, dt, net), None), y0, jnp.arange(n))
    located = cj.simulate(net, y0, t1=n * dt, solver="rk4", dt0=dt, dtype="float64")
    err_naive = np.max(np.abs(np.asarray(naive) - np.asarray(ref.ys[-1])))
    err_located = np.max(np.abs(np.asarray(located.ys[-1]) - np.asarray(ref.ys[-1])))
    assert err_located < err_naive / 20


def _numpy_part(hybrid) -> dict:
    return {k: np.asarray(getattr(hybrid, k), float) for k in ("eps", "p", "delta", "q", "Omega", "offset")} | {
        k: np.asarray(getattr(hybrid, k), float) for k in ("c_velocity", "c_product")
    }


def _numpy_field(P):
    """eq. (11) of one parameter set, written again in numpy, for the flat state (theta, theta')."""
    n = P["eps"].size

    def f(t, y):
        theta, v = y[:n], y[n:]
        x = theta - P["offset"]
        acc = (
            P["eps"] * (1 - P["p"] * x**2) * v
            + P["delta"] * (1 - P["q"] * v**2) * v
            - P["Omega"] ** 2 * x
            + (P["c_velocity"] * (v[:, None] - v[None, :])).sum(axis=1)
            + P["c_product"] @ (v * x)
        )
        return np.concatenate([v, acc])

    return f


def scipy_switched(net, y0, t1: float, rtol=1e-12, atol=1e-12):
    """A velocity-scheduled switched network by DOP853, independent of cpgjax's solvers: each segment
    stops at the zero of the signal oscillator's velocity that leaves its half (a terminal event)
    and the next restarts there with the other parameter set. Returns the flat final state and the
    number of switches."""
    assert net.signal == "velocity" and net.switch_phase is None and not net.negative.mixed
    fields = (_numpy_field(_numpy_part(net.negative)), _numpy_field(_numpy_part(net.positive)))
    k = net.n + net.signal_index
    y = np.asarray(y0, float).ravel()
    mode, t, switches = int(y[k] >= 0), 0.0, 0
    while True:

        def leave(t, y):
            return y[k]

        leave.terminal, leave.direction = True, (-1.0 if mode else 1.0)
        sol = solve_ivp(fields[mode], (t, t1), y, method="DOP853", rtol=rtol, atol=atol, events=leave)
        assert sol.status >= 0, sol.message
        t, y = sol.t[-1], sol.y[:, -1]
        if sol.status == 0:
            return y, switches
        mode, switches = 1 - mode, switches + 1


def test_network_step_embeds_in_a_scan(net, cycle_states):
    """The step that other loops (MJX) embed gives simulate's fixed-step trajectory, and both are
    the switched CPG's trajectory: scipy's DOP853 with located switches at 1e-12 (independent)."""
    dt = T / 100
    y0 = jnp.asarray(cycle_states[5], jnp.float32)

    def body(y, i):
        return cj.network_step(net, i * dt, y, dt), None

    y_scan, _ = jax.lax.scan(body, y0, jnp.arange(300, dtype=jnp.float32))
    run = cj.simulate(net, y0, t1=300 * dt, solver="rk4", dt0=dt, dtype="float32")
    exact, switches = scipy_switched(net, np.asarray(y0, float), 300 * dt)
    exact = exact.reshape(2, 3)
    assert switches == 6  # two per hip cycle: the run crosses the discontinuity
    # RK4 at T/100 with located switches, in float32: ~2e-3 deg (deg/s) over 3 cycles
    np.testing.assert_allclose(np.asarray(run.ys[-1], float), exact, rtol=0, atol=1e-2)
    np.testing.assert_allclose(np.asarray(y_scan, float), exact, rtol=0, atol=1e-2)
    np.testing.assert_allclose(np.asarray(y_scan), np.asarray(run.ys[-1]), atol=2e-3)


@pytest.mark.parametrize("solver", ["tsit5", "rk4"])
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_batch_equals_python_loop(net, cycle_states, solver):
    y0 = cycle_states[::50]
    kwargs = dict(t1=2 * T, ts=np.linspace(0, 2 * T, 9), solver=solver, dt0=T / 100 if solver == "rk4" else None)
    batch = cj.simulate(net, y0, **kwargs)
    for i in range(len(y0)):
        single = cj.simulate(net, y0[i], **kwargs)
        np.testing.assert_allclose(np.asarray(batch.ys[i]), np.asarray(single.ys), atol=2e-3)


def test_rk4_batch_when_many_lanes_switch_in_the_same_step(net, cycle_states):
    """Lanes-last batches finish only the lanes that crossed, in a buffer of L // 8 lanes; when
    more cross in one step (here 60 synchronised lanes of 64) every lane is finished."""
    y0 = np.concatenate([np.repeat(cycle_states[:1], 60, axis=0), cycle_states[[40, 80, 120, 160]]])
    kwargs = dict(t1=2 * T, ts=np.linspace(0, 2 * T, 9), solver="rk4", dt0=T / 100)
    batch = cj.simulate(net, y0, **kwargs)
    for i in (0, 59, 60, 63):
        single = cj.simulate(net, y0[i], **kwargs)
        np.testing.assert_allclose(np.asarray(batch.ys[i]), np.asarray(single.ys), atol=2e-3)


@pytest.mark.parametrize("solver", ["tsit5", "rk4"])
@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_batch_of_parameter_sets(solver):
    """A leading axis on the network's parameters: one network per lane, states shared or not."""
    spec = cj.paper_cpg_spec()
    omegas = [0.8, 1.0, 1.25]
    nets = [cj.retune(spec, omega=w) for w in omegas]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *nets)
    kwargs = dict(t1=2 * T, solver=solver, dt0=T / 200 if solver == "rk4" else None)
    y0 = cj.paper_initial_state()
    shared = cj.simulate(stacked, y0, **kwargs)
    per_lane = cj.simulate(stacked, jnp.stack([y0] * 3), **kwargs)
    for i, one in enumerate(nets):
        single = cj.simulate(one, y0, **kwargs)
        np.testing.assert_allclose(np.asarray(shared.ys[i]), np.asarray(single.ys), atol=2e-3)
        np.testing.assert_allclose(np.asarray(per_lane.ys[i]), np.asarray(single.ys), atol=2e-3)


@pytest.mark.parametrize("solver", ["tsit5", "rk4"])
def test_diverging_lane_is_flagged_and_spares_the_others(solver):
    unstable = _linear(2, eps=0.3)
    stable = _linear(2, eps=-0.3)
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), unstable, stable)
    y0 = jnp.ones((2, 2, 2))
    kwargs = dict(t1=60.0, ts=np.linspace(0, 60.0, 13), diverge_bound=1e3, solver=solver)
    if solver == "rk4":
        kwargs["dt0"] = 0.05
    run = cj.simulate(both, y0, **kwargs)
    assert list(np.asarray(run.status)) == [Status.DIVERGED, Status.SUCCESS]
    assert np.all(np.isnan(np.asarray(run.ys[0, -1])))  # flagged, and its later values are NaN
    single = cj.simulate(stable, y0[1], **kwargs)
    np.testing.assert_allclose(np.asarray(run.ys[1]), np.asarray(single.ys), rtol=1e-4, atol=1e-6)
    with pytest.raises(cj.SimulationError, match="DIVERGED"):
        cj.simulate(unstable, y0[0], **kwargs)


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_out_of_steps_and_switch_limit_are_reported(net, cycle_states):
    y0 = cycle_states[:3]
    run = cj.simulate(net, y0, t1=10 * T, max_steps=20)
    assert np.all(np.asarray(run.status) == Status.MAX_STEPS)
    run = cj.simulate(net, y0, t1=10 * T, max_switches=5)
    assert np.all(np.asarray(run.status) == Status.SWITCH_LIMIT)
    with pytest.raises(cj.SimulationError, match="MAX_STEPS"):
        cj.simulate(net, y0[0], t1=10 * T, max_steps=20)
    quiet = cj.simulate(net, y0[0], t1=10 * T, max_steps=20, throw=False)
    assert int(quiet.status) == Status.MAX_STEPS


def test_constant_step_diffrax_solver_on_the_switched_preset(net):
    run = cj.simulate(net, cj.paper_initial_state(), t1=3 * T, solver="dopri5", adaptive=False, dt0=T / 200)
    ref = cj.simulate(net, cj.paper_initial_state(), t1=3 * T, rtol=1e-8, atol=1e-8)
    assert np.max(np.abs(np.asarray(run.ys) - np.asarray(ref.ys))) < 1e-2


def test_dtypes(net):
    y0 = cj.paper_initial_state()
    assert cj.simulate(net, y0, t1=T).ys.dtype == jnp.float32
    with pytest.raises(ValueError, match="jax_enable_x64"):
        cj.simulate(net, y0, t1=T, dtype="float64")
    with jax.enable_x64(True):
        assert cj.simulate(net, y0, t1=T, dtype="float64").ys.dtype == jnp.float64
        assert cj.simulate(net, y0, t1=T, solver="rk4", dt0=T / 50, dtype="float64").ys.dtype == jnp.float64


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_jit_and_vmap_of_simulate(net, cycle_states):
    f = jax.jit(lambda y: cj.simulate(net, y, t1=T, throw=False).ys)
    g = jax.vmap(lambda y: cj.simulate(net, y, t1=T, solver="rk4", dt0=T / 100, throw=False).ys)
    y0 = jnp.asarray(cycle_states[:4])
    direct = cj.simulate(net, y0, t1=T).ys
    np.testing.assert_allclose(np.asarray(jax.vmap(f)(y0)), np.asarray(direct), atol=1e-3)
    np.testing.assert_allclose(np.asarray(g(y0)), np.asarray(direct), atol=1e-2)


def _one_oscillator_switched():
    """A switched network of one oscillator on its own velocity (float64): the two halves differ in
    frequency and offset, so the switching times enter the final state."""

    def part(omega, offset):
        one = jnp.ones(1, jnp.float64)
        return cj.HybridNetwork(
            eps=0.2 * one,
            p=one / 625.0,
            delta=0.2 * one,
            q=one / (625.0 * omega**2),
            Omega=omega * one,
            offset=offset * one,
        )

    return cj.SwitchedNetwork(negative=part(1.0, 3.0), positive=part(1.3, -3.0), signal_index=0)


def _check_gradient(network, y0, eps_of, lane: int, out: tuple, **kw):
    """Reverse mode of one final state component against central finite differences, in y0[0, 0]
    and in the eps of oscillator ``lane`` (``eps_of`` picks the parameter array)."""

    def final(m, y):
        return cj.simulate(m, y, t1=T, dtype="float64", **kw).ys[-1][out]

    # one reverse pass for both: compiling the step's gradient is the slow part on CPU
    grad_net, grad_y = eqx.filter_grad(lambda my: final(*my))((network, y0))
    h = 1e-5
    e = jnp.zeros_like(y0).at[0, 0].set(h)
    fd = (final(network, y0 + e) - final(network, y0 - e)) / (2 * h)
    assert abs(float(grad_y[0, 0]) - float(fd)) < 1e-4 * max(1.0, abs(float(fd)))

    def bumped(d):
        return eqx.tree_at(eps_of, network, eps_of(network).at[lane].add(d))

    fd = (final(bumped(h), y0) - final(bumped(-h), y0)) / (2 * h)
    assert abs(float(eps_of(grad_net)[lane]) - float(fd)) < 1e-4 * max(1.0, abs(float(fd)))
    assert abs(float(fd)) > 1e-2  # the parameter moves the final state: the check has something to check


@pytest.mark.slow  # 224 s wall at load 15-20 on the shared 2-core machine (reverse pass of an adaptive solve)
def test_gradients_against_finite_differences_adaptive_smooth(x64, net, cycle_states):
    """Reverse mode through the adaptive solve of a smooth network (the preset's first half)."""
    network = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if eqx.is_inexact_array(x) else x, net.negative)
    y0 = jnp.asarray(cycle_states[11], jnp.float64)
    _check_gradient(network, y0, lambda m: m.eps, 1, (0, 1), rtol=1e-10, atol=1e-10)


@pytest.mark.slow  # 28 s of CPU (the 3-oscillator version compiled for 2-3 min)
def test_gradients_against_finite_differences_rk4_switched(x64):
    """Reverse mode through the switched fixed-step solve, whose located switch makes the
    switching-time sensitivity part of the gradient: the preset's code path, on one oscillator
    switched on its own velocity (the 3-oscillator network's reverse pass takes minutes to compile)."""
    network = _one_oscillator_switched()
    y0 = jnp.array([[40.0], [10.0]], jnp.float64)
    kw = dict(solver="rk4", dt0=T / 400)
    run = cj.simulate(network, y0, t1=T, ts=np.arange(401) * kw["dt0"], dtype="float64", **kw)
    velocity = np.asarray(run.ys[:, 1, 0])
    assert np.sum(np.diff(np.sign(velocity)) != 0) >= 2  # the gradient crosses switches both ways
    _check_gradient(network, y0, lambda m: m.negative.eps, 0, (0, 0), **kw)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(y0=np.zeros((3, 3))), "y0 has shape"),
        (dict(y0=np.zeros((4, 2, 3, 1))), "y0 has shape"),
        (dict(t1=0.0), "t1=0.0 must be greater"),
        (dict(ts=np.array([0.0, 2 * T])), "within"),
        (dict(ts=np.array([1.0, 0.5])), "increase"),
        (dict(solver="euler"), "solver must be one of"),
        (dict(dtype="float16"), "dtype must be"),
        (dict(solver="rk4"), "needs a step dt0"),
        (dict(solver="rk4", dt0=0.3), "whole number of steps"),
        (dict(solver="rk4", dt0=T / 100, ts=np.linspace(0, T, 7)), "multiple of dt0"),
        (dict(adaptive=False), "constant steps need dt0"),
        (dict(rtol=0.0), "rtol and atol"),
    ],
)
def test_bad_input_names_the_value(net, kwargs, match):
    args = dict(y0=cj.paper_initial_state(), t1=T)
    args.update(kwargs)
    y0 = args.pop("y0")
    with pytest.raises(ValueError, match=match):
        cj.simulate(net, y0, **args)


def test_batch_size_mismatch_and_bad_network(net):
    spec = cj.paper_cpg_spec()
    two = jax.tree.map(lambda *xs: jnp.stack(xs), cj.retune(spec, omega=1.0), cj.retune(spec, omega=1.1))
    with pytest.raises(ValueError, match="3 initial states for a batch of 2 networks"):
        cj.simulate(two, jnp.stack([cj.paper_initial_state()] * 3), t1=T)
    with pytest.raises(ValueError, match="network must be"):
        cj.simulate({"eps": 1.0}, cj.paper_initial_state(), t1=T)
