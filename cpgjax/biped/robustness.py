"""Robustness scenarios: randomised bodies, gains, CPGs, initial states and pushes, as batches of walkers.

A scenario table (:func:`sample`) is a dict of numpy columns, one row per rollout, drawn from one
seed, so that the ``i``-th scenario is the same whenever the table is drawn again (a resumed study
redraws it and skips the rows already done). :func:`walkers` turns rows of it into a batch of
:class:`~cpgjax.biped.walker.Walker` around a base walker, which may hold any CPG: the study
applies the same rows to CPGs of hybrid, van der Pol and Rayleigh oscillators.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .model import BodyVariation
from .walker import Push, Walker, retimed

__all__ = ["COLUMNS", "GAINS", "Randomisation", "paired", "sample", "walkers", "wilson"]

#: the "small pushes" of the fall-rate targets: up to this force (N)
LOW_PUSH_N = 100.0
#: the PD gains a scenario scales
GAINS = ("hip_kp", "hip_kd", "knee_kp", "knee_kd", "ankle_kp", "ankle_kd", "trunk_kp", "trunk_kd")
MASS = ("mass_trunk", "mass_thigh", "mass_shank", "mass_foot")
#: the columns of a scenario table
COLUMNS = (
    *MASS,
    "length",
    "friction",
    "gain_factor",
    "period_factor",
    "push_phase_rad",
    "push_force_n",
    "push_direction_rad",
    "qvel_seed",
)


@dataclasses.dataclass(frozen=True)
class Randomisation:
    """The distributions of a robustness study, all uniform but the initial errors (normal).

    ``mass``: factor on each segment's mass (trunk, thigh, shank, foot, drawn separately);
    ``length``: factor on the leg lengths; ``friction``: the soles' friction coefficient;
    ``gains``: every PD gain times one factor in ``1 +- gains``; ``period``: the stride period
    times a factor in ``1 +- period``; ``qpos_noise`` (rad) and ``qvel_noise`` (rad/s, m/s):
    standard deviations of the initial errors of the trunk pitch and joints; ``force``: push
    magnitude (N), over ``duration_s`` seconds, at a gait phase uniform over the cycle, in a
    direction uniform over the sagittal plane, the first time that phase comes after ``after_s``.
    """

    mass: tuple[float, float] = (0.85, 1.15)
    length: tuple[float, float] = (0.95, 1.05)
    friction: tuple[float, float] = (0.6, 1.2)
    gains: float = 0.1
    period: float = 0.05
    qpos_noise: float = 0.02
    qvel_noise: float = 0.1
    force: tuple[float, float] = (0.0, 400.0)
    duration_s: float = 0.1
    after_s: float = 4.0

    def __post_init__(self):
        for name in ("mass", "length", "friction", "force"):
            low, high = getattr(self, name)
            if not 0 <= low <= high:
                raise ValueError(f"Randomisation: {name}={getattr(self, name)} must be 0 <= low <= high")
        for name in ("gains", "period"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"Randomisation: {name}={getattr(self, name)} must be in [0, 1)")
        for name in ("qpos_noise", "qvel_noise", "duration_s", "after_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"Randomisation: {name}={getattr(self, name)} must be >= 0")


def sample(n: int, seed: int = 0, randomisation: Randomisation | None = None) -> dict[str, np.ndarray]:
    """A table of ``n`` scenarios (:data:`COLUMNS`), the same for the same ``n`` and ``seed``."""
    if n < 1:
        raise ValueError(f"sample: n must be >= 1, got {n}")
    r = Randomisation() if randomisation is None else randomisation
    rng = np.random.default_rng(seed)
    table = {name: rng.uniform(*r.mass, n) for name in MASS}
    table["length"] = rng.uniform(*r.length, n)
    table["friction"] = rng.uniform(*r.friction, n)
    table["gain_factor"] = rng.uniform(1 - r.gains, 1 + r.gains, n)
    table["period_factor"] = rng.uniform(1 - r.period, 1 + r.period, n)
    table["push_phase_rad"] = rng.uniform(0, 2 * math.pi, n)
    table["push_force_n"] = rng.uniform(*r.force, n)
    table["push_direction_rad"] = rng.uniform(-math.pi, math.pi, n)
    table["qvel_seed"] = rng.integers(0, 2**31, n)
    return table


def _initial_errors(seeds: np.ndarray, r: Randomisation) -> tuple[np.ndarray, np.ndarray]:
    """The initial errors ``(n, 9)`` of each row, drawn from its own seed (so any subset of rows
    gets the same errors); the root's position and velocity stay exact."""
    draws = np.stack([np.random.default_rng(int(s)).standard_normal(14) for s in seeds])
    qpos = np.zeros((len(seeds), 9))
    qvel = np.zeros((len(seeds), 9))
    qpos[:, 2:] = r.qpos_noise * draws[:, :7]
    qvel[:, 2:] = r.qvel_noise * draws[:, 7:]
    return qpos, qvel


