#!/usr/bin/env python
"""Benchmark: batches of the preset CPG with cpgjax's fixed-step fast path against scipy.

Integrates N initial states "around the cycle" of :func:`cpgjax.paper_cpg` (degrees, omega = 1
rad/s, one hip cycle T = 2 pi s) over ``--cycles`` hip cycles (default 20) with

* cpgjax: ``simulate(net, y0_batch, t1, solver="rk4", dt0=T/steps_per_cycle, dtype="float32")``,
  saving only the final state (``ts=None``); the first call (compile + run) and the best of
  ``--repeats`` warm calls are timed, compile time = first - warm;
* scipy: ``solve_ivp(method="RK45", rtol=1e-6, atol=1e-6)`` on the same switched system written
  independently in numpy (Pina Filho & Dutra eq. 11, parameter set picked by the sign of the hip
  velocity), in a Python loop over a sample of ``--scipy-samples`` of the same initial states;

in the same process (GUIDE.md section 3, habit 7), and reports trajectories/s, network-steps/s and
the ratio of trajectories/s for every N. The fast path's angles are checked against a float64
reference (``solver="dopri8"``, rtol = atol = 1e-11, event-located switching) on a sample of
lanes over the whole run, against ``--tolerance-deg`` (default 0.1 deg).

Targets (reported, never asserted): ratio >= 1000 at N = 10^4 on CPU; network-steps/s >= 1e10 at
N >= 10^6 on GPU.

    python benchmarks/bench_preset.py --help
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time

import jax

# The reference solution is float64; the fast path still runs in float32 (simulate's dtype=).
jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import cpgjax  # noqa: E402

OMEGA = 1.0  # rad/s: the preset's hip frequency
REF_TOL = 1e-11  # rtol = atol of the float64 reference
SCIPY_TOL = 1e-6  # rtol = atol of the scipy baseline
RATIO_TARGET = 1000.0  # cpgjax / scipy trajectories/s at N = RATIO_TARGET_N on CPU
RATIO_TARGET_N = 10_000
STEPS_TARGET = 1e10  # network-steps/s at N >= STEPS_TARGET_N on GPU
STEPS_TARGET_N = 1_000_000


def write_json(path: str, figures: dict) -> None:
    """Write a benchmark's figures to ``path`` (creating its folder)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(figures, f, indent=2)
    print(f"wrote {path}")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--n", default="1,10,100,1000,10000", help="comma-separated batch sizes N")
    parser.add_argument("--cycles", type=int, default=20, help="hip cycles integrated (T = 2 pi / omega s each)")
    parser.add_argument("--steps-per-cycle", type=int, default=100, help="RK4 steps per hip cycle (dt0 = T / this)")
    parser.add_argument("--repeats", type=int, default=5, help="warm calls timed per N (best is kept)")
    parser.add_argument("--scipy-samples", type=int, default=20, help="trajectories integrated by scipy (timed)")
    parser.add_argument("--accuracy-lanes", type=int, default=16, help="lanes checked against the reference")
    parser.add_argument("--saves-per-cycle", type=int, default=4, help="save times per cycle in the accuracy check")
    parser.add_argument("--tolerance-deg", type=float, default=0.1, help="accuracy threshold on angles (deg)")
    parser.add_argument("--warmup-cycles", type=int, default=30, help="cycles run from paper_initial_state()")
    parser.add_argument("--phase-grid", type=int, default=4096, help="phases of the last warm-up cycle sampled")
    parser.add_argument("--perturb-angle", type=float, default=3.0, help="uniform angle perturbation +- (deg)")
    parser.add_argument("--perturb-velocity", type=float, default=3.0, help="uniform velocity perturbation +- (deg/s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the initial-state draw")
    parser.add_argument("--json", default=None, help="write all figures to this JSON file")
    args = parser.parse_args(argv)
    try:
        args.n_list = sorted({int(s) for s in args.n.split(",") if s.strip()})
    except ValueError:
        parser.error(f"--n must be comma-separated integers, got {args.n!r}")
    if not args.n_list or args.n_list[0] < 1:
        parser.error(f"--n needs batch sizes >= 1, got {args.n!r}")
    for name in ("cycles", "steps_per_cycle", "repeats", "saves_per_cycle", "warmup_cycles", "phase_grid"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.steps_per_cycle % args.saves_per_cycle:
        parser.error(
            f"--saves-per-cycle={args.saves_per_cycle} must divide --steps-per-cycle={args.steps_per_cycle}"
            " (the RK4 path saves on its step grid)"
        )
    if args.scipy_samples < 1 or args.accuracy_lanes < 1:
        parser.error("--scipy-samples and --accuracy-lanes must be >= 1")
    return args


def reference(net, y0, *, t1, ts=None, t0=0.0):
    """The float64 tight-tolerance solution (Dopri8, event-located switches)."""
    return cpgjax.simulate(
        net, y0, t0=t0, t1=t1, ts=ts, solver="dopri8", rtol=REF_TOL, atol=REF_TOL, dtype="float64", throw=False
    )


def draw_initial_states(net, n: int, args, period: float) -> np.ndarray:
    """``n`` states ``(n, 2, n_osc)`` around the cycle, float32-representable float64.

    The preset runs from :func:`cpgjax.paper_initial_state` for ``warmup_cycles``; its last cycle is
    saved on ``phase_grid`` phases, states are picked at uniformly random phases and perturbed
    uniformly in angles and velocities. Phases and perturbations come from separate streams, so
    the first k states do not depend on n.
    """
    t1 = args.warmup_cycles * period
    ts = (args.warmup_cycles - 1) * period + period * np.arange(args.phase_grid) / args.phase_grid
    sol = reference(net, cpgjax.paper_initial_state(), t1=t1, ts=ts)
    cycle = np.asarray(sol.ys)  # (phase_grid, 2, n_osc)
    if int(sol.status) != cpgjax.Status.SUCCESS or not np.all(np.isfinite(cycle)):
        raise RuntimeError(f"warm-up trajectory failed: status {cpgjax.Status(int(sol.status)).name}")
    phase_rng, perturb_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(args.seed).spawn(2))
    index = np.minimum((phase_rng.random(n) * args.phase_grid).astype(np.int64), args.phase_grid - 1)
    scale = np.array([args.perturb_angle, args.perturb_velocity])[:, None]
    y0 = cycle[index] + scale * perturb_rng.uniform(-1.0, 1.0, size=(n, *cycle.shape[1:]))
    # every consumer (float32 fast path, float64 reference, scipy) starts from identical numbers
    return y0.astype(np.float32).astype(np.float64)


