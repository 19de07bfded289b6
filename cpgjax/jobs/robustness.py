"""The ``cpgjax robustness`` job: fall rates of CPG-driven bipeds under pushes, by push and by oscillator.

``n`` scenarios are drawn from one seed (:func:`cpgjax.biped.robustness.sample`: body, gains,
stride period, initial errors, and a push over gait phase, magnitude and direction) of the
held-out stream (:func:`cpgjax.biped.optimise.held_out`, which no search generation draws from),
and each is rolled out with three CPGs: the paper's hybrid one and its van der Pol and Rayleigh
counterparts (:func:`cpgjax.presets.paper_cpg`, basis ``equal_total_damping``), under one
controller (``controller``: :data:`cpgjax.biped.walker.CONTROLLERS`, default the hybrid's best
measured, :func:`cpgjax.biped.optimise.best_controller`; the entrainment's phase estimator,
trained on the hybrid biped's walk, reads every family's sensors), each family with its own
``gains``: ``"searched"``, the shipped search's set of that family and controller
(:func:`cpgjax.biped.optimise.searched_walker`), or ``"nominal"``, the same nominal set for all.
With the default seed the scenarios are the search's held-out ones, so the hybrid's fall rate
there is the search's held-out figure, redone. MJX batches of ``batch_size`` scenarios times
three. Every finished batch is appended to ``DIR/results.csv``
(one row per rollout: its scenario and its :class:`~cpgjax.biped.walker.Outcome`) and flushed, so
an interrupted study keeps what it finished; run again with the same settings, it redraws the
same scenarios and does only the rows missing from the file. ``DIR/config.json`` records the
settings (the parameter sets, the biped model's fingerprint, and where the controller entrains,
the phase estimator's); a run with other settings into the same folder is refused, naming what differs.

``DIR/summary.json`` holds ``n`` (scenarios per oscillator), ``rollouts``, ``fall_rate`` (all
rollouts), ``fall_rate_by_oscillator``, per oscillator its fall rate with a Wilson 95 % interval,
overall and for pushes up to 100 N, the sweeps of fall rate against push magnitude, gait
phase and direction per oscillator, recovery times, and ``paired``: the families against each
other on the same scenarios (:func:`cpgjax.biped.robustness.paired`, McNemar's test); the figures
show the sweeps. :func:`compare` pairs two finished studies on the same scenarios, e.g. the
open and the closed loop.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from tqdm.auto import tqdm

from ..biped import feedback, model, optimise, robustness, walker
from ..errors import UsageError
from ..plot.robustness import figures
from ..presets import OSCILLATORS
from ..sharding import agree
from . import check_config, machine_info, mesh_from_args, run_job

FORCE_BINS = 8
PHASE_BINS = 8
DIRECTIONS = {"forward": 0.0, "up": math.pi / 2, "backward": math.pi, "down": -math.pi / 2}
OUTCOMES = ("fell", "t_fall", "duration_s", "distance_m", "speed_m_s", "step_length_m", "recovery_s")
HEADER = ("index", "oscillator", *robustness.COLUMNS, *OUTCOMES)


@dataclasses.dataclass(frozen=True)
class Study:
    """The finished results (numpy columns of ``results.csv``, sorted by oscillator and index)
    and the summary."""

    results: dict
    summary: dict


def _config(n, seed, duration_s, controller, gains, randomisation) -> dict:
    return {
        "n": n,
        "seed": seed,
        "scenarios": "held_out",
        "duration_s": duration_s,
        "controller": controller,
        "gains": gains,
        # the sets themselves: a rerun after the shipped sets changed is refused, not mixed
        "parameters": {k: optimise.searched_parameters(k, controller) for k in OSCILLATORS}
        if gains == "searched"
        else None,
        "oscillators": list(OSCILLATORS),
        "basis": optimise.BASIS,
        "model": model.fingerprint(),
        "estimator": feedback.fingerprint() if walker.entrains(controller) else None,
        "randomisation": dataclasses.asdict(randomisation),
    }


def _read(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _columns(rows: list[dict]) -> dict:
    columns = {k: np.asarray([r[k] for r in rows]) for k in HEADER}
    for k in HEADER:
        if k == "oscillator":
            continue
        columns[k] = columns[k].astype(float)
    columns["index"] = columns["index"].astype(int)
    columns["fell"] = columns["fell"].astype(bool)
    return columns


def compute(
    out: str | Path,
    *,
    n: int = 512,
    seed: int = 0,
    batch_size: int = 256,
    duration_s: float = 8.0,
    controller: str | None = None,
    gains: str = "searched",
    randomisation: robustness.Randomisation | None = None,
    progress: bool = True,
    mesh: Mesh | None = None,
) -> Study:
    """Run (or finish) the study into ``out`` (module docstring) and summarise it; with ``mesh``
    (:func:`cpgjax.sharding.batch_mesh`), each batch is split over its devices."""
    r = robustness.Randomisation() if randomisation is None else randomisation
    controller = optimise.best_controller() if controller is None else controller
    if controller not in walker.CONTROLLERS:
        raise UsageError(f"robustness: controller must be one of {', '.join(walker.CONTROLLERS)}, got {controller!r}")
    if gains not in optimise.GAINS:
        raise UsageError(f"robustness: gains must be one of {', '.join(optimise.GAINS)}, got {gains!r}")
    if n < 1 or batch_size < 1:
        raise UsageError(f"robustness: n={n} and batch_size={batch_size} must be >= 1")
    if not duration_s > r.after_s:
        raise UsageError(f"robustness: duration_s={duration_s} must exceed the push's earliest time {r.after_s} s")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = _config(n, seed, duration_s, controller, gains, r)
    check_config(out, config, "robustness")
    path = out / "results.csv"
    finished = {(int(row["index"]), row["oscillator"]) for row in _read(path)}
    left = agree(np.asarray([any((i, k) not in finished for k in OSCILLATORS) for i in range(n)]))
    todo = np.flatnonzero(left).tolist()
    table = optimise.held_out(n, r, seed)
    bases = {oscillator: optimise.walker_for(oscillator, controller, gains) for oscillator in OSCILLATORS}
    run = _runner(round(duration_s / TIMESTEP_S), mesh, walker.entrains(controller))
    size = min(batch_size, n)

    new_file = not path.exists()
    t0 = time.perf_counter()
    with path.open("a", newline="") as f, tqdm(total=len(todo), disable=not progress, desc="scenarios") as bar:
        writer = csv.writer(f)
        if new_file:
            writer.writerow(HEADER)
        for start in range(0, len(todo), size):
            chunk = todo[start : start + size]
            rows = np.asarray(chunk + [chunk[-1]] * (size - len(chunk)))  # padded: one compiled shape
            part = {k: v[rows] for k, v in table.items()}
            batch = jax.tree.map(
                lambda *x: jnp.concatenate(x), *[robustness.walkers(bases[k], part, r) for k in OSCILLATORS]
            )
            result = {k: np.asarray(v) for k, v in run(batch)._asdict().items()}
            for j, oscillator in enumerate(OSCILLATORS):
                for m, index in enumerate(chunk):
                    if (index, oscillator) in finished:
                        continue
                    lane = j * size + m
                    scenario = [f"{table[c][index]:.9g}" for c in robustness.COLUMNS]
                    outcome = [f"{result[c][lane]:.9g}" if c != "fell" else int(result[c][lane]) for c in OUTCOMES]
                    writer.writerow([index, oscillator, *scenario, *outcome])
            f.flush()
            os.fsync(f.fileno())
            bar.update(len(chunk))
    compute_s = time.perf_counter() - t0
    rows = [row for row in _read(path) if int(row["index"]) < n]
    results = _columns(rows)
    summary = summarise(results, n)
    summary.update(
        {
            "settings": config,
            "computed_rollouts_this_run": 3 * len(todo),
            "compute_s": compute_s,
            "machine": machine_info(),
        }
    )
    return Study(results=results, summary=summary)


TIMESTEP_S = float(model.load_model().opt.timestep)


@functools.cache
def _runner(n_steps: int, mesh: Mesh | None, with_estimator: bool = False):
    """The compiled rollout of ``n_steps`` to outcomes (one per process: a resumed study reuses it),
    with the entrainment's phase estimator where the controller has it."""
    mx = model.put_model()
    estimator = feedback.estimator() if with_estimator else None
    return jax.jit(
        lambda batch: walker.outcome(walker.rollout(mx, batch, n_steps, mesh=mesh, estimator=estimator)[0], batch)
    )


