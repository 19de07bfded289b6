#!/usr/bin/env python
"""Benchmark: CPG-driven MJX bipeds in batch against C MuJoCo's multi-threaded ``mujoco.rollout``.

For each batch size B of ``--batch-list``, ``--steps`` steps (5 ms each) of B bipeds are timed
(first call and best of ``--repeats`` warm calls, each ended by ``block_until_ready``) three ways,
all in this process and on the default JAX device:

* **full**: :func:`cpgjax.biped.walker.rollout`, the CPG (RK4, :func:`cpgjax.network_step`), the
  PD controller with trunk stabilisation, fall detection and the running measurements, and
  ``mjx.step``, in one ``lax.scan``; each lane with its own body and gains (a robustness batch of
  :mod:`cpgjax.biped.robustness`, pushes included);
* **bare**: ``mjx.step`` alone on the same batch of models, with constant torques, in a scan;
* **cpg**: the CPG step alone over the batch in a scan; its share of the full step's time is
  ``cpg / full``, and the controller's (CPG included) is ``(full - bare) / full``; with
  ``--controller entrain`` or ``closed`` the phase estimator's update alone over the batch is
  timed too, and ``cpg+est`` is ``(cpg + estimator) / full``. (Bare and CPG
  are timed at the ``--breakdown`` batch sizes, by default the largest: each costs a compile.)

Baseline: C MuJoCo's ``mujoco.rollout`` with one thread per CPU core (``--threads``, default all),
open loop (it takes no controller): ``--rollout-batch`` copies of the nominal biped's initial
state replaying the torques of the nominal MJX rollout, the same steps. It is timed the same
way; biped-steps/s = batch x steps / time. Its single-thread rate is reported too. A check of
agreement: the first ``--agree-steps`` steps of the nominal rollout replayed in C MuJoCo from the
same state stay within a few millimetres of MJX's (the same model in two engines, float32 against
float64). ``--ablation B`` also times bare ``mjx.step`` at batch B for the model's settings
against the alternatives they were chosen over (:data:`VARIANTS`). Targets (reported, never
asserted): with ``--controller closed``, >= 1e7 biped-steps/s at B = 32768 on one GPU,
>= 10x the all-core ``mujoco.rollout`` rate, the CPG and phase estimator together under 5 % of
the step.

    python benchmarks/bench_biped.py --help
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
from common import environment, environment_line, fmt, report, time_calls, write_json  # noqa: E402

jax.config.update("jax_enable_x64", False)  # float32, as users run it (whatever the environment says)

import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import mujoco.rollout  # noqa: E402
import numpy as np  # noqa: E402

from cpgjax import network_step  # noqa: E402
from cpgjax.biped import feedback, model, robustness, walker  # noqa: E402

STEPS_TARGET = 1.0e7  # biped-steps/s on one GPU, closed loop (issue 16; 6e6 open loop before it) ...
STEPS_TARGET_B = 32768  # ... at this batch
RATIO_TARGET = 10.0  # x the all-core mujoco.rollout rate
CPG_SHARE_TARGET = 0.05


def parse_args(argv=None) -> argparse.Namespace:
    gpu = jax.devices()[0].platform == "gpu"
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    default_batches = "1,16,256,4096,16384,32768" if gpu else "1,16,128"
    parser.add_argument("--batch-list", default=default_batches, help="comma-separated batch sizes")
    parser.add_argument("--steps", type=int, default=1000 if gpu else 200, help="steps per rollout (5 ms each)")
    parser.add_argument("--repeats", type=int, default=3, help="warm calls per measurement (best is kept)")
    parser.add_argument("--threads", type=int, default=os.cpu_count(), help="mujoco.rollout threads")
    parser.add_argument("--rollout-batch", type=int, default=4096 if gpu else 256, help="mujoco.rollout batch")
    parser.add_argument("--agree-steps", type=int, default=40, help="steps of the MJX / C MuJoCo agreement check")
    parser.add_argument(
        "--breakdown", help="batch sizes also timed bare and CPG-only (comma-separated; default: the largest)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the robustness batch")
    parser.add_argument(
        "--controller",
        default="open",
        choices=tuple(walker.CONTROLLERS),
        help="the walkers' feedback (entrain and closed run the phase estimator in the loop)",
    )
    parser.add_argument(
        "--ablation",
        type=int,
        default=0,
        metavar="B",
        help="also time the model's MJX settings against others at batch B",
    )
    parser.add_argument("--json", help="write all figures to this JSON file")
    args = parser.parse_args(argv)
    args.batch_list = [int(b) for b in args.batch_list.split(",")]
    args.breakdown = [int(b) for b in args.breakdown.split(",")] if args.breakdown else [max(args.batch_list)]
    if min(args.batch_list) < 1 or args.steps < 1 or args.repeats < 1 or args.threads < 1:
        parser.error("batch sizes, --steps, --repeats and --threads must be >= 1")
    return args


def timed_paths(mx, batch: walker.Walker, n_steps: int, repeats: int, breakdown: bool, estimator=None) -> dict:
    """Full timings of one batch, and with ``breakdown`` its bare and CPG-only timings (and the
    phase estimator's alone, where the controller runs one)."""
    full = jax.jit(lambda w: walker.outcome(walker.rollout(mx, w, n_steps, estimator=estimator)[0], w).fell)
    fell, t_full = time_calls(lambda: full(batch), repeats)
    if not breakdown:
        return {"full": t_full, "fell": np.asarray(fell)}
    t_est = None
    if estimator is not None:
        samples = jnp.asarray(feedback.samples(estimator, feedback.recording())[:n_steps])

        def estimator_one(w):
            dt = mx.opt.timestep
            state = estimator.init(0.0, samples[0])

            def advance(carry, x):
                t, s = carry
                s, out = estimator.update(s, t + dt, x)
                return (t + dt, s), out.phase

            return jax.lax.scan(advance, (jnp.zeros(()), state), samples)[1][-1]

        est = jax.jit(jax.vmap(estimator_one))
        _, t_est = time_calls(lambda: est(batch), repeats)

    def bare_one(w):
        m = model.vary(mx, w.body)
        data = model.forward(m, model.make_data(m))
        torque = jnp.zeros(6).at[1].set(1.0)

        def advance(d, _):
            return model.step(m, d.replace(ctrl=torque)), None

        return jax.lax.scan(advance, data, None, length=n_steps)[0].qpos

    bare = jax.jit(jax.vmap(bare_one))
    _, t_bare = time_calls(lambda: bare(batch), repeats)

    def cpg_one(w):
        dt = mx.opt.timestep

        def advance(carry, _):
            t, y = carry
            return (t + dt, network_step(w.cpg, t, y, dt)), None

        return jax.lax.scan(advance, (jnp.zeros(()), w.cpg_state), None, length=n_steps)[0][1]

    cpg = jax.jit(jax.vmap(cpg_one))
    _, t_cpg = time_calls(lambda: cpg(batch), repeats)
    return {"full": t_full, "bare": t_bare, "cpg": t_cpg, "estimator": t_est, "fell": np.asarray(fell)}


#: the model's MJX settings against the alternatives they were chosen over (``--ablation``)
VARIANTS = {
    "shipped (biped.xml: Newton, pyramidal, 4 sole spheres)": {},
    "Newton 2 / 6 iterations (fails the solver check)": {"iterations": 2},
    "Newton 4 / 6 iterations": {"iterations": 4},
    "MuJoCo's default iterations (100 / 50)": {"iterations": 100, "ls_iterations": 50},
    "elliptic cones": {"cone": mujoco.mjtCone.mjCONE_ELLIPTIC},
    "CG solver (2 / 6 iterations)": {"solver": mujoco.mjtSolver.mjSOL_CG, "iterations": 2},
    "every capsule collides with the floor": {"capsules_collide": True},
}


def ablation_model(change: dict) -> mujoco.MjModel:
    """The shipped C model with one change of :data:`VARIANTS`."""
    m = model.load_model()
    for key, value in change.items():
        if key == "capsules_collide":
            capsules = m.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE
            m.geom_contype[capsules] = 1
        else:
            setattr(m.opt, key, value)
    return m


def _time_bare(m: mujoco.MjModel, batch: int, n_steps: int, repeats: int) -> tuple[dict, int]:
    """Bare ``mjx.step`` (constant torques) on ``batch`` copies of ``m`` from the nominal initial
    state; the timings and the number of contact slots."""
    mx = model.put_model(m)
    state = walker.reset(mx, walker.default_walker())
    data = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), state.data)
    torque = jnp.zeros(6).at[1].set(1.0)

    def advance(d, _):
        return jax.vmap(lambda one: model.step(mx, one.replace(ctrl=torque)))(d), None

    run = jax.jit(lambda d: jax.lax.scan(advance, d, None, length=n_steps)[0].qpos)
    _, t = time_calls(lambda: run(data), repeats)
    return t, int(model.make_data(mx)._impl.contact.dist.shape[0])


