"""The ``cpgjax search`` job: CMA-ES over a biped controller, per oscillator family and controller.

For every family in ``families`` and controller in ``controllers`` (the same budget and seeds for
each), :mod:`cpgjax.biped.optimise` runs ``generations`` generations of CMA-ES, each one MJX batch
of ``population`` candidates times ``scenarios`` randomised push scenarios, into
``DIR/<family>-<controller>/``: ``history.json`` (a row per finished generation: best and mean
score, walked fraction, the population's median speed and step length, the mean and best
candidate) and ``state.npz`` (the CMA-ES state after them). Both are rewritten (atomically) after
every generation, so an interrupted search keeps its finished generations; run again with the same
settings, it goes on from there, also to more generations than before. ``DIR/config.json``
records the settings that every search in the folder shares: all but the families, the
controllers and the number of generations, with the biped model's fingerprint and the phase
estimator's (which the entraining controllers read). Other settings into the same folder are
refused, naming what differs; other families or controllers are not, so one folder can hold
searches run one at a time or side by side (one process per family and controller, each on its
own core), and a run over all of them then only assembles what they computed.

With ``restarts`` R > 1, each family and controller is searched R times independently: restart
``r`` is the search of seed ``seed + r`` (its CMA-ES draws and its generations' scenarios), all R
in one MJX batch per generation, restart 0 in ``history.json`` / ``state.npz`` and restart ``r``
in ``history-r.json`` / ``state-r.npz`` (so a folder takes more restarts later).

Then the initial mean (the nominal set) and every restart's final mean are evaluated on the same
``held_out`` scenarios (those of ``seed``), from a seed stream no generation draws from: fall
rate with its Wilson 95 % interval, overall and for pushes up to 100 N, mean score, median speed
and step length (reported, never scored). The restart that fell least (then: the higher mean
score) is the set's final mean; its held-out figures are in-sample for that choice. The
evaluation is kept in ``held_out.json`` beside the search's histories and reused while they hold
the same generations and final means. ``DIR/summary.json`` has one entry per search and
``table``: family, controller, held-out fall rates of the initial and the final mean, and each
restart's. ``DIR/searched.json`` holds the final means with their held-out figures, their
convergence curves, each restart's seed, final mean and fall rates, and the settings, in the form
the package ships (:func:`cpgjax.biped.optimise.searched`): copied to
``cpgjax/biped/searched.json``, a run's sets
become the walk and robustness jobs' defaults.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np
from jax.sharding import Mesh

from ..biped import feedback, model, optimise, robustness
from ..biped import walker as W
from ..errors import UsageError
from ..plot.search import figures
from . import atomic_write, check_config, machine_info, mesh_from_args, run_job, strict

#: the columns of each generation that searched.json keeps: the search's convergence curve
CONVERGENCE = ("generation", "best_score", "mean_score", "walked_fraction")


@dataclasses.dataclass(frozen=True)
class Searches:
    """What the job computed: per ``"family-controller"`` its history rows and held-out
    evaluation, and the summary."""

    runs: dict
    summary: dict


def _save_state(path: Path, cma: optimise.CMA, done: int) -> None:
    leaves = [np.asarray(x) for x in jax.tree.leaves(cma.state)]
    atomic_write(path, lambda f: np.savez(f, *leaves, done=done))


def _load_state(path: Path, cma: optimise.CMA) -> int:
    """Restore ``cma``'s state from ``path``; the number of generations it holds (0 without a file)."""
    if not path.exists():
        return 0
    with np.load(path) as f:
        leaves = [f[f"arr_{i}"] for i in range(len(f.files) - 1)]
        done = int(f["done"])
    treedef = jax.tree.structure(cma.state)
    cma.state = jax.tree.unflatten(treedef, [jax.numpy.asarray(x) for x in leaves])
    return done


def _paths(out: Path, restart: int) -> tuple[Path, Path]:
    """Restart ``restart``'s history and CMA-ES state (restart 0: ``history.json``, ``state.npz``)."""
    suffix = "" if restart == 0 else f"-{restart}"
    return out / f"history{suffix}.json", out / f"state{suffix}.npz"


