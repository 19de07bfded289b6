"""CPG-driven walking of the planar biped in MJX: ``reset``, ``step`` and ``rollout`` over a pytree state.

One :class:`Walker` is one biped: its CPG (any network of :mod:`cpgjax.network`, in radians), its
controller :class:`Gains`, its body (:class:`~cpgjax.biped.model.BodyVariation`), a
:class:`Push` and initial-state errors. Every leaf may carry a leading batch axis; :func:`rollout`
vmaps over it, so thousands of bipeds, each with its own body, CPG and disturbance, run in one
``lax.scan`` in which each step integrates the CPG with :func:`cpgjax.network_step` (RK4) and
the body with ``mjx.step``.

The control law, per step (angles in radians, torques in N m):

* **CPG to joint targets** (the paper's kinematics, :mod:`cpgjax.biped.kinematics`): the hip
  oscillator ``theta9`` is the angle between the thighs, so the thighs' targets relative to the
  vertical are ``-theta9 / 2`` (leg a) and ``+theta9 / 2`` (leg b); the knee targets are the knee
  oscillators' flexions ``theta3`` and ``-theta12``. Leg b is in stance while the hip velocity is
  negative (the first half of Table 2), leg a in the other half.
* **Ankles** follow Winter's normative ankle pattern (:class:`cpgjax.gait.PhaseTrajectory`)
  indexed by the CPG's phase ``phi = atan2(-theta9' / omega, theta9)`` (0 at leg b's heel strike,
  ``pi`` at leg a's), each leg's half-cycle of stance mapped onto Winter's 60 % of stance.
* **PD torques** track the targets. The hips track thigh angles in the world frame, like
  SIMBICON (Yin, Loken & van de Panne, 2007); the swing thigh's target also moves with the
  balance feedback ``balance_d (x_com - x_stance_ankle) + balance_v x_com'``.
* **Trunk**: the loaded legs' hips hold the trunk at the lean angle (a PD on the pitch), in
  proportion to the feet's touch-sensor loads, and so take up what the swing hip applies to the
  trunk: the hip torques sum to the trunk's PD torque.

Three sensory feedback pathways, each a :class:`Gains` field that is 0 (off) by default, all
inside the same step (:data:`CONTROLLERS` names their combinations):

* **(a) Phase reset** (``Gains.reset`` in [0, 1]): at each heel strike (a foot landing ahead of
  the other after at least ``AIRBORNE_S`` in the air) the CPG state moves that fraction of the
  way to its heel-strike state, the CPG's limit-cycle state at the phase where that leg's heel
  strikes in the nominal open-loop walk (:attr:`Walker.strike_states`, at
  :func:`nominal_strike_phases`: the feet land about 0.8 rad after the hip's extremes, behind
  the targets): with ``reset_whole = 0`` the hip oscillator only (theta9 and its rate, the
  knees left as they are); with ``reset_whole = 1`` the whole network. A touchdown more than
  ``RESET_WINDOW_RAD`` from the CPG's phase for that leg's strike (a scuff of the swinging foot,
  say) resets nothing.
* **(b) Entrainment by estimated phase** (``Gains.entrain``, rad/s): a :mod:`cpgjax.phase`
  estimator trained on the biped's own open-loop walk (:mod:`cpgjax.biped.feedback`) reads the
  foot loads and leg a's thigh inclination every step; its phase ``phi_e`` forces the CPG, whose
  whole network runs on a clock of rate ``1 + entrain / omega * sin(phi_e - phi)`` (Kuramoto
  coupling on the network's phase ``phi``: ``phi' = omega + entrain sin(phi_e - phi)``, the
  waveform kept).
* **(c) Phase-dependent reflexes** (``Gains.reflex`` = 1): the stance leg's ankle and hip get
  torques from the trunk pitch error ``lean - pitch`` and the centre-of-mass velocity error
  ``reflex_speed - v_com`` (the ankle's weighted by ``sin`` of the stance leg's CPG phase, peak
  at mid-stance); and the SIMBICON swing-foot placement is gated by the swing leg's CPG phase:
  0 in stance, rising as ``(1 - cos(pi s / PLACEMENT_RAMP)) / 2`` over the first
  ``PLACEMENT_RAMP`` of the swing's progress ``s`` in [0, 1), then 1 (a placement that ramped
  over the whole swing, none at lift-off, made the reflex and closed controllers fall).

Falls (trunk below half the standing height, pitch beyond 0.8 rad) and non-finite states set
``done``; a done lane freezes and never stops the batch.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jaxtyping import Array, ArrayLike
from mujoco import mjx

from ..gait.normative import normative_gait
from ..gait.reference import PhaseTrajectory
from ..network import HybridNetwork, SwitchedNetwork, convert_units, time_scale
from ..phase import EstimatorState, PhaseEstimator
from ..presets import paper_cpg, paper_initial_state
from ..sharding import map_batch
from ..simulate import integrate_fixed, network_step
from . import model
from .model import PITCH, ROOT_X, TRUNK_BODY, BodyVariation, layout, vary

__all__ = [
    "CONTROLLERS",
    "Gains",
    "Outcome",
    "Push",
    "Trace",
    "WalkState",
    "Walker",
    "default_walker",
    "entrainment_clock",
    "gait_phase",
    "nominal_strike_phases",
    "retimed",
    "strike_states",
    "with_controller",
    "outcome",
    "reset",
    "rollout",
    "step",
    "targets",
]

STANDING_HEIGHT_M = 0.81  # trunk (hip) height of the standing model
FALL_HEIGHT = 0.5  # a fall: the hip below this fraction of the standing height ...
FALL_PITCH_RAD = 0.8  # ... or the trunk leaning more than this
CONTACT_N = 25.0  # a foot is on the ground above this touch load (5 % of body weight)
AIRBORNE_S = 0.1  # a touchdown ends at least this long in the air
ERROR_TAU_S = 0.5  # time constant of the filtered tracking error (recovery after a push)
RECOVERY_FACTOR, RECOVERY_MARGIN_RAD = 1.2, 0.01  # back on the cycle: within 1.2 x pre-push error + 0.01 rad
PLACEMENT_RAMP = 0.2  # the gated swing-foot placement reaches full strength at this fraction of the swing
RESET_WINDOW_RAD = math.pi / 2  # the phase reset ignores touchdowns further than this from its phase
HIP = 1  # the hip oscillator theta9 in the paper's CPG order (theta3, theta9, theta12)


def _array(default):
    return eqx.field(converter=jnp.asarray, default=default)


class Gains(eqx.Module):
    """Controller gains (N m/rad and N m s/rad), the trunk's lean (rad), the balance feedback
    (rad/m, rad s/m), the ankle pattern's scale, and the feedback pathways (module docstring):
    ``reset`` (strength in [0, 1]) and ``reset_whole`` (0 hip only, 1 whole network);
    ``entrain`` (rad/s); ``reflex`` (0 or 1), its stance hip and ankle gains on the pitch error
    (N m/rad) and on the centre-of-mass velocity error (N m s/m) and its reference speed (m/s).
    The PD and balance defaults are the final mean, rounded, of a robust cross-entropy search (open
    loop) that :mod:`cpgjax.biped.optimise`'s CMA-ES has since replaced; the feedback is off by
    default."""

    hip_kp: Array = _array(414.0)
    hip_kd: Array = _array(47.0)
    knee_kp: Array = _array(338.0)
    knee_kd: Array = _array(14.1)
    ankle_kp: Array = _array(144.0)
    ankle_kd: Array = _array(5.9)
    trunk_kp: Array = _array(854.0)
    trunk_kd: Array = _array(92.0)
    lean: Array = _array(0.137)
    balance_d: Array = _array(0.331)
    balance_v: Array = _array(0.311)
    ankle_scale: Array = _array(0.624)
    reset: Array = _array(0.0)
    reset_whole: Array = _array(0.0)
    entrain: Array = _array(0.0)
    reflex: Array = _array(0.0)
    reflex_hip_pitch: Array = _array(100.0)
    reflex_hip_velocity: Array = _array(0.0)
    reflex_ankle_pitch: Array = _array(50.0)
    reflex_ankle_velocity: Array = _array(20.0)
    reflex_speed: Array = _array(0.9)


#: the controllers: their feedback fields of :class:`Gains` (the others keep their values)
CONTROLLERS = {
    "open": {"reset": 0.0, "reset_whole": 0.0, "entrain": 0.0, "reflex": 0.0},
    "reset": {"reset": 1.0, "reset_whole": 1.0, "entrain": 0.0, "reflex": 0.0},
    "entrain": {"reset": 0.0, "reset_whole": 0.0, "entrain": 2.0, "reflex": 0.0},
    "reflex": {"reset": 0.0, "reset_whole": 0.0, "entrain": 0.0, "reflex": 1.0},
    "closed": {"reset": 1.0, "reset_whole": 1.0, "entrain": 2.0, "reflex": 1.0},
}


def entrains(controller: str) -> bool:
    """Whether ``controller`` (:data:`CONTROLLERS`) forces the CPG with the estimated phase, so that
    its rollouts need the phase estimator (:func:`cpgjax.biped.feedback.estimator`)."""
    return CONTROLLERS[controller]["entrain"] > 0


class Push(eqx.Module):
    """An external force on the trunk's centre of mass: ``force`` N along ``direction`` (rad in the
    sagittal plane, 0 forward, pi/2 up) for ``duration`` s, starting at the first time after
    ``after`` s that the CPG's phase passes ``phase`` (rad, 0 = leg b's heel strike). A zero force
    is no push."""

    phase: Array = _array(0.0)
    force: Array = _array(0.0)
    direction: Array = _array(0.0)
    duration: Array = _array(0.1)
    after: Array = _array(4.0)


class Walker(eqx.Module):
    """One biped (or a batch: a leading axis on any leaf): CPG, gains, body, push, initial state.

    ``cpg`` is in radians; ``omega`` (rad/s) its gait frequency, used to read its phase;
    ``ankle`` Winter's ankle pattern in radians (one joint); ``cpg_state`` the CPG's initial state
    ``(2, n)``; ``speed`` the initial forward speed (m/s); ``qpos_error`` and ``qvel_error``
    ``(9,)`` are added to the initial joint positions and velocities (rad, m, per s);
    ``strike_states`` ``(2, 2, n)``: the CPG's limit-cycle states at leg a's and leg b's heel
    strikes (:func:`strike_states` at :func:`nominal_strike_phases`), the targets of the phase
    reset.
    """

    cpg: HybridNetwork | SwitchedNetwork
    omega: Array = eqx.field(converter=jnp.asarray)
    ankle: PhaseTrajectory
    cpg_state: Array = eqx.field(converter=jnp.asarray)
    gains: Gains = eqx.field(default_factory=Gains)
    body: BodyVariation = eqx.field(default_factory=BodyVariation)
    push: Push = eqx.field(default_factory=Push)
    speed: Array = _array(1.27)
    qpos_error: Array = _array((0.0,) * 9)
    qvel_error: Array = _array((0.0,) * 9)
    strike_states: Array | None = None

    def broadcast(self, n: int) -> Walker:
        """A batch of ``n`` copies of this (unbatched) biped: every leaf with a leading axis ``n``,
        ready for :func:`equinox.tree_at` to give each lane its own values. Every leaf is strongly
        typed: a default left as a Python number would be weakly typed, so a batch whose lanes set
        it (a searched gain) and one whose lanes do not would compile the rollout twice."""
        return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.result_type(x)), (n,) + jnp.shape(x)), self)


def default_walker(
    period_s: float = 1.375, *, oscillator: str = "hybrid", basis: str = "same_eps", harmonics: int = 6
) -> Walker:
    """The paper's CPG (Tables 1-2, radians; or its van der Pol or Rayleigh counterpart, see
    :func:`cpgjax.presets.paper_cpg`) at a stride period of ``period_s`` seconds, with the default
    gains, the nominal body and no push; Winter's natural-cadence ankle pattern to ``harmonics``
    harmonics."""
    if not period_s > 0:
        raise ValueError(f"default_walker: period_s must be > 0, got {period_s}")
    omega = 2 * math.pi / period_s
    cpg = time_scale(convert_units(paper_cpg(1.0, oscillator, basis), "rad"), omega)
    ankle = PhaseTrajectory.from_cycle(normative_gait("natural"), harmonics=harmonics, joints=("ankle",))
    y0 = jnp.deg2rad(paper_initial_state())
    strikes = jnp.asarray(_paper_strike_states(float(period_s), oscillator, basis))
    return Walker(cpg=cpg, omega=omega, ankle=ankle.to_radians(), cpg_state=y0, strike_states=strikes)


@functools.lru_cache(maxsize=32)
def _paper_strike_states(period_s: float, oscillator: str, basis: str) -> np.ndarray:
    omega = 2 * math.pi / period_s
    cpg = time_scale(convert_units(paper_cpg(1.0, oscillator, basis), "rad"), omega)
    return np.asarray(strike_states(cpg, jnp.deg2rad(paper_initial_state()), omega, nominal_strike_phases()))


@functools.cache
def nominal_strike_phases() -> tuple[float, float]:
    """The CPG phases (rad, legs a and b) at which the nominal open-loop biped's heels strike:
    the circular mean over the touchdowns after ``SETTLE_S`` of the shipped open-loop walk
    (:func:`cpgjax.biped.feedback.recording`), a touchdown being a foot's load rising above
    ``CONTACT_N`` after at least ``AIRBORNE_S`` below it: the rule by which :func:`step` sees a
    touchdown and fires the reset, rather than :func:`cpgjax.gait.detect_heel_strikes`, whose
    range-relative threshold and minimum stance would place the strikes elsewhere."""
    from .feedback import recording  # the recording is made by rolling this module's walker out

    walk = recording()
    t, loads, phase = walk["t"], walk["samples"][:, :2], walk["cpg_phase"]
    dt = float(t[1] - t[0])
    means = []
    for leg in range(2):
        on = loads[:, leg] > CONTACT_N
        # samples since the foot was last loaded, before each sample
        last_on = np.maximum.accumulate(np.where(on, np.arange(len(on)), -len(on)))
        airborne = (np.arange(1, len(on)) - last_on[:-1]) * dt > AIRBORNE_S
        k = np.flatnonzero(on[1:] & airborne) + 1
        k = k[t[k] >= SETTLE_S]
        if len(k) < 2:
            raise ValueError(f"nominal_strike_phases: {len(k)} heel strikes of leg {'ab'[leg]} in the recording")
        means.append(float(np.mod(np.angle(np.mean(np.exp(1j * phase[k]))), 2 * np.pi)))
    return means[0], means[1]


def strike_states(
    cpg, y0: Array, omega: float, phases: tuple[float, float], cycles: int = 3, per_cycle: int = 1000
) -> Array:
    """The states ``(2, 2, n)`` of ``cpg``'s limit cycle at the gait phases ``phases`` (rad; legs
    a's and b's heel strikes): from ``y0`` after ``cycles`` periods ``2 pi / omega`` (the design's
    initial state lies near, not on, the cycle), where the gait phase crosses each in the last
    period, linearly interpolated between RK4 samples (``per_cycle`` steps a period)."""
    period = 2 * math.pi / float(omega)
    n = cycles * per_cycle
    _, ys, _ = integrate_fixed(cpg, jnp.asarray(y0), t0=0.0, dt=period / per_cycle, n_steps=n, save_every=1)
    last = ys[-per_cycle - 1 :]
    phase = jax.vmap(lambda y: gait_phase(y, omega))(last)

    def at(target):
        ahead = jnp.mod(phase - target, 2 * jnp.pi)  # phase past the target, in [0, 2 pi)
        i = jnp.argmax(ahead[1:] < ahead[:-1])  # the step in which it crosses the target
        w = (2 * jnp.pi - ahead[i]) / (2 * jnp.pi - ahead[i] + ahead[i + 1])
        return last[i] + w * (last[i + 1] - last[i])

    return jnp.stack([at(p) for p in phases])


def retimed(batch: Walker, factor: Array) -> Walker:
    """``batch`` (a leading axis) with each lane's CPG running ``factor`` ``(B,)`` times faster
    (:func:`cpgjax.network.time_scale`): its ``omega`` scaled, and its heel-strike states too,
    since the re-timed cycle passes the same angles at scaled rates."""
    if batch.strike_states is not None:
        rates = jnp.stack([jnp.ones_like(factor), factor], axis=-1)[:, None, :, None]
        batch = eqx.tree_at(lambda w: w.strike_states, batch, batch.strike_states * rates)
    return eqx.tree_at(lambda w: (w.cpg, w.omega), batch, (time_scale(batch.cpg, factor), batch.omega * factor))


def with_controller(walker: Walker, controller: str) -> Walker:
    """``walker`` (one or a batch) with the feedback fields of :data:`CONTROLLERS` ``[controller]``
    (the phase reset needs ``walker.strike_states``, which :func:`default_walker` sets)."""
    if controller not in CONTROLLERS:
        raise ValueError(f"with_controller: controller must be one of {sorted(CONTROLLERS)}, got {controller!r}")
    fields = CONTROLLERS[controller]
    return eqx.tree_at(
        lambda w: [getattr(w.gains, k) for k in fields],
        walker,
        [jnp.full_like(getattr(walker.gains, k), v) for k, v in fields.items()],
    )


def gait_phase(cpg_state: Array, omega: ArrayLike) -> Array:
    """The CPG's gait phase in ``[0, 2 pi)`` (rad): the angle of the hip oscillator in its
    ``(theta9, -theta9' / omega)`` plane, 0 at its maximum (leg b's heel strike)."""
    phase = jnp.arctan2(-cpg_state[1, HIP] / omega, cpg_state[0, HIP])
    return jnp.mod(phase, 2 * jnp.pi)


class Targets(NamedTuple):
    """Joint targets of one CPG state: thigh angles to the vertical, knee flexions and ankle
    dorsiflexions (rad, ``(2,)``: legs a, b) and their rates (rad/s); ``stance_b``: leg b in stance."""

    thigh: Array
    knee: Array
    ankle: Array
    thigh_rate: Array
    knee_rate: Array
    ankle_rate: Array
    stance_b: Array
    phase: Array


def _ankle_phase(phase: Array, stance: float = 0.6) -> tuple[Array, Array]:
    """Winter's cycle phase (rad) of a leg at CPG leg phase ``phase`` (0 = its heel strike): the
    CPG's half cycle of stance onto Winter's ``stance`` fraction; and ``d psi / d phase``."""
    phase = jnp.mod(phase, 2 * jnp.pi)
    in_stance = phase < jnp.pi
    rate = jnp.where(in_stance, 2 * stance, 2 * (1 - stance))
    psi = jnp.where(in_stance, 2 * stance * phase, 2 * jnp.pi * stance + rate * (phase - jnp.pi))
    return psi, rate


def targets(walker: Walker, cpg_state: Array) -> Targets:
    """The joint targets of ``walker``'s controller at CPG state ``cpg_state`` ``(2, 3)`` (rad)."""
    theta, rate = cpg_state[0], cpg_state[1]
    phase = gait_phase(cpg_state, walker.omega)
    leg_phase = jnp.stack([phase - jnp.pi, phase])  # leg a lands at pi, leg b at 0
    psi, dpsi = _ankle_phase(leg_phase)
    scale = walker.gains.ankle_scale
    ankle = scale * walker.ankle.angles(psi)[:, 0]
    ankle_rate = scale * walker.ankle.velocities(psi, dpsi * walker.omega)[:, 0]
    half = jnp.asarray([-0.5, 0.5])
    return Targets(
        thigh=half * theta[HIP],
        knee=jnp.stack([theta[0], -theta[2]]),
        ankle=ankle,
        thigh_rate=half * rate[HIP],
        knee_rate=jnp.stack([rate[0], -rate[2]]),
        ankle_rate=ankle_rate,
        stance_b=rate[HIP] < 0,
        phase=phase,
    )