# ---------------------------------------------------------------------------------------------
# cpgjax fast path


def run_fast(net, y0, *, t1, dt0, ts=None):
    sol = cpgjax.simulate(net, y0, t1=t1, ts=ts, solver="rk4", dt0=dt0, dtype="float32")
    jax.block_until_ready((sol.ys, sol.status))
    return sol


def time_calls(fn, repeats: int) -> tuple[object, dict]:
    """First call (compile + run) and the best of ``repeats`` warm calls, each ended by
    ``block_until_ready``."""
    start = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - start
    warm = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn())
        warm.append(time.perf_counter() - start)
    return out, {"first_s": first, "warm_s": min(warm), "warm_all_s": warm, "compile_s": first - min(warm)}


def time_fast(net, y0_np: np.ndarray, *, t1: float, dt0: float, repeats: int) -> dict:
    y0 = jax.device_put(jnp.asarray(y0_np, jnp.float32))  # transfer outside the timed calls
    jax.block_until_ready(y0)
    sol, timing = time_calls(lambda: run_fast(net, y0, t1=t1, dt0=dt0), repeats)
    status = np.asarray(sol.status)
    return timing | {
        "failures": int(np.sum(status != cpgjax.Status.SUCCESS)),
        "final": np.asarray(sol.ys[:, -1], np.float64),  # (N, 2, n_osc)
    }


# ---------------------------------------------------------------------------------------------
# scipy baseline: eq. (11) written again in numpy


def numpy_parameters(hybrid) -> dict:
    if getattr(hybrid, "mixed", ()):
        raise ValueError("the baseline implements eq. (11) without mixed-product edges")
    names = ("eps", "p", "delta", "q", "Omega", "offset", "c_velocity", "c_product")
    return {k: np.asarray(getattr(hybrid, k), np.float64) for k in names}