def evaluate_held_out(
    base: W.Walker,
    means: dict[str, dict],
    table: dict,
    *,
    horizon_s: float,
    randomisation: robustness.Randomisation,
    lanes: int,
    mesh: Mesh | None = None,
) -> dict:
    """Each parameter set of ``means`` on every row of ``table``, in batches of ``lanes`` (padded:
    the generations' compiled shape); per set the statistics of the module docstring."""
    names = list(means)
    n = len(table["length"])
    values, rows = optimise.grid({k: np.asarray([means[m][k] for m in names]) for k in means[names[0]]}, table)
    total = len(names) * n
    parts = []
    for start in range(0, total, lanes):
        index = np.arange(start, min(start + lanes, total))
        padded = np.concatenate([index, np.full(lanes - index.size, index[-1])])
        out = optimise.outcomes(
            base,
            {k: v[padded] for k, v in values.items()},
            {k: v[padded] for k, v in rows.items()},
            horizon_s=horizon_s,
            randomisation=randomisation,
            mesh=mesh,
        )
        parts.append({k: v[: index.size] for k, v in out.items()})
    out = {k: np.concatenate([p[k] for p in parts]).reshape(len(names), n) for k in parts[0]}
    low = table["push_force_n"] <= robustness.LOW_PUSH_N
    result = {}
    for i, name in enumerate(names):
        fell = out["fell"][i]
        step = out["step_length_m"][i]
        result[name] = {
            "parameters": means[name],
            "scenarios": int(n),
            "fall_rate": float(fell.mean()),
            "fall_rate_wilson95": robustness.wilson(int(fell.sum()), n),
            "pushes_up_to_100n": int(low.sum()),
            "fall_rate_up_to_100n": float(fell[low].mean()) if low.any() else None,
            "fall_rate_up_to_100n_wilson95": robustness.wilson(int(fell[low].sum()), int(low.sum())),
            "mean_score": float(out["score"][i].mean()),
            "median_speed_m_s": float(np.nanmedian(out["speed_m_s"][i])),
            "median_step_length_m": float(np.nanmedian(step)) if np.isfinite(step).any() else None,
            "fell": fell.astype(int).tolist(),
        }
    return result


def _chosen(restarts: list[dict]) -> int:
    """The restart whose final mean fell least on the held-out scenarios (then the higher mean score)."""
    return min(range(len(restarts)), key=lambda r: (restarts[r]["fall_rate"], -restarts[r]["mean_score"]))