def _leg_phases(phase: Array) -> Array:
    """Each leg's CPG phase ``(2,)`` in ``[0, 2 pi)``, 0 at its heel strike (legs a, b)."""
    return jnp.mod(jnp.stack([phase - jnp.pi, phase]), 2 * jnp.pi)


def placement_gate(phase: Array) -> Array:
    """The swing-foot placement's gate per leg ``(2,)`` at CPG phase ``phase``: over a leg's swing
    (its phase in ``[pi, 2 pi)``, progress ``s = phase / pi - 1``) ``(1 - cos(pi s /
    PLACEMENT_RAMP)) / 2`` until ``s = PLACEMENT_RAMP``, then 1; 0 in stance."""
    leg = _leg_phases(phase)
    progress = leg / jnp.pi - 1
    ramp = (1 - jnp.cos(jnp.pi * jnp.minimum(progress / PLACEMENT_RAMP, 1.0))) / 2
    return jnp.where(leg >= jnp.pi, ramp, 0.0)


def reflex_torques(walker: Walker, goal: Targets, data: mjx.Data, com_velocity: Array) -> tuple[Array, Array]:
    """The reflexes' extra hip and ankle torques ``(2,)`` each (legs a, b; N m), before the
    ``Gains.reflex`` switch: on the stance leg (by the CPG), from the trunk pitch error
    ``lean - pitch`` and the centre-of-mass velocity error ``reflex_speed - com_velocity``; the
    ankle's weighted by ``sin`` of the leg's phase (peak at mid-stance)."""
    g = walker.gains
    stance = jnp.stack([~goal.stance_b, goal.stance_b]).astype(data.qpos.dtype)
    pitch_error = g.lean - data.qpos[PITCH]
    velocity_error = g.reflex_speed - com_velocity
    window = jnp.maximum(jnp.sin(_leg_phases(goal.phase)), 0.0)
    hip = stance * (g.reflex_hip_pitch * pitch_error + g.reflex_hip_velocity * velocity_error)
    # a stance ankle's dorsiflexing (positive) torque tips the shank, and the body, forward over
    # the foot: too slow or leaning back (positive errors) dorsiflexes, too fast plantarflexes
    ankle = stance * window * (g.reflex_ankle_pitch * pitch_error + g.reflex_ankle_velocity * velocity_error)
    return hip, ankle