def walkers(base: Walker, table: dict[str, np.ndarray], randomisation: Randomisation | None = None) -> Walker:
    """The batch of walkers of the rows of ``table`` around ``base`` (its CPG re-timed by each
    row's period factor, its gains scaled, its body varied, pushed). ``base`` is one walker, or a
    batch with one lane per row."""
    r = Randomisation() if randomisation is None else randomisation
    n = len(table["length"])
    batch = base.broadcast(n) if jnp.ndim(base.omega) == 0 else base
    dtype = batch.omega.dtype

    def col(name):
        return jnp.asarray(table[name], dtype)

    gains = eqx.tree_at(
        lambda g: [getattr(g, k) for k in GAINS],
        batch.gains,
        [getattr(batch.gains, k) * col("gain_factor") for k in GAINS],
    )
    factor = 1 / col("period_factor")
    body = BodyVariation(
        mass=jnp.stack([col(k) for k in MASS], axis=-1), length=col("length"), friction=col("friction")
    )
    push = Push(
        phase=col("push_phase_rad"),
        force=col("push_force_n"),
        direction=col("push_direction_rad"),
        duration=jnp.full(n, r.duration_s, dtype),
        after=jnp.full(n, r.after_s, dtype),
    )
    qpos, qvel = _initial_errors(table["qvel_seed"], r)
    return eqx.tree_at(
        lambda w: (w.gains, w.body, w.push, w.qpos_error, w.qvel_error),
        retimed(batch, factor),
        (
            gains,
            body,
            push,
            jnp.asarray(qpos, dtype),
            jnp.asarray(qvel, dtype),
        ),
    )


def wilson(k: int, n: int, z: float = 1.959964) -> list[float] | None:
    """The Wilson score interval ``[low, high]`` of a rate of ``k`` in ``n`` (95 % for the default
    ``z``); None without trials."""
    if n <= 0:
        return None
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return [max(0.0, centre - half), min(1.0, centre + half)]


def paired(fell_a, fell_b) -> dict:
    """Two arms' falls on the same scenarios compared pairwise (McNemar's test): ``only_a`` and
    ``only_b`` count the scenarios that fell with one arm only, ``z`` is ``(only_a - only_b) /
    sqrt(only_a + only_b)`` (negative: ``a`` falls less) and ``p`` the two-sided exact binomial
    p-value of that split (1.0 without such scenarios)."""
    a, b = np.asarray(fell_a, bool), np.asarray(fell_b, bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired: the arms must be 1-d and of one length, got shapes {a.shape} and {b.shape}")
    only_a, only_b = int((a & ~b).sum()), int((b & ~a).sum())
    n = only_a + only_b
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1)) / 2**n if n else 0.5
    return {
        "only_a": only_a,
        "only_b": only_b,
        "z": (only_a - only_b) / math.sqrt(n) if n else 0.0,
        "p": min(1.0, 2 * tail),
    }
