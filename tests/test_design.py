"""Harmonic-balance design (cpgjax.design) against independent checks.

The central check does not reuse the design formulas: it plugs the target trajectories into
eq. (11) with the designed p, q, Omega and verifies, by quadrature over one fundamental period,
that the residual has no first harmonic at each oscillator's own frequency. The closed forms of
the paper (eqs. 8-10, 15-16, 23-31) are written out again here and compared with the general
formulas; retuning is checked by simulation.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import cpgjax
from cpgjax.design import DesignSpec, DesignStatus, SwitchedSpec, balance, design, paper_design, retune
from cpgjax.presets import TABLE_1, TABLE_2
from cpgjax.sharding import stack

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
KEYS = ("eps", "p", "delta", "q", "Omega", "offset", "c_velocity", "c_product")
PAPER_NAMES = ("theta3", "theta9", "theta12")


# --- the independent harmonic-balance check -----------------------------------------------------


def first_harmonic_residual(spec, net, samples=256):
    """Project r_i(t) = theta_i'' - f_i(theta, theta') onto cos and sin of (n_i omega t + alpha_i).

    theta_i are the targets of ``spec``; f is eq. (11) with the parameters of ``net``, written out
    here in numpy. Returns (proj_cos, proj_sin, scale), scale being the largest sum of absolute
    values of the terms of eq. (11) for each oscillator (the size of round-off in r).
    """
    A, alpha, off = (np.asarray(getattr(spec, k), float) for k in ("amplitude", "phase", "offset"))
    omega = float(spec.omega)
    nu = np.asarray(spec.ratio, float) * omega
    t = np.arange(samples) * (2 * np.pi / omega) / samples  # one fundamental period, uniform
    phi = t[:, None] * nu[None, :] + alpha[None, :]
    theta = off + A * np.cos(phi)
    dtheta = -A * nu * np.sin(phi)
    ddtheta = -A * nu**2 * np.cos(phi)
    eps, p, delta, q, Omega, offset = (np.asarray(getattr(net, k), float) for k in KEYS[:6])
    cv, cp = np.asarray(net.c_velocity, float), np.asarray(net.c_product, float)
    x = theta - offset
    terms = [
        eps * dtheta,
        -eps * p * x**2 * dtheta,
        delta * dtheta,
        -delta * q * dtheta**3,
        -(Omega**2) * x,
        dtheta * cv.sum(axis=1),  # sum_j c_ij theta_i'
        -dtheta @ cv.T,  # - sum_j c_ij theta_j'
        (dtheta * x) @ cp.T,  # sum_j c_ij theta_j' (theta_j - theta_j0)
    ]
    r = ddtheta - sum(terms)
    scale = (np.abs(ddtheta) + sum(np.abs(term) for term in terms)).max(axis=0)
    return (r * np.cos(phi)).mean(axis=0), (r * np.sin(phi)).mean(axis=0), scale


@st.composite
def design_specs(draw, kind):
    n = draw(st.integers(2, 4))
    vec = lambda lo, hi, size=n: np.asarray(draw(st.lists(st.floats(lo, hi), min_size=size, max_size=size)))  # noqa: E731
    mat = lambda lo, hi: vec(lo, hi, n * n).reshape(n, n)  # noqa: E731
    ratio = tuple(draw(st.lists(st.sampled_from([1, 2]), min_size=n, max_size=n)))
    signs = np.where(draw(st.lists(st.booleans(), min_size=n, max_size=n)), 1.0, -1.0)
    eps, delta = vec(0.1, 1.0), vec(0.1, 1.0)
    if kind == "mixed":
        kinds = draw(st.lists(st.sampled_from(["hybrid", "vdp", "rayleigh"]), min_size=n, max_size=n))
    else:
        kinds = [kind] * n
    eps = np.where([k == "rayleigh" for k in kinds], 0.0, eps)
    delta = np.where([k == "vdp" for k in kinds], 0.0, delta)
    return DesignSpec(
        amplitude=signs * vec(0.5, 2.0),
        phase=vec(-np.pi, np.pi),
        offset=vec(-2.0, 2.0),
        eps=eps,
        delta=delta,
        ratio=ratio,
        omega=draw(st.floats(0.5, 3.0)),
        c_velocity=mat(-0.15, 0.15),
        c_product=mat(-0.15, 0.15),
        names=tuple(f"osc{i}" for i in range(n)),
    )


@pytest.mark.parametrize("kind", ["hybrid", "vdp", "rayleigh", "mixed"])
@FAST
@given(data=st.data())
def test_designed_targets_balance_first_harmonic(x64, kind, data):
    spec = data.draw(design_specs(kind))
    assume(np.all(np.asarray(balance(spec).status) == DesignStatus.OK))
    net = design(spec)
    c, s, scale = first_harmonic_residual(spec, net)
    assert np.all(np.abs(c) <= 1e-9 * scale), (c, scale)
    assert np.all(np.abs(s) <= 1e-9 * scale), (s, scale)
    # pure van der Pol oscillators have q = 0, pure Rayleigh ones p = 0; hybrids obey Hebisch (eq. 8)
    eps, delta = np.asarray(spec.eps), np.asarray(spec.delta)
    p, q = np.asarray(net.p), np.asarray(net.q)
    nu = np.asarray(spec.ratio) * float(spec.omega)
    assert np.all(q[delta == 0] == 0) and np.all(p[eps == 0] == 0)
    hybrid = (eps > 0) & (delta > 0)
    np.testing.assert_allclose(q[hybrid], eps[hybrid] * p[hybrid] / (delta[hybrid] * nu[hybrid] ** 2), rtol=1e-12)
    # the check can fail: a 1e-4 relative error in Omega shows up far above the tolerance
    wrong = eqx.tree_at(lambda m: m.Omega, net, net.Omega * (1 + 1e-4))
    c_wrong, _, _ = first_harmonic_residual(spec, wrong)
    assert np.all(np.abs(c_wrong) > 1e-7 * scale)


def test_first_harmonic_check_detects_a_wrong_p(x64):
    spec = cpgjax.paper_cpg_spec().negative
    net = design(spec)
    _, s, scale = first_harmonic_residual(spec, net)
    assert np.all(np.abs(s) <= 1e-9 * scale)
    # p (and Hebisch's q with it) 1 % off: the sin projection (damping balance) no longer vanishes
    wrong = eqx.tree_at(lambda m: (m.p, m.q), net, (net.p * 1.01, net.q * 1.01))
    _, s_wrong, _ = first_harmonic_residual(spec, wrong)
    assert np.all(np.abs(s_wrong) > 1e-6 * scale)


# --- the paper's closed forms -------------------------------------------------------------------


def paper_spec(A, offset, eps, delta, c, omega):
    """A DesignSpec of eqs. (17)-(22), laid out here from the equations (not from cpgjax.presets)."""
    return DesignSpec(
        amplitude=A,
        offset=offset,
        eps=eps,
        delta=delta,
        ratio=(2, 1, 2),
        omega=omega,
        c_velocity=[[0, 0, c["c3_12"]], [0, 0, 0], [c["c12_3"], 0, 0]],
        c_product=[[0, c["c3_9"], 0], [c["c9_3"], 0, c["c9_12"]], [0, c["c12_9"], 0]],
        names=PAPER_NAMES,
    )


def _assert_same_network(a, b, rtol):
    for key in KEYS:
        np.testing.assert_allclose(np.asarray(getattr(a, key)), np.asarray(getattr(b, key)), rtol=rtol, err_msg=key)
    assert a.names == b.names and a.unit == b.unit


COUPLINGS = ("c3_9", "c9_3", "c3_12", "c12_3", "c9_12", "c12_9")


@pytest.mark.parametrize("half", ["half_1", "half_2"])
def test_paper_design_equals_general_design_table_2(x64, half):
    A, off = TABLE_2[half]["amplitude"], TABLE_2[half]["offset"]
    c = {k: TABLE_1[k] for k in COUPLINGS}
    closed = paper_design(
        A3=A[0], A9=A[1], A12=A[2], theta3o=off[0], theta9o=off[1], theta12o=off[2],
        eps=TABLE_1["eps"], delta=TABLE_1["delta"], **c,
    )  # fmt: skip
    general = design(paper_spec(A, off, TABLE_1["eps"], TABLE_1["delta"], c, 1.0))
    _assert_same_network(closed, general, rtol=1e-12)
    # and the preset is that design
    preset = cpgjax.paper_cpg()
    _assert_same_network(closed, preset.negative if half == "half_1" else preset.positive, rtol=1e-12)


NONZERO_AMPLITUDE = st.tuples(st.floats(5.0, 60.0), st.booleans()).map(lambda a: a[0] if a[1] else -a[0])


@FAST
@given(
    A=st.tuples(NONZERO_AMPLITUDE, NONZERO_AMPLITUDE, NONZERO_AMPLITUDE),
    off=st.tuples(*[st.floats(-40.0, 40.0)] * 3),
    eps=st.tuples(*[st.floats(0.005, 0.3)] * 3),
    delta=st.tuples(*[st.floats(0.005, 0.3)] * 3),
    c=st.tuples(*[st.floats(-0.2, 0.2)] * 6),
    omega=st.floats(0.5, 3.0),
)
def test_paper_design_equals_general_design_random(x64, A, off, eps, delta, c, omega):
    c = dict(zip(COUPLINGS, c, strict=True))
    spec = paper_spec(A, off, eps, delta, c, omega)
    kwargs = dict(A3=A[0], A9=A[1], A12=A[2], theta3o=off[0], theta9o=off[1], theta12o=off[2], omega=omega)
    try:
        closed = paper_design(eps=eps, delta=delta, **kwargs, **c)
    except ValueError as error:
        # eqs. (23)-(31) have no solution only where p < 0: design must refuse the same oscillator
        name = str(error).split("'")[1]
        with pytest.raises(ValueError, match=rf"'{name}'.*p = -"):
            design(spec)
        return
    _assert_same_network(closed, design(spec), rtol=1e-10)


def test_same_frequency_network_reduces_to_eqs_9_10(x64):
    # eqs. (8)-(10), written out for a 3-oscillator network at one frequency with phases
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(20):
        A = rng.uniform(0.5, 2.0, 3) * rng.choice([-1, 1], 3)
        alpha = rng.uniform(-np.pi, np.pi, 3)
        eps, delta = rng.uniform(0.1, 1.0, 3), rng.uniform(0.1, 1.0, 3)
        c = rng.uniform(0.0, 0.1, (3, 3))
        w = rng.uniform(0.5, 3.0)
        spec = DesignSpec(
            amplitude=A, phase=alpha, offset=rng.normal(size=3), eps=eps, delta=delta,
            ratio=(1, 1, 1), omega=w, c_velocity=c,
        )  # fmt: skip
        if np.any(np.asarray(balance(spec).status)):
            continue
        p = np.zeros(3)
        Omega2 = np.zeros(3)
        for i in range(3):
            s_p = sum(c[i, j] * (A[i] - A[j] * np.cos(alpha[i] - alpha[j])) for j in range(3))
            p[i] = 1 / A[i] ** 2 + delta[i] / (A[i] ** 2 * eps[i]) + s_p / (A[i] ** 3 * eps[i])  # eq. (9)
            s_O = sum(A[j] * c[i, j] * np.sin(alpha[i] - alpha[j]) for j in range(3))
            Omega2[i] = w**2 - w / A[i] * s_O  # eq. (10), squared
        q = eps * p / (delta * w**2)  # eq. (8)
        net = design(spec)
        np.testing.assert_allclose(np.asarray(net.p), p, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(net.q), q, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(net.Omega), np.sqrt(Omega2), rtol=1e-12)
        checked += 1
    assert checked >= 10


def test_integer_ratio_network_reduces_to_eqs_15_16(x64):
    # eqs. (15)-(16): oscillators h, k at 2 omega (velocity-coupled to each other), i1, i2 at omega
    # (product-coupled into h and k); order (h, k, i1, i2)
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(20):
        A = rng.uniform(0.5, 2.0, 4) * rng.choice([-1, 1], 4)
        alpha = rng.uniform(-np.pi, np.pi, 4)
        eps, delta = rng.uniform(0.1, 1.0, 4), rng.uniform(0.1, 1.0, 4)
        w = rng.uniform(0.5, 3.0)
        cv = np.zeros((4, 4))
        cv[0, 1], cv[1, 0] = rng.uniform(0, 0.1, 2)
        cp = np.zeros((4, 4))
        cp[:2, 2:] = rng.uniform(-0.1, 0.1, (2, 2))
        spec = DesignSpec(
            amplitude=A, phase=alpha, offset=np.zeros(4), eps=eps, delta=delta,
            ratio=(2, 2, 1, 1), omega=w, c_velocity=cv, c_product=cp,
        )  # fmt: skip
        if np.any(np.asarray(balance(spec).status)):
            continue
        net = design(spec)
        for h, k in ((0, 1), (1, 0)):
            prod = [(i, cp[h, i]) for i in (2, 3)]
            p_h = (
                1 / A[h] ** 2
                + delta[h] / (A[h] ** 2 * eps[h])
                + sum(A[i] ** 2 * ci * np.cos(alpha[h] - 2 * alpha[i]) for i, ci in prod) / (4 * A[h] ** 3 * eps[h])
                + cv[h, k] * (A[h] - A[k] * np.cos(alpha[h] - alpha[k])) / (A[h] ** 3 * eps[h])
            )  # eq. (15)
            Omega_h = np.sqrt(
                4 * w**2
                + w / (2 * A[h]) * sum(A[i] ** 2 * ci * np.sin(alpha[h] - 2 * alpha[i]) for i, ci in prod)
                - 2 * w / A[h] * A[k] * cv[h, k] * np.sin(alpha[h] - alpha[k])
            )  # eq. (16)
            assert float(net.p[h]) == pytest.approx(p_h, rel=1e-12)
            assert float(net.Omega[h]) == pytest.approx(Omega_h, rel=1e-12)
            assert float(net.q[h]) == pytest.approx(eps[h] * p_h / (delta[h] * 4 * w**2), rel=1e-12)
        # the uncoupled fundamentals: eqs. (9)-(10) without coupling
        np.testing.assert_allclose(np.asarray(net.p[2:]), (1 + delta[2:] / eps[2:]) / A[2:] ** 2, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(net.Omega[2:]), w, rtol=1e-12)
        checked += 1
    assert checked >= 10


@pytest.mark.parametrize("omega", [1.0, 2.0])
def test_hebisch_relation_in_paper_cpg(x64, omega):
    net = cpgjax.paper_cpg(omega)
    nu = np.array([2.0, 1.0, 2.0]) * omega
    for half in (net.negative, net.positive):
        eps, p, delta, q = (np.asarray(getattr(half, k)) for k in ("eps", "p", "delta", "q"))
        np.testing.assert_allclose(q, eps * p / (delta * nu**2), rtol=1e-12)
        assert np.all(p > 0) and np.all(q > 0)


# --- retune -------------------------------------------------------------------------------------


def test_retune_omega_equals_design_at_new_omega(x64):
    spec = cpgjax.paper_cpg_spec()
    new = retune(spec, omega=2.0)
    reference = design(cpgjax.paper_cpg_spec(omega=2.0))
    old = design(spec)
    for a, b, o in ((new.negative, reference.negative, old.negative), (new.positive, reference.positive, old.positive)):
        _assert_same_network(a, b, rtol=1e-12)
        # eqs. (23)-(31): p does not depend on omega, q scales as 1/omega^2, Omega as omega
        np.testing.assert_allclose(np.asarray(a.p), np.asarray(o.p), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(a.q), np.asarray(o.q) / 4, rtol=1e-12)
        np.testing.assert_allclose(np.asarray(a.Omega), 2 * np.asarray(o.Omega), rtol=1e-12)
    # a plain DesignSpec with phases and mixed ratios
    kwargs = dict(
        amplitude=[1.0, -0.8, 1.3], phase=[0.3, -1.0, 2.0], offset=[0.1, 0.0, -0.2], eps=[0.5, 0.3, 0.4],
        delta=[0.2, 0.6, 0.1], ratio=(1, 2, 1), c_velocity=0.03 * np.ones((3, 3)), c_product=0.02 * np.ones((3, 3)),
    )  # fmt: skip
    _assert_same_network(retune(DesignSpec(**kwargs), omega=1.7), design(DesignSpec(**kwargs, omega=1.7)), rtol=1e-12)


# one RK4 set-up for every simulation in this file (compiled once): 3 hip cycles at omega = 1
T1 = 6 * math.pi
RK4 = dict(t1=T1, ts=np.linspace(0.0, T1, 1501), solver="rk4", dt0=T1 / 3000, dtype="float64")


def hip_maxima_times(tr):
    """Times of hip maxima: down-crossings of the hip velocity, linearly interpolated."""
    ts, v = np.asarray(tr.ts), np.asarray(tr.dtheta)[:, 1]
    k = np.nonzero((v[:-1] > 0) & (v[1:] <= 0))[0]
    return ts[k] + (ts[k + 1] - ts[k]) * v[k] / (v[k] - v[k + 1])


def test_retune_omega_scales_the_simulated_period(x64):
    spec = cpgjax.paper_cpg_spec()
    periods = {}
    for omega in (1.0, 1.5, 2.0):
        tr = cpgjax.simulate(retune(spec, omega=omega), cpgjax.paper_initial_state(), **RK4)
        maxima = hip_maxima_times(tr)
        assert maxima.size >= 2
        periods[omega] = np.diff(maxima).mean()
        # observed: within 1e-5 of 2 pi / omega (eps, delta and couplings are small)
        assert periods[omega] == pytest.approx(2 * np.pi / omega, rel=1e-3)
    assert periods[1.0] / periods[2.0] == pytest.approx(2.0, rel=1e-3)


def design_table(amplitude, key):
    """design() of Table 1 and the offsets of one half of Table 2 with the given amplitudes."""
    c = {k: TABLE_1[k] for k in COUPLINGS}
    return design(paper_spec(amplitude, TABLE_2[key]["offset"], TABLE_1["eps"], TABLE_1["delta"], c, 1.0))


def test_retune_hip_amplitude_in_both_halves(x64):
    spec = cpgjax.paper_cpg_spec()
    net = retune(spec, amplitudes={"theta9": 40.0})
    e9, d9 = TABLE_1["eps"][1], TABLE_1["delta"][1]
    for half, key in ((net.negative, "half_1"), (net.positive, "half_2")):
        assert float(half.p[1]) == pytest.approx(1 / 40.0**2 + d9 / (40.0**2 * e9), rel=1e-12)  # eq. (26)
        A = list(TABLE_2[key]["amplitude"])
        A[1] = 40.0
        _assert_same_network(half, design_table(A, key), rtol=1e-12)
    # simulated: the hip now swings +-40 deg instead of +-50 deg
    y0 = np.array(cpgjax.paper_initial_state())
    y0[0, 1] = 40.0
    theta = np.asarray(cpgjax.simulate(net, jnp.asarray(y0), **RK4).theta)
    last = theta[-500:, 1]  # the last cycle
    assert abs(last.max() - 40.0) < 0.2 and abs(-last.min() - 40.0) < 0.2
    # a pair sets the two halves separately
    pair = retune(spec, amplitudes={"theta3": (-25.0, -12.0)})
    expected = {"half_1": -25.0, "half_2": -12.0}
    for half, key in ((pair.negative, "half_1"), (pair.positive, "half_2")):
        A = list(TABLE_2[key]["amplitude"])
        A[0] = expected[key]
        _assert_same_network(half, design_table(A, key), rtol=1e-12)


def test_retune_errors():
    spec = cpgjax.paper_cpg_spec()
    with pytest.raises(ValueError, match=r"no oscillator named 'theta99'"):
        retune(spec, amplitudes={"theta99": 40.0})
    with pytest.raises(ValueError, match=r"no oscillator named 'hip'"):
        retune(spec.negative, amplitudes={"hip": 40.0})
    for omega in (0.0, -1.0):
        with pytest.raises(ValueError, match=r"omega must be > 0"):
            retune(spec, omega=omega)


# --- bad inputs: ValueError from design, status codes from balance ------------------------------

NAMES = ("theta1", "theta2", "theta3")


def bad_spec(case):
    """Specs of three oscillators at one frequency, each failing in one oscillator."""
    kw = dict(amplitude=[1.0, 1.5, 2.0], phase=[0.0, 0.0, 0.0], offset=[0.0, 0.0, 0.0], eps=[0.5, 0.5, 0.5],
              delta=[0.5, 0.5, 0.5], ratio=(1, 1, 1), c_velocity=np.zeros((3, 3)), names=NAMES)  # fmt: skip
    if case == "zero_amplitude":  # theta3
        kw["amplitude"] = [1.0, 1.5, 0.0]
    elif case == "no_damping":  # theta2
        kw["eps"], kw["delta"] = [0.5, 0.0, 0.5], [0.5, 0.0, 0.5]
    elif case == "omega2":  # theta1: Omega^2 = 1 - (1/1) * 3 * 1.5 * sin(pi/2) < 0 (eq. 10)
        kw["phase"] = [np.pi / 2, 0.0, 0.0]
        kw["c_velocity"] = np.array([[0, 3.0, 0], [0, 0, 0], [0, 0, 0]])
    elif case == "p":  # theta2: C = 1 * (1.5 - 10) < -(eps + delta) A  =>  p < 0 (eq. 9)
        kw["amplitude"] = [1.0, 1.5, 10.0]
        kw["c_velocity"] = np.array([[0, 0, 0], [0, 0, 1.0], [0, 0, 0]])
    elif case == "q":  # theta3 pure Rayleigh with a negative coupling term: q < 0
        kw["eps"] = [0.5, 0.5, 0.0]
        kw["amplitude"] = [5.0, 1.5, 1.0]
        kw["c_velocity"] = np.array([[0, 0, 0], [0, 0, 0], [1.0, 0, 0]])
    return DesignSpec(**kw)


# case: (status codes per oscillator, failing oscillator, the quantity as the message gives it)
BAD_CASES = {
    "ok": ([0, 0, 0], None, None),
    "zero_amplitude": ([0, 0, DesignStatus.ZERO_AMPLITUDE], "theta3", r"amplitude A = 0(\.0)? is zero"),
    "no_damping": ([0, DesignStatus.NO_DAMPING, 0], "theta2", r"eps = 0(\.0)? and delta = 0(\.0)?"),
    "omega2": ([DesignStatus.NEGATIVE_OMEGA_SQUARED, 0, 0], "theta1", r"Omega\^2 = -3\.5 < 0"),
    "p": ([0, DesignStatus.NEGATIVE_P, 0], "theta2", r"\bp = -[0-9.e+-]+ < 0"),
    "q": ([0, 0, DesignStatus.NEGATIVE_Q], "theta3", r"\bq = -[0-9.e+-]+ < 0"),
}


@pytest.mark.parametrize("case", list(BAD_CASES))
def test_design_errors_name_oscillator_and_quantity(case):
    codes, name, quantity = BAD_CASES[case]
    spec = bad_spec(case)
    assert np.asarray(balance(spec).status).tolist() == [int(c) for c in codes]
    if name is None:
        assert isinstance(design(spec), cpgjax.HybridNetwork)
        return
    with pytest.raises(ValueError, match=rf"^design: oscillator '{name}' has no real .*{quantity}"):
        design(spec)
    # in a switched spec the message also says which half
    for label, switched in (
        ("negative half", SwitchedSpec(negative=spec, positive=bad_spec("ok"), signal_index=0)),
        ("positive half", SwitchedSpec(negative=bad_spec("ok"), positive=spec, signal_index=0)),
    ):
        with pytest.raises(ValueError, match=rf"^design \({label}\): oscillator '{name}' .*{quantity}"):
            design(switched)


def test_negative_p_value_in_message_is_eq_9():
    # theta2 of bad_spec("p"): eq. (9) with A = 1.5, eps = delta = 0.5, c = 1 to A_k = 10
    A, e, d = 1.5, 0.5, 0.5
    p = 1 / A**2 + d / (A**2 * e) + (A - 10.0) / (A**3 * e)
    with pytest.raises(ValueError, match=rf"p = {p:.6g} < 0"):
        design(bad_spec("p"))


def test_balance_failed_entries_hold_nan():
    # balance's docstring: "failed entries hold NaN", so that a failed design cannot be used unnoticed
    for case in ("zero_amplitude", "no_damping", "omega2", "p", "q"):
        result = balance(bad_spec(case))
        failed = np.asarray(result.status) != DesignStatus.OK
        for key in ("p", "q", "Omega"):
            value = np.asarray(getattr(result, key))
            assert np.all(np.isnan(value[failed])), (case, key, value)
            assert np.all(np.isfinite(value[~failed])), (case, key, value)


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(A3=0.0), r"'theta3' has A3 = 0"),
        (dict(A9=0.0), r"'theta9' has A9 = 0"),
        (dict(A12=0.0), r"'theta12' has A12 = 0"),
        (dict(eps=(0.01, 0.0, 0.01)), r"'theta9' has eps = 0"),
        (dict(eps=(0.01, 0.1, 0.0)), r"'theta12' has eps = 0"),
        (dict(delta=(0.0, 0.1, 0.01)), r"'theta3' has delta = 0"),
        # eq. (23) with c3_12 = -1: 4 c (A3 - A12) = -76 outweighs 4 A3 (eps + delta) + A9^2 c3_9
        (dict(A3=29.0, c3_12=-1.0), r"'theta3' has p = -[0-9.e+-]+ < 0"),
    ],
)
def test_paper_design_errors(changes, match):
    half = TABLE_2["half_1"]
    kwargs = dict(
        A3=half["amplitude"][0], A9=half["amplitude"][1], A12=half["amplitude"][2],
        theta3o=half["offset"][0], theta9o=half["offset"][1], theta12o=half["offset"][2],
        **{k: TABLE_1[k] for k in (*COUPLINGS, "eps", "delta")},
    )  # fmt: skip
    kwargs.update(changes)
    with pytest.raises(ValueError, match=match):
        paper_design(**kwargs)


def test_design_spec_rejects_negative_damping():
    base = dict(amplitude=[1.0, 1.0], offset=[0.0, 0.0], ratio=(1, 1))
    with pytest.raises(ValueError, match=r"eps must be >= 0"):
        DesignSpec(eps=[0.5, -0.1], delta=[0.5, 0.5], **base)
    with pytest.raises(ValueError, match=r"delta must be >= 0"):
        DesignSpec(eps=[0.5, 0.5], delta=[-1.0, 0.5], **base)
    with pytest.raises(ValueError, match=r"ratio must be positive integers"):
        DesignSpec(eps=[0.5, 0.5], delta=[0.5, 0.5], **{**base, "ratio": (1, 0)})
    with pytest.raises(ValueError, match=r"amplitude has shape \(3,\), expected \(\.\.\., 2\)"):
        DesignSpec(eps=[0.5, 0.5], delta=[0.5, 0.5], **{**base, "amplitude": [1.0, 1.0, 1.0]})


def _same_balance(a, b):
    np.testing.assert_array_equal(np.asarray(a.status), np.asarray(b.status))
    for key in ("p", "q", "Omega", "Omega_squared"):
        np.testing.assert_allclose(np.asarray(getattr(a, key)), np.asarray(getattr(b, key)), rtol=1e-5, equal_nan=True)


def test_balance_jit_and_vmap_over_batch_of_specs():
    cases = list(BAD_CASES)
    specs = [bad_spec(case) for case in cases]
    loop = [balance(s) for s in specs]
    for s, eager in zip(specs, loop, strict=True):
        _same_balance(jax.jit(balance)(s), eager)
    batch = stack(specs)
    assert batch.amplitude.shape == (len(cases), 3) and batch.omega.shape == (len(cases),)
    for batched in (jax.vmap(balance)(batch), jax.jit(jax.vmap(balance))(batch), balance(batch)):
        _same_balance(batched, stack(loop))
        assert np.asarray(batched.status).tolist() == [[int(c) for c in BAD_CASES[k][0]] for k in cases]


def test_design_error_advice_points_to_a_reachable_balance():
    # Under jit, design's error names the function that gives per-oscillator status codes;
    # that name must lead to balance.
    with pytest.raises(Exception, match=r"call cpgjax\.balance") as caught:
        jax.block_until_ready(eqx.filter_jit(design)(bad_spec("p")).p)
    assert "cpgjax.balance" in str(caught.value)
    assert cpgjax.balance is balance


def test_design_under_jit(x64):
    spec = cpgjax.paper_cpg_spec().negative
    _assert_same_network(eqx.filter_jit(design)(spec), design(spec), rtol=1e-12)
    with pytest.raises(Exception, match=r"no real solution"):
        jax.block_until_ready(eqx.filter_jit(design)(bad_spec("p")).p)


def test_grad_of_p_wrt_amplitude_matches_finite_differences(x64):
    spec = DesignSpec(
        amplitude=[1.2, -0.9, 1.6, 0.8], phase=[0.2, -0.5, 1.1, 0.0], offset=[0.0, 0.3, -0.1, 0.0],
        eps=[0.4, 0.6, 0.3, 0.5], delta=[0.3, 0.0, 0.5, 0.2], ratio=(1, 2, 2, 1),
        c_velocity=0.04 * np.arange(16.0).reshape(4, 4) / 16, c_product=0.05 * np.eye(4)[::-1] + 0.02,
    )  # fmt: skip
    assert np.all(np.asarray(balance(spec).status) == DesignStatus.OK)

    @jax.jit
    def p_of(A, weights):  # weights . p, so that one compiled gradient serves every p_i
        return jnp.dot(weights, balance(eqx.tree_at(lambda s: s.amplitude, spec, A)).p)

    grad_p = jax.jit(jax.grad(p_of))
    A0 = spec.amplitude
    h = 1e-6
    for i in range(4):
        e_i = jnp.eye(4)[i]
        grad = np.asarray(grad_p(A0, e_i))  # d p_i / d A
        fd = np.array([float(p_of(A0.at[j].add(h), e_i) - p_of(A0.at[j].add(-h), e_i)) / (2 * h) for j in range(4)])
        np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-9)
        assert abs(grad[i]) > 0.1  # p depends on its own amplitude (~ -2/A^3)

    # and the jacobian of Omega, to check the sin terms (Omega^2 depends on the other amplitudes)
    @jax.jit
    def Omega_of(A):
        return balance(eqx.tree_at(lambda s: s.amplitude, spec, A)).Omega

    jac = np.asarray(jax.jacfwd(Omega_of)(A0))
    fd = np.stack([np.asarray(Omega_of(A0.at[j].add(h)) - Omega_of(A0.at[j].add(-h))) / (2 * h) for j in range(4)], -1)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-9)


def test_mixed_edges_in_the_balance_match_a_projection_of_the_forcing(x64):
    """The balance's coupling terms against the first harmonic of the coupling forcing, computed
    numerically on the target trajectories: an oscillator at 3 omega driven by 1 x 2 omega, and
    two at omega driven by the difference frequency, one way round and the other."""
    omega = 1.3
    amplitude = np.array([20.0, 8.0, 4.0, 6.0, 5.0])
    phase = np.array([0.0, 0.7, -1.2, 0.4, 2.0])
    ratio = (1, 2, 3, 1, 1)
    mixed = ((2, 0, 1), (3, 1, 0), (4, 0, 1))  # frequencies 1 + 2, 2 - 1 and -(1 - 2)
    c_mixed = np.array([0.05, 0.03, 0.04])
    eps = delta = np.full(5, 0.3)
    spec = DesignSpec(
        amplitude=amplitude, offset=np.zeros(5), phase=phase, eps=eps, delta=delta, ratio=ratio, omega=omega,
        mixed=mixed, c_mixed=c_mixed,
    )  # fmt: skip
    result = balance(spec)
    t = np.linspace(0, 2 * np.pi / omega, 4096, endpoint=False)
    psi = np.asarray(ratio)[:, None] * omega * t + phase[:, None]
    x = amplitude[:, None] * np.cos(psi)
    v = -amplitude[:, None] * np.asarray(ratio)[:, None] * omega * np.sin(psi)
    for e, (h, j, k) in enumerate(mixed):
        force = c_mixed[e] * v[j] * x[k]
        S = 2 * np.mean(force * np.sin(psi[h]))
        K = 2 * np.mean(force * np.cos(psi[h]))
        nu = ratio[h] * omega
        C = -S / nu
        p = ((eps[h] + delta[h]) * amplitude[h] + C) / (eps[h] * amplitude[h] ** 3)
        assert float(result.p[h]) == pytest.approx(p, rel=1e-9)
        assert float(result.Omega_squared[h]) == pytest.approx(nu**2 + K / amplitude[h], rel=1e-9)