def _torques(walker: Walker, goal: Targets, data: mjx.Data, com_velocity: Array | float = 0.0) -> Array:
    """PD joint torques ``(6,)`` (hip a, knee a, ankle a, hip b, knee b, ankle b), N m, with the
    reflexes (``Gains.reflex``) at centre-of-mass velocity ``com_velocity`` (m/s)."""
    g = walker.gains
    ids = layout()
    q, dq = data.qpos[3:].reshape(2, 3), data.qvel[3:].reshape(2, 3)
    pitch, pitch_rate = data.qpos[PITCH], data.qvel[PITCH]
    thigh, thigh_rate = q[:, 0] - pitch, dq[:, 0] - pitch_rate
    feet = ids["foot"]
    stance_ankle_x = jnp.where(goal.stance_b, data.xpos[feet[1], 0], data.xpos[feet[0], 0])
    balance = g.balance_d * (data.subtree_com[TRUNK_BODY, 0] - stance_ankle_x) + g.balance_v * data.qvel[ROOT_X]
    swing = jnp.stack([goal.stance_b, ~goal.stance_b]).astype(q.dtype)
    gated = g.reflex > 0
    swing = swing * jnp.where(gated, placement_gate(goal.phase), 1.0)
    hip_pd = g.hip_kp * (goal.thigh + swing * balance - thigh) + g.hip_kd * (goal.thigh_rate - thigh_rate)
    trunk = g.trunk_kp * (g.lean - pitch) - g.trunk_kd * pitch_rate
    load = data.sensordata[:2]
    weight = load / (load[0] + load[1] + CONTACT_N)
    free = jnp.sum((1 - weight) * hip_pd)
    hip = (1 - weight) * hip_pd + weight * (trunk - free)
    knee = g.knee_kp * (goal.knee - q[:, 1]) + g.knee_kd * (goal.knee_rate - dq[:, 1])
    ankle = g.ankle_kp * (goal.ankle - q[:, 2]) + g.ankle_kd * (goal.ankle_rate - dq[:, 2])
    reflex_hip, reflex_ankle = reflex_torques(walker, goal, data, jnp.asarray(com_velocity, q.dtype))
    hip = hip + jnp.where(gated, reflex_hip, 0.0)
    ankle = ankle + jnp.where(gated, reflex_ankle, 0.0)
    return jnp.stack([hip, knee, ankle], axis=1).reshape(6)


