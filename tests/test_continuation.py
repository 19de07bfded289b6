"""continuation: branches of cycles against closed forms and published values.

The Hopf normal form (radius sqrt(mu), period 2 pi / omega, the Hopf point at mu = 0), the
subcritical Hopf normal form with a quintic term (fold of cycles at mu = -1/4, r^2 = 1/2; in two
parameters the fold curve mu = -a^2 / 4 of r' = r (mu + a r^2 - r^4)), van
der Pol's period and amplitude against the small- and large-eps expansions, and the Rossler
system's period-doubling (against the published period-1 orbit at c = 5.7). Batches against
one branch at a time."""

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax import continuation as ct
from cpgjax import limit_cycle as lc
from cpgjax.oscillators import VanDerPolParams, van_der_pol


class NormalForm(eqx.Module):
    mu: jax.Array
    omega: jax.Array
    cubic: jax.Array
    quintic: jax.Array


def normal_form(t, y, p):
    """r' = r (mu + cubic r^2 - quintic r^4), theta' = omega. Supercritical (cubic = -1,
    quintic = 0): cycles of radius sqrt(mu) for mu > 0. Subcritical (cubic = quintic = 1): cycles
    on mu = r^4 - r^2, a fold at mu = -1/4, r^2 = 1/2. One field for both, so that the tests share
    its compiled continuation."""
    r2 = y[0] ** 2 + y[1] ** 2
    g = p.mu + p.cubic * r2 - p.quintic * r2**2
    return jnp.stack([g * y[0] - p.omega * y[1], g * y[1] + p.omega * y[0]])


def MU(system):  # the parameter, selected by a function (one object: one compiled continuation)
    return system.params.mu


def _field(mu, omega, sub=False):
    shape = np.shape(mu)
    cubic, quintic = (1.0, 1.0) if sub else (-1.0, 0.0)
    return lc.Field(
        normal_form,
        NormalForm(*(jnp.asarray(np.broadcast_to(v, shape), jnp.float64) for v in (mu, omega, cubic, quintic))),
    )


def _start(system, y0, period):
    return lc.find_limit_cycle(system, jnp.asarray(y0), period=period, dtype="float64", steps_per_period=256)


def _valid(branch, lane=None):
    sl = (lane,) if lane is not None else ()
    n = int(branch.count[sl])
    return n, jax.tree.map(lambda x: np.asarray(x[sl][:n]) if eqx.is_array(x) and x.ndim > len(sl) else x, branch)


