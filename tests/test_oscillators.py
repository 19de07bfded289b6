"""Single-oscillator fields (cpgjax.oscillators) against independent references.

References: the equations of Pina Filho & Dutra (1)-(4) and Heliot & Espiau (1), (2), (8), (9)
written out again in numpy, integrated by scipy's DOP853; closed forms (Hopf radius sqrt(mu) and
frequency omega; the exact circular limit cycle of the hybrid oscillator under Hebisch's relation);
central finite differences for derivatives and a Python loop for vmap.
"""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from cpgjax import oscillators as osc

FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


# --- independent numpy right-hand sides, written from the papers' equations -------------------


def np_van_der_pol(t, y, eps, p, Omega, x0):
    # Pina Filho & Dutra eq. (1): x'' - eps (1 - p (x - x0)^2) x' + Omega^2 (x - x0) = 0
    x, v = y
    return np.array([v, eps * (1 - p * (x - x0) ** 2) * v - Omega**2 * (x - x0)])


def np_rayleigh(t, y, delta, q, Omega, x0):
    # eq. (2): x'' - delta (1 - q x'^2) x' + Omega^2 (x - x0) = 0
    x, v = y
    return np.array([v, delta * (1 - q * v**2) * v - Omega**2 * (x - x0)])


def np_hybrid(t, y, eps, p, delta, q, Omega, x0):
    # eq. (4): first-order form of eq. (3)
    x, v = y
    return np.array([v, eps * (1 - p * (x - x0) ** 2) * v + delta * (1 - q * v**2) * v - Omega**2 * (x - x0)])


def np_asymmetric_vdp(t, y, mu, b, omega0):
    # Heliot & Espiau eq. (2): x'' - mu (1 - b x - x^2) x' + omega0^2 x = 0
    x, v = y
    return np.array([v, mu * (1 - b * x - x**2) * v - omega0**2 * x])


def np_hopf(t, y, gamma, mu, omega, C=0.0, S=0.0):
    # Heliot & Espiau eqs. (8)-(9)
    x, z = y
    r2 = x**2 + z**2
    return np.array([gamma * (mu - r2) * x - omega * z + C, gamma * (mu - r2) * z + omega * x + S])


def np_phase(t, y, omega, drive=0.0):
    # Heliot & Espiau eq. (1) plus an additive drive
    return np.array([omega + drive])


# forcing of the Hopf oscillator: c (cos(w_f t), sin(w_f t)), i.e. eq. (10) with one phase
# estimate phi = w_f t; the drive of the phase oscillator: a sin(w_d t)
HOPF_FORCE_C, HOPF_FORCE_W = 0.4, 1.5
DRIVE_A, DRIVE_W = 0.3, 1.3


def _hopf_forced(t, y, params):
    forcing = HOPF_FORCE_C * jnp.stack([jnp.cos(HOPF_FORCE_W * t), jnp.sin(HOPF_FORCE_W * t)])
    return osc.hopf(t, y, params, forcing=forcing)


def _phase_driven(t, y, params):
    return osc.phase_oscillator(t, y, params, drive=DRIVE_A * jnp.sin(DRIVE_W * t))