class WalkState(eqx.Module):
    """The state of one rollout (a batch: leading axes), with the running measurements.

    ``done``: the lane stopped, at a fall or a non-finite state (also read as ``fell``);
    ``t_fall`` (s, inf if not); ``x0``: the trunk's initial position (m); ``loaded_at`` ``(2,)``:
    when each foot was last on the ground (s); ``last_foot`` (-1 none, 0 leg a, 1 leg b) and
    ``last_x``: the latest heel strike and its ankle position; ``step_sum`` and ``steps``: summed
    step lengths (m) and their count, between heel strikes of alternate feet after ``SETTLE_S``;
    ``push_start`` (s, inf until the push), ``error``: the filtered tracking error (rad),
    ``error_sum`` / ``error_n``: its sum before the push, ``last_exceed``: the last time after
    the push it exceeded its recovery tolerance; ``strike`` ``(2,)``: a heel strike of leg a, b at
    the last step; ``com_velocity``: the centre of mass's forward velocity (m/s) at the last
    step's start; ``estimator`` and ``estimated_phase``: the phase estimator's state and phase
    (rad; the CPG's phase without an estimator).
    """

    data: mjx.Data
    cpg: Array
    done: Array
    t_fall: Array
    x0: Array
    loaded_at: Array
    last_foot: Array
    last_x: Array
    step_sum: Array
    steps: Array
    push_start: Array
    prev_phase: Array
    error: Array
    error_sum: Array
    error_n: Array
    last_exceed: Array
    strike: Array
    com_velocity: Array
    estimated_phase: Array
    estimator: EstimatorState | None = None

    @property
    def fell(self) -> Array:
        """The lane fell (or turned non-finite): the same as ``done``."""
        return self.done


