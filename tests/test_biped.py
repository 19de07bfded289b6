"""The MJX biped: model, CPG + PD rollouts in batch, pushes, done flags, scenarios and the search (CPU)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from cpgjax import integrate_fixed
from cpgjax.biped import feedback, model, optimise, robustness
from cpgjax.biped import walker as W
from cpgjax.phase import SensorDroppedWarning, estimate
from cpgjax.sharding import batch_mesh
from cpgjax.simulate import network_step

pytestmark = [pytest.mark.xdist_group("biped"), pytest.mark.slow]  # one worker compiles the shared rollout

STEPS = 240  # 1.2 s at the 5 ms step
PUSH_AFTER_S = 0.2


@pytest.fixture(scope="session")
def mx():
    return model.put_model()


LANES = 9
RESET_HIP, RESET_WHOLE, REFLEX, ENTRAIN = 5, 6, 7, 8  # the feedback lanes


@pytest.fixture(scope="session")
def estimator():
    return feedback.estimator()


@pytest.fixture(scope="session")  # session: xdist may run other files between these tests
def lanes(mx, estimator):
    """Nine lanes of one batch (the shipped phase estimator reading every lane's sensors): nominal;
    pushed forward; a non-finite initial state; another body; no trunk control and no initial
    speed (it falls); then the feedback pathways, each alone: the hip's phase reset at full
    strength; the whole network's at half strength; the reflexes; the entrainment."""
    base = W.default_walker()
    batch = base.broadcast(LANES)
    force = np.zeros(LANES)
    force[1] = 300.0
    push = W.Push(
        phase=jnp.full(LANES, 1.0),
        force=jnp.asarray(force),
        direction=jnp.zeros(LANES),
        duration=jnp.full(LANES, 0.1),
        after=jnp.full(LANES, PUSH_AFTER_S),
    )
    qvel = np.zeros((LANES, 9))
    qvel[2, 4] = np.nan
    mass = np.ones((LANES, 4))
    mass[3] = [1.1, 0.9, 1.05, 1.0]
    length, friction = np.ones(LANES), np.ones(LANES)
    length[3], friction[3] = 1.04, 0.7
    body = model.BodyVariation(mass=jnp.asarray(mass), length=jnp.asarray(length), friction=jnp.asarray(friction))
    weak = jnp.ones(LANES).at[4].set(0.0)
    reset, whole, reflex, entrain = (jnp.zeros(LANES) for _ in range(4))
    reset = reset.at[RESET_HIP].set(1.0).at[RESET_WHOLE].set(0.5)
    whole = whole.at[RESET_WHOLE].set(1.0)
    reflex = reflex.at[REFLEX].set(1.0)
    entrain = entrain.at[ENTRAIN].set(2.0)
    batch = eqx.tree_at(
        lambda w: (
            w.push,
            w.qvel_error,
            w.body,
            w.gains.trunk_kp,
            w.gains.trunk_kd,
            w.speed,
            w.gains.reset,
            w.gains.reset_whole,
            w.gains.reflex,
            w.gains.entrain,
        ),
        batch,
        (
            push,
            jnp.asarray(qvel, jnp.float32),
            body,
            batch.gains.trunk_kp * weak,
            batch.gains.trunk_kd * weak,
            batch.speed * weak,
            reset,
            whole,
            reflex,
            entrain,
        ),
    )
    state, trace = jax.jit(lambda w: W.rollout(mx, w, STEPS, save_every=1, estimator=estimator))(batch)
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


def test_default_settings_restore_each_part_alone():
    shipped = model.load_model()
    capsules = shipped.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE
    full = model.default_settings()
    assert (full.opt.iterations, full.opt.ls_iterations, full.opt.cone) == (100, 50, mujoco.mjtCone.mjCONE_ELLIPTIC)
    assert np.all(full.geom_contype[capsules] == 1)
    solver = model.default_settings(parts=("solver",))
    assert (solver.opt.iterations, solver.opt.ls_iterations) == (100, 50)
    assert solver.opt.cone == shipped.opt.cone and np.all(solver.geom_contype == shipped.geom_contype)
    cones = model.default_settings(parts=("cones",))
    assert cones.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and cones.opt.iterations == shipped.opt.iterations
    contacts = model.default_settings(parts=("contacts",))
    assert np.all(contacts.geom_contype[capsules] == 1) and contacts.opt.cone == shipped.opt.cone
    assert shipped.opt.iterations == model.load_model().opt.iterations and not np.any(shipped.geom_contype[capsules])
    with pytest.raises(ValueError, match="'friction'"):
        model.default_settings(parts=("friction",))


def test_the_c_replay_steps_a_varied_body_as_mjx_does(mx):
    """C MuJoCo through ``c_physics`` and MJX, from one state of a heavier, longer-legged body 3 m
    down the floor: the fields the controller reads agree (a wrong subtree mass in C once put the
    centre of mass 0.45 m off here)."""
    v = model.vary(mx, model.BodyVariation(mass=(1.15, 0.85, 1.1, 0.9), length=1.05, friction=0.8))
    d = model.make_data(v)
    d = d.replace(qpos=d.qpos.at[model.ROOT_X].set(3.0).at[model.ROOT_Z].add(0.05), qvel=d.qvel.at[0].set(1.0))
    c_step = jax.jit(model.c_physics(model.load_model()))
    mjx_step = jax.jit(model.step)
    a, b = d, d
    for _ in range(20):
        a, b = mjx_step(v, a), c_step(v, b)
    for field in ("qpos", "qvel", "subtree_com", "cvel", "xpos"):
        np.testing.assert_allclose(getattr(b, field), getattr(a, field), atol=2e-3, err_msg=field)
    com = (v.body_mass[1:, None] * a.xipos[1:]).sum(0) / v.body_mass[1:].sum()
    np.testing.assert_allclose(b.subtree_com[model.TRUNK_BODY], com, atol=2e-3)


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
    """Nine lanes over 8 devices: padded with copies of the entrained lane 8, which never show."""
    base, batch, state, trace = lanes
    mesh = batch_mesh()
    split, split_trace = jax.jit(
        lambda w: W.rollout(mx, w, STEPS, save_every=1, mesh=mesh, estimator=feedback.estimator())
    )(batch)
    assert split.done.shape == (LANES,) and split_trace.qpos.shape == trace.qpos.shape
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
    for saved in (trace.torque, trace.load, trace.cpg, trace.com_velocity):  # what the trace reads stops too
        assert np.array_equal(saved[4][frozen], np.broadcast_to(saved[4][frozen][0], saved[4][frozen].shape))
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


def test_with_parameters_sets_lanes_and_checks_names():
    base = W.default_walker()
    values = {"period_s": np.asarray([1.2, 1.6]), "hip_kp": np.asarray([100.0, 200.0])}
    batch = optimise.with_parameters(base, values)
    np.testing.assert_allclose(batch.omega, 2 * np.pi / values["period_s"], rtol=1e-6)
    np.testing.assert_allclose(batch.gains.hip_kp, values["hip_kp"])
    # the heel-strike states of a re-timed cycle: the same angles, the rates scaled
    factor = float(base.omega) / float(batch.omega[1])
    np.testing.assert_allclose(batch.strike_states[1, :, 0], base.strike_states[:, 0], rtol=1e-6)
    np.testing.assert_allclose(batch.strike_states[1, :, 1] * factor, base.strike_states[:, 1], rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="unknown parameters"):
        optimise.with_parameters(base, {"hip_gain": np.ones(2)})


# --- the feedback pathways -------------------------------------------------------------------


def test_nominal_strike_phases_are_a_symmetric_gait_lagging_the_hip():
    a, b = W.nominal_strike_phases()
    # the legs strike half a cycle apart, each after its hip extreme (0 for leg b, pi for leg a)
    assert abs(math.remainder(a - b - math.pi, 2 * math.pi)) < 0.3
    assert 0.2 < b < math.pi / 2 and math.pi + 0.2 < a < 1.5 * math.pi


def test_strike_states_lie_on_the_cycle_at_its_heel_strikes(mx):
    base = W.default_walker()
    states = np.asarray(base.strike_states)
    for state, phase in zip(states, W.nominal_strike_phases(), strict=True):
        assert abs(math.remainder(float(W.gait_phase(state, base.omega)) - phase, 2 * math.pi)) < 1e-3
    # a period on from leg a's state comes back to it (it is on the limit cycle)
    dt = float(mx.opt.timestep) / 4
    period = 2 * math.pi / float(base.omega)
    _, ys, _ = integrate_fixed(base.cpg, jnp.asarray(states[0]), t0=0.0, dt=dt, n_steps=round(period / dt))
    np.testing.assert_allclose(ys[-1], states[0], atol=2e-2)


def _strikes(trace, lane):
    strike = np.asarray(trace.strike[lane])
    done = np.asarray(trace.done[lane])
    return [(k, int(strike[k, 1])) for k in np.flatnonzero(strike.any(axis=1) & ~done) if k > 0]


def _free_step(base, trace, lane, k, dt):
    """The CPG state a step on from the saved one before step ``k``, without any reset."""
    before = jnp.asarray(trace.cpg[lane, k - 1])
    return np.asarray(network_step(base.cpg, float(trace.t[lane, k - 1]), before, dt))


def _in_window(base, free, leg_b):
    goal = base.strike_states[leg_b]
    gap = float(W.gait_phase(jnp.asarray(free), base.omega) - W.gait_phase(goal, base.omega))
    return abs(math.remainder(gap, 2 * math.pi)) < W.RESET_WINDOW_RAD


def test_phase_reset_puts_the_hip_at_its_heel_strike_state(lanes, mx):
    base, batch, _, trace = lanes
    dt = float(mx.opt.timestep)
    strikes = _strikes(trace, RESET_HIP)
    seen = set()
    for k, leg_b in strikes:
        free = _free_step(base, trace, RESET_HIP, k, dt)
        now = np.asarray(trace.cpg[RESET_HIP, k])
        inside = _in_window(base, free, leg_b)
        seen.add(inside)
        if inside:  # the hip (angle and rate) at the cycle's state of that heel strike, the knees free
            np.testing.assert_allclose(now[:, W.HIP], base.strike_states[leg_b][:, W.HIP], atol=1e-6)
            np.testing.assert_allclose(np.delete(now, W.HIP, axis=1), np.delete(free, W.HIP, axis=1), atol=1e-5)
        else:  # a touchdown far from the strike's phase (a scuff) resets nothing
            np.testing.assert_allclose(now, free, atol=1e-5)
    assert seen == {True, False}, f"the reset lane's touchdowns were all {'inside' if True in seen else 'outside'}"


def test_whole_network_reset_moves_halfway_to_the_cycles_strike_state(lanes, mx):
    base, batch, _, trace = lanes
    strikes = _strikes(trace, RESET_WHOLE)
    dt = float(mx.opt.timestep)
    moved = 0
    for k, leg_b in strikes:
        free = _free_step(base, trace, RESET_WHOLE, k, dt)
        if _in_window(base, free, leg_b):
            goal = np.asarray(base.strike_states[leg_b])
            np.testing.assert_allclose(trace.cpg[RESET_WHOLE, k], free + 0.5 * (goal - free), atol=1e-5)
            moved += 1
    assert moved, "no heel strike of the whole-network reset lane was inside the reset window"


def test_reflexes_add_the_stance_torques_and_gate_the_placement():
    m = model.load_model()
    mx = model.put_model(m)
    base = W.default_walker()
    d = mujoco.MjData(m)
    goal = W.targets(base, base.cpg_state)
    legs = np.stack([np.asarray(goal.thigh) + 0.3, np.asarray(goal.knee), np.asarray(goal.ankle)], axis=1)
    d.qpos[:] = [0.0, 0.8, 0.3, *legs.reshape(6)]  # leaning 0.3 rad forward
    d.qvel[:] = [1.5, 0.0, 0.2, 0, 0, 0, 0, 0, 0]
    mujoco.mj_forward(m, d)
    mujoco.mj_subtreeVel(m, d)
    data = mjx.put_data(m, d)
    # the centre of mass's velocity, against C MuJoCo's mj_subtreeVel
    v = float(W.com_velocity(mx, data))
    assert v == pytest.approx(float(d.subtree_linvel[1, 0]), rel=1e-4)
    on = eqx.tree_at(lambda w: w.gains.reflex, base, jnp.asarray(1.0))
    g = on.gains
    diff = np.asarray(W._torques(on, goal, data, v) - W._torques(base, goal, data, v)).reshape(2, 3)
    stance_b = bool(goal.stance_b)
    stance, swing = (1, 0) if stance_b else (0, 1)
    pitch_error, v_error = float(g.lean) - 0.3, float(g.reflex_speed) - v
    window = max(math.sin(float(goal.phase) - (0 if stance_b else math.pi)), 0.0)
    expected_ankle = window * (float(g.reflex_ankle_pitch) * pitch_error + float(g.reflex_ankle_velocity) * v_error)
    assert diff[stance, 2] == pytest.approx(expected_ankle, abs=1e-3)
    assert diff[swing, 2] == 0.0 and np.all(diff[:, 1] == 0.0)  # no reflex on the swing ankle nor the knees
    # the hips: without balance feedback (so that the placement gate changes nothing) the stance
    # hip gains the pitch and velocity reflex, the swing hip nothing
    still = eqx.tree_at(lambda w: (w.gains.balance_d, w.gains.balance_v), base, (jnp.asarray(0.0), jnp.asarray(0.0)))
    still_on = eqx.tree_at(lambda w: w.gains.reflex, still, jnp.asarray(1.0))
    hips = np.asarray(W._torques(still_on, goal, data, v) - W._torques(still, goal, data, v)).reshape(2, 3)[:, 0]
    expected_hip = float(g.reflex_hip_pitch) * pitch_error + float(g.reflex_hip_velocity) * v_error
    assert hips[stance] == pytest.approx(expected_hip, rel=1e-4) and hips[swing] == pytest.approx(0.0, abs=1e-4)
    # the placement gate: nothing at lift-off (a leg's phase pi), half way up the ramp at half the
    # ramp's progress, all from the ramp's end to the heel strike, nothing in stance
    half = math.pi * (1 + W.PLACEMENT_RAMP / 2)  # leg b's phase then
    np.testing.assert_allclose(W.placement_gate(jnp.asarray(0.0)), [0.0, 0.0], atol=1e-6)  # leg a at pi: lift-off
    np.testing.assert_allclose(W.placement_gate(jnp.asarray(half)), [0.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(W.placement_gate(jnp.asarray(math.pi - 1e-4)), [1.0, 0.0], atol=1e-6)  # a lands
    np.testing.assert_allclose(W.placement_gate(jnp.asarray(1.5 * math.pi)), [0.0, 1.0], atol=1e-6)


def test_reflex_lane_walks_otherwise(lanes):
    _, _, state, trace = lanes
    assert not bool(state.fell[REFLEX])
    assert not np.allclose(trace.torque[REFLEX], trace.torque[0], atol=1e-3)


def test_shipped_estimator_reads_the_phase_of_its_training_walk(estimator):
    """In-sample: the walk it was trained on (the shipped recording)."""
    walk = feedback.recording()
    assert not bool(walk["fell"]) and set(estimator.names) <= set(W.SENSORS)
    use = walk["t"] >= W.SETTLE_S
    out = estimate(estimator, walk["t"][use], feedback.samples(estimator, walk)[use])
    error = np.angle(np.exp(1j * (np.asarray(out.phase) - walk["cpg_phase"][use])))
    settled = np.arange(error.size) > 400  # after 2 s of the estimator's own warm-up
    assert np.sqrt(np.mean(error[settled] ** 2)) < 0.3


def test_training_on_the_shipped_recording_gives_the_shipped_estimator(estimator):
    """A change to the phase training must come with a retrained estimator
    (``python -m cpgjax.biped.feedback``), so that what ships is what the training makes."""
    with pytest.warns(SensorDroppedWarning, match="load_b_n"):
        retrained = feedback.train(feedback.recording())
    assert retrained.names == estimator.names
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_leaves_with_path(estimator)]
    for path, a, b in zip(paths, jax.tree.leaves(retrained), jax.tree.leaves(estimator), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-4, err_msg=path)


def _entrained_frequency(estimator, walk, stretch: float, gain: float) -> float:
    """The CPG's mean frequency (rad/s) over the last 6 s, forced through entrainment_clock by
    the estimator reading the training walk replayed ``stretch`` times slower."""
    base = eqx.tree_at(lambda w: w.gains.entrain, W.default_walker(), jnp.asarray(gain))
    use = walk["t"] >= W.SETTLE_S
    samples = np.tile(feedback.samples(estimator, walk)[use], (3, 1))  # 36 s of the steady gait
    t = stretch * 0.005 * np.arange(len(samples))
    out = estimate(estimator, t, samples)
    dt = float(t[1] - t[0])

    def advance(y, x):
        phase_e, ready = x
        clock = W.entrainment_clock(base, W.gait_phase(y, base.omega), phase_e, ready)
        y = network_step(base.cpg, 0.0, y, dt * clock)
        return y, W.gait_phase(y, base.omega)

    _, phase = jax.lax.scan(advance, base.strike_states[0], (out.phase, jnp.any(out.ready, axis=-1)))
    unwrapped = np.unwrap(np.asarray(phase))
    last = t > t[-1] - 6.0
    return float(np.polyfit(t[last], unwrapped[last], 1)[0])


def test_entrainment_makes_the_cpg_follow_a_slowed_stride(estimator):
    walk = feedback.recording()
    omega = float(W.default_walker().omega)
    assert _entrained_frequency(estimator, walk, 1.1, 0.0) == pytest.approx(omega, rel=0.01)  # open loop: its own
    assert _entrained_frequency(estimator, walk, 1.1, 2.0) == pytest.approx(omega / 1.1, rel=0.01)


def test_entrained_lane_tracks_its_estimate_and_walks(lanes):
    _, _, state, trace = lanes
    assert not bool(state.fell[ENTRAIN])
    phase = np.asarray(jax.vmap(jax.vmap(lambda y: W.gait_phase(y, W.default_walker().omega)))(trace.cpg))
    # the same CPG as the open-loop lane's until the estimator is ready (its observers' warm-up),
    # then forced by it
    np.testing.assert_allclose(phase[ENTRAIN][:20], phase[0][:20], atol=1e-5)
    assert np.abs(np.angle(np.exp(1j * (phase[ENTRAIN] - phase[0])))).max() > 1e-3