def time_ablation(batch: int, n_steps: int, repeats: int) -> list[dict]:
    """:func:`_time_bare` for each of :data:`VARIANTS`."""
    rows = []
    for name, change in VARIANTS.items():
        m = ablation_model(change)
        t, contacts = _time_bare(m, batch, n_steps, repeats)
        solver = {"iterations": int(m.opt.iterations), "ls_iterations": int(m.opt.ls_iterations)}
        rate = batch * n_steps / t["warm_s"]
        rows.append({"variant": name, "contacts": contacts, **solver, **t, "steps_per_s": rate})
        print(
            f"  {name}: {solver['iterations']} / {solver['ls_iterations']} solver iterations, {contacts} contact"
            f" slots, {fmt(rate)} steps/s (compile {t['compile_s']:.3g} s)"
        )
    return rows


def nominal_replay(mx, n_steps: int):
    """The nominal biped's initial state (C MuJoCo's full physics state) and its MJX torques and
    joint positions over ``n_steps`` steps."""
    base = walker.default_walker()
    state = walker.reset(model.vary(mx, base.body), base)
    _, trace = jax.jit(lambda w: walker.rollout(mx, w, n_steps, save_every=1))(base)
    m = model.load_model()
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(state.data.qpos, np.float64)
    d.qvel[:] = np.asarray(state.data.qvel, np.float64)
    mujoco.mj_forward(m, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, initial, spec)
    return m, initial, np.asarray(trace.torque, np.float64), np.asarray(trace.qpos, np.float64)