SETTLE_S = 2.0  # measurements of steps and of the nominal tracking error start here
#: the sensors the phase estimator reads, in its sample order (:func:`sensors`)
SENSORS = ("load_a_n", "load_b_n", "thigh_a_rad")


def sensors(data: mjx.Data, names: tuple[str, ...] = SENSORS) -> Array:
    """The sensors ``names`` (of :data:`SENSORS`: the foot loads, N, legs a and b, and leg a's
    thigh inclination to the vertical, rad, forward positive), as one sample ``(len(names),)``;
    an estimator reads those it was trained with (``PhaseEstimator.names``: training may drop
    some)."""
    unknown = [n for n in names if n not in SENSORS]
    if unknown:
        raise ValueError(f"sensors: unknown sensors {unknown}; the biped has {SENSORS}")
    every = jnp.stack([data.sensordata[0], data.sensordata[1], data.qpos[3] - data.qpos[PITCH]])
    return every[jnp.asarray([SENSORS.index(n) for n in names])]


def com_velocity(mx: mjx.Model, data: mjx.Data) -> Array:
    """The forward velocity (m/s) of the biped's centre of mass, from the bodies' spatial
    velocities ``cvel`` (about the biped's centre of mass ``subtree_com``, as MuJoCo's
    ``mj_subtreeVel``)."""
    centre = data.subtree_com[TRUNK_BODY]
    angular, linear = data.cvel[1:, :3], data.cvel[1:, 3:]
    velocity = linear + jnp.cross(angular, data.xipos[1:] - centre[None])
    mass = mx.body_mass[1:]
    return jnp.sum(mass * velocity[:, 0]) / jnp.sum(mass)