def switched_field(negative: dict, positive: dict, hip: int, phi: float):
    """``f(t, y)`` for solve_ivp with the flat state ``(theta_1..n, theta'_1..n)``: ``negative`` while
    ``cos(phi) theta_hip' + sin(phi) Omega_hip (theta_hip - theta_hip0)`` (``negative``'s Omega
    and offset) is below zero, ``positive`` otherwise."""
    n = negative["eps"].size
    c, s = math.cos(phi), math.sin(phi) * negative["Omega"][hip]
    centre = negative["offset"][hip]

    def field(t, y):
        theta, v = y[:n], y[n:]
        P = negative if c * v[hip] + s * (theta[hip] - centre) < 0 else positive
        x = theta - P["offset"]
        acc = (
            P["eps"] * (1.0 - P["p"] * x**2) * v
            + P["delta"] * (1.0 - P["q"] * v**2) * v
            - P["Omega"] ** 2 * x
            + (P["c_velocity"] * (v[:, None] - v[None, :])).sum(axis=1)
            + P["c_product"] @ (v * x)
        )
        return np.concatenate([v, acc])

    return field


def numpy_field(net):
    """``f(t, y)`` for solve_ivp of a switched network (velocity-scheduled, with its switch phase)."""
    if net.signal != "velocity":
        raise ValueError(f"the baseline implements the velocity-scheduled preset, got signal={net.signal!r}")
    phi = 0.0 if net.switch_phase is None else float(net.switch_phase)
    return switched_field(numpy_parameters(net.negative), numpy_parameters(net.positive), net.signal_index, phi)


def time_scipy(net, y0_np: np.ndarray, *, t1: float) -> dict:
    field = numpy_field(net)
    finals, steps, nfev, per_traj = [], [], [], []
    statuses = []
    start_all = time.perf_counter()
    for y0 in y0_np:
        start = time.perf_counter()
        sol = solve_ivp(field, (0.0, t1), y0.reshape(-1), method="RK45", rtol=SCIPY_TOL, atol=SCIPY_TOL)
        per_traj.append(time.perf_counter() - start)
        statuses.append(int(sol.status))
        steps.append(len(sol.t) - 1)  # accepted steps (no t_eval, no dense output)
        nfev.append(int(sol.nfev))
        finals.append(sol.y[:, -1].reshape(y0.shape))
    total = time.perf_counter() - start_all
    k = len(y0_np)
    return {
        "samples": k,
        "total_s": total,
        "per_traj_s": per_traj,
        "traj_per_s": k / total,
        "accepted_steps": steps,
        "mean_accepted_steps": float(np.mean(steps)),
        "mean_nfev": float(np.mean(nfev)),
        "network_steps_per_s": float(np.sum(steps)) / total,
        "failures": int(np.sum(np.asarray(statuses) != 0)),
        "final": np.asarray(finals),
    }


# ---------------------------------------------------------------------------------------------


def fmt(x: float, digits: int = 3) -> str:
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.{digits - 1}e}"