def time_rollout(m, initial: np.ndarray, torque: np.ndarray, batch: int, threads: int, repeats: int) -> dict:
    """``mujoco.rollout`` of ``batch`` copies, open loop, with ``threads`` threads."""
    datas = [mujoco.MjData(m) for _ in range(threads)]
    states = np.tile(initial, (batch, 1))
    controls = np.tile(torque[None], (batch, 1, 1))

    def call():
        return mujoco.rollout.rollout(m, datas, states, controls)

    times = []
    for _ in range(repeats + 1):  # the first call warms the thread pool
        start = time.perf_counter()
        state, _ = call()
        times.append(time.perf_counter() - start)
    steps = batch * torque.shape[0]
    return {
        "threads": threads,
        "batch": batch,
        "first_s": times[0],
        "warm_s": min(times[1:]),
        "steps_per_s": steps / min(times[1:]),
        "final_state": state[:, -1],
    }


def main(argv=None) -> int:
    args = parse_args(argv)
    env = environment(steps=args.steps, threads=args.threads)
    print(environment_line(env))
    mx = model.put_model()
    dt = float(mx.opt.timestep)
    print(
        f"MJX planar biped: nq={mx.nq}, 4 sole-floor contacts, {args.steps} steps of {dt * 1e3:g} ms"
        f" ({args.steps * dt:g} s); robustness batches (seed {args.seed}): bodies, gains, periods, pushes"
    )

    m, initial, torque, mjx_qpos = nominal_replay(mx, args.steps)
    steps_agree = min(args.agree_steps, args.steps)
    replay, _ = mujoco.rollout.rollout(m, [mujoco.MjData(m)], initial[None], torque[None, :steps_agree])
    qpos_c = replay[0, :, 1 : 1 + m.nq]
    agree = float(np.max(np.abs(qpos_c[:, :3] - mjx_qpos[:steps_agree, :3])))
    print(f"agreement: C MuJoCo replaying MJX's torques, {steps_agree} steps: max |root x, z, pitch| diff {agree:.3g}")

    rollout_all = time_rollout(m, initial, torque, args.rollout_batch, args.threads, args.repeats)
    rollout_one = time_rollout(m, initial, torque, max(args.rollout_batch // args.threads, 16), 1, args.repeats)
    print(
        f"mujoco.rollout ({mujoco.__version__}), open loop: {args.threads} threads, batch {args.rollout_batch}:"
        f" {fmt(rollout_all['steps_per_s'])} biped-steps/s; 1 thread: {fmt(rollout_one['steps_per_s'])}"
    )

    header = (
        f"{'B':>7} {'first s':>8} {'warm s':>8} {'steps/s':>10} {'bare steps/s':>12} {'ctrl share':>10}"
        f" {'cpg+est':>9} {'x rollout':>9} {'falls':>6}"
    )
    print()
    print(header)
    print("-" * len(header))
    rows = []
    base = walker.with_controller(walker.default_walker(), args.controller)
    estimator = feedback.estimator() if args.controller in ("entrain", "closed") else None
    print(f"controller: {args.controller}" + (f" (phase estimator on {estimator.names})" if estimator else ""))
    for b in args.batch_list:
        batch = robustness.walkers(base, robustness.sample(b, seed=args.seed))
        t = timed_paths(mx, batch, args.steps, args.repeats, b in args.breakdown, estimator)
        full_s = t["full"]["warm_s"]
        bare_s, cpg_s = (t["bare"]["warm_s"], t["cpg"]["warm_s"]) if "bare" in t else (np.nan, np.nan)
        est_s = t["estimator"]["warm_s"] if t.get("estimator") else 0.0
        steps = b * args.steps
        row = {
            "B": b,
            "first_s": t["full"]["first_s"],
            "warm_s": full_s,
            "compile_s": t["full"]["compile_s"],
            "steps_per_s": steps / full_s,
            "bare_steps_per_s": steps / bare_s if "bare" in t else None,
            "cpg_alone_s": cpg_s if "bare" in t else None,
            "controller_share": (full_s - bare_s) / full_s if "bare" in t else None,
            "cpg_share": cpg_s / full_s if "bare" in t else None,
            "estimator_alone_s": est_s if "bare" in t and estimator is not None else None,
            "cpg_and_estimator_share": (cpg_s + est_s) / full_s if "bare" in t else None,
            "ratio_vs_rollout": steps / full_s / rollout_all["steps_per_s"],
            "fall_fraction": float(np.mean(t["fell"])),
        }
        rows.append(row)
        print(
            f"{b:>7} {row['first_s']:>8.3g} {full_s:>8.3g} {fmt(row['steps_per_s']):>10}"
            f" {fmt(steps / bare_s):>12} {(full_s - bare_s) / full_s:>10.1%} {(cpg_s + est_s) / full_s:>9.2%}"
            f" {fmt(row['ratio_vs_rollout']):>9}"
            f" {row['fall_fraction']:>6.2f}"
        )

    ablation = None
    if args.ablation:
        print(f"\nablation: bare mjx.step, batch {args.ablation}, {args.steps} steps")
        ablation = time_ablation(args.ablation, args.steps, args.repeats)

    print()
    on = env["platform"]
    big = [r for r in rows if r["B"] == STEPS_TARGET_B]
    targets = []
    if on == "gpu" and big:
        r = big[0]
        targets += [
            {
                "target": f"biped-steps/s >= {STEPS_TARGET:g} at B = {STEPS_TARGET_B}",
                "verdict": "MET" if r["steps_per_s"] >= STEPS_TARGET else "MISSED",
                "value": f"{r['steps_per_s']:.3g}",
            },
            {
                "target": f">= {RATIO_TARGET:g}x the all-core mujoco.rollout",
                "verdict": "MET" if r["ratio_vs_rollout"] >= RATIO_TARGET else "MISSED",
                "value": f"{r['ratio_vs_rollout']:.3g}x",
            },
            {
                "target": f"CPG and phase estimator share < {CPG_SHARE_TARGET:.0%} ({args.controller})",
                "verdict": "MET" if r["cpg_and_estimator_share"] < CPG_SHARE_TARGET else "MISSED",
                "value": f"{r['cpg_and_estimator_share']:.2%}",
            },
        ]
    else:
        targets.append(
            {
                "target": f"GPU targets at B = {STEPS_TARGET_B}",
                "verdict": "NOT CHECKED",
                "value": f"platform {on}, batches {args.batch_list}",
            }
        )
    report(env, targets)
    if args.json:
        write_json(
            args.json,
            {
                "environment": env,
                "settings": {k: v for k, v in vars(args).items() if k != "json"} | {"timestep_s": dt},
                "agreement_max_abs": agree,
                "rollout_all_cores": {k: v for k, v in rollout_all.items() if k != "final_state"},
                "rollout_one_thread": {k: v for k, v in rollout_one.items() if k != "final_state"},
                "mjx": rows,
                "ablation": ablation,
                "targets": targets,
            },
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