@pytest.fixture(scope="module")
def hopf_branches():
    """A batch of two supercritical normal forms (omega 2 and 3) continued from mu = 1 down to
    the Hopf point, and the omega = 3 lane alone."""
    with jax.enable_x64(True):
        batch = _field([1.0, 1.0], [2.0, 3.0])
        cycles = lc.find_limit_cycle(
            batch,
            jnp.array([[1.0, 0.0], [1.0, 0.0]]),
            period=jnp.array([3.0, 2.0]),
            dtype="float64",
            steps_per_period=256,
        )
        kw = dict(bounds=(0.0, 2.0), direction=-1, max_points=60)
        branch = ct.continue_cycle(batch, cycles, "params.mu", **kw)
        single = _field(1.0, 3.0)
        cycle = _start(single, [1.0, 0.0], 2.0)
        alone = ct.continue_cycle(single, cycle, MU, **kw)
        return branch, alone, single, cycle


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_hopf_normal_form_radius_period_and_multipliers(hopf_branches, x64):
    branch, *_ = hopf_branches
    for lane, omega in enumerate((2.0, 3.0)):
        n, b = _valid(branch, lane)
        assert n > 10
        # the branch runs down to the Hopf point and stops there, not through it
        assert ct.BranchStatus(int(b.status[-1])) == ct.BranchStatus.EQUILIBRIUM
        assert np.all(b.status[:-1] == ct.BranchStatus.OK)
        assert b.param.min() < 0.05 and b.param.max() <= 1.0 + 1e-12
        np.testing.assert_allclose(b.amplitude[:, 0], np.sqrt(b.param), rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(b.amplitude[:, 1], np.sqrt(b.param), rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(b.period, 2 * math.pi / omega, rtol=1e-8)
        # radial linearisation r' = -2 mu (r - sqrt(mu)): multiplier exp(-2 mu T)
        np.testing.assert_allclose(b.multipliers[:, 0].real, np.exp(-2 * b.param * 2 * math.pi / omega), rtol=1e-5)
        assert np.all(b.stable)
    # unused slots are NaN and UNUSED
    n = int(branch.count[0])
    assert np.all(np.isnan(np.asarray(branch.param[0, n:])))
    assert np.all(np.asarray(branch.status[0, n:]) == ct.BranchStatus.UNUSED)


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_batched_branch_matches_one_branch(hopf_branches, x64):
    branch, alone, *_ = hopf_branches
    n = int(alone.count)
    assert int(branch.count[1]) == n
    np.testing.assert_allclose(np.asarray(branch.param[1, :n]), np.asarray(alone.param[:n]), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(branch.amplitude[1, :n]), np.asarray(alone.amplitude[:n]), rtol=1e-9)


@pytest.mark.slow
def test_hopf_point_of_the_equilibrium_starts_the_branch(x64):
    system = _field(-0.5, 2.0)
    points = ct.find_hopf(system, jnp.array([0.0, 0.0]), "params.mu", (-1.0, 1.0), num=21)
    assert len(points) == 1
    hopf = points[0]
    assert abs(float(hopf.param)) < 1e-10
    np.testing.assert_allclose(float(hopf.omega), 2.0, rtol=1e-10)
    branch = ct.continue_cycle(
        system, hopf, "params.mu", bounds=(-1.0, 0.6), max_points=40, step=0.05, steps_per_period=256
    )
    n, b = _valid(branch)
    assert ct.BranchStatus(int(b.status[-1])) == ct.BranchStatus.BOUND
    assert b.param[-1] > 0.4
    np.testing.assert_allclose(b.amplitude[1:, 0] ** 2, b.param[1:], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(b.period[1:], math.pi, rtol=1e-8)


def test_subcritical_fold_of_cycles_and_its_curve_in_closed_form(x64):
    system = _field(0.5, 1.0, sub=True)
    r0 = math.sqrt((1 + math.sqrt(3.0)) / 2)  # the outer cycle at mu = 0.5
    cycle = _start(system, [r0, 0.0], 2 * math.pi)
    branch = ct.continue_cycle(system, cycle, MU, bounds=(-1.0, 1.0), direction=-1, max_points=60)
    n, b = _valid(branch)
    r2 = b.amplitude[:, 0] ** 2
    # both branches of cycles: mu = r^4 - r^2
    np.testing.assert_allclose(b.param, r2**2 - r2, atol=2e-6)  # RK4, 256 steps a period
    assert r2.min() < 0.1 and r2.max() > 1.2  # it went round the fold onto the inner branch
    # stable outside (r^2 > 1/2), unstable inside; multiplier exp(T (2 r^2 - 4 r^4))
    away = np.abs(r2 - 0.5) > 0.05
    np.testing.assert_array_equal(b.stable[away], r2[away] > 0.5)
    np.testing.assert_allclose(
        b.multipliers[:, 0].real, np.exp(2 * math.pi * (2 * r2 - 4 * r2**2)), rtol=1e-5, atol=1e-9
    )
    found = ct.locate(system, branch)
    folds = [f for f in found if f.kind == "fold"]
    assert len(folds) == 1 and len(found) == 1
    np.testing.assert_allclose(folds[0].param, -0.25, atol=1e-8)
    np.testing.assert_allclose(folds[0].amplitude[0] ** 2, 0.5, atol=1e-4)
    np.testing.assert_allclose(folds[0].multipliers.real, [1.0], atol=1e-6)
    # two parameters: r' = r (mu + a r^2 - r^4) folds on mu = -a^2 / 4, at r^2 = a / 2
    for direction, end in ((1, ct.BranchStatus.BUDGET), (-1, ct.BranchStatus.BOUND)):
        curve = ct.continue_fold(
            system, branch, folds[0], "params.cubic", bounds=(0.5, 2.0), direction=direction, max_points=20
        )
        a = curve.second
        assert curve.end == end and curve.count >= 8
        assert (a.max() > 1.3) if direction == 1 else (a.min() < 0.6)
        np.testing.assert_allclose(curve.first, -(a**2) / 4, atol=1e-7)
        np.testing.assert_allclose(np.sum(curve.state**2, axis=-1), a / 2, atol=1e-7)
        np.testing.assert_allclose(curve.period, 2 * math.pi, rtol=1e-8)
        np.testing.assert_allclose(np.abs(curve.multipliers[:, 0]), 1.0, atol=1e-9)
    with pytest.raises(ValueError, match="params.quartic"):
        ct.continue_fold(system, branch, folds[0], "params.quartic")
    with pytest.raises(ValueError, match="needs a fold"):
        ct.continue_fold(system, branch, dataclasses.replace(folds[0], kind="torus"), "params.cubic")


def test_parameter_paths():
    paths = ct.select_parameter("negative.c_product[0,1],c_product[2,1]")
    assert [(p.attrs, p.index) for p in paths] == [(("negative", "c_product"), (0, 1)), (("c_product",), (2, 1))]
    assert ct.select_parameter(MU) == (MU,)


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_bad_arguments_are_named(hopf_branches, x64):
    _, alone, system, cycle = hopf_branches
    with pytest.raises(ValueError, match="params.nu"):
        ct.continue_cycle(system, cycle, "params.nu")
    with pytest.raises(ValueError, match="not of the form"):
        ct.continue_cycle(system, cycle, "params.mu[")
    with pytest.raises(ValueError, match="outside bounds"):
        ct.continue_cycle(system, cycle, "params.mu", bounds=(2.0, 3.0))
    with pytest.raises(ValueError, match="direction"):
        ct.continue_cycle(system, cycle, "params.mu", direction=0)
    with pytest.raises(ValueError, match="step"):
        ct.continue_cycle(system, cycle, "params.mu", step=-1.0)
    with pytest.raises(ValueError, match="unknown kinds"):
        ct.locate(system, alone, kinds=("hopf",))
    with pytest.raises(ValueError, match="batch"):
        ct.locate(_field([1.0, 1.0], [2.0, 3.0]), alone)


def _vdp(eps):
    return lc.Field(van_der_pol, VanDerPolParams(eps=jnp.asarray(eps, jnp.float64), p=1.0, Omega=1.0, x0=0.0))


@pytest.mark.slow
def test_van_der_pol_small_eps_expansion(x64):
    # Andersen & Geer (1982), SIAM J. Appl. Math. 42, 678: T = 2 pi (1 + eps^2/16 - 5 eps^4/3072 + O(eps^6)),
    # amplitude 2 + eps^2 / 96 + O(eps^4)
    system = _vdp(0.05)
    cycle = lc.find_limit_cycle(
        system, jnp.array([2.0, 0.0]), period=2 * math.pi, dtype="float64", settle_periods=200, steps_per_period=256
    )
    branch = ct.continue_cycle(system, cycle, "params.eps", bounds=(0.0, 0.5), max_points=60, step=0.2)
    n, b = _valid(branch)
    assert ct.BranchStatus(int(b.status[-1])) == ct.BranchStatus.BOUND and b.param[-1] > 0.45
    e = b.param
    period = 2 * math.pi * (1 + e**2 / 16 - 5 * e**4 / 3072)
    assert np.all(np.abs(b.period / period - 1) < 0.002 * e**6 + 1e-8)
    assert np.all(np.abs(b.amplitude[:, 0] - (2 + e**2 / 96)) < 0.01 * e**4 + 1e-6)  # + the sampling
    assert np.all(np.abs(b.amplitude[:, 0] - 2) > 0.5 * e**2 / 96)  # the eps^2 term is resolved
    # averaging: multiplier exp(-2 pi eps) to first order
    assert np.all(np.abs(np.log(b.multipliers[:, 0].real) / (-2 * math.pi * e) - 1) < 0.1 * e + 1e-4)


ALPHA = 2.338107410  # the first zero of Ai(-x)


@pytest.mark.slow
def test_van_der_pol_large_eps_expansion(x64):
    # Dorodnitsyn (1947), see Grasman, Asymptotic Methods for Relaxation Oscillations (1987), ch. 3:
    # T = (3 - 2 ln 2) eps + 3 alpha eps^(-1/3) - (2/3) ln(eps) / eps + O(1/eps)
    system = _vdp(2.0)
    cycle = lc.find_limit_cycle(
        system, jnp.array([2.0, 0.0]), period=8.0, dtype="float64", steps_per_period=2048, settle_periods=20
    )
    branch = ct.continue_cycle(system, cycle, "params.eps", bounds=(1.0, 20.0), max_points=80, step=0.2)
    n, b = _valid(branch)
    assert b.param[-1] > 19.0
    e = b.param
    leading = (3 - 2 * math.log(2)) * e
    asymptotic = leading + 3 * ALPHA * e ** (-1 / 3) - 2 / 3 * np.log(e) / e
    error = np.abs(b.period - asymptotic) / b.period
    big = e > 10
    assert np.all(error[big] < 0.01)
    assert np.all(np.abs(b.period - leading)[big] / b.period[big] > 0.05)  # the correction terms matter
    assert error[-1] < error[np.argmin(np.abs(e - 5))]  # the expansion improves with eps
    # the amplitude tends to 2 from above; against scipy's stiff solver at the largest eps
    assert np.all(b.amplitude[big, 0] > 2) and np.all(np.diff(b.amplitude[big, 0]) < 0)
    from scipy.integrate import solve_ivp

    eps = float(e[-1])
    sol = solve_ivp(
        lambda t, y: [y[1], eps * (1 - y[0] ** 2) * y[1] - y[0]],
        (0.0, 10 * b.period[-1]),
        [2.0, 0.0],
        method="Radau",
        rtol=1e-10,
        atol=1e-10,
        dense_output=True,
    )
    x = sol.sol(np.linspace(8 * b.period[-1], 10 * b.period[-1], 200001))[0]
    np.testing.assert_allclose(b.amplitude[-1, 0], 0.5 * (x.max() - x.min()), rtol=1e-4)


class RosslerParams(eqx.Module):
    a: jax.Array
    b: jax.Array
    c: jax.Array


def rossler(t, y, p):
    return jnp.stack([-y[1] - y[2], y[0] + p.a * y[1], p.b + y[2] * (y[0] - p.c)])


def _rossler_returns(c, t_end=3000.0):
    """y at the downward crossings of x = 0 on scipy's attractor of the Rossler system."""
    from scipy.integrate import solve_ivp

    def f(t, y):
        return [-y[1] - y[2], y[0] + 0.2 * y[1], 0.2 + y[2] * (y[0] - c)]

    def section(t, y):
        return y[0]

    section.direction = -1
    sol = solve_ivp(f, (0.0, t_end), [0.0, 4.0, 0.1], rtol=1e-8, atol=1e-8, events=section)
    return sol.y_events[0][:, 1]


@pytest.mark.slow
def test_rossler_period_doubling(x64):
    # Strogatz, Nonlinear Dynamics and Chaos (1994), sec. 12.3: with a = b = 0.2 the attracting cycle
    # has period 1 at c = 2.5 and period 2 at c = 3.5. ChaosBook's Rossler page
    # (cns.physics.gatech.edu/ChaosBook/extras/simon/Roessler.html) gives the period-1 orbit at c = 5.7,
    # on the section x = 0, y > 0: T = 5.88108845586, y = 6.09176831742, z = 1.29973195919,
    # multipliers 1, -2.403953527, ~0.
    system = lc.Field(rossler, RosslerParams(*(jnp.asarray(v, jnp.float64) for v in (0.2, 0.2, 2.5))))
    cycle = lc.find_limit_cycle(
        system, jnp.array([0.0, 4.0, 0.1]), period=6.0, dtype="float64", steps_per_period=1024, settle_periods=60
    )
    branch = ct.continue_cycle(system, cycle, "params.c", bounds=(2.0, 5.7), max_points=100, step=0.1)
    n, b = _valid(branch)
    found = ct.locate(system, branch)
    doublings = [f for f in found if f.kind == "period_doubling"]
    assert len(doublings) == 1
    c_pd = doublings[0].param
    assert 2.5 < c_pd < 3.5  # Strogatz's period 1 at 2.5 and period 2 at 3.5
    # independently: scipy's attractor just below the doubling returns to one point of the section,
    # just above it alternates between two
    below, above = (_rossler_returns(c_pd + dc) for dc in (-0.03, 0.03))
    assert np.ptp(below[-20:]) < 1e-3
    assert np.abs(above[-1] - above[-2]) > 20 * np.ptp(below[-20:]) and np.abs(above[-1] - above[-3]) < 1e-3
    np.testing.assert_allclose(np.min(doublings[0].multipliers.real), -1.0, atol=1e-6)
    assert np.all(b.stable[b.param < c_pd - 0.01]) and not np.any(b.stable[b.param > c_pd + 0.01])
    # the branch lands on c = 5.7: the published orbit
    assert ct.BranchStatus(int(b.status[-1])) == ct.BranchStatus.BOUND
    np.testing.assert_allclose(b.param[-1], 5.7, rtol=1e-12)
    np.testing.assert_allclose(b.period[-1], 5.88108845586, rtol=1e-8)
    np.testing.assert_allclose(b.state[-1], [0.0, 6.09176831742, 1.29973195919], atol=1e-7)
    np.testing.assert_allclose(np.sort(b.multipliers[-1].real), [-2.403953527, 0.0], atol=1e-7)


def test_fold_bordering_of_a_non_finite_jacobian_is_nan_without_an_svd_of_it(monkeypatch):
    # cuSolver's batched solvers fail every lane on one non-finite matrix (see
    # test_limit_cycle's diverged-lane test): such a Jacobian never reaches the SVD
    svd = jnp.linalg.svd

    def finite_only(a, *args, **kwargs):
        assert np.all(np.isfinite(np.asarray(a))), "a non-finite matrix reached the SVD"
        return svd(a, *args, **kwargs)

    monkeypatch.setattr(jnp.linalg, "svd", finite_only)
    J = jnp.asarray(np.random.default_rng(0).normal(size=(3, 4)))
    u, v = ct._border(J.at[1, 2].set(jnp.nan), 3)
    assert np.all(np.isnan(np.asarray(u))) and np.all(np.isnan(np.asarray(v)))
    u, v = ct._border(J, 3)  # the smallest singular value's vectors: J u ~ s v, both unit
    s = np.linalg.svd(np.asarray(J)[:, :3], compute_uv=False)[-1]
    np.testing.assert_allclose(np.abs(np.asarray(J)[:, :3] @ np.asarray(v)), np.abs(s * np.asarray(u)), atol=1e-5)
