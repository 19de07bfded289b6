"""The gait optimiser: evosax's CMA-ES over controller parameters, each generation one MJX batch.

One search is one oscillator family (hybrid, van der Pol, Rayleigh: :func:`base_walker`) and one
controller (:data:`cpgjax.biped.walker.CONTROLLERS`), over the box :func:`space` of that
controller: the stride period, the initial speed, the PD and balance gains, and the gains of the
controller's feedback pathways. CMA-ES (Hansen 2016, evosax's ``CMA_ES``) runs in the unit cube
of that box (clipped to it), from the mean of :func:`initial_mean` (the nominal set) with a
step size ``std_init`` in cube units.

Each generation draws ``scenarios`` rows of :func:`cpgjax.biped.robustness.sample` (bodies,
gains, stride period, initial errors, pushes) from the generation's own seed; every candidate
meets the same rows, so that the ranking is not the luck of the draw. A candidate's score is

    mean over its scenarios of  duration / horizon - tracking error (rad),

survival first, then the thighs and knees on the CPG's angles. Speed and step length are not in
it: :func:`evaluate` reports them beside the score. Held-out scenarios (:func:`held_out`) come
from another seed stream than any generation's. Independent searches of one parameter space (the
restarts of ``cpgjax search --restarts``, each with its own seed) share one batch per generation
(:func:`run_generation`, :func:`evaluate_blocks`).

It is the package's one gait search (it replaced a home-made cross-entropy loop, which had found
the nominal open-loop gains, :class:`~cpgjax.biped.walker.Gains`' defaults, and scored a gap from
the CPG's own speed). evosax (with flax) is an optional extra: ``pip install "cpgjax[search]"``;
:func:`with_parameters`, :data:`SPACE` and the searched sets need neither.

The package ships the final means of one ``cpgjax search`` run over every family and controller
(``searched.json``, a copy of that run's ``DIR/searched.json``, with its settings, machine and
held-out fall rates): :func:`searched_walker` is a family's walker under a controller with them,
and :func:`best_controller` the controller whose set fell least on the held-out scenarios. The
walk and robustness jobs run those by default.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from ..errors import CpgjaxError
from . import model, robustness
from . import walker as W
from .kinematics import step_length

__all__ = [
    "FAMILIES",
    "FEEDBACK_SPACE",
    "GAINS",
    "SPACE",
    "MissingExtra",
    "base_walker",
    "best_controller",
    "cpg_speed",
    "evaluate",
    "evaluate_blocks",
    "grid",
    "held_out",
    "initial_mean",
    "outcomes",
    "run_generation",
    "score",
    "searched",
    "searched_parameters",
    "searched_walker",
    "space",
    "walker_for",
    "with_parameters",
]

FAMILIES = ("hybrid", "vdp", "rayleigh")
BASIS = "equal_total_damping"  # the robustness study's basis for the three families
HELD_OUT_SEED = 2**30  # held-out scenario tables are drawn from seeds above this
#: the searched parameters and their ranges: the stride period (s), the initial speed (m/s) and
#: Gains fields
SPACE = {
    "period_s": (0.8, 1.6),
    "speed": (0.5, 1.5),
    "hip_kp": (100.0, 800.0),
    "hip_kd": (5.0, 60.0),
    "knee_kp": (50.0, 500.0),
    "knee_kd": (2.0, 30.0),
    "ankle_kp": (10.0, 200.0),
    "ankle_kd": (0.5, 8.0),
    "trunk_kp": (200.0, 1500.0),
    "trunk_kd": (10.0, 150.0),
    "lean": (-0.1, 0.25),
    "balance_d": (0.0, 1.5),
    "balance_v": (0.0, 0.8),
    "ankle_scale": (0.0, 1.5),
}


def _check_space(names) -> None:
    gains = {f.name for f in dataclasses.fields(W.Gains)}
    unknown = [n for n in names if n not in ("period_s", "speed") and n not in gains]
    if unknown:
        raise ValueError(
            f"with_parameters: unknown parameters {unknown}; use 'period_s', 'speed' or Gains fields {sorted(gains)}"
        )


def cpg_speed(walker: W.Walker) -> jax.Array:
    """The speed (m/s) of the CPG's own gait: its double-support step length (the hip at its
    initial extreme) twice per stride period."""
    step = step_length(jnp.rad2deg(walker.cpg_state[..., 0, :]))
    return 2 * step * walker.omega / (2 * math.pi)


def with_parameters(base: W.Walker, values: dict[str, jax.Array]) -> W.Walker:
    """A batch of copies of the unbatched ``base``, lane ``i`` with ``values[name][i]`` for each
    name: ``"period_s"`` re-times the CPG (:func:`cpgjax.network.time_scale`), ``"speed"`` sets the
    initial speed, the others replace :class:`~cpgjax.biped.walker.Gains` fields."""
    _check_space(values)
    n = len(next(iter(values.values())))
    batch = base.broadcast(n)
    gains = [k for k in values if k not in ("period_s", "speed")]
    batch = eqx.tree_at(
        lambda w: [getattr(w.gains, k) for k in gains],
        batch,
        [jnp.asarray(values[k], batch.omega.dtype) for k in gains],
    )
    if "speed" in values:
        batch = eqx.tree_at(lambda w: w.speed, batch, jnp.asarray(values["speed"], batch.omega.dtype))
    if "period_s" in values:
        omega = 2 * math.pi / jnp.asarray(values["period_s"], batch.omega.dtype)
        batch = W.retimed(batch, omega / base.omega)
    return batch


#: the feedback gains a controller's search adds to :data:`SPACE`
FEEDBACK_SPACE = {
    "reset": {"reset": (0.0, 1.0)},
    "entrain": {"entrain": (0.0, 6.0)},
    "reflex": {
        "reflex_hip_pitch": (0.0, 300.0),
        "reflex_hip_velocity": (0.0, 150.0),
        "reflex_ankle_pitch": (0.0, 200.0),
        "reflex_ankle_velocity": (0.0, 100.0),
        "reflex_speed": (0.5, 1.5),
    },
}


class MissingExtra(CpgjaxError):
    """An optional dependency is not installed (the message names the extra)."""


def _evosax():
    try:
        from evosax.algorithms import CMA_ES
    except ImportError as e:  # evosax needs flax
        raise MissingExtra(
            f"the gait search needs evosax and flax ({e}); install them with: pip install 'cpgjax[search]'"
        ) from e
    return CMA_ES


def space(controller: str) -> dict[str, tuple[float, float]]:
    """The searched box of ``controller``: :data:`SPACE` and its feedback gains."""
    if controller not in W.CONTROLLERS:
        raise ValueError(f"space: controller must be one of {sorted(W.CONTROLLERS)}, got {controller!r}")
    box = dict(SPACE)
    parts = ("reset", "entrain", "reflex") if controller == "closed" else (controller,)
    for part in parts:
        box.update(FEEDBACK_SPACE.get(part, {}))
    return box


def base_walker(family: str, controller: str) -> W.Walker:
    """The nominal walker of ``family`` (its CPG from :func:`cpgjax.presets.paper_cpg`, basis
    ``equal_total_damping``) under ``controller``."""
    if family not in FAMILIES:
        raise ValueError(f"base_walker: family must be one of {FAMILIES}, got {family!r}")
    return W.with_controller(W.default_walker(oscillator=family, basis=BASIS), controller)


#: the shipped searched sets (module docstring)
SEARCHED = Path(__file__).with_name("searched.json")


@functools.cache
def searched() -> dict:
    """The shipped searched sets: ``settings`` and ``machine`` of the search that found them, and
    ``sets[family][controller]`` with its ``parameters`` (the final mean), ``generations``, its
    ``convergence`` (per generation: best and mean score of the population, walked fraction) and
    ``held_out`` fall rates (fractions, with Wilson 95 % intervals)."""
    return json.loads(SEARCHED.read_text())


def searched_parameters(family: str, controller: str) -> dict[str, float]:
    """The shipped searched parameters of ``family`` under ``controller`` (:func:`with_parameters`' names)."""
    sets = searched()["sets"]
    if controller not in sets.get(family, {}):
        shipped = ", ".join(f"{f}-{c}" for f in sets for c in sets[f])
        raise ValueError(f"no searched parameters for family {family!r}, controller {controller!r}; shipped: {shipped}")
    return sets[family][controller]["parameters"]


def best_controller(family: str = "hybrid") -> str:
    """The controller whose searched set fell least often on the held-out scenarios (a point
    estimate: see the set's ``fall_rate_wilson95``)."""
    if family not in FAMILIES:
        raise ValueError(f"best_controller: family must be one of {FAMILIES}, got {family!r}")
    sets = searched()["sets"][family]
    return min(sets, key=lambda c: sets[c]["held_out"]["fall_rate"])


def searched_walker(family: str = "hybrid", controller: str | None = None) -> W.Walker:
    """The walker of :func:`base_walker` (one biped) with the shipped searched parameters of
    ``family`` under ``controller`` (default :func:`best_controller`)."""
    controller = best_controller(family) if controller is None else controller
    values = searched_parameters(family, controller)
    one = with_parameters(base_walker(family, controller), {k: np.asarray([v]) for k, v in values.items()})
    return jax.tree.map(lambda x: x[0], one)


#: the parameter sets the walk and robustness jobs can run: the shipped search's or the nominal ones
GAINS = ("searched", "nominal")


def walker_for(family: str, controller: str, gains: str = "searched") -> W.Walker:
    """:func:`searched_walker` (``gains="searched"``) or :func:`base_walker` (``"nominal"``: the
    nominal stride period, initial speed and :class:`~cpgjax.biped.walker.Gains`)."""
    if gains not in GAINS:
        raise ValueError(f"walker_for: gains must be one of {GAINS}, got {gains!r}")
    return searched_walker(family, controller) if gains == "searched" else base_walker(family, controller)


def initial_mean(base: W.Walker, box: dict) -> dict[str, float]:
    """The search's start: ``base``'s values of the box's parameters (its stride period, initial
    speed and gains), clipped into the box."""
    values = {"period_s": 2 * math.pi / float(base.omega), "speed": float(base.speed)}
    out = {}
    for k, (lo, hi) in box.items():
        v = values[k] if k in values else float(getattr(base.gains, k))
        out[k] = min(max(v, lo), hi)
    return out


def score(result: W.Outcome, horizon_s: float) -> jax.Array:
    """Per rollout: ``duration / horizon - tracking error`` (module docstring); higher is better."""
    return result.duration_s / horizon_s - result.tracking_error_rad


def held_out(n: int, randomisation: robustness.Randomisation | None = None, seed: int = 0) -> dict:
    """``n`` held-out scenarios (:func:`cpgjax.biped.robustness.sample`, seed ``HELD_OUT_SEED + seed``)."""
    return robustness.sample(n, HELD_OUT_SEED + seed, randomisation)


@functools.cache
def _runner(n_steps: int, mesh: Mesh | None):
    """The rollout to outcomes, compiled once for every controller: the phase estimator always
    reads the sensors (a lane without entrainment ignores it), so that all searches share it."""
    from .feedback import estimator as load

    mx = model.put_model()
    estimator = load()
    return jax.jit(lambda batch: W.outcome(W.rollout(mx, batch, n_steps, mesh=mesh, estimator=estimator)[0], batch))


def outcomes(
    base: W.Walker,
    values: dict[str, np.ndarray],
    rows: dict,
    *,
    horizon_s: float,
    randomisation: robustness.Randomisation | None = None,
    mesh: Mesh | None = None,
) -> dict[str, np.ndarray]:
    """Lane by lane: lane ``i`` is ``base`` with the parameters ``values[name][i]`` on scenario
    row ``i`` of ``rows`` (both ``(N,)`` per key). Its ``score``, ``fell``, ``speed_m_s``,
    ``step_length_m`` and ``tracking_error_rad``, each ``(N,)``: one batch of ``N`` lanes (the
    same compiled rollout for every call of one ``N`` and horizon, whatever the controller)."""
    batch = robustness.walkers(with_parameters(base, values), rows, randomisation)
    n_steps = round(horizon_s / float(model.load_model().opt.timestep))
    result = _runner(n_steps, mesh)(batch)
    out = {
        "score": np.asarray(score(result, horizon_s)),
        "fell": np.asarray(result.fell),
        "speed_m_s": np.asarray(result.speed_m_s),
        "step_length_m": np.asarray(result.step_length_m),
        "tracking_error_rad": np.asarray(result.tracking_error_rad),
    }
    out["score"] = np.where(np.isfinite(out["score"]), out["score"], -1.0)  # a non-finite lane scores as a fall
    return out


def grid(candidates: dict[str, np.ndarray], table: dict) -> tuple[dict, dict]:
    """The lanes of every candidate (``(P,)`` per key) on every row of ``table`` (``K`` rows):
    candidate-major, ``P K`` lanes."""
    p = len(next(iter(candidates.values())))
    k = len(table["length"])
    lanes = {name: np.repeat(np.asarray(v, float), k) for name, v in candidates.items()}
    return lanes, {c: np.tile(v, p) for c, v in table.items()}


def evaluate_blocks(
    base: W.Walker,
    blocks: list[tuple[dict[str, np.ndarray], dict]],
    *,
    horizon_s: float,
    randomisation: robustness.Randomisation | None = None,
    mesh: Mesh | None = None,
) -> list[dict[str, np.ndarray]]:
    """:func:`evaluate` of several ``(candidates, table)`` blocks (of one parameter space) in one
    batch: each block's candidates meet its own table's rows."""
    grids = [grid(c, t) for c, t in blocks]
    values = {k: np.concatenate([g[0][k] for g in grids]) for k in grids[0][0]}
    rows = {k: np.concatenate([g[1][k] for g in grids]) for k in grids[0][1]}
    out = outcomes(base, values, rows, horizon_s=horizon_s, randomisation=randomisation, mesh=mesh)
    parts, start = [], 0
    for candidates, table in blocks:
        p, k = len(next(iter(candidates.values()))), len(table["length"])
        parts.append({name: v[start : start + p * k].reshape(p, k) for name, v in out.items()})
        start += p * k
    return parts


def evaluate(
    base: W.Walker,
    candidates: dict[str, np.ndarray],
    table: dict,
    *,
    horizon_s: float,
    randomisation: robustness.Randomisation | None = None,
    mesh: Mesh | None = None,
) -> dict[str, np.ndarray]:
    """Every candidate (``candidates[name]`` ``(P,)``) on every scenario row of ``table`` (``K``
    rows): ``score``, ``fell``, ``speed_m_s``, ``step_length_m`` and ``tracking_error_rad``, each
    ``(P, K)``, from one batch of ``P K`` lanes (:func:`outcomes`)."""
    return evaluate_blocks(base, [(candidates, table)], horizon_s=horizon_s, randomisation=randomisation, mesh=mesh)[0]


@dataclasses.dataclass
class CMA:
    """A CMA-ES search in the unit cube of ``box``: ``ask`` a population of parameter dicts,
    ``tell`` their scores (higher is better); ``state`` is evosax's (arrays), restorable."""

    box: dict
    population: int
    mean: dict
    std_init: float = 0.2
    seed: int = 0
    state: object = None

    def __post_init__(self):
        cma = _evosax()
        self.names = list(self.box)
        self.low = np.asarray([self.box[k][0] for k in self.names])
        self.high = np.asarray([self.box[k][1] for k in self.names])
        start = (np.asarray([self.mean[k] for k in self.names]) - self.low) / (self.high - self.low)
        self.es = cma(population_size=self.population, solution=jnp.zeros(len(self.names)))
        self.params = self.es.default_params.replace(std_init=jnp.asarray(self.std_init))
        if self.state is None:
            with jax.numpy_rank_promotion("allow"):  # evosax relies on NumPy's rank promotion
                self.state = self.es.init(jax.random.key(self.seed), jnp.asarray(start), self.params)

    def values(self, unit: np.ndarray) -> dict[str, np.ndarray]:
        x = self.low + (self.high - self.low) * np.clip(unit, 0.0, 1.0)
        return {k: x[..., i] for i, k in enumerate(self.names)}

    def ask(self, generation: int) -> tuple[np.ndarray, dict]:
        key = jax.random.fold_in(jax.random.key(self.seed), 2 * generation)
        with jax.numpy_rank_promotion("allow"):
            unit, self.state = self.es.ask(key, self.state, self.params)
        unit = np.asarray(unit)
        return unit, self.values(unit)

    def tell(self, generation: int, unit: np.ndarray, scores: np.ndarray) -> None:
        key = jax.random.fold_in(jax.random.key(self.seed), 2 * generation + 1)
        # evosax minimises: the fitness is minus the score
        with jax.numpy_rank_promotion("allow"):
            self.state, _ = self.es.tell(key, jnp.asarray(unit), -jnp.asarray(scores), self.state, self.params)

    def current_mean(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.values(np.asarray(self.state.mean)).items()}


def run_generation(
    cmas: list[CMA],
    base: W.Walker,
    generation: int,
    *,
    scenarios: int,
    horizon_s: float,
    randomisation: robustness.Randomisation | None,
    seeds: list[int],
    mesh: Mesh | None = None,
) -> list[dict]:
    """One generation of independent searches (``cmas``, of one parameter space, with their
    ``seeds``) in one batch: each asks, meets its generation's scenarios (seed
    ``seed * 100003 + generation``) and is told its scores. Returns a row per search: mean and
    best candidate score, walked fraction, and the median speed and step length of the
    population (reported, not scored)."""
    asked = [cma.ask(generation) for cma in cmas]
    tables = [robustness.sample(scenarios, seed * 100003 + generation, randomisation) for seed in seeds]
    blocks = list(zip([values for _, values in asked], tables, strict=True))
    outs = evaluate_blocks(base, blocks, horizon_s=horizon_s, randomisation=randomisation, mesh=mesh)
    rows = []
    for cma, (unit, values), out in zip(cmas, asked, outs, strict=True):
        scores = out["score"].mean(axis=1)
        cma.tell(generation, unit, scores)
        best = int(np.argmax(scores))
        rows.append(
            {
                "generation": generation,
                "best_score": float(scores[best]),
                "mean_score": float(scores.mean()),
                "walked_fraction": float(1 - out["fell"].mean()),
                "median_speed_m_s": float(np.nanmedian(out["speed_m_s"])),
                "median_step_length_m": float(np.nanmedian(out["step_length_m"]))
                if np.isfinite(out["step_length_m"]).any()
                else None,
                "best": {k: float(v[best]) for k, v in values.items()},
                "mean": cma.current_mean(),
            }
        )
    return rows
