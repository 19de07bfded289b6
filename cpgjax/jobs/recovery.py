"""``cpgjax recovery``: does the hybrid oscillator recover its rhythm faster? (Pina Filho & Dutra, section 6)

The paper states that the hybrid oscillator "recover[s] the periodicity of the movement faster
than the van der Pol oscillators, using similar parameters", and that the same holds against
Rayleigh oscillators. This job tests it:

* single oscillators (hybrid, van der Pol, Rayleigh) designed by harmonic balance to the same
  amplitude and frequency (the paper's hip: 50 deg at 1 rad/s), compared on two bases:
  ``same_eps`` (van der Pol's eps equals the hybrid's eps, Rayleigh's delta the hybrid's delta)
  and ``equal_total_damping`` (van der Pol's eps and Rayleigh's delta equal the hybrid's
  eps + delta), over a sweep of the damping (hybrid eps = delta, as in the paper's Table 1);
* the paper's 3-oscillator CPG and its van der Pol and Rayleigh counterparts on the same bases.

Each system's limit cycle is found by shooting, its leading Floquet multiplier computed, and an
ensemble of perturbations (common to all systems, in each cycle's own scale) is integrated until
it returns within ``tol`` of the orbit. :func:`compute` returns the numbers, :func:`run` adds
the figures and ``summary.json`` (layout in docs/limit-cycles.md).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from ..design import DesignSpec, design
from ..errors import UsageError
from ..limit_cycle import LimitCycle, asymptotic_phase, find_limit_cycle, perturb, recovery
from ..network import HybridNetwork
from ..plot.recovery import figures
from ..presets import BASES, OSCILLATORS, PAPER_NAMES, dampings, paper_cpg, paper_initial_state
from ..sharding import stack
from ..simulate import simulate
from . import machine_info, mesh_from_args, run_job

__all__ = ["BASES", "TYPES", "Study", "compute", "run"]

TYPES = OSCILLATORS
AMPLITUDE_DEG = 50.0  # the hip's amplitude A9 of Table 2
DEFAULT_DAMPING = 0.1  # the hip's eps = delta of Table 1
DAMPING = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0)  # swept hybrid eps = delta
STEPS = 128  # RK4 steps per period of every flow


def _oscillator(eps: float, delta: float, omega: float) -> HybridNetwork:
    spec = DesignSpec(
        amplitude=[AMPLITUDE_DEG], offset=[0.0], eps=[eps], delta=[delta], ratio=(1,), omega=omega, names=("x",)
    )
    return design(spec)


def _take(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


def _quartiles(times: np.ndarray) -> np.ndarray:
    """Quartiles of recovery times over the last axis, a lane that never recovers (NaN) counting
    as infinitely slow."""
    return np.percentile(np.where(np.isnan(times), np.inf, times), [25, 50, 75], axis=-1)


def _stats(times: np.ndarray, cycle_multiplier: float, period: float, shifts: np.ndarray) -> dict:
    """Median and IQR of recovery times in periods; lanes that never recover count as infinite
    (reported as null when a quantile falls on them)."""
    q25, q50, q75 = _quartiles(times)

    def finite(x):
        return float(x) if np.isfinite(x) else None

    return {
        "median_recovery_periods": finite(q50),
        "iqr_recovery_periods": finite(q75 - q25),
        "floquet_multiplier": float(cycle_multiplier),
        "recovered_fraction": float(np.mean(np.isfinite(times))),
        "period_s": float(period),
        "median_abs_phase_shift_rad": float(np.nanmedian(np.abs(shifts))),
    }


def _ensemble(systems, cycles: LimitCycle, key, size: int, periods: int, tol: float, components=None, mesh=None):
    """Recovery of the same perturbation ensemble (same phases, directions and magnitudes in
    each cycle's scale) for a batch of systems; returns times and shifts, shape (systems, size)."""
    count = cycles.period.shape[0]
    draws = [perturb(_take(cycles, i), key, size, components=components) for i in range(count)]
    states = jnp.concatenate([d.state for d in draws])
    phase0 = jnp.concatenate([d.phase for d in draws])

    def repeat(x):
        return jnp.repeat(x, size, axis=0)

    rec = recovery(
        jax.tree.map(repeat, systems),
        jax.tree.map(repeat, cycles),
        states,
        phase0=phase0,
        periods=periods,
        tol=tol,
        mesh=mesh,
    )
    shape = (count, size)
    return np.asarray(rec.time_periods).reshape(shape), np.asarray(rec.phase_shift).reshape(shape)


@dataclasses.dataclass(frozen=True)
class Study:
    """Everything ``cpgjax recovery`` reports; arrays are numpy."""

    summary: dict
    damping: np.ndarray  # (S,) swept hybrid eps = delta
    sweep: dict  # (basis, kind) -> {"median": (S,), "q25": (S,), "q75": (S,), "multiplier": (S,)}
    orbits: dict  # kind -> (STEPS, 2, 1) orbit at the default damping, basis same_eps (deg, deg/s)
    paths: dict  # kind -> (T, 2, 1) one perturbed trajectory at the default damping
    path_distance: dict  # kind -> (C,) its distance to the orbit (fraction of scale)
    path_periods: np.ndarray  # (C,) times of path_distance in periods
    isochron_grid: tuple  # (x (G,), v (G,)) in deg and deg/s
    isochrons: dict  # kind -> (G, G) asymptotic phase on the grid (NaN where unresolved)
    isochron_orbits: dict  # kind -> (STEPS, 2, 1) orbits of the isochron systems
    isochron_damping: float
    cpg_distance: np.ndarray  # (checks + 1, lanes) distance to the CPG's orbit for a few lanes
    cpg_times: dict  # (basis, kind) -> (size,) recovery periods of the CPG ensemble


def compute(
    *,
    omega: float = 1.0,
    damping: tuple[float, ...] = DAMPING,
    ensemble: int = 512,
    periods: int = 60,
    tol: float = 0.02,
    seed: int = 0,
    isochron_points: int = 61,
    mesh: Mesh | None = None,
) -> Study:
    """Run the comparison (see the module docstring). ``damping`` lists the hybrid's eps = delta
    of the sweep (it must contain the default, 0.1); ``ensemble`` perturbations per system over
    ``periods`` periods; recovered once within ``tol`` (a fraction of the cycle's scale). With
    ``mesh`` (:func:`cpgjax.sharding.batch_mesh`), the cycles and ensembles are split over its
    devices."""
    t_start = time.perf_counter()
    damping = tuple(float(d) for d in damping)
    if DEFAULT_DAMPING not in damping:
        raise UsageError(f"recovery: damping must include the default {DEFAULT_DAMPING}, got {damping}")
    if not omega > 0:
        raise UsageError(f"recovery: omega must be > 0 rad/s, got {omega}")
    key = jax.random.PRNGKey(seed)
    T = 2 * math.pi / omega

    # --- single oscillators: every (kind, basis, damping) in one batch (the hybrid appears once)
    labels = [("hybrid", None, d) for d in damping]
    labels += [(k, b, d) for k in ("vdp", "rayleigh") for b in BASES for d in damping]
    nets = [_oscillator(*dampings(k, b or "same_eps", d, d), omega) for k, b, d in labels]
    systems = stack(nets)
    start = jnp.broadcast_to(jnp.array([[0.8 * AMPLITUDE_DEG], [0.0]]), (len(nets), 2, 1))
    cycles = find_limit_cycle(systems, start, period=T, steps_per_period=STEPS, throw=True, mesh=mesh)
    times, shifts = _ensemble(systems, cycles, key, ensemble, periods, tol, mesh=mesh)
    multiplier = np.asarray(cycles.leading_multiplier)
    period = np.asarray(cycles.period)

    def row(kind, basis, d):
        return labels.index((kind, None if kind == "hybrid" else basis, d))

    comparisons, sweep = {}, {}
    sweep_json = {"damping": list(damping)}
    for basis in BASES:
        comparisons[basis], sweep_json[basis] = {}, {}
        for kind in TYPES:
            idx = [row(kind, basis, d) for d in damping]
            entries = [_stats(times[i], multiplier[i], period[i], shifts[i]) for i in idx]
            sweep_json[basis][kind] = entries
            comparisons[basis][kind] = entries[damping.index(DEFAULT_DAMPING)]
            q25, q50, q75 = _quartiles(times[idx])
            sweep[basis, kind] = {"median": q50, "q25": q25, "q75": q75, "multiplier": multiplier[idx]}

    # --- one perturbed trajectory per kind at the default damping (basis same_eps), for the figure
    orbits, paths, path_distance = {}, {}, {}
    shown = 8  # periods
    for kind in TYPES:
        i = row(kind, "same_eps", DEFAULT_DAMPING)
        cyc, net = _take(cycles, i), _take(systems, i)
        orbits[kind] = np.asarray(cyc.orbit)
        y0 = perturb(cyc, key, 1).state
        dt = float(cyc.period) / STEPS
        run = simulate(net, y0[0], t1=dt * STEPS * shown, ts=dt * np.arange(STEPS * shown + 1), solver="rk4", dt0=dt)
        paths[kind] = np.asarray(run.ys)
        rec = recovery(net, cyc, y0, periods=shown, tol=tol, checks_per_period=32, keep_distance=True)
        path_distance[kind] = np.asarray(rec.distance[:, 0])

    # --- isochrons at a damping where their shapes differ (equal total damping, hybrid eps = 0.5)
    iso_d = 0.5 if 0.5 in damping else max(damping)
    grid_x = np.linspace(-1.6, 1.6, isochron_points) * AMPLITUDE_DEG
    grid_v = np.linspace(-1.6, 1.6, isochron_points) * AMPLITUDE_DEG * omega
    X, V = np.meshgrid(grid_x, grid_v)
    points = np.stack([X.ravel(), V.ravel()], -1)[:, :, None]
    isochrons, iso_orbits = {}, {}
    for kind in TYPES:
        i = row(kind, "equal_total_damping", iso_d)
        cyc = _take(cycles, i)
        phase, left = asymptotic_phase(_take(systems, i), cyc, points, periods=20)
        phase = np.where(np.asarray(left) < tol, np.asarray(phase), np.nan)
        isochrons[kind] = phase.reshape(X.shape)
        iso_orbits[kind] = np.asarray(cyc.orbit)

    # --- the paper's CPG and its van der Pol and Rayleigh counterparts (joint angles perturbed)
    cpg_labels = [("hybrid", None)] + [(k, b) for k in ("vdp", "rayleigh") for b in BASES]
    cpg_nets = [paper_cpg(omega, kind, basis or "same_eps") for kind, basis in cpg_labels]
    cpg_cycles = stack(  # one at a time: one compile serves all five (same shapes)
        [find_limit_cycle(net, paper_initial_state(), period=T, steps_per_period=STEPS, throw=True) for net in cpg_nets]
    )
    cpg_systems = stack(cpg_nets)
    angles = np.arange(3)
    cpg_t, cpg_s = _ensemble(cpg_systems, cpg_cycles, key, ensemble, periods, tol, components=angles, mesh=mesh)
    cpg_mult = np.asarray(cpg_cycles.leading_multiplier)
    cpg_period = np.asarray(cpg_cycles.period)
    paper = _take(cpg_cycles, 0)
    few = perturb(paper, key, 16, components=angles)
    cpg_distance = np.asarray(
        recovery(
            _take(cpg_systems, 0), paper, few.state, periods=min(periods, 20), tol=tol, keep_distance=True
        ).distance
    )
    # one joint displaced at a time (the paper: the hybrid's advantage shows most at the hip)
    per_joint = {
        name: _ensemble(cpg_systems, cpg_cycles, key, ensemble, periods, tol, components=[j], mesh=mesh)
        for j, name in enumerate(PAPER_NAMES)
    }
    cpg_times, cpg_cmp = {}, {}
    joint_cmp = {name: {} for name in PAPER_NAMES}
    for basis in BASES:
        cpg_cmp[basis] = {}
        for name in PAPER_NAMES:
            joint_cmp[name][basis] = {}
        for kind in TYPES:
            i = cpg_labels.index((kind, None if kind == "hybrid" else basis))
            cpg_cmp[basis][kind] = _stats(cpg_t[i], cpg_mult[i], cpg_period[i], cpg_s[i])
            cpg_times[basis, kind] = cpg_t[i]
            for name, (times_j, shifts_j) in per_joint.items():
                joint_cmp[name][basis][kind] = _stats(times_j[i], cpg_mult[i], cpg_period[i], shifts_j[i])
    cpg_summary = dict(cpg_cmp["same_eps"]["hybrid"])
    cpg_summary["floquet_multipliers_abs"] = sorted(map(float, np.abs(np.asarray(paper.multipliers))), reverse=True)
    cpg_summary["comparisons"] = cpg_cmp
    cpg_summary["per_joint"] = joint_cmp

    summary = {
        "claim": (
            "Pina Filho & Dutra, section 6: the hybrid oscillator recovers the periodicity of the movement faster"
            " than van der Pol (and Rayleigh) oscillators using similar parameters"
        ),
        "setup": {
            "amplitude_deg": AMPLITUDE_DEG,
            "omega_rad_s": omega,
            "default_damping": DEFAULT_DAMPING,
            "hybrid_delta_over_eps": 1.0,
            "ensemble": ensemble,
            "periods": periods,
            "tol_fraction_of_scale": tol,
            "perturbation": "uniform phase on the orbit samples, uniform direction of the scaled state, magnitude"
            " uniform in [0.05, 0.5] of the cycle's scale; CPG: joint angles only (all three, and one at a time)",
            "steps_per_period": STEPS,
            "checks_per_period": 16,
            "seed": seed,
        },
        "comparisons": comparisons,
        "sweep": sweep_json,
        "cpg": cpg_summary,
        "findings": _findings(comparisons, sweep, damping, cpg_cmp, joint_cmp),
        "runtime_s": time.perf_counter() - t_start,
        "machine": machine_info(),
    }
    return Study(
        summary=summary,
        damping=np.asarray(damping),
        sweep=sweep,
        orbits=orbits,
        paths=paths,
        path_distance=path_distance,
        path_periods=np.arange(shown * 32 + 1) / 32,
        isochron_grid=(grid_x, grid_v),
        isochrons=isochrons,
        isochron_orbits=iso_orbits,
        isochron_damping=iso_d,
        cpg_distance=cpg_distance,
        cpg_times=cpg_times,
    )


def _ratio(a, b) -> str:
    """``b / a`` as text ("n/a" where a median is censored or zero)."""
    return "n/a" if a is None or b is None or a == 0 else f"{b / a:.2f}x"


def _findings(comparisons: dict, sweep: dict, damping: tuple, cpg: dict, joints: dict) -> list[str]:
    """Sentences read off the numbers: how much longer van der Pol and Rayleigh take to recover
    than the hybrid on each basis, for single oscillators, the CPG, and one displaced joint."""

    def ratio(table, kind):
        return _ratio(table["hybrid"]["median_recovery_periods"], table[kind]["median_recovery_periods"])

    out = []
    for basis, text in (("same_eps", "with the same eps"), ("equal_total_damping", "at equal total damping")):
        for kind, name in (("vdp", "van der Pol"), ("rayleigh", "Rayleigh")):
            ratios = sweep[basis, kind]["median"] / sweep[basis, "hybrid"]["median"]
            by_joint = ", ".join(f"{joint} {ratio(joints[joint][basis], kind)}" for joint in PAPER_NAMES)
            out.append(
                f"{text}, {name} takes {ratio(comparisons[basis], kind)} the hybrid's median recovery time at"
                f" damping {DEFAULT_DAMPING} ({np.nanmin(ratios):.2f}x to {np.nanmax(ratios):.2f}x over damping"
                f" {damping[0]} to {damping[-1]}); in the 3-oscillator CPG {ratio(cpg[basis], kind)}"
                f" (one joint displaced: {by_joint})"
            )
    return out


def run(out: str | Path = "cpgjax-recovery", **kwargs) -> dict:
    """Compute, write the figures and ``summary.json`` to ``out``, and return the summary."""
    return run_job(compute, figures, out, **kwargs)


def main(args) -> dict:
    """``cpgjax recovery``: the summary's headline keys."""
    for key in ("ensemble", "periods"):
        if getattr(args, key) < 1:
            raise UsageError(f"--{key} must be >= 1, got {getattr(args, key)}")
    summary = run(args.out, ensemble=args.ensemble, periods=args.periods, seed=args.seed, mesh=mesh_from_args(args))
    brief = {k: summary[k] for k in ("comparisons", "findings", "runtime_s")}
    brief["cpg"] = {k: v for k, v in summary["cpg"].items() if k != "comparisons"}
    return brief
