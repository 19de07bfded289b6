"""``cpgjax continuation``: branches of the paper's CPG cycle, their bifurcations, the 1:2 tongue.

One parameter (``--param PATH --range A B``): the cycle of the paper's CPG (Pina Filho & Dutra,
eqs. 17-19 with Tables 1-2) is found by shooting and continued both ways from the paper's value
over ``[A, B]`` (two branches, vmapped), with its Floquet multipliers; folds, period doublings and
torus bifurcations are located (:func:`cpgjax.continuation.locate`), and each amplitude along the
branch is set against the forward harmonic balance (the first-harmonic amplitude equations of
:mod:`cpgjax.design` solved for the amplitudes at the branch's frequency), so that the point
where harmonic balance stops being a good guide shows.

Two parameters (``--second PATH --range C D``): for ``--rows`` values of the second parameter,
the locked cycle is continued both ways in the first; the nearest fold or torus point on each side
of the start bounds the region where the 1:2 locked cycle exists (the Arnold tongue). Where both
edges of a row are folds, each edge is then followed as a curve of folds in the two parameters
(:func:`cpgjax.continuation.continue_fold`) across the second range: the tongue, which the other
rows' edges check. A batched brute-force grid of simulations (``--grid`` x ``--grid``) measures
the knee/hip rotation number at each point, as an independent check of the tongue.

The switch: ``--network switched`` (default) continues the paper's switched CPG; the shooting
handles the switch (the RK4 step locates it, so the flow is differentiable with the saltation
matrices). ``negative`` or ``positive`` continues one half's parameter set as a smooth network,
where only the couplings lock knee to hip (the switch itself, changing the knees' parameters at
every hip reversal, forces the knees at the hip's frequency and locks them over a wide range).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..continuation import (
    BranchStatus,
    continue_cycle,
    continue_fold,
    locate,
    rotation_number,
    select_parameter,
)
from ..errors import CpgjaxError, UsageError
from ..limit_cycle import find_limit_cycle
from ..network import HybridNetwork
from ..plot.continuation import figures
from ..presets import TABLE_2, paper_cpg, paper_initial_state
from ..sharding import stack
from . import machine_info, mesh_from_args, run_job

__all__ = ["Study", "compute", "harmonic_balance_amplitudes", "run"]

NETWORKS = ("switched", "negative", "positive")
RATIO = (2, 1, 2)  # the knees at twice the hip's frequency
KNEE, HIP = 0, 1
STEPS = 128  # RK4 steps per period


class NoCycleError(CpgjaxError):
    """The paper's CPG has no cycle to continue at the start."""


@jax.jit
def harmonic_balance_amplitudes(net: HybridNetwork, omega, guess) -> jax.Array:
    """The amplitudes (deg) that the first-harmonic balance of eq. (11) predicts for ``net``
    oscillating at ``omega`` rad/s (knees at 2 omega, phases zero): the solution ``A`` of
    ``(eps + delta) A + C(A) = (eps p + 3 delta q nu^2) A^3 / 4`` per oscillator, ``C`` the
    coupling term of :mod:`cpgjax.design` (Newton from ``guess``; NaN where it fails)."""
    ratio = np.asarray(RATIO, float)
    nu = ratio * omega
    same = (ratio[:, None] == ratio[None, :]).astype(float)
    double = (ratio[:, None] == 2 * ratio[None, :]).astype(float)

    def residual(A, _):
        coupling = jnp.sum(net.c_velocity * (A[:, None] - same * A[None, :]), -1)
        coupling += jnp.sum(net.c_product * double * (ratio[None, :] / ratio[:, None]) * A[None, :] ** 2, -1) / 2
        cubic = (net.eps * net.p + 3 * net.delta * net.q * nu**2) / 4
        return (net.eps + net.delta) * A + coupling - cubic * A**3

    guess = jnp.asarray(guess)
    tol = max(1e-10, 100 * float(jnp.finfo(guess.dtype).eps))  # 1e-10 in float64, ~1e-5 in float32
    sol = optx.root_find(residual, optx.Newton(rtol=tol, atol=tol), guess, max_steps=50, throw=False)
    return jnp.where(sol.result == optx.RESULTS.successful, sol.value, jnp.nan)