def reset(mx: mjx.Model, walker: Walker, estimator: PhaseEstimator | None = None) -> WalkState:
    """The initial state of one biped: its joints at the CPG's initial targets, the trunk at the
    lean angle and the initial speed, the lowest sole on the floor, plus the initial errors.
    ``mx`` is already varied to the walker's body (:func:`~cpgjax.biped.model.vary`), as for
    :func:`step`. With ``estimator`` (for the entrainment), it starts on the first sample."""
    goal = targets(walker, walker.cpg_state)
    legs = jnp.stack([goal.thigh + walker.gains.lean, goal.knee, goal.ankle], axis=1).reshape(6)
    qpos = jnp.concatenate([jnp.asarray([0.0, 0.0, 1.0]) * walker.gains.lean, legs]) + walker.qpos_error
    data = model.make_data(mx)
    sole = layout()["sole"]
    low = jnp.min(model.kinematics(mx, data.replace(qpos=qpos)).geom_xpos[sole, 2] - mx.geom_size[sole, 0])
    qpos = qpos.at[1].add(-low)
    qvel = jnp.zeros(9).at[ROOT_X].set(walker.speed) + walker.qvel_error
    data = model.forward(mx, data.replace(qpos=qpos, qvel=qvel))
    zero = jnp.asarray(0.0)
    inf = jnp.asarray(jnp.inf)
    return WalkState(
        data=data,
        cpg=walker.cpg_state,
        done=jnp.asarray(False),
        t_fall=inf,
        x0=qpos[ROOT_X],
        loaded_at=jnp.zeros(2),
        last_foot=jnp.asarray(-1),
        last_x=zero,
        step_sum=zero,
        steps=jnp.asarray(0),
        push_start=inf,
        prev_phase=goal.phase,
        error=zero,
        error_sum=zero,
        error_n=jnp.asarray(0),
        last_exceed=zero,
        strike=jnp.zeros(2, bool),
        com_velocity=com_velocity(mx, data),
        estimated_phase=goal.phase,
        estimator=None if estimator is None else estimator.init(0.0, sensors(data, estimator.names)),
    )


def _wrap(angle: Array) -> Array:
    return jnp.mod(angle + jnp.pi, 2 * jnp.pi) - jnp.pi


def entrainment_clock(walker: Walker, phase: Array, estimated_phase: Array, ready: Array | bool = True) -> Array:
    """The rate of the CPG's clock under entrainment (b): ``1 + entrain / omega sin(phi_e - phi)``
    at CPG phase ``phi`` and estimated phase ``phi_e`` (1 while the estimator is not ``ready``)."""
    coupling = jnp.where(ready, walker.gains.entrain * jnp.sin(estimated_phase - phase), 0.0)
    return 1 + coupling / walker.omega


