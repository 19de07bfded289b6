"""Coupled networks (cpgjax.network) against an independent numpy eq. (11), scipy and finite differences.

The numpy field below is written from Pina Filho & Dutra eq. (11), with the velocity coupling of
eq. (5) (van der Pol factor as in eq. (3), GUIDE section 4), as explicit loops over oscillators
and edges. The paper's CPG parameters are recomputed here from eqs. (23)-(31) and Tables 1-2.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

import cpgjax
from cpgjax import HybridNetwork, SwitchedNetwork, convert_units, vector_field
from cpgjax.presets import TABLE_1, TABLE_2
from cpgjax.sharding import stack

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
KEYS = ("eps", "p", "delta", "q", "Omega", "offset", "c_velocity", "c_product")
HIP = 1  # index of theta9 in (theta3, theta9, theta12)


# --- independent references -------------------------------------------------------------------


def np_network_field(y, P):
    """Eq. (11) for state y = (theta, dtheta) of shape (2, n); P maps KEYS to numpy arrays."""
    theta, dtheta = np.asarray(y, float)
    n = theta.size
    acc = np.zeros(n)
    for i in range(n):
        xi = theta[i] - P["offset"][i]
        acc[i] = (
            P["eps"][i] * (1 - P["p"][i] * xi**2) * dtheta[i]
            + P["delta"][i] * (1 - P["q"][i] * dtheta[i] ** 2) * dtheta[i]
            - P["Omega"][i] ** 2 * xi
        )
        for j in range(n):
            xj = theta[j] - P["offset"][j]
            acc[i] += P["c_velocity"][i, j] * (dtheta[i] - dtheta[j])  # same-frequency coupling, eq. (5)
            acc[i] += P["c_product"][i, j] * dtheta[j] * xj  # integer-ratio coupling, eq. (11)
    return np.stack([dtheta, acc])


def paper_params(half, omega=1.0):
    """Eqs. (23)-(31) with Table 1 and one half of Table 2, as numpy arrays (theta3, theta9, theta12)."""
    T = TABLE_1
    A3, A9, A12 = half["amplitude"]
    e3, e9, e12 = T["eps"]
    d3, d9, d12 = T["delta"]
    p3 = (4 * T["c3_12"] * (A3 - A12) + 4 * A3 * (e3 + d3) + A9**2 * T["c3_9"]) / (4 * A3**3 * e3)
    p9 = 1 / A9**2 + d9 / (A9**2 * e9)
    p12 = (4 * T["c12_3"] * (A12 - A3) + 4 * A12 * (e12 + d12) + A9**2 * T["c12_9"]) / (4 * A12**3 * e12)
    w = omega
    return {
        "eps": np.array(T["eps"], float),
        "p": np.array([p3, p9, p12]),
        "delta": np.array(T["delta"], float),
        "q": np.array([e3 * p3 / (4 * d3 * w**2), e9 * p9 / (d9 * w**2), e12 * p12 / (4 * d12 * w**2)]),
        "Omega": np.array([2 * w, w, 2 * w]),
        "offset": np.array(half["offset"], float),
        # eqs. (17)-(19): c_velocity holds c_{3,12}, c_{12,3}; c_product c_{3,9}, c_{9,3}, c_{9,12}, c_{12,9}
        "c_velocity": np.array([[0, 0, T["c3_12"]], [0, 0, 0], [T["c12_3"], 0, 0]], float),
        "c_product": np.array([[0, T["c3_9"], 0], [T["c9_3"], 0, T["c9_12"]], [0, T["c12_9"], 0]], float),
    }


NEGATIVE = paper_params(TABLE_2["half_1"])  # 0 < omega t <= pi: hip velocity < 0
POSITIVE = paper_params(TABLE_2["half_2"])


def random_params(rng, n):
    return {
        "eps": rng.uniform(0.0, 1.0, n),
        "p": rng.uniform(0.0, 2.0, n),
        "delta": rng.uniform(0.0, 1.0, n),
        "q": rng.uniform(0.0, 2.0, n),
        "Omega": rng.uniform(0.5, 2.0, n),
        "offset": rng.uniform(-1.0, 1.0, n),
        "c_velocity": rng.normal(0.0, 0.5, (n, n)),
        "c_product": rng.normal(0.0, 0.5, (n, n)),
    }


def network_of(P, unit="deg", names=None):
    return HybridNetwork(**{k: jnp.asarray(P[k]) for k in KEYS}, names=names, unit=unit)


def np_switched_field(y, P_neg=NEGATIVE, P_pos=POSITIVE):
    return np_network_field(y, P_pos if y[1][HIP] >= 0 else P_neg)


# --- vector_field -----------------------------------------------------------------------------


@FAST
@given(seed=st.integers(0, 2**31 - 1))
def test_vector_field_matches_numpy_eq11_random_network(x64, seed):
    rng = np.random.default_rng(seed)
    P = random_params(rng, 4)
    net = network_of(P)
    for _ in range(3):
        y = rng.normal(0.0, 1.5, (2, 4))
        out = np.asarray(vector_field(0.3, jnp.asarray(y), net))
        ref = np_network_field(y, P)
        assert out.shape == (2, 4)
        np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)


def test_paper_cpg_parameters_match_eqs_23_31():
    net = cpgjax.paper_cpg()
    for half, P in ((net.negative, NEGATIVE), (net.positive, POSITIVE)):
        for key in KEYS:
            np.testing.assert_allclose(np.asarray(getattr(half, key)), P[key], rtol=1e-6, atol=0, err_msg=key)
    assert net.names == ("theta3", "theta9", "theta12") and net.unit == "deg" and net.signal_index == HIP


@pytest.mark.parametrize("hip_velocity", [-20.0, -1e-3, 0.0, 1e-3, 35.0])
def test_paper_cpg_field_on_both_sides_of_switch(x64, hip_velocity):
    net = cpgjax.paper_cpg()
    rng = np.random.default_rng(1)
    for _ in range(3):
        y = np.stack([rng.uniform(-40, 40, 3), rng.uniform(-60, 60, 3)])
        y[1, HIP] = hip_velocity
        out = np.asarray(vector_field(0.0, jnp.asarray(y), net))
        # negative hip velocity -> first half of Table 2; zero or positive -> second half
        expected_half = POSITIVE if hip_velocity >= 0 else NEGATIVE
        other_half = NEGATIVE if hip_velocity >= 0 else POSITIVE
        np.testing.assert_allclose(out, np_network_field(y, expected_half), rtol=1e-12, atol=1e-12)
        # the two halves really differ here, so picking the wrong one would be caught
        assert np.abs(np_network_field(y, other_half) - out).max() > 1e-2


def test_switch_on_angle_signal():
    rng = np.random.default_rng(2)
    A, B = random_params(rng, 3), random_params(rng, 3)
    net = SwitchedNetwork(negative=network_of(A), positive=network_of(B), signal_index=2, signal="angle")
    for angle, P in ((-0.5, A), (0.5, B)):
        y = rng.normal(size=(2, 3))
        y[0, 2] = angle
        out = np.asarray(vector_field(0.0, jnp.asarray(y), net))
        np.testing.assert_allclose(out, np_network_field(y, P), rtol=1e-5, atol=1e-5)
        assert float(cpgjax.network.schedule_signal(net, jnp.asarray(y))) == pytest.approx(angle)


# --- the switched CPG integrated, against scipy with event-located switches ----------------------


def scipy_switched(y0, ts, rtol=1e-12, atol=1e-12):
    """Integrate the paper's switched CPG with DOP853: stop at each zero of the hip velocity (a
    terminal event in the direction that leaves the active half) and restart with the other set."""
    t1 = ts[-1]
    y = np.asarray(y0, float).ravel()
    hip_v = 3 + HIP
    # on the surface at t0: take the half the flow enters (hip acceleration sign)
    acc = np_network_field(y.reshape(2, 3), NEGATIVE)[1, HIP]
    positive = y[hip_v] > 0 or (y[hip_v] == 0 and acc >= 0)
    t, out, switches = ts[0], [], 0
    while t < t1:
        P = POSITIVE if positive else NEGATIVE

        def event(t, y):
            return y[hip_v]

        event.terminal = True
        event.direction = -1.0 if positive else 1.0
        sol = solve_ivp(
            lambda t, y, P=P: np_network_field(y.reshape(2, 3), P).ravel(),
            (t, t1),
            y,
            method="DOP853",
            rtol=rtol,
            atol=atol,
            events=event,
            dense_output=True,
        )
        assert sol.status >= 0
        t_end = sol.t[-1]
        sel = ts[(ts >= t) & (ts <= t_end)] if not out else ts[(ts > t) & (ts <= t_end)]
        out.append(sol.sol(sel).T)
        t, y = t_end, sol.y[:, -1]
        if sol.status == 1:
            positive, switches = not positive, switches + 1
    return np.concatenate(out).reshape(-1, 2, 3), switches


T1 = 10 * math.pi  # five hip cycles at omega = 1 rad/s
TS = np.linspace(0.0, T1, 251)


def test_simulate_paper_cpg_matches_scipy(x64):
    net = cpgjax.paper_cpg()
    y0 = np.asarray(cpgjax.paper_initial_state(), float)
    ref, switches = scipy_switched(y0, TS)
    tr = cpgjax.simulate(net, jnp.asarray(y0), t1=T1, ts=TS, solver="tsit5", rtol=1e-9, atol=1e-9, dtype="float64")
    assert int(tr.status) == cpgjax.Status.SUCCESS
    assert ref.shape == tr.ys.shape
    # observed agreement ~3e-8 deg (angles) and deg/s (velocities) over five cycles
    np.testing.assert_allclose(np.asarray(tr.ys), ref, rtol=0, atol=1e-5)
    # a switch at each zero of the hip velocity: about two per cycle (9 in 5 cycles from theta9 = A9)
    assert int(tr.num_switches) == switches and 8 <= switches <= 10
    # and the two halves matter: scipy with the first half throughout drifts away from it
    unswitched = solve_ivp(
        lambda t, y: np_network_field(y.reshape(2, 3), NEGATIVE).ravel(),
        (0, T1),
        y0.ravel(),
        method="DOP853",
        rtol=1e-9,
        atol=1e-9,
        t_eval=TS,
    ).y.T.reshape(-1, 2, 3)
    assert np.abs(unswitched - ref).max() > 1.0


# --- units ------------------------------------------------------------------------------------

DEG = math.pi / 180.0


def _same_params(a, b, rtol=1e-12):
    for key in KEYS:
        np.testing.assert_allclose(np.asarray(getattr(a, key)), np.asarray(getattr(b, key)), rtol=rtol, atol=0)


def test_convert_units_field_is_equivariant(x64):
    # theta_rad = theta_deg * pi/180 for every trajectory  <=>  f_rad(s y) = s f_deg(y)
    rng = np.random.default_rng(4)
    deg = network_of(random_params(rng, 4), unit="deg")
    rad = convert_units(deg, "rad")
    assert rad.unit == "rad" and deg.unit == "deg" and rad.names == deg.names
    for _ in range(5):
        y = rng.normal(0.0, 30.0, (2, 4))
        np.testing.assert_allclose(
            np.asarray(vector_field(0.0, jnp.asarray(y * DEG), rad)),
            np.asarray(vector_field(0.0, jnp.asarray(y), deg)) * DEG,
            rtol=1e-12,
            atol=1e-12,
        )
    # and the reverse conversion, from a network given in radians
    rad2 = network_of(random_params(rng, 4), unit="rad")
    deg2 = convert_units(rad2, "deg")
    y = rng.normal(size=(2, 4))
    np.testing.assert_allclose(
        np.asarray(vector_field(0.0, jnp.asarray(y / DEG), deg2)),
        np.asarray(vector_field(0.0, jnp.asarray(y), rad2)) / DEG,
        rtol=1e-12,
    )


@pytest.mark.parametrize("switched", [False, True], ids=["hybrid", "switched"])
def test_convert_units_trajectories(x64, switched):
    net = cpgjax.paper_cpg()
    if not switched:
        net = net.negative
    rad = convert_units(net, "rad")
    y0 = np.array(cpgjax.paper_initial_state(), float)
    y0[0] += np.array([-6.0, -10.0, 6.0])  # the paper's perturbed start (-3, 40, 3) deg
    # fixed-step RK4 on the same grid: the rad run must be the deg run scaled, to round-off
    t1 = 4 * math.pi
    kw = dict(t1=t1, ts=np.linspace(0, t1, 101), solver="rk4", dt0=t1 / 2000, dtype="float64")
    ys_deg = np.asarray(cpgjax.simulate(net, jnp.asarray(y0), **kw).ys)
    ys_rad = np.asarray(cpgjax.simulate(rad, jnp.asarray(y0 * DEG), **kw).ys)
    assert np.ptp(ys_deg[:, 0, HIP]) > 50.0  # the hip swings
    np.testing.assert_allclose(ys_rad, ys_deg * DEG, rtol=1e-10, atol=1e-12)


def test_convert_units_round_trip_and_identity():
    net = cpgjax.paper_cpg()
    back = convert_units(convert_units(net, "rad"), "deg")
    assert isinstance(back, SwitchedNetwork) and back.unit == "deg" and back.signal_index == net.signal_index
    for a, b in ((back.negative, net.negative), (back.positive, net.positive)):
        _same_params(a, b, rtol=1e-6)  # float32 parameters
    rad = convert_units(net.negative, "rad")
    # offsets in radians, p and q per rad^2 (x (180/pi)^2), c_product per rad
    np.testing.assert_allclose(np.asarray(rad.offset), np.asarray(NEGATIVE["offset"]) * DEG, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(rad.p), NEGATIVE["p"] / DEG**2, rtol=1e-6)
    assert convert_units(rad, "rad") is rad
    with pytest.raises(ValueError, match=r"unit must be one of .*'grad'"):
        convert_units(net, "grad")


# --- constructor errors -----------------------------------------------------------------------


def _kwargs(n=3, **changes):
    P = {k: np.ones(n) for k in ("eps", "p", "delta", "q", "Omega", "offset")}
    P.update(c_velocity=np.zeros((n, n)), c_product=np.zeros((n, n)))
    P.update(changes)
    return P


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(p=np.ones(4)), r"p has shape \(4,\), expected \(3,\)"),
        (dict(Omega=np.ones((2, 3))), r"Omega has shape \(2, 3\)"),
        (dict(offset=np.ones(2)), r"offset has shape \(2,\)"),
        (dict(c_velocity=np.zeros((3, 2))), r"c_velocity has shape \(3, 2\), expected \(3, 3\)"),
        (dict(c_product=np.zeros((4, 4))), r"c_product has shape \(4, 4\)"),
        (dict(eps=1.0), r"eps must have shape"),
        (dict(names=("a", "b")), r"2 names \('a', 'b'\) for 3 oscillators"),
        (dict(unit="grad"), r"unit must be one of \('deg', 'rad'\), got 'grad'"),
    ],
)
def test_hybrid_network_constructor_errors(changes, match):
    with pytest.raises(ValueError, match=match):
        HybridNetwork(**_kwargs(**changes))


def test_switched_network_constructor_errors():
    a = HybridNetwork(**_kwargs(), names=("a", "b", "c"))
    with pytest.raises(ValueError, match=r"same names, unit and mixed edges.*\('a', 'b', 'c'\).*\('x', 'b', 'c'\)"):
        SwitchedNetwork(negative=a, positive=HybridNetwork(**_kwargs(), names=("x", "b", "c")), signal_index=0)
    with pytest.raises(ValueError, match=r"same names, unit and mixed edges.*deg.*rad"):
        SwitchedNetwork(negative=a, positive=HybridNetwork(**_kwargs(), names=a.names, unit="rad"), signal_index=0)
    batched = HybridNetwork(
        **_kwargs(**{k: np.ones((2, 3)) for k in ("eps", "p", "delta", "q", "Omega", "offset")},
                  c_velocity=np.zeros((2, 3, 3)), c_product=np.zeros((2, 3, 3))),
        names=a.names,
    )  # fmt: skip
    assert batched.batch_shape == (2,)
    with pytest.raises(ValueError, match=r"batch shapes differ: \(\) and \(2,\)"):
        SwitchedNetwork(negative=a, positive=batched, signal_index=0)
    for index in (3, -1):
        with pytest.raises(ValueError, match=rf"signal_index={index} is not an oscillator"):
            SwitchedNetwork(negative=a, positive=a, signal_index=index)
    with pytest.raises(ValueError, match=r"signal must be 'velocity' or 'angle', got 'force'"):
        SwitchedNetwork(negative=a, positive=a, signal_index=1, signal="force")


# --- jit, vmap, grad --------------------------------------------------------------------------


def test_vmap_and_jit_over_batch_of_networks():
    rng = np.random.default_rng(5)
    B, n = 4, 3
    Ps = [random_params(rng, n) for _ in range(B)]
    batch = network_of({k: np.stack([P[k] for P in Ps]) for k in KEYS})
    assert batch.batch_shape == (B,)
    ys = rng.normal(size=(B, 2, n))
    out = np.asarray(jax.jit(jax.vmap(vector_field, in_axes=(None, 0, 0)))(0.0, jnp.asarray(ys), batch))
    loop = np.stack([np.asarray(jax.jit(vector_field)(0.0, jnp.asarray(ys[b]), network_of(Ps[b]))) for b in range(B)])
    np.testing.assert_allclose(out, loop, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out, np.stack([np_network_field(ys[b], Ps[b]) for b in range(B)]), rtol=1e-4, atol=1e-4)
    # one state, many networks
    out1 = np.asarray(jax.vmap(vector_field, in_axes=(None, None, 0))(0.0, jnp.asarray(ys[0]), batch))
    np.testing.assert_allclose(out1, np.stack([np_network_field(ys[0], P) for P in Ps]), rtol=1e-4, atol=1e-4)


def test_vmap_switched_networks_select_per_lane():
    base = cpgjax.paper_cpg()
    B = 4
    scales = np.linspace(0.8, 1.2, B)
    batch = stack([jax.tree.map(lambda a, s=s: a * s, base) for s in scales])
    rng = np.random.default_rng(6)
    ys = np.stack([rng.uniform(-30, 30, (2, 3)) for _ in range(B)])
    ys[:, 1, HIP] = [-5.0, 5.0, -0.1, 0.0]  # lanes on both sides of the switch
    out = np.asarray(jax.vmap(vector_field, in_axes=(None, 0, 0))(0.0, jnp.asarray(ys), batch))
    for b, s in enumerate(scales):
        Pn = {k: v * s for k, v in NEGATIVE.items()}
        Pp = {k: v * s for k, v in POSITIVE.items()}
        np.testing.assert_allclose(out[b], np_switched_field(ys[b], Pn, Pp), rtol=1e-4, atol=1e-4)


def _fd_check(scalar, net, h=1e-6, rtol=1e-6):
    """Compare eqx.filter_grad of scalar at net with central differences, entry by entry."""
    grad = eqx.filter_grad(scalar)(net)
    f = jax.jit(scalar)
    params, static = eqx.partition(net, eqx.is_inexact_array)
    g_leaves = jax.tree.leaves(eqx.filter(grad, eqx.is_inexact_array))
    leaves, treedef = jax.tree.flatten(params)
    assert len(g_leaves) == len(leaves) == 9 * (2 if isinstance(net, SwitchedNetwork) else 1)  # 9 fields: c_mixed too
    for k, leaf in enumerate(leaves):
        fd = np.zeros(leaf.shape)
        for idx in np.ndindex(leaf.shape):
            bumped = []
            for sign in (1, -1):
                new = list(leaves)
                new[k] = leaf.at[idx].add(sign * h)
                bumped.append(float(f(eqx.combine(jax.tree.unflatten(treedef, new), static))))
            fd[idx] = (bumped[0] - bumped[1]) / (2 * h)
        np.testing.assert_allclose(np.asarray(g_leaves[k]), fd, rtol=rtol, atol=1e-7, err_msg=f"leaf {k}")
    return g_leaves


def test_grad_wrt_network_parameters_matches_finite_differences(x64):
    rng = np.random.default_rng(7)
    net = network_of(random_params(rng, 3))
    y = jnp.asarray(rng.normal(size=(2, 3)))
    w = jnp.asarray(rng.normal(size=(3,)))

    def scalar(network):
        return jnp.dot(w, vector_field(0.0, y, network)[1]) ** 2

    g = _fd_check(scalar, net)
    assert all(np.abs(np.asarray(x)).max() > 1e-4 for x in g if x.size)  # every parameter kind matters


def test_grad_through_switched_network_flows_to_active_half_only(x64):
    net = cpgjax.paper_cpg()
    rng = np.random.default_rng(8)
    y = np.stack([rng.uniform(-30, 30, 3), rng.uniform(-30, 30, 3)])
    y[1, HIP] = 12.0  # positive hip velocity: the positive half is active
    y = jnp.asarray(y)

    def scalar(network):
        return jnp.sum(vector_field(0.0, y, network)[1] * jnp.asarray([1.0, -2.0, 0.5]))

    g = _fd_check(scalar, net, rtol=1e-6)
    negative, positive = g[:8], g[8:]
    assert all(np.all(np.asarray(x) == 0) for x in negative)
    assert np.abs(np.asarray(positive[1])).max() > 1.0  # d/dp of the active half


def test_jacobian_wrt_state_matches_finite_differences(x64):
    rng = np.random.default_rng(9)
    P = random_params(rng, 4)
    net = network_of(P)
    y = rng.normal(size=(2, 4))
    jac = np.asarray(jax.jacfwd(vector_field, argnums=1)(0.0, jnp.asarray(y), net))  # (2, 4, 2, 4)
    h = 1e-6
    fd = np.zeros_like(jac)
    for idx in np.ndindex(2, 4):
        e = np.zeros((2, 4))
        e[idx] = h
        fd[(...,) + idx] = (np_network_field(y + e, P) - np_network_field(y - e, P)) / (2 * h)
    np.testing.assert_allclose(jac, fd, rtol=1e-7, atol=1e-8)


# --- mixed coupling, the vector layout, time scaling, the switch phase ------------------------

MIXED = ((2, 0, 1), (0, 1, 3))


@FAST
@given(seed=st.integers(0, 2**31 - 1))
def test_mixed_coupling_and_both_layouts_match_numpy(x64, seed):
    rng = np.random.default_rng(seed)
    P = random_params(rng, 4)
    c_mixed = rng.normal(0.0, 0.5, len(MIXED))
    net = HybridNetwork(**{k: jnp.asarray(P[k]) for k in KEYS}, mixed=MIXED, c_mixed=jnp.asarray(c_mixed))
    y = rng.normal(0.0, 1.5, (2, 4))
    ref = np_network_field(y, P)
    x = y[0] - P["offset"]
    for e, (i, j, k) in enumerate(MIXED):
        ref[1, i] += c_mixed[e] * y[1, j] * x[k]
    np.testing.assert_allclose(np.asarray(vector_field(0.0, jnp.asarray(y), net)), ref, rtol=1e-12, atol=1e-12)
    rows = cpgjax.network.accelerations(net, tuple(jnp.asarray(y[0])), tuple(jnp.asarray(y[1])))
    vector = cpgjax.network.accelerations(net, jnp.asarray(y[0]), jnp.asarray(y[1]))
    np.testing.assert_allclose(np.stack(rows), ref[1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(vector, ref[1], rtol=1e-12, atol=1e-12)


def test_mixed_edges_are_checked():
    with pytest.raises(ValueError, match=r"mixed edge \(0, 1, 1\) has j == k"):
        HybridNetwork(**_kwargs(), mixed=((0, 1, 1),))
    with pytest.raises(ValueError, match=r"mixed edge \(0, 1, 5\) must be three oscillator indices"):
        HybridNetwork(**_kwargs(), mixed=((0, 1, 5),))
    with pytest.raises(ValueError, match=r"c_mixed has shape \(2,\), expected \(1,\)"):
        HybridNetwork(**_kwargs(), mixed=((0, 1, 2),), c_mixed=jnp.zeros(2))


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_time_scale_runs_the_same_cycle_faster(x64):
    net = cpgjax.paper_cpg()
    y0 = np.asarray(cpgjax.paper_initial_state())
    factor = 2.5
    ts = np.linspace(0, 4 * np.pi, 9)
    slow = cpgjax.simulate(net, y0, t1=4 * np.pi, ts=ts, rtol=1e-10, atol=1e-10)
    fast = cpgjax.simulate(
        cpgjax.network.time_scale(net, factor), y0 * np.array([[1.0], [factor]]), t1=4 * np.pi / factor,
        ts=ts / factor, rtol=1e-10, atol=1e-10,
    )  # fmt: skip
    np.testing.assert_allclose(fast.theta, slow.theta, atol=1e-6)
    np.testing.assert_allclose(fast.dtheta, factor * slow.dtheta, atol=1e-5)
    with pytest.raises(ValueError, match="factor must be > 0, got -1"):
        cpgjax.network.time_scale(net, -1.0)


def test_switch_phase_turns_the_switching_line():
    net = cpgjax.paper_cpg()
    phi = 0.7
    turned = SwitchedNetwork(negative=net.negative, positive=net.positive, signal_index=HIP, switch_phase=phi)
    # on the hip's cycle theta9 = A cos(wt), w = Omega: the signal is -A w sin(wt - phi)
    A, w = 50.0, float(net.negative.Omega[HIP])
    for wt in np.linspace(0, 2 * np.pi, 13):
        y = jnp.asarray([[0.0, A * np.cos(wt), 0.0], [0.0, -A * w * np.sin(wt), 0.0]])
        g = float(cpgjax.network.schedule_signal(turned, y))
        assert g == pytest.approx(-A * w * np.sin(wt - phi), abs=1e-3)
    # the rate is the signal's time derivative along the field
    y = jnp.asarray([[5.0, 30.0, -4.0], [1.0, -20.0, 2.0]])
    dy = vector_field(0.0, y, turned)
    h = 1e-3
    fd = (cpgjax.network.schedule_signal(turned, y + h * dy) - cpgjax.network.schedule_signal(turned, y - h * dy)) / (
        2 * h
    )
    assert float(cpgjax.network.schedule_rate(turned, dy)) == pytest.approx(float(fd), rel=1e-4)
    with pytest.raises(ValueError, match="switch_phase needs signal='velocity'"):
        SwitchedNetwork(
            negative=net.negative, positive=net.positive, signal_index=HIP, signal="angle", switch_phase=0.1
        )