def _rate(fell: np.ndarray) -> float | None:
    return float(np.mean(fell)) if fell.size else None


def _binned(values: np.ndarray, fell: np.ndarray, edges: np.ndarray) -> list:
    which = np.clip(np.digitize(values, edges) - 1, 0, len(edges) - 2)
    return [_rate(fell[which == b]) for b in range(len(edges) - 1)]


def sweep_edges(results: dict) -> tuple[np.ndarray, np.ndarray]:
    """The bin edges of the push-magnitude (N) and gait-phase (rad) sweeps."""
    force = results["push_force_n"]
    high = float(np.max(force)) if force.size else 1.0
    return np.linspace(0.0, max(high, 1e-9), FORCE_BINS + 1), np.linspace(0.0, 2 * math.pi, PHASE_BINS + 1)


def _direction_of(angle: np.ndarray) -> np.ndarray:
    """The nearest of :data:`DIRECTIONS` (index) of push directions (rad)."""
    centres = np.asarray(list(DIRECTIONS.values()))
    gap = np.abs(np.angle(np.exp(1j * (angle[:, None] - centres[None, :]))))
    return np.argmin(gap, axis=1)


def _fell_by_index(results: dict, oscillator: str, n: int) -> np.ndarray | None:
    """``oscillator``'s falls by scenario index ``0..n-1``; None while a row is missing."""
    mine = (results["oscillator"] == oscillator) & (results["index"] < n)
    if len(set(results["index"][mine].tolist())) != n:
        return None
    out = np.zeros(n, bool)
    out[results["index"][mine]] = results["fell"][mine]
    return out