# Every field runs in one diffrax solve of the stacked, uncoupled system: each slice of the state
# evolves exactly by its own field (args holds one parameter pytree per slot), and the whole file
# compiles the solver once instead of once per field.
SLOTS = ["van_der_pol", "rayleigh", "hybrid", "asymmetric_van_der_pol", "hopf", "hopf_forced", "phase_oscillator"]
FIELDS = {
    "van_der_pol": osc.van_der_pol,
    "rayleigh": osc.rayleigh,
    "hybrid": osc.hybrid,
    "asymmetric_van_der_pol": osc.asymmetric_van_der_pol,
    "hopf": osc.hopf,
    "hopf_forced": _hopf_forced,
    "phase_oscillator": _phase_driven,
}
SIZES = {name: 1 if name == "phase_oscillator" else 2 for name in SLOTS}
# (params factory, numpy rhs of the same system, initial state)
SETUPS = {
    "van_der_pol": (
        lambda: osc.VanDerPolParams(eps=0.8, p=0.5, Omega=1.3, x0=0.4),
        lambda t, y: np_van_der_pol(t, y, 0.8, 0.5, 1.3, 0.4),
        [1.0, 0.0],
    ),
    "rayleigh": (
        lambda: osc.RayleighParams(delta=0.7, q=0.6, Omega=0.9, x0=-0.3),
        lambda t, y: np_rayleigh(t, y, 0.7, 0.6, 0.9, -0.3),
        [0.5, 0.2],
    ),
    "hybrid": (
        lambda: osc.HybridParams(eps=0.5, p=0.8, delta=0.3, q=1.2, Omega=1.1, x0=0.2),
        lambda t, y: np_hybrid(t, y, 0.5, 0.8, 0.3, 1.2, 1.1, 0.2),
        [0.1, -0.3],
    ),
    "asymmetric_van_der_pol": (
        lambda: osc.AsymmetricVdPParams(mu=1.5, b=0.4, omega0=2.0),
        lambda t, y: np_asymmetric_vdp(t, y, 1.5, 0.4, 2.0),
        [0.3, 0.0],
    ),
    "hopf": (
        lambda: osc.HopfParams(gamma=0.7, mu=2.0, omega=1.7),
        lambda t, y: np_hopf(t, y, 0.7, 2.0, 1.7),
        [0.2, 0.1],
    ),
    "hopf_forced": (
        lambda: osc.HopfParams(gamma=0.7, mu=2.0, omega=1.7),
        lambda t, y: np_hopf(
            t, y, 0.7, 2.0, 1.7, HOPF_FORCE_C * np.cos(HOPF_FORCE_W * t), HOPF_FORCE_C * np.sin(HOPF_FORCE_W * t)
        ),
        [0.2, 0.1],
    ),
    "phase_oscillator": (
        lambda: osc.PhaseParams(omega=2.5),
        lambda t, y: np_phase(t, y, 2.5, DRIVE_A * np.sin(DRIVE_W * t)),
        [0.7],
    ),
}
N_SAVE = 1201  # every solve saves this many points, so the compiled solver is reused


def _stacked_field(t, y, args):
    out, k = [], 0
    for name, params in zip(SLOTS, args, strict=True):
        out.append(FIELDS[name](t, y[k : k + SIZES[name]], params))
        k += SIZES[name]
    return jnp.concatenate(out)


@jax.jit
def _diffrax_solve_all(y0, args, ts):
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_stacked_field),
        diffrax.Dopri8(),
        t0=ts[0],
        t1=ts[-1],
        dt0=1e-3,
        y0=y0,
        args=args,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=1e-11, atol=1e-11),
        max_steps=200_000,
    )
    return sol.ys


def _as_f64(params):
    return jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), params)


def solve(t1, **overrides):
    """Integrate every slot with diffrax (x64) on N_SAVE points of [0, t1]; ``overrides`` maps a
    slot name to ``(params, y0)``. Returns (ts, {name: ys})."""
    params = [SETUPS[name][0]() for name in SLOTS]
    y0 = [SETUPS[name][2] for name in SLOTS]
    for name, (prm, y) in overrides.items():
        params[SLOTS.index(name)], y0[SLOTS.index(name)] = prm, y
    ts = np.linspace(0.0, t1, N_SAVE)
    y0 = jnp.asarray(np.concatenate([np.asarray(y, float) for y in y0]))
    ys = np.asarray(_diffrax_solve_all(y0, tuple(_as_f64(p) for p in params), jnp.asarray(ts)))
    bounds = np.cumsum([0] + [SIZES[name] for name in SLOTS])
    return ts, {name: ys[:, bounds[i] : bounds[i + 1]] for i, name in enumerate(SLOTS)}