def _predicted_half_range(system, omega, guess_negative, guess_positive) -> np.ndarray:
    """Harmonic balance's half-range of each angle: one network's |A|, or for the switched CPG
    the envelope of its two halves (each half's offset +- its balanced amplitude)."""
    if isinstance(system, HybridNetwork):
        return np.abs(np.asarray(harmonic_balance_amplitudes(system, omega, guess_negative)))
    a = np.asarray(harmonic_balance_amplitudes(system.negative, omega, guess_negative))
    b = np.asarray(harmonic_balance_amplitudes(system.positive, omega, guess_positive))
    o_a, o_b = np.asarray(system.negative.offset), np.asarray(system.positive.offset)
    top = np.maximum(o_a + np.abs(a), o_b + np.abs(b))
    bottom = np.minimum(o_a - np.abs(a), o_b - np.abs(b))
    return 0.5 * (top - bottom)


def _network(kind: str):
    cpg = paper_cpg()
    return {"switched": cpg, "negative": cpg.negative, "positive": cpg.positive}[kind]


def _take(tree, i):
    return jax.tree.map(lambda x: x[i] if hasattr(x, "ndim") and x.ndim else x, tree)


def _check_param(system, path: str, name: str):
    from ..continuation import _check_selectors, _get

    try:
        selectors = select_parameter(path)
        _check_selectors(system, selectors, ())
    except ValueError as err:
        raise UsageError(f"{name} {path!r}: {err}") from None
    return selectors, float(_get(system, selectors))


def _set_value(system, path: str, value):
    from ..continuation import _set

    return _set(system, select_parameter(path), jnp.asarray(value))


@dataclasses.dataclass
class Study:
    network: str
    param: str
    range: tuple
    names: tuple
    start: dict
    branch: dict  # numpy arrays per lane (0: increasing, 1: decreasing)
    bifurcations: list
    tongue: dict | None
    summary: dict


def _branch_arrays(branch, system, param: str, lanes: int) -> dict:
    """The branch as numpy arrays (lanes, points), with harmonic balance's prediction (Newton
    from Table 2's amplitudes of each half)."""
    guess = tuple(np.asarray(TABLE_2[half]["amplitude"]) for half in ("half_1", "half_2"))
    out = {k: np.asarray(getattr(branch, k)) for k in ("param", "period", "stable", "status", "count")}
    out["amplitude"] = np.asarray(branch.amplitude)[..., 0, :]  # the angles' half-ranges, (lanes, N, n)
    out["leading"] = np.asarray(branch.leading_multiplier)
    out["multipliers"] = np.asarray(branch.multipliers)
    hb = np.full(out["amplitude"].shape, np.nan)
    for lane in range(lanes):
        for i in range(int(out["count"][lane])):
            s = _set_value(_take(system, lane), param, out["param"][lane, i])
            hb[lane, i] = _predicted_half_range(s, 2 * math.pi / out["period"][lane, i], *guess)
    out["hb_amplitude"] = hb
    return out