def step(
    mx: mjx.Model, walker: Walker, state: WalkState, estimator: PhaseEstimator | None = None, physics=model.step
) -> WalkState:
    """One control and physics step of one biped (``mx`` already varied to its body); the
    entrainment (``Gains.entrain``) needs the ``estimator`` that :func:`reset` started.
    ``physics(mx, data)`` steps the body: ``mjx.step``, or C MuJoCo (:func:`cpgjax.biped.model.c_physics`)."""
    data, g, push = state.data, walker.gains, walker.push
    t = data.time
    dt = mx.opt.timestep
    goal = targets(walker, state.cpg)
    # the push starts the first time after push.after that the gait phase passes push.phase
    ahead, before = _wrap(goal.phase - push.phase), _wrap(state.prev_phase - push.phase)
    starts = (t >= push.after) & (before < 0) & (ahead >= 0) & jnp.isinf(state.push_start)
    push_start = jnp.where(starts, t, state.push_start)
    pushing = (t >= push_start) & (t < push_start + push.duration)
    force = jnp.where(pushing, push.force, 0.0) * jnp.stack([jnp.cos(push.direction), 0.0, jnp.sin(push.direction)])
    xfrc = data.xfrc_applied.at[TRUNK_BODY, :3].set(force)
    new = physics(mx, data.replace(ctrl=_torques(walker, goal, data, state.com_velocity), xfrc_applied=xfrc))

    # (b) entrainment: the network's clock runs at 1 + entrain / omega sin(phi_e - phi)
    if estimator is None:
        estimator_state, estimated_phase, clock = None, goal.phase, 1.0
    else:
        estimator_state, estimate = estimator.update(state.estimator, new.time, sensors(new, estimator.names))
        estimated_phase = estimate.phase
        clock = entrainment_clock(walker, goal.phase, estimated_phase, jnp.any(estimate.ready))
    cpg = network_step(walker.cpg, t, state.cpg, dt * clock)
    contact = new.sensordata[:2] > CONTACT_N
    # a touchdown: a foot loaded after AIRBORNE_S in the air (not the bounces of an impact)
    touchdown = contact & (data.sensordata[:2] <= CONTACT_N) & (t - state.loaded_at > AIRBORNE_S)
    loaded_at = jnp.where(contact, new.time, state.loaded_at)
    # a heel strike: a foot lands ahead of the other one (a swinging foot's scuffs land behind)
    ankle_x = new.xpos[layout()["foot"], 0]
    strike = touchdown & (ankle_x > ankle_x[::-1])
    # (a) phase reset: a fraction g.reset of the way to the heel strike's state (the hip's or all),
    # at a heel strike within RESET_WINDOW_RAD of the CPG's phase for it (not at a scuff in swing)
    if walker.strike_states is not None:
        goal_state = walker.strike_states[strike[1].astype(int)]
        reset_to = jnp.where(g.reset_whole > 0, goal_state, cpg.at[:, HIP].set(goal_state[:, HIP]))
        expected = jnp.abs(_wrap(gait_phase(cpg, walker.omega) - gait_phase(goal_state, walker.omega)))
        resets = (strike[0] | strike[1]) & (expected < RESET_WINDOW_RAD)
        cpg = jnp.where(resets, cpg + g.reset * (reset_to - cpg), cpg)

    measuring = t >= SETTLE_S
    leg = jnp.where(strike[1], 1, 0)
    lands = strike[0] | strike[1]
    alternate = lands & (state.last_foot >= 0) & (state.last_foot != leg) & measuring
    step_sum = state.step_sum + jnp.where(alternate, jnp.abs(ankle_x[leg] - state.last_x), 0.0)
    steps = state.steps + alternate
    last_foot = jnp.where(lands, leg, state.last_foot)
    last_x = jnp.where(lands, ankle_x[leg], state.last_x)

    q = new.qpos[3:].reshape(2, 3)
    deviation = jnp.concatenate([q[:, 0] - new.qpos[PITCH] - goal.thigh, q[:, 1] - goal.knee])
    error = state.error + dt / ERROR_TAU_S * (jnp.sqrt(jnp.mean(deviation**2)) - state.error)
    before_push = measuring & (t < push_start)
    error_sum = state.error_sum + jnp.where(before_push, error, 0.0)
    error_n = state.error_n + before_push
    tolerance = RECOVERY_FACTOR * state.error_sum / jnp.maximum(state.error_n, 1) + RECOVERY_MARGIN_RAD
    exceeds = (t >= push_start + push.duration) & (error > tolerance)
    last_exceed = jnp.where(exceeds, t, state.last_exceed)

    height = new.xpos[TRUNK_BODY, 2] / (STANDING_HEIGHT_M * walker.body.length)
    finite = jnp.all(jnp.isfinite(new.qpos)) & jnp.all(jnp.isfinite(new.qvel)) & jnp.all(jnp.isfinite(cpg))
    fell = (height < FALL_HEIGHT) | (jnp.abs(new.qpos[PITCH]) > FALL_PITCH_RAD) | ~finite
    done = state.done | fell
    stop = done & ~state.done
    moved = WalkState(
        data=new,
        cpg=cpg,
        done=done,
        t_fall=jnp.where(stop, new.time, state.t_fall),
        x0=state.x0,
        loaded_at=loaded_at,
        last_foot=last_foot,
        last_x=last_x,
        step_sum=step_sum,
        steps=steps,
        push_start=push_start,
        prev_phase=goal.phase,
        error=error,
        error_sum=error_sum,
        error_n=error_n,
        last_exceed=last_exceed,
        strike=strike,
        com_velocity=com_velocity(mx, new),
        estimated_phase=estimated_phase,
        estimator=estimator_state,
    )
    # a lane keeps the state of the step it fell at (the last finite one if it turned non-finite)
    keep = state.done | ~finite
    frozen = jax.tree.map(lambda old, now: jnp.where(keep, old, now), state, moved)
    return eqx.tree_at(lambda s: (s.done, s.t_fall), frozen, (done, moved.t_fall))