@pytest.fixture(scope="module")
def default_solution():
    with jax.enable_x64(True):
        return solve(10.0)


def _scipy_solve(rhs, y0, ts):
    sol = solve_ivp(rhs, (ts[0], ts[-1]), y0, method="DOP853", rtol=1e-10, atol=1e-10, t_eval=ts)
    assert sol.success
    return sol.y.T


@pytest.mark.parametrize("name", SLOTS)
def test_field_trajectory_matches_scipy(default_solution, name):
    ts, ys = default_solution
    _, np_rhs, y0 = SETUPS[name]
    ref = _scipy_solve(np_rhs, np.asarray(y0, float), ts)
    assert ys[name].shape == ref.shape
    # both solvers at ~1e-10 tolerances over 10 s: observed agreement ~1e-9
    np.testing.assert_allclose(ys[name], ref, rtol=0, atol=1e-6)
    # the trajectory actually moves (a field returning zeros would fail above, but say it)
    assert np.ptp(ref, axis=0).max() > 0.5


def test_phase_oscillator_closed_form(default_solution):
    # phi' = omega + a sin(w t)  =>  phi(t) = phi0 + omega t + (a / w) (1 - cos(w t))
    ts, ys = default_solution
    exact = 0.7 + 2.5 * ts + DRIVE_A / DRIVE_W * (1 - np.cos(DRIVE_W * ts))
    np.testing.assert_allclose(ys["phase_oscillator"][:, 0], exact, rtol=0, atol=1e-7)
    # shape and dtype follow the state
    out = osc.phase_oscillator(0.0, jnp.zeros(1, jnp.float32), osc.PhaseParams(omega=2.0))
    assert out.shape == (1,) and out.dtype == jnp.float32 and float(out[0]) == 2.0


# --- closed forms -----------------------------------------------------------------------------


def _harmonic_fit(ts, x, omega):
    """Least-squares fit x ~ c + a cos(omega t) + b sin(omega t): (offset c, amplitude, max residual)."""
    basis = np.stack([np.ones_like(ts), np.cos(omega * ts), np.sin(omega * ts)], -1)
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return coef[0], np.hypot(coef[1], coef[2]), np.abs(basis @ coef - x).max()


def _peak(values):
    """Maximum of a smooth sampled signal, refined by a parabola through the top three samples."""
    k = int(np.clip(np.argmax(values), 1, values.size - 2))
    a, b, c = values[k - 1 : k + 2]
    return b + (a - c) ** 2 / (8 * (2 * b - a - c)) if 2 * b - a - c > 0 else b


@pytest.mark.parametrize("gamma, mu, omega", [(1.0, 2.25, 3.0), (2.0, 0.16, 0.8)])
def test_hopf_limit_cycle_radius_and_frequency(x64, gamma, mu, omega):
    # In Heliot & Espiau's notation mu is the SQUARED radius: r -> sqrt(mu), phase advances at omega.
    y0 = [0.3 * np.sqrt(mu), 0.0]
    ts, ys = solve(40.0, hopf=(osc.HopfParams(gamma, mu, omega), y0))
    ys = ys["hopf"]
    r = np.hypot(ys[:, 0], ys[:, 1])
    late = ts > 30.0
    np.testing.assert_allclose(r[late], np.sqrt(mu), rtol=1e-7)
    phase = np.unwrap(np.arctan2(ys[:, 1], ys[:, 0]))
    slope = np.polyfit(ts[late], phase[late], 1)[0]
    assert abs(slope - omega) < 1e-7 * omega, slope
    # it is mu, not mu^2 or sqrt(mu), that is the squared radius
    assert abs(r[-1] ** 2 - mu) < 1e-6 * mu