def _in_x64(fn):
    """Run ``fn`` with 64-bit JAX, and leave the process's setting as it was (tests and notebooks
    run other work in the same process)."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.enable_x64(True):
            return fn(*args, **kwargs)

    return wrapped


@_in_x64
def compute(
    *,
    param: str,
    value_range: tuple[float, float],
    second: str | None = None,
    second_range: tuple[float, float] | None = None,
    network: str = "switched",
    points: int = 100,
    rows: int = 8,
    grid: int = 16,
    periods: int = 100,
    mesh=None,
) -> Study:
    """The numbers of the job (see the module's docstring); :func:`run` adds the files."""
    if network not in NETWORKS:
        raise UsageError(f"--network must be one of {NETWORKS}, got {network!r}")
    lo, hi = (float(v) for v in value_range)
    if not lo < hi:
        raise UsageError(f"--range must be A B with A < B, got {value_range}")
    for name, v, low in (("--points", points, 2), ("--rows", rows, 2), ("--grid", grid, 2), ("--periods", periods, 10)):
        if int(v) != v or v < low:
            raise UsageError(f"{name} must be an integer >= {low}, got {v}")
    t0 = time.perf_counter()
    system = _network(network)
    system = jax.tree.map(lambda x: x.astype(jnp.float64) if hasattr(x, "dtype") and x.dtype.kind == "f" else x, system)
    _, p0 = _check_param(system, param, "--param")
    if not lo <= p0 <= hi:
        raise UsageError(f"--range {lo} {hi} must contain the paper's value of {param}, {p0}")
    y0 = paper_initial_state()
    cycle = find_limit_cycle(system, y0, dtype="float64", steps_per_period=STEPS, reference=HIP, throw=False)
    if int(cycle.status) != 0:
        raise NoCycleError(
            f"no limit cycle of the {network} CPG at the paper's parameters (status {int(cycle.status)})"
        )
    start = {
        "param": p0,
        "period_s": float(cycle.period),
        "leading_multiplier": float(cycle.leading_multiplier),
        "find_s": time.perf_counter() - t0,
    }
    pair = stack([system, system])
    cycles = stack([cycle, cycle])
    t1 = time.perf_counter()
    branch = continue_cycle(
        pair, cycles, param, bounds=(lo, hi), direction=[1, -1], max_points=points, reference=HIP, mesh=mesh
    )
    jax.block_until_ready(branch.param)
    t_branch = time.perf_counter() - t1
    found = locate(pair, branch)
    arrays = _branch_arrays(branch, pair, param, 2)
    names = system.names
    rel = np.abs(arrays["hb_amplitude"] - arrays["amplitude"]) / np.maximum(arrays["amplitude"], 1e-9)
    summary = {
        "network": network,
        "param": param,
        "range": [lo, hi],
        "start": start,
        "branches": [
            {
                "direction": d,
                "points": int(arrays["count"][lane]),
                "end": BranchStatus(int(arrays["status"][lane, int(arrays["count"][lane]) - 1])).name,
                "param_reached": float(arrays["param"][lane, int(arrays["count"][lane]) - 1]),
                "stable_points": int(np.sum(arrays["stable"][lane])),
            }
            for lane, d in enumerate((1, -1))
        ],
        "bifurcations": [b.as_dict() | {"direction": (1, -1)[b.lane]} for b in found],
        "harmonic_balance": {
            "max_relative_error": {n: float(np.nanmax(rel[..., i])) for i, n in enumerate(names)},
            "at_start": {n: float(arrays["hb_amplitude"][0, 0, i]) for i, n in enumerate(names)},
        },
        "continuation_s": t_branch,
    }
    tongue = None
    if second is not None:
        tongue = _tongue(system, cycle, param, (lo, hi), second, second_range, p0, points, rows, grid, periods, mesh)
        summary["tongue"] = {k: v for k, v in tongue.items() if k not in ("rho", "grid_p", "grid_q")}
    summary["machine"] = machine_info()
    return Study(
        network=network,
        param=param,
        range=(lo, hi),
        names=names,
        start=start,
        branch=arrays,
        bifurcations=found,
        tongue=tongue,
        summary=summary,
    )


def _fold_curves(batch, branch, edge_folds, qs, second, second_range, prange, points) -> dict | None:
    """Both edges of the tongue as fold curves in the two parameters (``continue_fold`` both ways
    from the row nearest the middle of ``second_range`` whose two edges are folds), each from one
    bound of the second parameter to the other (or as far as it goes): ``{"lower": {"first": [...],
    "second": [...], "ends": [...]}, "upper": ...}``, or None without such a row."""
    both = [r for r in range(len(qs)) if (r, "lower") in edge_folds and (r, "upper") in edge_folds]
    both = [r for r in both if edge_folds[r, "lower"].kind == edge_folds[r, "upper"].kind == "fold"]
    if not both:
        return None
    mid = min(both, key=lambda r: abs(qs[r] - 0.5 * sum(second_range)))
    out = {}
    for side in ("lower", "upper"):
        down, up = (
            continue_fold(
                batch,
                branch,
                edge_folds[mid, side],
                second,
                bounds=second_range,
                first_bounds=prange,
                direction=direction,
                max_points=points,
                second_scale=second_range[1] - second_range[0],
                step=0.02,
                max_step=0.05,
            )
            for direction in (-1, 1)
        )
        first = np.concatenate([down.first[::-1], up.first[1:]])
        sec = np.concatenate([down.second[::-1], up.second[1:]])
        out[side] = {
            "first": first.tolist(),
            "second": sec.tolist(),
            "from_row": float(qs[mid]),
            "ends": [down.end.name, up.end.name],
        }
    return out


def _tongue(system, cycle, param, prange, second, second_range, p0, points, rows, grid, periods, mesh) -> dict:
    if second_range is None:
        raise UsageError("--second needs its own --range C D")
    c, d = (float(v) for v in second_range)
    if not c < d:
        raise UsageError(f"the second --range must be C D with C < D, got {second_range}")
    _check_param(system, second, "--second")
    t0 = time.perf_counter()
    qs = np.linspace(c, d, rows)
    nets = [_set_value(system, second, q) for q in qs]
    batch = stack(nets)
    y0 = jnp.broadcast_to(paper_initial_state(), (rows, 2, system.n))
    cycles = find_limit_cycle(batch, y0, dtype="float64", steps_per_period=STEPS, reference=HIP, throw=False)
    ok = np.asarray(cycles.status) == 0
    lower = np.full(rows, np.nan)
    upper = np.full(rows, np.nan)
    kinds_lower = [None] * rows
    kinds_upper = [None] * rows
    edge_folds = {}  # (row, "lower" | "upper") -> the fold located there, a start for its curve
    if ok.any():
        idx = np.flatnonzero(ok)
        lanes = np.concatenate([idx, idx])
        directions = np.concatenate([np.ones(len(idx), int), -np.ones(len(idx), int)])
        two = _take(batch, jnp.asarray(lanes))
        two_cycles = _take(cycles, jnp.asarray(lanes))
        branch = continue_cycle(
            two, two_cycles, param, bounds=prange, direction=directions, max_points=points, reference=HIP, mesh=mesh
        )
        for b in locate(two, branch, kinds=("fold", "torus")):
            row = int(lanes[b.lane])
            if b.param < p0 and not b.param <= lower[row]:
                lower[row], kinds_lower[row] = b.param, b.kind
                edge_folds[row, "lower"] = b
            if b.param > p0 and not b.param >= upper[row]:
                upper[row], kinds_upper[row] = b.param, b.kind
                edge_folds[row, "upper"] = b
    t_cont = time.perf_counter() - t0
    t2 = time.perf_counter()
    curves = _fold_curves(two, branch, edge_folds, qs, second, (c, d), prange, points) if edge_folds else None
    t_curves = time.perf_counter() - t2
    # brute force: rotation numbers of the knee against the hip on a grid
    t1 = time.perf_counter()
    gp = np.linspace(*prange, grid)
    gq = np.linspace(c, d, grid)
    nets = [_set_value(_set_value(system, second, q), param, p) for q in gq for p in gp]
    grid_batch = stack(nets)
    start = jnp.broadcast_to(paper_initial_state(), (grid * grid, 2, system.n))
    rho = rotation_number(
        grid_batch,
        start,
        numerator=KNEE,
        denominator=HIP,
        period=float(cycle.period),
        periods=periods,
        settle_periods=periods,
        mesh=mesh,
    )
    rho = np.asarray(rho).reshape(grid, grid)
    t_grid = time.perf_counter() - t1
    # locked: the knee's phase drifts by less than pi against twice the hip's over the run (a
    # quasi-periodic knee slips by 2 pi (rho - 2) periods; near the tongue's edges the slips slow
    # down, and a run of finite length calls the slowest of them locked)
    locked = np.abs(rho - 2.0) < 0.5 / periods
    # the tongue at the grid's rows: between the fold curves where both were continued, else
    # between the rows' edges (interpolated in the second parameter)
    if curves is not None:
        edges = {side: (np.asarray(v["second"]), np.asarray(v["first"])) for side, v in curves.items()}
    else:
        have = np.isfinite(lower) & np.isfinite(upper)
        edges = {"lower": (qs[have], lower[have]), "upper": (qs[have], upper[have])} if have.sum() >= 2 else None
    inside = np.zeros_like(locked)
    if edges is not None:
        lo_q = np.interp(gq, *edges["lower"], left=np.nan, right=np.nan)
        hi_q = np.interp(gq, *edges["upper"], left=np.nan, right=np.nan)
        inside = (gp[None, :] >= lo_q[:, None]) & (gp[None, :] <= hi_q[:, None])
    agree = float(np.mean(inside == locked))
    rows_vs_curves = None
    if curves is not None:
        diffs = [
            np.abs(np.interp(qs, *edges[side], left=np.nan, right=np.nan) - np.asarray(row_edges))
            for side, row_edges in (("lower", lower), ("upper", upper))
        ]
        diffs = np.concatenate(diffs)
        rows_vs_curves = float(np.nanmax(diffs)) if np.isfinite(diffs).any() else None
    return {
        "second": second,
        "second_range": [c, d],
        "rows": qs.tolist(),
        "start_found": ok.tolist(),
        "lower": lower.tolist(),
        "upper": upper.tolist(),
        "lower_kind": kinds_lower,
        "upper_kind": kinds_upper,
        "continuation_s": t_cont,
        "fold_curves": curves,
        "fold_curves_s": t_curves,
        "tongue_from": "fold curves" if curves is not None else "rows",
        "rows_vs_fold_curves_max_abs": rows_vs_curves,
        "grid_points": grid * grid,
        "grid_periods": periods,
        "grid_s": t_grid,
        "locked_fraction": float(np.mean(locked)),
        "agreement_with_grid": agree,
        "rho": rho,
        "grid_p": gp,
        "grid_q": gq,
    }


def _write_csv(study: Study, out: Path) -> Path:
    path = out / "branch.csv"
    b = study.branch
    names = study.names
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["direction", "index", "param", "period_s"]
            + [f"amplitude_{n}_deg" for n in names]
            + [f"hb_amplitude_{n}_deg" for n in names]
            + ["leading_multiplier", "stable", "status"]
        )
        for lane, d in enumerate((1, -1)):
            for i in range(int(b["count"][lane])):
                w.writerow(
                    [d, i, f"{b['param'][lane, i]:.10g}", f"{b['period'][lane, i]:.10g}"]
                    + [f"{v:.6g}" for v in b["amplitude"][lane, i]]
                    + [f"{v:.6g}" for v in b["hb_amplitude"][lane, i]]
                    + [
                        f"{b['leading'][lane, i]:.6g}",
                        int(b["stable"][lane, i]),
                        BranchStatus(int(b["status"][lane, i])).name,
                    ]
                )
    return path