def search_one(
    out: Path,
    family: str,
    controller: str,
    *,
    population: int,
    generations: int,
    restarts: int,
    scenarios: int,
    horizon_s: float,
    held_out: int,
    seed: int,
    std_init: float,
    randomisation: robustness.Randomisation,
    progress: bool = True,
    mesh: Mesh | None = None,
) -> dict:
    """One family and controller into ``out``: ``restarts`` independent searches (restart ``r``
    with seed ``seed + r``), one batch per generation, each resumed where it holds finished
    generations."""
    out.mkdir(parents=True, exist_ok=True)
    base = optimise.base_walker(family, controller)
    box = optimise.space(controller)
    start = optimise.initial_mean(base, box)
    seeds = [seed + r for r in range(restarts)]
    cmas = [optimise.CMA(box, population, start, std_init=std_init, seed=s) for s in seeds]
    done, histories = [], []
    for r, cma in enumerate(cmas):
        history_path, state_path = _paths(out, r)
        done.append(_load_state(state_path, cma))
        history = json.loads(history_path.read_text())[: done[r]] if history_path.exists() else []
        if len(history) != done[r]:
            raise UsageError(
                f"search: {history_path} holds {len(history)} history rows for {done[r]} generations; use another --out"
            )
        histories.append(history)
    computed = 0
    t0 = time.perf_counter()
    for generation in range(min(done), generations):
        active = [r for r in range(restarts) if done[r] == generation]
        rows = optimise.run_generation(
            [cmas[r] for r in active],
            base,
            generation,
            scenarios=scenarios,
            horizon_s=horizon_s,
            randomisation=randomisation,
            seeds=[seeds[r] for r in active],
            mesh=mesh,
        )
        for r, row in zip(active, rows, strict=True):
            row["wall_s"] = time.perf_counter() - t0
            histories[r].append(row)
            history_path, state_path = _paths(out, r)
            text = json.dumps(histories[r], indent=1).encode()
            atomic_write(history_path, lambda f, text=text: f.write(text))
            _save_state(state_path, cmas[r], generation + 1)
            done[r] += 1
            if progress:
                print(
                    f"search {family}-{controller} restart {r}: generation {generation} best {row['best_score']:.3f} "
                    f"mean {row['mean_score']:.3f} walked {row['walked_fraction']:.2f}",
                    flush=True,
                )
        computed += len(active)
    search_s = time.perf_counter() - t0
    finals = [cma.current_mean() for cma in cmas]
    held_path = out / "held_out.json"
    kept = json.loads(held_path.read_text()) if held_path.exists() else None
    lengths = [len(h) for h in histories]
    if not (
        kept
        and kept["generations"] == lengths
        and [one["parameters"] for one in kept["evaluation"]["restarts"]] == finals
    ):
        table = optimise.held_out(held_out, randomisation, seed)
        t1 = time.perf_counter()
        means = {"initial": start} | {f"restart{r}": final for r, final in enumerate(finals)}
        sets = evaluate_held_out(
            base,
            means,
            table,
            horizon_s=horizon_s,
            randomisation=randomisation,
            lanes=restarts * population * scenarios,
            mesh=mesh,
        )
        each = [sets[f"restart{r}"] | {"seed": seeds[r]} for r in range(restarts)]
        chosen = _chosen(each)
        evaluation = {"initial": sets["initial"], "final": each[chosen], "chosen_restart": chosen, "restarts": each}
        kept = {"generations": lengths, "held_out_s": time.perf_counter() - t1, "evaluation": evaluation}
        text = json.dumps(strict(kept), allow_nan=False)
        atomic_write(held_path, lambda f: f.write(text.encode()))
        kept = json.loads(text)  # as a resumed run reads it back
    evaluation = kept["evaluation"]
    chosen = evaluation["chosen_restart"]
    return {
        "family": family,
        "controller": controller,
        "generations": len(histories[chosen]),
        "restarts": restarts,
        "chosen_restart": chosen,
        "initial_mean": start,
        "final_mean": finals[chosen],
        "computed_generations_this_run": computed,
        "search_s": search_s,
        "held_out_s": kept["held_out_s"],
        "history": histories[chosen],
        "histories": histories,
        "held_out": evaluation,
    }


def _without_lanes(run: dict) -> dict:
    """A search's summary entry: no history rows, no per-scenario outcomes (they stay in its folder)."""
    held = run["held_out"]
    clean = lambda one: {k: v for k, v in one.items() if k != "fell"}  # noqa: E731
    return {k: v for k, v in run.items() if k not in ("history", "histories")} | {
        "held_out": held
        | {"initial": clean(held["initial"]), "final": clean(held["final"])}
        | {"restarts": [clean(one) for one in held["restarts"]]}
    }


def _split(value, allowed, what) -> list[str]:
    items = list(allowed) if value == "all" else [v.strip() for v in str(value).split(",") if v.strip()]
    bad = [v for v in items if v not in allowed]
    if not items or bad:
        raise UsageError(f"search: {what} {value!r} is not 'all' or a comma list of {', '.join(allowed)}")
    return items