def test_hopf_forcing_is_added_to_the_velocity():
    # eq. (9): the forcing (C_forc, S_forc) enters additively in (x', y')
    params = osc.HopfParams(gamma=0.9, mu=1.3, omega=2.1)
    y = jnp.asarray([0.4, -0.7])
    forcing = jnp.asarray([0.25, -0.6])
    free = np.asarray(osc.hopf(0.0, y, params))
    forced = np.asarray(osc.hopf(0.0, y, params, forcing=forcing))
    np.testing.assert_allclose(forced - free, np.asarray(forcing), rtol=0, atol=1e-6)
    np.testing.assert_allclose(forced, np_hopf(0.0, np.asarray(y), 0.9, 1.3, 2.1, 0.25, -0.6), rtol=1e-6)


def test_hybrid_paper_figure_amplitude_sqrt2(x64):
    # Fig. 3-4: eps = p = delta = q = Omega = 1, x0 = 0. Harmonic balance with Hebisch's relation
    # (q = eps p / (delta Omega^2), which these values satisfy) predicts A = sqrt((eps+delta)/(eps p)).
    # Although eps = 1 is not small, the prediction is EXACT here: with Hebisch's relation the
    # damping is eps + delta - eps p (x^2 + x'^2 / Omega^2), a function of the radius in the
    # (x, x'/Omega) plane only, so d/dt (x^2 + x'^2/Omega^2) = 2 x'^2 / Omega^2 * damping and the
    # limit cycle is the circle of radius sqrt(2), run harmonically at Omega. Measured: the
    # simulated amplitude matches sqrt(2) to ~1e-8 (integration and peak-interpolation error), so
    # we assert 1e-6; harmonic balance is not usually this good (next test).
    eps = p = delta = q = Omega = 1.0
    ts, ys = solve(60.0, hybrid=(osc.HybridParams(eps, p, delta, q, Omega, 0.0), [0.1, 0.0]))
    late = ts > 40.0
    x, v = ys["hybrid"][late].T
    predicted = np.sqrt((eps + delta) / (eps * p))
    assert abs(_peak(x) - predicted) < 1e-6
    assert abs(_peak(-x) - predicted) < 1e-6
    assert abs(_peak(v) - Omega * predicted) < 1e-6
    np.testing.assert_allclose(x**2 + v**2 / Omega**2, predicted**2, rtol=1e-6)
    # x(t) is a pure harmonic at Omega (period 2 pi / Omega) of that amplitude
    offset, amplitude, residual = _harmonic_fit(ts[late], x, Omega)
    assert abs(amplitude - predicted) < 1e-6 and abs(offset) < 1e-6 and residual < 1e-6


def test_van_der_pol_harmonic_balance_amplitude_is_approximate(x64):
    # For pure van der Pol (delta = 0) the first-harmonic balance gives A = 2 / sqrt(p); at
    # eps = 1 the true cycle is not a circle and its amplitude is 2.0086 (a classical value), so
    # the balance is only accurate to O(eps^2): within 1 % here.
    ts, ys = solve(60.0, van_der_pol=(osc.VanDerPolParams(eps=1.0, p=1.0, Omega=1.0, x0=0.0), [0.1, 0.0]))
    amplitude = _peak(ys["van_der_pol"][ts > 40.0, 0])
    assert abs(amplitude - 2.0) < 0.02
    assert abs(amplitude - 2.00862) < 1e-3


def test_hybrid_hebisch_cycle_radius_over_random_parameters(x64):
    # The exact circle above holds for every eps, delta, p, Omega with q from Hebisch's relation,
    # and is centred on x0.
    rng = np.random.default_rng(3)
    for _ in range(6):
        eps, delta = rng.uniform(0.5, 2.0), rng.uniform(0.05, 2.0)
        p, Omega, x0 = rng.uniform(0.3, 3.0), rng.uniform(0.7, 2.0), rng.uniform(-1.0, 1.0)
        q = eps * p / (delta * Omega**2)
        R = np.sqrt((eps + delta) / (eps * p))
        ts, ys = solve(30.0, hybrid=(osc.HybridParams(eps, p, delta, q, Omega, x0), [x0 + 0.5 * R, 0.0]))
        x, v = ys["hybrid"][ts > 20.0].T
        np.testing.assert_allclose(np.hypot(x - x0, v / Omega), R, rtol=1e-6)
        offset, amplitude, residual = _harmonic_fit(ts[ts > 20.0], x, Omega)
        assert abs(offset - x0) < 1e-6 and abs(amplitude - R) < 1e-6 * R and residual < 1e-6