def load_average() -> list[float] | None:
    """1, 5 and 15 min load averages: other processes on the machine inflate the timings."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def environment(**settings) -> dict:
    """Where a benchmark ran (devices, versions, machine, load) and its ``settings``."""
    devices = jax.devices()
    return {
        "devices": str(devices),
        "platform": devices[0].platform,
        "device_kind": devices[0].device_kind,
        "jax_version": jax.__version__,
        "cpgjax_version": cpgjax.__version__,
        "numpy_version": np.__version__,
        "scipy_version": __import__("scipy").__version__,
        "python": sys.version.split()[0],
        "machine": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        **settings,
        "loadavg_at_start": load_average(),
    }


def report(env: dict, targets: list[dict] = ()) -> None:
    """Print each target (``target``, ``verdict``, ``value``) and record and print the load
    average at the end in ``env``."""
    for t in targets:
        print(f"target: {t['target']}: {t['verdict']} ({t['value']})")
    env["loadavg_at_end"] = load_average()
    print(f"load average at the end: {env['loadavg_at_end']} (timings are wall-clock; other load slows them)")


def environment_line(env: dict) -> str:
    """The one-line summary of :func:`environment` that each benchmark prints first."""
    return (
        f"devices: {env['devices']}  platform: {env['platform']}  jax {env['jax_version']}  cpus: {env['cpu_count']}"
        f"  load average: {env['loadavg_at_start']}"
    )


def main(argv=None) -> int:
    args = parse_args(argv)
    env = environment(steps_per_cycle=args.steps_per_cycle)
    period = 2 * math.pi / OMEGA
    t1 = args.cycles * period
    dt0 = period / args.steps_per_cycle
    n_steps = args.cycles * args.steps_per_cycle
    n_max = args.n_list[-1]
    print(environment_line(env))
    print(
        f"preset paper_cpg(omega={OMEGA}), {args.cycles} hip cycles = {t1:.6g} s; fast path rk4 float32,"
        f" dt0 = T/{args.steps_per_cycle} = {dt0:.6g} s, {n_steps} steps; scipy RK45 rtol=atol={SCIPY_TOL:g}"
    )

    net = cpgjax.paper_cpg(OMEGA)

    start = time.perf_counter()
    y0_all = draw_initial_states(net, max(n_max, args.scipy_samples, args.accuracy_lanes), args, period)
    draw_s = time.perf_counter() - start
    print(
        f"drew {len(y0_all)} initial states (seed {args.seed}, {args.warmup_cycles} warm-up cycles,"
        f" +-{args.perturb_angle:g} deg, +-{args.perturb_velocity:g} deg/s) in {draw_s:.1f} s"
    )

    # --- scipy baseline on the first scipy_samples states (the same for every N)
    scipy = time_scipy(net, y0_all[: args.scipy_samples], t1=t1)
    print(
        f"scipy: {scipy['samples']} trajectories in {scipy['total_s']:.2f} s ->"
        f" {fmt(scipy['traj_per_s'])} traj/s, {fmt(scipy['network_steps_per_s'])} network-steps/s"
        f" (mean {scipy['mean_accepted_steps']:.0f} accepted steps/trajectory), failures {scipy['failures']}"
    )

    # --- accuracy: fast path vs float64 reference on the save grid over all cycles
    rng = np.random.default_rng(np.random.SeedSequence(args.seed).spawn(3)[2])
    first = list(range(min(4, args.scipy_samples, args.accuracy_lanes, len(y0_all))))
    pool = np.arange(len(first), min(n_max, len(y0_all)))
    extra = rng.choice(pool, size=min(args.accuracy_lanes - len(first), pool.size), replace=False) if pool.size else []
    lanes = np.asarray(first + sorted(int(i) for i in extra), np.int64)
    ts = np.linspace(0.0, t1, args.cycles * args.saves_per_cycle + 1)
    start = time.perf_counter()
    ref = reference(net, jnp.asarray(y0_all[lanes]), t1=t1, ts=ts)
    ref_theta = np.asarray(ref.theta)
    ref_s = time.perf_counter() - start
    ref_failures = int(np.sum(np.asarray(ref.status) != cpgjax.Status.SUCCESS))
    fast = run_fast(net, jnp.asarray(y0_all[lanes], jnp.float32), t1=t1, dt0=dt0, ts=ts)
    err = np.abs(np.asarray(fast.theta, np.float64) - ref_theta)  # (lanes, len(ts), n_osc)
    max_err = float(np.nanmax(err)) if np.all(np.isfinite(err)) else float("inf")
    err_by_cycle = [float(np.max(err[:, : 1 + c * args.saves_per_cycle])) for c in range(1, args.cycles + 1)]
    acc_pass = max_err <= args.tolerance_deg
    ref_final = np.asarray(ref.ys[:, -1])  # (lanes, 2, n_osc)
    in_scipy = np.flatnonzero(lanes < args.scipy_samples)
    scipy_err = float(np.max(np.abs(scipy["final"][lanes[in_scipy], 0] - ref_final[in_scipy, 0])))
    print(
        f"accuracy: {len(lanes)} lanes, {len(ts)} save times over {args.cycles} cycles; reference dopri8 float64"
        f" rtol=atol={REF_TOL:g} ({ref_s:.1f} s incl. compile, {ref_failures} failures)"
    )
    print(
        f"  fast path max |theta - theta_ref| = {max_err:.3g} deg"
        f" -> {'PASS' if acc_pass else 'FAIL'} (<= {args.tolerance_deg:g} deg)"
    )
    print(f"  scipy RK45 final-state max |theta - theta_ref| = {scipy_err:.3g} deg ({len(in_scipy)} lanes)")

    # --- fast path sweep over N
    rows = []
    header = (
        f"{'N':>8} {'first s':>9} {'warm s':>9} {'compile s':>9} {'traj/s':>10} {'net-steps/s':>11}"
        f" {'scipy traj/s':>12} {'ratio':>9} {'fails':>5} {'final err deg':>13}"
    )
    print()
    print(header)
    print("-" * len(header))
    for n in args.n_list:
        r = time_fast(net, y0_all[:n], t1=t1, dt0=dt0, repeats=args.repeats)
        check = lanes[lanes < n]
        idx = np.searchsorted(lanes, check) if check.size else check
        final_err = float(np.max(np.abs(r["final"][check, 0] - ref_final[idx, 0]))) if check.size else float("nan")
        row = {
            "N": n,
            "first_s": r["first_s"],
            "warm_s": r["warm_s"],
            "warm_all_s": r["warm_all_s"],
            "compile_s": r["compile_s"],
            "traj_per_s": n / r["warm_s"],
            "network_steps_per_s": n * n_steps / r["warm_s"],
            "ratio_vs_scipy": (n / r["warm_s"]) / scipy["traj_per_s"],
            "failures": r["failures"],
            "final_err_deg": final_err if check.size else None,  # None: no checked lane in this batch
            "final_err_lanes": int(check.size),
        }
        rows.append(row)
        print(
            f"{n:>8} {row['first_s']:>9.3g} {row['warm_s']:>9.3g} {row['compile_s']:>9.3g}"
            f" {fmt(row['traj_per_s']):>10} {fmt(row['network_steps_per_s']):>11}"
            f" {fmt(scipy['traj_per_s']):>12} {fmt(row['ratio_vs_scipy']):>9} {row['failures']:>5}"
            f" {final_err:>13.3g}"
        )
        if row["compile_s"] < 0:
            print(f"  note: N={n}: first call faster than the best warm call: timing noise exceeds compile time")
        del r

    # --- targets
    print()
    targets = []
    on = env["platform"]
    hits = [r for r in rows if r["N"] == RATIO_TARGET_N]
    if on == "cpu":
        if hits:
            ok = hits[0]["ratio_vs_scipy"] >= RATIO_TARGET
            verdict = "MET" if ok else "MISSED"
            detail = f"{hits[0]['ratio_vs_scipy']:.4g}x"
        else:
            verdict, detail = "NOT CHECKED", f"N = {RATIO_TARGET_N} not in the sweep"
    else:
        verdict, detail = "NOT CHECKED", f"CPU target, platform is {on}"
    targets.append(
        {"target": f"ratio >= {RATIO_TARGET:g} at N = {RATIO_TARGET_N} on CPU", "verdict": verdict, "value": detail}
    )
    big = [r for r in rows if r["N"] >= STEPS_TARGET_N]
    if on == "gpu":
        if big:
            best = max(r["network_steps_per_s"] for r in big)
            verdict = "MET" if all(r["network_steps_per_s"] >= STEPS_TARGET for r in big) else "MISSED"
            detail = ", ".join(f"N={r['N']}: {r['network_steps_per_s']:.3g}" for r in big) + f" (best {best:.3g})"
        else:
            verdict, detail = "NOT CHECKED", f"no N >= {STEPS_TARGET_N} in the sweep"
    else:
        verdict, detail = "NOT CHECKED", f"GPU target, platform is {on}"
    targets.append(
        {
            "target": f"network-steps/s >= {STEPS_TARGET:g} at N >= {STEPS_TARGET_N} on GPU",
            "verdict": verdict,
            "value": detail,
        }
    )
    targets.append(
        {
            "target": f"fast path within {args.tolerance_deg:g} deg of the float64 reference over {args.cycles} cycles",
            "verdict": "PASS" if acc_pass else "FAIL",
            "value": f"max error {max_err:.3g} deg",
        }
    )
    report(env, targets)

    if args.json:
        out = {
            "environment": env,
            "settings": {k: v for k, v in vars(args).items() if k not in ("json", "n")}
            | {"t1_s": t1, "dt0_s": dt0, "n_steps": n_steps, "ref_tol": REF_TOL, "scipy_tol": SCIPY_TOL},
            "draw_s": draw_s,
            "scipy": {k: v for k, v in scipy.items() if k != "final"},
            "accuracy": {
                "lanes": lanes.tolist(),
                "save_times": len(ts),
                "max_err_deg": max_err,
                "max_err_deg_up_to_cycle": err_by_cycle,
                "tolerance_deg": args.tolerance_deg,
                "pass": acc_pass,
                "reference_failures": ref_failures,
                "reference_s": ref_s,
                "scipy_final_err_deg": scipy_err,
            },
            "fast_path": rows,
            "targets": targets,
        }
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
