"""The MJX biped: model, CPG + PD rollouts in batch, pushes, done flags, scenarios and the search (CPU)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cpgjax import integrate_fixed
from cpgjax.biped import model, robustness, search
from cpgjax.biped import walker as W
from cpgjax.sharding import batch_mesh

pytestmark = [pytest.mark.xdist_group("biped"), pytest.mark.slow]  # one worker compiles the shared rollout

STEPS = 240  # 1.2 s at the 5 ms step
PUSH_AFTER_S = 0.2


@pytest.fixture(scope="session")
def mx():
    return model.put_model()


@pytest.fixture(scope="session")  # session: xdist may run other files between these tests
def lanes(mx):
    """Five lanes of one batch: nominal; pushed forward; a non-finite initial state; another body;
    no trunk control and no initial speed (it falls)."""
    base = W.default_walker()
    batch = base.broadcast(5)
    push = W.Push(
        phase=jnp.full(5, 1.0),
        force=jnp.asarray([0.0, 300.0, 0.0, 0.0, 0.0]),
        direction=jnp.zeros(5),
        duration=jnp.full(5, 0.1),
        after=jnp.full(5, PUSH_AFTER_S),
    )
    qvel = np.zeros((5, 9))
    qvel[2, 4] = np.nan
    body = model.BodyVariation(
        mass=jnp.asarray([[1.0] * 4] * 3 + [[1.1, 0.9, 1.05, 1.0], [1.0] * 4]),
        length=jnp.asarray([1, 1, 1, 1.04, 1]),
        friction=jnp.asarray([1.0, 1.0, 1.0, 0.7, 1.0]),
    )
    weak = jnp.asarray([1.0, 1, 1, 1, 0])
    batch = eqx.tree_at(
        lambda w: (w.push, w.qvel_error, w.body, w.gains.trunk_kp, w.gains.trunk_kd, w.speed),
        batch,
        (
            push,
            jnp.asarray(qvel, jnp.float32),
            body,
            batch.gains.trunk_kp * weak,
            batch.gains.trunk_kd * weak,
            batch.speed * weak,
        ),
    )
    state, trace = jax.jit(lambda w: W.rollout(mx, w, STEPS, save_every=1))(batch)
    return base, batch, state, trace


def test_model_matches_winters_table():
    m = model.load_model()
    assert (m.nq, m.nv, m.nu) == (9, 9, 6)
    assert [m.actuator(i).name for i in range(m.nu)] == list(model.JOINTS)
    assert m.body_mass.sum() == pytest.approx(model.BODY_MASS_KG, rel=1e-3)
    for segment, row in model.ANTHROPOMETRY.items():
        body = m.body("trunk" if segment == "trunk" else f"{segment}_a")
        mass = row["mass"] * model.BODY_MASS_KG
        assert body.mass[0] == pytest.approx(mass, rel=0.01)
        assert body.inertia[1] == pytest.approx(mass * (row["gyration"] * row["length"]) ** 2, rel=0.02)
        assert np.linalg.norm(body.ipos) == pytest.approx(
            row["com"] * row["length"] if segment != "foot" else math.hypot(0.055, 0.045), rel=0.03
        )
    colliding = [m.geom(i).name for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]]
    assert sorted(colliding) == ["floor", "heel_a", "heel_b", "toe_a", "toe_b"]
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert d.sensordata.shape == (2,)


def test_vary_scales_masses_and_lengths(mx):
    v = model.vary(mx, model.BodyVariation(mass=(2.0, 1.0, 0.5, 1.0), length=1.1, friction=0.5))
    ids = model.layout()
    assert float(v.body_mass[1]) == pytest.approx(2 * float(mx.body_mass[1]))
    assert np.allclose(v.body_mass[ids["shank"]], 0.5 * mx.body_mass[ids["shank"]])
    assert np.allclose(v.body_pos[ids["foot"]], 1.1 * mx.body_pos[ids["foot"]])
    assert np.allclose(v.body_inertia[ids["thigh"]], 1.21 * mx.body_inertia[ids["thigh"]])
    assert np.allclose(v.geom_friction[ids["sole"], 0], 0.5)
    with pytest.raises(ValueError, match="mass"):
        model.BodyVariation(mass=(1.0, 1.0))


def test_short_rollout_is_finite_and_walks(lanes):
    _, _, state, trace = lanes
    for lane in (0, 3):
        assert np.isfinite(np.asarray(trace.qpos[lane])).all()
        assert not bool(state.done[lane])
        assert float(state.data.qpos[lane, 0] - state.x0[lane]) > 0.5  # moving forward at about 1 m/s
    assert not np.allclose(trace.qpos[0], trace.qpos[3])  # another body walks otherwise
    # the feet hold the body up: a foot is loaded at every saved step
    assert (np.asarray(trace.load[0]).max(axis=-1) > W.CONTACT_N).mean() > 0.95


def test_cpg_inside_the_scan_equals_the_standalone_integrator(lanes, mx):
    base, _, _, trace = lanes
    dt = float(mx.opt.timestep)
    _, ys, healthy = integrate_fixed(base.cpg, base.cpg_state, t0=0.0, dt=dt, n_steps=STEPS, save_every=1)
    assert bool(healthy)
    np.testing.assert_allclose(trace.cpg[0], ys[1:], atol=1e-5)
    # a push moves the body, not the open-loop CPG (until a fall freezes the lane)
    going = ~np.asarray(trace.done[1])
    np.testing.assert_allclose(trace.cpg[1][going], ys[1:][going], atol=1e-5)


def test_a_push_changes_the_trajectory(lanes):
    _, batch, state, trace = lanes
    start = float(state.push_start[1])
    assert PUSH_AFTER_S <= start < 1.0
    assert np.isinf(float(state.push_start[2])) or bool(state.done[2])
    t = np.asarray(trace.t[1])
    before, after = t <= start, t > start + 0.1
    np.testing.assert_allclose(trace.qpos[1][before], trace.qpos[0][before], atol=1e-6)
    # 300 N for 0.1 s on 50 kg: about 0.6 m/s more forward speed, less what the feet push back
    x_gain = np.asarray(trace.qpos[1][after, 0] - trace.qpos[0][after, 0])
    assert x_gain[-1] > 0.05
    result = W.outcome(state, batch)
    assert bool(result.pushed[1]) and not bool(result.pushed[0])


def test_non_finite_lanes_are_flagged_and_do_not_stop_the_batch(lanes, mx):
    base, batch, state, trace = lanes
    assert bool(state.done[2]) and bool(state.fell[2])
    assert bool(trace.done[2, 0])
    result = W.outcome(state, batch)
    assert bool(result.fell[2]) and not bool(result.fell[0])
    # the other lanes are what they would be alone
    alone, _ = jax.jit(lambda w: W.rollout(mx, w, STEPS))(base)
    np.testing.assert_allclose(alone.data.qpos, state.data.qpos[0], atol=1e-4)


@pytest.mark.multidevice
def test_a_sharded_rollout_equals_the_single_device_one(lanes, mx):
    """Five lanes over 8 devices: padded with copies of the falling lane 4, which never show."""
    base, batch, state, trace = lanes
    mesh = batch_mesh()
    split, split_trace = jax.jit(lambda w: W.rollout(mx, w, STEPS, save_every=1, mesh=mesh))(batch)
    assert split.done.shape == (5,) and split_trace.qpos.shape == trace.qpos.shape
    np.testing.assert_array_equal(np.asarray(split.done), np.asarray(state.done))
    np.testing.assert_array_equal(np.asarray(split_trace.done), np.asarray(trace.done))
    np.testing.assert_allclose(np.asarray(split_trace.qpos), np.asarray(trace.qpos), atol=1e-4)
    np.testing.assert_allclose(np.asarray(split_trace.torque), np.asarray(trace.torque), rtol=1e-3, atol=0.5)
    with pytest.raises(ValueError, match="a mesh splits a batch; got one biped"):
        W.rollout(mx, base, STEPS, mesh=mesh)


def test_a_fall_sets_done_and_freezes_the_lane(lanes):
    _, batch, state, trace = lanes
    assert bool(state.fell[4]) and 0 < float(state.t_fall[4]) < STEPS * 0.005
    frozen = np.asarray(trace.done[4])
    assert frozen.any() and np.allclose(trace.qpos[4][frozen], trace.qpos[4][frozen][0])
    assert np.allclose(trace.t[4][frozen], float(state.t_fall[4]))  # its clock stopped at the fall
    assert np.isnan(float(W.outcome(state, batch).recovery_s[4]))


def test_targets_follow_the_papers_kinematics():
    base = W.default_walker()
    goal = W.targets(base, base.cpg_state)
    theta = np.asarray(base.cpg_state[0])
    np.testing.assert_allclose(goal.thigh, [-theta[1] / 2, theta[1] / 2], rtol=1e-6)
    np.testing.assert_allclose(goal.knee, [theta[0], -theta[2]], rtol=1e-6)
    assert float(goal.phase) == pytest.approx(0.0, abs=1e-6)  # theta9 at its maximum: leg b's heel strike
    # the phase advances a quarter cycle a quarter period later
    y = jnp.stack([jnp.zeros(3), jnp.asarray([0.0, -theta[1] * float(base.omega), 0.0])])
    assert float(W.gait_phase(y, base.omega)) == pytest.approx(math.pi / 2, abs=1e-5)


def test_scenarios_are_reproducible_and_row_wise():
    a, b = robustness.sample(16, seed=3), robustness.sample(16, seed=3)
    assert all(np.array_equal(a[k], b[k]) for k in robustness.COLUMNS)
    r = robustness.Randomisation()
    assert r.force[0] <= a["push_force_n"].min() and a["push_force_n"].max() <= r.force[1]
    base = W.default_walker()
    whole = robustness.walkers(base, a)
    rows = robustness.walkers(base, {k: v[5:7] for k, v in a.items()})
    for x, y in zip(jax.tree.leaves(rows), jax.tree.leaves(whole), strict=True):
        np.testing.assert_allclose(x, y[5:7], rtol=1e-6)
    assert float(whole.omega[0]) == pytest.approx(float(base.omega) / a["period_factor"][0], rel=1e-6)
    with pytest.raises(ValueError, match="gains"):
        robustness.Randomisation(gains=1.5)


def test_search_improves_and_checks_names(mx):
    base = W.default_walker()
    values = {"period_s": np.asarray([1.2, 1.6]), "hip_kp": np.asarray([100.0, 200.0])}
    batch = search.with_parameters(base, values)
    np.testing.assert_allclose(batch.omega, 2 * np.pi / values["period_s"], rtol=1e-6)
    np.testing.assert_allclose(batch.gains.hip_kp, values["hip_kp"])
    with pytest.raises(ValueError, match="unknown parameters"):
        search.with_parameters(base, {"hip_gain": np.ones(2)})
    found = search.search(mx, base, population=8, iterations=2, horizon_s=0.6, seed=0)
    assert len(found.history) == 2 and set(found.mean) == set(search.SPACE)
    assert all(lo <= found.best[k] <= hi for k, (lo, hi) in search.SPACE.items())
    assert np.isfinite(found.best_score)