# --- the fields themselves at random points, jit, vmap, derivatives ---------------------------


POS = st.floats(0.0, 3.0, allow_nan=False)
REAL = st.floats(-3.0, 3.0, allow_nan=False)


@FAST
@given(
    eps=POS,
    p=POS,
    delta=POS,
    q=POS,
    Omega=st.floats(0.1, 3.0),
    x0=REAL,
    x=REAL,
    v=REAL,
    t=st.floats(0.0, 10.0),
)
def test_fields_match_numpy_pointwise(x64, eps, p, delta, q, Omega, x0, x, v, t):
    y = jnp.asarray([x, v])
    yn = np.asarray([x, v])

    def close(a, b):
        np.testing.assert_allclose(np.asarray(a), b, rtol=1e-12, atol=1e-11)

    hybrid = osc.HybridParams(eps, p, delta, q, Omega, x0)
    close(osc.hybrid(t, y, hybrid), np_hybrid(t, yn, eps, p, delta, q, Omega, x0))
    close(osc.van_der_pol(t, y, osc.VanDerPolParams(eps, p, Omega, x0)), np_van_der_pol(t, yn, eps, p, Omega, x0))
    close(osc.rayleigh(t, y, osc.RayleighParams(delta, q, Omega, x0)), np_rayleigh(t, yn, delta, q, Omega, x0))
    asymmetric = osc.AsymmetricVdPParams(mu=eps, b=x0, omega0=Omega)
    close(osc.asymmetric_van_der_pol(t, y, asymmetric), np_asymmetric_vdp(t, yn, eps, x0, Omega))
    close(osc.hopf(t, y, osc.HopfParams(eps, p, Omega)), np_hopf(t, yn, eps, p, Omega))
    close(osc.hopf(t, y, osc.HopfParams(eps, p, Omega), forcing=[q, x0]), np_hopf(t, yn, eps, p, Omega, q, x0))
    close(osc.phase_oscillator(t, y[:1], osc.PhaseParams(Omega), drive=x0), np_phase(t, yn[:1], Omega, x0))
    # Hybrid reduces to van der Pol at delta = 0 and to Rayleigh at eps = 0
    close(osc.hybrid(t, y, osc.HybridParams(eps, p, 0.0, q, Omega, x0)), np_van_der_pol(t, yn, eps, p, Omega, x0))
    close(osc.hybrid(t, y, osc.HybridParams(0.0, p, delta, q, Omega, x0)), np_rayleigh(t, yn, delta, q, Omega, x0))


def _array_params(cls, values):
    return cls(*(jnp.asarray(v, jnp.float64) for v in values))


# field, params class, nominal parameter values, state
DERIV_CASES = [
    ("hybrid", osc.hybrid, osc.HybridParams, (0.6, 0.9, 0.4, 1.1, 1.3, 0.2), (0.7, -0.4)),
    ("van_der_pol", osc.van_der_pol, osc.VanDerPolParams, (0.6, 0.9, 1.3, 0.2), (0.7, -0.4)),
    ("rayleigh", osc.rayleigh, osc.RayleighParams, (0.4, 1.1, 1.3, 0.2), (0.7, -0.4)),
    ("asymmetric_van_der_pol", osc.asymmetric_van_der_pol, osc.AsymmetricVdPParams, (1.2, 0.3, 1.7), (0.7, -0.4)),
    ("hopf", osc.hopf, osc.HopfParams, (0.8, 1.4, 2.2), (0.7, -0.4)),
    ("hopf_forced", _hopf_forced, osc.HopfParams, (0.8, 1.4, 2.2), (0.7, -0.4)),
    ("phase_oscillator", _phase_driven, osc.PhaseParams, (2.5,), (0.7,)),
]