class Trace(NamedTuple):
    """Saved samples of a rollout (every ``save_every`` steps, after each): time (s), joint
    positions ``(..., 9)``, CPG state ``(..., 2, n)``, joint torques ``(..., 6)`` (N m), foot loads
    ``(..., 2)`` (N), ``done``, heel strikes ``(..., 2)`` at that step (legs a, b), the estimated
    phase (rad) and the centre of mass's forward velocity (m/s)."""

    t: Array
    qpos: Array
    cpg: Array
    torque: Array
    load: Array
    done: Array
    strike: Array
    estimated_phase: Array
    com_velocity: Array


def _rollout_one(mx: mjx.Model, walker: Walker, estimator, n_steps: int, save_every: int | None, physics):
    mx = vary(mx, walker.body)
    state = reset(mx, walker, estimator)

    def advance(state, _):
        state = step(mx, walker, state, estimator, physics)
        return state, None

    if save_every is None:
        state, _ = jax.lax.scan(advance, state, None, length=n_steps)
        return state, None

    def block(state, _):
        state, _ = jax.lax.scan(advance, state, None, length=save_every)
        d = state.data
        return state, Trace(
            d.time,
            d.qpos,
            state.cpg,
            d.ctrl,
            d.sensordata[:2],
            state.done,
            state.strike,
            state.estimated_phase,
            state.com_velocity,
        )

    return jax.lax.scan(block, state, None, length=n_steps // save_every)


def rollout(
    mx: mjx.Model,
    walker: Walker,
    n_steps: int,
    *,
    save_every: int | None = None,
    batched: bool | None = None,
    mesh: Mesh | None = None,
    estimator: PhaseEstimator | None = None,
    physics=model.step,
) -> tuple[WalkState, Trace | None]:
    """``n_steps`` steps of one biped or a batch (every leaf of ``walker`` with the same leading
    axis; ``batched`` defaults to whether ``walker.omega`` has one). Returns the final
    :class:`WalkState` and, with ``save_every``, a :class:`Trace` of every ``save_every``-th step
    (time axis after the batch axis). With ``mesh`` (:func:`cpgjax.sharding.batch_mesh`), the
    batch is split over its devices (:func:`cpgjax.sharding.map_batch`). ``estimator`` (one,
    shared by the batch; :func:`cpgjax.biped.feedback.estimator`) reads the sensors for the
    entrainment (``Gains.entrain``); without it the entrainment is off. ``physics``: the body's
    step, ``mjx.step`` (:func:`cpgjax.biped.model.step`) or C MuJoCo's
    (:func:`cpgjax.biped.model.c_physics`, for the solver check)."""
    if n_steps < 1 or (save_every is not None and (save_every < 1 or n_steps % save_every)):
        raise ValueError(f"rollout: n_steps={n_steps} must be a positive multiple of save_every={save_every}")
    batched = jnp.ndim(walker.omega) > 0 if batched is None else batched
    one = jax.tree_util.Partial(_rollout_one, n_steps=n_steps, save_every=save_every, physics=physics)
    if not batched:
        if mesh is not None:
            raise ValueError("rollout: a mesh splits a batch; got one biped")
        return one(mx, walker, estimator)
    return map_batch(
        lambda w, m, e: jax.vmap(lambda x: one(m, x, e))(w), mesh, walker, mx, estimator, in_axes=(0, None, None)
    )


RECOVERY_MARGIN_S = 1.0  # a push is recovered if the error stayed within tolerance this long before the end


class Outcome(NamedTuple):
    """What one rollout did (arrays of the batch shape): ``fell``, ``t_fall`` (s, NaN if it did
    not), ``duration_s`` (time walked), ``distance_m`` (the trunk's forward travel), ``speed_m_s``
    (distance over duration), ``step_length_m`` (mean distance between heel strikes of alternate
    feet after the first ``SETTLE_S``; NaN without steps), ``pushed``, ``recovery_s`` (time from
    the push's end until the filtered tracking error last exceeded ``RECOVERY_FACTOR`` times its
    pre-push mean plus ``RECOVERY_MARGIN_RAD``; NaN if not pushed, fallen, or not back for the
    last ``RECOVERY_MARGIN_S``) and ``tracking_error_rad`` (the mean filtered RMS error of thighs
    and knees before the push)."""

    fell: Array
    t_fall: Array
    duration_s: Array
    distance_m: Array
    speed_m_s: Array
    step_length_m: Array
    pushed: Array
    recovery_s: Array
    tracking_error_rad: Array


def outcome(state: WalkState, walker: Walker) -> Outcome:
    """The :class:`Outcome` of final rollout states (one or a batch)."""
    duration = state.data.time  # a fallen lane's clock stopped at its fall
    distance = state.data.qpos[..., ROOT_X] - state.x0
    pushed = jnp.isfinite(state.push_start) & (walker.push.force > 0)
    push_end = state.push_start + walker.push.duration
    back = pushed & ~state.fell & (state.last_exceed < duration - RECOVERY_MARGIN_S)
    return Outcome(
        fell=state.fell,
        t_fall=jnp.where(state.fell, state.t_fall, jnp.nan),
        duration_s=duration,
        distance_m=distance,
        speed_m_s=distance / jnp.maximum(duration, 1e-9),
        step_length_m=jnp.where(state.steps > 0, state.step_sum / jnp.maximum(state.steps, 1), jnp.nan),
        pushed=pushed,
        recovery_s=jnp.where(back, jnp.maximum(state.last_exceed - push_end, 0.0), jnp.nan),
        tracking_error_rad=state.error_sum / jnp.maximum(state.error_n, 1),
    )