def compute(
    out: str | Path,
    *,
    families="hybrid",
    controllers="open",
    population: int = 16,
    generations: int = 8,
    restarts: int = 1,
    scenarios: int = 4,
    horizon_s: float = 6.0,
    held_out: int = 64,
    seed: int = 0,
    std_init: float = 0.15,
    randomisation: robustness.Randomisation | None = None,
    progress: bool = True,
    mesh: Mesh | None = None,
) -> Searches:
    """Run (or resume) every search into ``out`` and evaluate each on the held-out scenarios."""
    r = robustness.Randomisation() if randomisation is None else randomisation
    families = _split(families, optimise.FAMILIES, "family")
    controllers = _split(controllers, tuple(W.CONTROLLERS), "controller")
    if population < 4 or population % 2 or min(generations, restarts, scenarios, held_out) < 1:
        raise UsageError(
            f"search: population={population} (even, >= 4), generations={generations}, restarts={restarts},"
            f" scenarios={scenarios} and held_out={held_out} (>= 1) out of range"
        )
    if not horizon_s > 0:
        raise UsageError(f"search: horizon_s={horizon_s} must be > 0 (tracking is scored after {W.SETTLE_S} s)")
    if not 0 < std_init <= 1:
        raise UsageError(f"search: std_init={std_init} must be in (0, 1] (a share of each parameter's range)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    shared = {  # every search of the folder: not the families, controllers, generations or restarts
        "population": population,
        "scenarios": scenarios,
        "horizon_s": horizon_s,
        "held_out": held_out,
        "seed": seed,
        "std_init": std_init,
        "model": model.fingerprint(),
        "estimator": feedback.fingerprint(),
        "randomisation": dataclasses.asdict(r),
    }
    check_config(out, shared, "search")
    settings = {
        "families": families,
        "controllers": controllers,
        **shared,
        "generations": generations,
        "restarts": restarts,
    }
    runs = {}
    for family in families:
        for controller in controllers:
            runs[f"{family}-{controller}"] = search_one(
                out / f"{family}-{controller}",
                family,
                controller,
                population=population,
                generations=generations,
                restarts=restarts,
                scenarios=scenarios,
                horizon_s=horizon_s,
                held_out=held_out,
                seed=seed,
                std_init=std_init,
                randomisation=r,
                progress=progress,
                mesh=mesh,
            )
    table = [
        {
            "family": run["family"],
            "controller": run["controller"],
            **{
                f"{which}_{key}": run["held_out"][which][key]
                for which in ("initial", "final")
                for key in ("fall_rate", "fall_rate_wilson95", "fall_rate_up_to_100n", "mean_score")
            },
            "final_median_speed_m_s": run["held_out"]["final"]["median_speed_m_s"],
            "final_median_step_length_m": run["held_out"]["final"]["median_step_length_m"],
            "chosen_restart": run["chosen_restart"],
            "restart_fall_rates": [one["fall_rate"] for one in run["held_out"]["restarts"]],
            "restart_fall_rates_up_to_100n": [one["fall_rate_up_to_100n"] for one in run["held_out"]["restarts"]],
        }
        for run in runs.values()
    ]
    summary = {
        "settings": settings,
        "table": table,
        "searches": {k: _without_lanes(v) for k, v in runs.items()},
        "machine": machine_info(),
    }
    shipped = {"settings": settings, "machine": summary["machine"], "sets": {}}
    for name, one in summary["searches"].items():
        final = one["held_out"]["final"]
        shipped["sets"].setdefault(one["family"], {})[one["controller"]] = {
            "parameters": one["final_mean"],
            "generations": one["generations"],
            "convergence": [{k: row[k] for k in CONVERGENCE} for row in runs[name]["history"]],
            "held_out": {k: v for k, v in final.items() if k not in ("parameters", "mean_score")},
            "restarts": [
                {k: v for k, v in each.items() if k in ("seed", "parameters", "fall_rate", "fall_rate_up_to_100n")}
                for each in one["held_out"]["restarts"]
            ],
        }
    text = json.dumps(strict(shipped), indent=1, allow_nan=False).encode()
    atomic_write(out / "searched.json", lambda f: f.write(text))
    return Searches(runs=runs, summary=summary)


def run(out: str | Path = "cpgjax-search", **kwargs) -> dict:
    """Compute (or resume) the searches, draw the figures and write ``summary.json``."""
    return run_job(lambda **kw: compute(out, **kw), figures, out, **kwargs)


def main(args) -> dict:
    """``cpgjax search``: the held-out table."""
    summary = run(
        args.out,
        families=args.family,
        controllers=args.controller,
        population=args.population,
        generations=args.generations,
        restarts=args.restarts,
        scenarios=args.scenarios,
        horizon_s=args.horizon,
        held_out=args.held_out,
        seed=args.seed,
        mesh=mesh_from_args(args),
    )
    return {k: summary[k] for k in ("table", "runtime_s")}