@pytest.mark.parametrize("name, field, cls, values, state", DERIV_CASES, ids=[c[0] for c in DERIV_CASES])
def test_jacobian_wrt_state_matches_finite_differences(x64, name, field, cls, values, state):
    params = _array_params(cls, values)
    y = jnp.asarray(state, jnp.float64)
    t = 0.8
    jac = np.asarray(jax.jacfwd(field, argnums=1)(t, y, params))
    h = 1e-6
    fd = np.stack(
        [
            (np.asarray(field(t, y.at[k].add(h), params)) - np.asarray(field(t, y.at[k].add(-h), params))) / (2 * h)
            for k in range(y.size)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(jac, fd, rtol=1e-7, atol=1e-8)
    # reverse mode agrees with forward mode
    np.testing.assert_allclose(np.asarray(jax.jacrev(field, argnums=1)(t, y, params)), jac, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name, field, cls, values, state", DERIV_CASES, ids=[c[0] for c in DERIV_CASES])
def test_grad_wrt_parameters_matches_finite_differences(x64, name, field, cls, values, state):
    params = _array_params(cls, values)
    y = jnp.asarray(state, jnp.float64)
    weights = jnp.asarray([1.0, -0.7][: y.size])

    def scalar(prm):
        return jnp.dot(weights, field(0.8, y, prm))

    grad = jax.grad(scalar)(params)
    leaves, treedef = jax.tree.flatten(params)
    grad_leaves = jax.tree.leaves(grad)
    h = 1e-6
    for k, g in enumerate(grad_leaves):
        up = [leaf + (h if i == k else 0.0) for i, leaf in enumerate(leaves)]
        down = [leaf - (h if i == k else 0.0) for i, leaf in enumerate(leaves)]
        fd = (float(scalar(jax.tree.unflatten(treedef, up))) - float(scalar(jax.tree.unflatten(treedef, down)))) / (
            2 * h
        )
        assert abs(float(g) - fd) <= 1e-7 * max(1.0, abs(fd)), (name, k, float(g), fd)
    # at least one parameter matters, so the check above has something to compare
    assert any(abs(float(g)) > 1e-3 for g in grad_leaves)


@pytest.mark.parametrize("name, field, cls, values, state", DERIV_CASES, ids=[c[0] for c in DERIV_CASES])
def test_jit_and_vmap_match_python_loop(name, field, cls, values, state):
    rng = np.random.default_rng(0)
    B = 5
    scale = rng.uniform(0.5, 1.5, (B, len(values)))
    batch = cls(*(jnp.asarray(v * s, jnp.float32) for v, s in zip(values, scale.T, strict=True)))
    ys = jnp.asarray(rng.normal(size=(B, len(state))), jnp.float32)
    ts = jnp.asarray(rng.uniform(0, 5, B), jnp.float32)
    batched = np.asarray(jax.vmap(field)(ts, ys, batch))
    jitted = jax.jit(field)
    loop = []
    for b in range(B):
        one = jax.tree.map(lambda a, b=b: a[b], batch)
        loop.append(np.asarray(jitted(ts[b], ys[b], one)))
        # eager and jitted agree
        np.testing.assert_allclose(np.asarray(field(ts[b], ys[b], one)), loop[-1], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(batched, np.stack(loop), rtol=1e-5, atol=1e-5)
    assert batched.shape == (B, len(state))
    # parameters differ per lane, so a vmap that ignored the batch of parameters would fail
    assert np.ptp(batched, axis=0).max() > 1e-3
