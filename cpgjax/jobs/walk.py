"""The ``cpgjax walk`` job: the nominal CPG-driven gait of the MJX biped.

Rolls out the paper's hybrid CPG (in radians) driving the biped under ``controller``
(:data:`cpgjax.biped.walker.CONTROLLERS`: open loop, or with the CPG's sensory feedback; default
the best measured, :func:`cpgjax.biped.optimise.best_controller`) for ``duration_s`` seconds of
simulated time, with ``gains``: ``"searched"``, the shipped search's stride period, initial speed
and gains for that controller (:func:`cpgjax.biped.optimise.searched_walker`), or ``"nominal"``,
a 1.375 s stride and :class:`~cpgjax.biped.walker.Gains`' defaults
(``cpgjax search`` finds other sets). Writes ``DIR/walk.csv``
(time, trunk position and pitch, joint angles, CPG angles, foot loads), a stick diagram like the
paper's Fig. 10, the joint angles against the CPG's targets, and ``DIR/summary.json`` with
``fell``, ``duration_s``, ``distance_m``, ``step_length_m``, ``speed_m_s`` and more (README).
"""

from __future__ import annotations

import csv
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from ..biped import feedback, kinematics, model, optimise, walker
from ..errors import UsageError
from ..plot.walk import figures
from ..presets import PAPER_NAMES
from . import machine_info, run_job

SAVE_EVERY = 4  # steps between saved samples (50 Hz at the 5 ms step)
PAPER_STEP_LENGTH_M = 0.63  # Pina Filho & Dutra, Fig. 10


@dataclasses.dataclass(frozen=True)
class Walk:
    """What the job computed, as numpy (for the figures and the summary)."""

    summary: dict
    t: np.ndarray  # (T,) s
    qpos: np.ndarray  # (T, 9)
    cpg: np.ndarray  # (T, 2, 3) rad, rad/s
    load: np.ndarray  # (T, 2) N
    targets: dict  # thigh, knee, ankle -> (T, 2) rad
    points: dict  # skeleton -> (T, 2) m


def compute(duration_s: float = 30.0, *, controller: str | None = None, gains: str = "searched") -> Walk:
    """The walk (module docstring) under ``controller`` (:data:`cpgjax.biped.walker.CONTROLLERS`;
    default :func:`cpgjax.biped.optimise.best_controller`) with ``gains`` (:data:`cpgjax.biped.optimise.GAINS`)."""
    controller = optimise.best_controller() if controller is None else controller
    if controller not in walker.CONTROLLERS:
        raise UsageError(f"walk: controller must be one of {', '.join(walker.CONTROLLERS)}, got {controller!r}")
    if gains not in optimise.GAINS:
        raise UsageError(f"walk: gains must be one of {', '.join(optimise.GAINS)}, got {gains!r}")
    if not duration_s > walker.SETTLE_S:
        raise UsageError(f"walk: duration_s must be > {walker.SETTLE_S} s, got {duration_s}")
    mx = model.put_model()
    base = optimise.walker_for("hybrid", controller, gains)
    estimator = feedback.estimator() if float(base.gains.entrain) > 0 else None
    n_steps = SAVE_EVERY * round(duration_s / float(mx.opt.timestep) / SAVE_EVERY)
    t0 = time.perf_counter()
    state, trace = jax.jit(lambda w: walker.rollout(mx, w, n_steps, save_every=SAVE_EVERY, estimator=estimator))(base)
    result = walker.outcome(state, base)
    jax.block_until_ready(result)
    rollout_s = time.perf_counter() - t0
    goal = jax.vmap(lambda y: walker.targets(base, y))(trace.cpg)
    points = model.skeleton(model.vary(mx, base.body), trace.qpos)
    out = {k: np.asarray(v).item() for k, v in result._asdict().items()}
    walked = out["duration_s"] - walker.SETTLE_S
    summary = {
        "fell": bool(out["fell"]),
        "duration_s": out["duration_s"],
        "distance_m": out["distance_m"],
        "step_length_m": out["step_length_m"],
        "speed_m_s": out["speed_m_s"],
        "t_fall_s": None if not out["fell"] else out["t_fall"],
        "steps": int(state.steps),
        "cadence_steps_per_min": 60 * int(state.steps) / walked if walked > 0 else None,
        "stride_period_s": float(2 * np.pi / base.omega),
        "cpg_speed_m_s": float(optimise.cpg_speed(base)),
        "cpg_step_length_m": float(kinematics.step_length(np.rad2deg(np.asarray(base.cpg_state[0])))),
        "paper_step_length_m": PAPER_STEP_LENGTH_M,
        "tracking_error_rad": out["tracking_error_rad"],
        "controller": controller,
        "gains_source": gains,
        "initial_speed_m_s": float(base.speed),
        "gains": {f.name: float(getattr(base.gains, f.name)) for f in dataclasses.fields(base.gains)},
        "timestep_s": float(mx.opt.timestep),
        "rollout_s": rollout_s,
        "machine": machine_info(),
    }
    return Walk(
        summary=summary,
        t=np.asarray(trace.t),
        qpos=np.asarray(trace.qpos),
        cpg=np.asarray(trace.cpg),
        load=np.asarray(trace.load),
        targets={k: np.asarray(getattr(goal, k)) for k in ("thigh", "knee", "ankle")},
        points={k: np.asarray(v) for k, v in points.items()},
    )


def write_csv(result: Walk, path: Path) -> Path:
    """``walk.csv``: one row per saved sample."""
    legs = [f"{j}_rad" for j in model.JOINTS]
    header = ["t_s", "x_m", "z_m", "pitch_rad", *legs, *(f"{n}_rad" for n in PAPER_NAMES), "load_a_n", "load_b_n"]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for i in range(result.t.size):
            writer.writerow([f"{v:.6g}" for v in (result.t[i], *result.qpos[i], *result.cpg[i, 0], *result.load[i])])
    return path


def run(out: str | Path = "cpgjax-walk", **kwargs) -> dict:
    """Compute, write ``walk.csv``, the figures and ``summary.json``; return the summary."""

    def compute_and_write(**kw):
        result = compute(**kw)
        write_csv(result, Path(out) / "walk.csv")
        return result

    return run_job(compute_and_write, figures, out, **kwargs)


def main(args) -> dict:
    """``cpgjax walk``: the summary's headline keys."""
    summary = run(args.out, duration_s=args.duration, controller=args.controller, gains=args.gains)
    keys = ("controller", "gains_source", "fell", "duration_s", "distance_m", "step_length_m", "speed_m_s", "runtime_s")
    return {k: summary[k] for k in keys}