def compare(a: str | Path, b: str | Path) -> dict:
    """Two finished studies on the same scenarios (another controller or set), family by family:
    :func:`cpgjax.biped.robustness.paired` of ``a``'s falls against ``b``'s (``only_a``: the
    scenarios that fell in ``a`` only). Studies whose scenarios differ (``n``, ``seed``,
    ``duration_s`` or the randomisation) are refused, naming the setting."""
    studies = []
    for folder in (Path(a), Path(b)):
        if not (folder / "config.json").exists() or not (folder / "results.csv").exists():
            raise UsageError(f"robustness compare: {folder} holds no finished study (config.json, results.csv)")
        studies.append((json.loads((folder / "config.json").read_text()), _columns(_read(folder / "results.csv"))))
    (config_a, results_a), (config_b, results_b) = studies
    for key in ("n", "seed", "scenarios", "duration_s", "randomisation"):
        if config_a.get(key) != config_b.get(key):
            raise UsageError(
                f"robustness compare: the studies' scenarios differ in {key}: {config_a.get(key)!r} in {a},"
                f" {config_b.get(key)!r} in {b}"
            )
    n = config_a["n"]
    out = {}
    for oscillator in OSCILLATORS:
        fell = [_fell_by_index(results, oscillator, n) for results in (results_a, results_b)]
        if any(f is None for f in fell):
            raise UsageError(f"robustness compare: {oscillator}'s {n} rows are not all in {a} and {b}; finish both")
        out[oscillator] = robustness.paired(*fell)
    return out


def summarise(results: dict, n: int) -> dict:
    """The summary of the finished rows (module docstring)."""
    force_edges, phase_edges = sweep_edges(results)
    by_index = {k: _fell_by_index(results, k, n) for k in OSCILLATORS}
    by = {}
    for oscillator in OSCILLATORS:
        mine = results["oscillator"] == oscillator
        fell = results["fell"][mine]
        recovery = results["recovery_s"][mine]
        direction = _direction_of(results["push_direction_rad"][mine])
        low = results["push_force_n"][mine] <= robustness.LOW_PUSH_N
        by[oscillator] = {
            "rollouts": int(mine.sum()),
            "fall_rate": _rate(fell),
            "fall_rate_wilson95": robustness.wilson(int(fell.sum()), fell.size),
            "pushes_up_to_100n": int(low.sum()),
            "fall_rate_up_to_100n": _rate(fell[low]),
            "fall_rate_up_to_100n_wilson95": robustness.wilson(int(fell[low].sum()), int(low.sum())),
            "fall_rate_by_force": _binned(results["push_force_n"][mine], fell, force_edges),
            "fall_rate_by_phase": _binned(results["push_phase_rad"][mine], fell, phase_edges),
            "fall_rate_by_direction": {d: _rate(fell[direction == i]) for i, d in enumerate(DIRECTIONS)},
            "recovered_fraction_of_standing": _rate(np.isfinite(recovery[~fell])),
            "median_recovery_s": float(np.nanmedian(recovery)) if np.isfinite(recovery).any() else None,
            "median_distance_m": float(np.median(results["distance_m"][mine])) if mine.any() else None,
        }
    return {
        "n": n,
        "rollouts": int(results["fell"].size),
        # the families against each other, scenario by scenario (where both have every row)
        "paired": {
            f"{a}-{b}": robustness.paired(by_index[a], by_index[b])
            for i, a in enumerate(OSCILLATORS)
            for b in OSCILLATORS[i + 1 :]
            if by_index[a] is not None and by_index[b] is not None
        },
        "fall_rate": _rate(results["fell"]),
        "fall_rate_by_oscillator": {k: v["fall_rate"] for k, v in by.items()},
        "force_bins_n": force_edges.tolist(),
        "phase_bins_rad": phase_edges.tolist(),
        "by_oscillator": by,
    }


def run(out: str | Path = "cpgjax-robustness", **kwargs) -> dict:
    """Compute (or resume) the study, draw the figures and write ``summary.json``."""
    return run_job(functools.partial(compute, out), figures, out, **kwargs)


def main(args) -> dict:
    """``cpgjax robustness``: the summary's headline keys."""
    summary = run(
        args.out,
        n=args.n,
        seed=args.seed,
        batch_size=args.batch_size,
        duration_s=args.duration,
        controller=args.controller,
        gains=args.gains,
        mesh=mesh_from_args(args),
    )
    return {k: summary[k] for k in ("n", "rollouts", "fall_rate", "fall_rate_by_oscillator", "runtime_s")}