def _all_figures(study: Study, out: Path) -> list:
    paths = figures(study, out)
    return [*paths, _write_csv(study, out)]


def run(out: str | Path, **kwargs) -> dict:
    """Compute, draw the figures, write ``branch.csv`` and ``summary.json``; returns the summary."""
    return run_job(compute, _all_figures, out, **kwargs)


def main(args) -> dict:
    """``cpgjax continuation``: the brief dict printed by the CLI."""
    ranges = args.range or []
    if len(ranges) not in (1, 2):
        raise UsageError("give --range A B once for --param (and once more for --second)")
    if args.second is None and len(ranges) == 2:
        raise UsageError("a second --range needs --second PATH")
    if args.second is not None and len(ranges) != 2:
        raise UsageError("--second needs its own --range C D (give --range twice)")
    mesh = mesh_from_args(args)
    summary = run(
        args.out,
        param=args.param,
        value_range=tuple(ranges[0]),
        second=args.second,
        second_range=tuple(ranges[1]) if args.second else None,
        network=args.network,
        points=args.points,
        rows=args.rows,
        grid=args.grid,
        periods=args.periods,
        mesh=mesh,
    )
    brief = {
        "network": summary["network"],
        "param": summary["param"],
        "branches": summary["branches"],
        "bifurcations": [(b["kind"], round(b["param"], 6)) for b in summary["bifurcations"]],
    }
    if "tongue" in summary:
        brief["tongue_agreement_with_grid"] = summary["tongue"]["agreement_with_grid"]
    brief["runtime_s"] = summary["runtime_s"]
    return brief
