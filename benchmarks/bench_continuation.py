#!/usr/bin/env python
"""Benchmark: the 1:2 tongue of the paper's CPG on a grid, batched shooting against scipy.

The grid: ``--grid`` x ``--grid`` (default 64 x 64) networks, one half of the paper's CPG as a
smooth network (Table 2's first half, ``paper_cpg().negative``; see docs/continuation.md for why
the tongue is taken without the switch), with both knees' ``Omega`` over ``--omega`` and the
hip-to-knee product coupling ``c_product[0,1] = c_product[2,1]`` over ``--coupling``. At each
point: is there a 1:2 locked cycle, and is it stable?

* cpgjax: one batched ``find_limit_cycle`` over the whole grid (float64, ``--steps`` RK4 steps a
  period, ``--settle`` settling periods, Newton shooting on the hip's section, monodromy by
  ``jax.jacfwd``, multipliers): locked where the cycle is found with its period within 1e-3 of
  the hip's 2 pi, stable where its leading multiplier is below 1. Also timed: the brute-force
  rotation numbers of the same grid (``continuation.rotation_number``, ``--periods`` periods).
* scipy: per grid point, ``solve_ivp`` (RK45, ``rtol = atol = --scipy-tol``) settles the same
  ``--settle`` periods, the last two downward crossings of the hip's offset (events) give the guess,
  and a Python Newton loop shoots (finite-difference Jacobian, one ``solve_ivp`` per column), with
  a finite-difference monodromy for the multipliers. Timed on the first ``--scipy-samples`` grid
  points (spread over the grid) on one core and extrapolated to the grid, said so in the output;
  the locked/stable verdicts of both are compared on those points.
* One branch of ``--branch-points`` (default 200) points: ``continue_cycle`` of the same network in
  the knees' ``Omega`` with a fixed step (``step = max_step = --branch-step``), first call and warm.

cpgjax calls are timed as the first call (compile + run) and the best of ``--repeats`` warm calls.
Figures are reported, never asserted. ``--json PATH`` writes them with the environment.

    python benchmarks/bench_continuation.py --help
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import environment, environment_line, fmt, hybrid_field, numpy_parameters, report, time_calls, write_json  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from cpgjax.continuation import continue_cycle, rotation_number  # noqa: E402
from cpgjax.limit_cycle import find_limit_cycle  # noqa: E402
from cpgjax.presets import paper_cpg, paper_initial_state  # noqa: E402

HIP, KNEES = 1, (0, 2)
ESCAPE = 1e3  # deg or deg/s: a trajectory beyond it has left the gait's cycle (amplitudes of tens of deg)


def grid_networks(args):
    base = jax.tree.map(lambda x: x.astype(jnp.float64) if hasattr(x, "dtype") else x, paper_cpg().negative)
    om = np.linspace(*args.omega, args.grid)
    cp = np.linspace(*args.coupling, args.grid)
    O, C = np.meshgrid(om, cp)  # rows: coupling, columns: Omega
    n = O.size
    Omega = jnp.broadcast_to(base.Omega, (n, 3)).at[:, KNEES[0]].set(O.ravel()).at[:, KNEES[1]].set(O.ravel())
    c_product = jnp.broadcast_to(base.c_product, (n, 3, 3))
    c_product = c_product.at[:, KNEES[0], HIP].set(C.ravel()).at[:, KNEES[1], HIP].set(C.ravel())
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape) if hasattr(x, "shape") else x, base)
    batch = eqx.tree_at(lambda b: (b.Omega, b.c_product), batch, (Omega, c_product))
    return base, batch, O.ravel(), C.ravel()


def jax_verdicts(cycles):
    found = np.asarray(cycles.status) == 0
    period = np.asarray(cycles.period)
    locked = found & (np.abs(period - 2 * math.pi) < 1e-3)
    stable = locked & (np.asarray(cycles.leading_multiplier) < 1.0)
    return locked, stable


def scipy_point(net_np: dict, y0: np.ndarray, args) -> tuple[bool, bool, float]:
    """Settle, guess from the section crossings, Newton shooting with a finite-difference Jacobian,
    finite-difference monodromy: (locked, stable, period)."""
    f = hybrid_field(net_np)
    tol = args.scipy_tol
    n = 3
    k = HIP  # the hip's angle, crossing its offset downwards
    value = float(net_np["offset"][k])
    T0 = 2 * math.pi

    def section(t, y):
        return y[k] - value

    section.direction = -1

    def escaped(t, y):  # a Newton iterate thrown off the cycle can blow up; RK45 then crawls
        return ESCAPE - np.max(np.abs(y))

    escaped.terminal = True
    s = solve_ivp(f, (0, args.settle * T0), y0, rtol=tol, atol=tol, events=(section, escaped))
    ev = s.t_events[0]
    if len(ev) < 2:
        return False, False, math.nan
    T = ev[-1] - ev[-2]
    x = s.y_events[0][-1].copy()
    free = [i for i in range(2 * n) if i != k]

    def flow(x, T):
        sol = solve_ivp(f, (0, T), x, rtol=tol, atol=tol, events=escaped)
        return sol.y[:, -1] if sol.status == 0 else np.full_like(x, np.nan)

    def residual(z):
        x = np.empty(2 * n)
        x[free] = z[:-1]
        x[k] = value
        return flow(x, z[-1]) - x

    z = np.concatenate([x[free], [T]])
    for _ in range(10):
        r = residual(z)
        if not np.all(np.isfinite(r)):
            return False, False, math.nan  # the iterate escaped (see ESCAPE)
        if np.max(np.abs(r)) < 1e-6:
            break
        J = np.empty((2 * n, 2 * n))
        for j in range(2 * n):
            h = 1e-6 * max(1.0, abs(z[j]))
            dz = z.copy()
            dz[j] += h
            J[:, j] = (residual(dz) - r) / h
        z = z - np.linalg.lstsq(J, r, rcond=None)[0]
        if not (np.all(np.isfinite(z)) and 0.5 * T0 < z[-1] < 2 * T0):
            return False, False, math.nan  # Newton left the 1:2 cycle's neighbourhood
    ok = np.max(np.abs(residual(z))) < 1e-4
    x = np.empty(2 * n)
    x[free] = z[:-1]
    x[k] = value
    T = z[-1]
    M = np.empty((2 * n, 2 * n))
    base = flow(x, T)
    for j in range(2 * n):
        dx = x.copy()
        dx[j] += 1e-6 * max(1.0, abs(x[j]))
        M[:, j] = (flow(dx, T) - base) / (dx[j] - x[j])
    mult = np.linalg.eigvals(M)
    nontrivial = np.delete(mult, np.argmin(np.abs(mult - 1)))
    locked = bool(ok and abs(T - 2 * math.pi) < 1e-3)
    return locked, bool(locked and np.max(np.abs(nontrivial)) < 1.0), float(T)


def _jax_parts(args, batch, y0, n, figures):
    def shoot():
        return find_limit_cycle(
            batch, y0, dtype="float64", steps_per_period=args.steps, settle_periods=args.settle, reference=HIP
        )

    cycles, t_shoot = time_calls(shoot, args.repeats)
    locked, stable = jax_verdicts(cycles)
    figures["cpgjax_shooting"] = t_shoot | {
        "locked_fraction": float(locked.mean()),
        "stable_fraction": float(stable.mean()),
    }
    print(
        f"cpgjax shooting, {n} points: first {fmt(t_shoot['first_s'])} s, warm {fmt(t_shoot['warm_s'])} s"
        f" ({fmt(n / t_shoot['warm_s'])} points/s); locked {locked.mean():.1%}, stable {stable.mean():.1%}"
    )

    def rotations():
        return rotation_number(
            batch,
            y0,
            numerator=KNEES[0],
            denominator=HIP,
            period=2 * math.pi,
            periods=args.periods,
            settle_periods=args.settle,
        )

    rho, t_rot = time_calls(rotations, args.repeats)
    rho = np.asarray(rho)
    locked_rho = np.abs(rho - 2) < 0.5 / args.periods  # the knee's phase drifts by less than pi
    figures["cpgjax_rotation_grid"] = t_rot | {
        "locked_fraction": float(locked_rho.mean()),
        "agreement_with_shooting_stable": float(np.mean(locked_rho == stable)),
    }
    print(
        f"cpgjax rotation numbers, {n} points x {args.periods + args.settle} periods: warm {fmt(t_rot['warm_s'])} s;"
        f" locked {locked_rho.mean():.1%}, agrees with stable shooting on {np.mean(locked_rho == stable):.1%}"
    )
    figures["_verdicts"] = (locked, stable)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", type=int, default=64)
    ap.add_argument("--omega", type=float, nargs=2, default=(1.985, 2.015), help="knees' Omega range (rad/s)")
    ap.add_argument("--coupling", type=float, nargs=2, default=(0.0005, 0.002), help="hip-to-knee c_product range")
    ap.add_argument("--steps", type=int, default=128)
    ap.add_argument("--settle", type=int, default=30)
    ap.add_argument("--periods", type=int, default=100, help="periods of the rotation-number grid")
    ap.add_argument("--scipy-samples", type=int, default=8)
    ap.add_argument("--scipy-tol", type=float, default=1e-8)
    ap.add_argument("--branch-points", type=int, default=200)
    ap.add_argument("--branch-step", type=float, default=0.004)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--skip-branch", action="store_true")
    ap.add_argument("--skip-scipy", action="store_true")
    ap.add_argument("--skip-jax", action="store_true", help="time the scipy baseline alone (no comparison)")
    ap.add_argument("--json")
    args = ap.parse_args()
    env = environment(**vars(args))
    print(environment_line(env))
    base, batch, O, C = grid_networks(args)
    n = O.size
    y0 = jnp.broadcast_to(paper_initial_state().astype(jnp.float64), (n, 2, 3))
    figures = {"env": env, "grid_points": n}

    if args.skip_jax:
        locked = stable = np.zeros(n, bool)
    else:
        _jax_parts(args, batch, y0, n, figures)
        locked, stable = figures.pop("_verdicts")
    if not args.skip_scipy:
        picks = np.linspace(0, n - 1, args.scipy_samples).round().astype(int)
        y0_np = np.asarray(paper_initial_state(), np.float64).reshape(-1)
        times, agree = [], []
        for i in picks:
            net_i = jax.tree.map(lambda x, i=i: x[i] if hasattr(x, "ndim") and x.ndim else x, batch)
            P = numpy_parameters(net_i)
            start = time.perf_counter()
            lk, st, _ = scipy_point(P, y0_np, args)
            times.append(time.perf_counter() - start)
            print(f"  scipy, grid point {i}: {fmt(times[-1])} s, locked {lk}, stable {st}", flush=True)
            agree.append((lk == locked[i]) and (st == stable[i]))
        per_point = float(np.mean(times))
        extrapolated = per_point * n
        figures["scipy"] = {
            "samples": len(picks),
            "per_point_s": per_point,
            "extrapolated_grid_s": extrapolated,
            "agreement_on_samples": float(np.mean(agree)),
        }
        ratio = extrapolated / figures["cpgjax_shooting"]["warm_s"] if "cpgjax_shooting" in figures else math.nan
        figures["ratio_scipy_over_cpgjax"] = ratio
        print(
            f"scipy solve_ivp + Python shooting: {fmt(per_point)} s/point on {len(picks)} points, extrapolated to"
            f" {n} points: {fmt(extrapolated)} s; ratio {fmt(ratio)}x; verdicts agree on {np.mean(agree):.0%}"
        )
    if not args.skip_branch:
        cycle = find_limit_cycle(
            base, paper_initial_state(), dtype="float64", steps_per_period=args.steps, reference=HIP
        )

        def branch():
            return continue_cycle(
                base,
                cycle,
                "Omega[0],Omega[2]",
                bounds=(1.9, 2.1),
                max_points=args.branch_points,
                step=args.branch_step,
                max_step=args.branch_step,
                reference=HIP,
            )

        b, t_branch = time_calls(branch, args.repeats)
        figures["branch"] = t_branch | {"points": int(b.count), "end": int(b.end)}
        print(
            f"one branch: {int(b.count)} points, first {fmt(t_branch['first_s'])} s, warm {fmt(t_branch['warm_s'])} s"
            f" ({fmt(1e3 * t_branch['warm_s'] / int(b.count))} ms/point) on {env['platform']}"
        )
    report(env)
    if args.json:
        write_json(args.json, figures)


if __name__ == "__main__":
    main()
