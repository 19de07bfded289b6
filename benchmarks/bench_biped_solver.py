#!/usr/bin/env python
r"""Solver check: does the biped's cheap MJX solver change who falls?

The same ``--n`` randomised push scenarios (:func:`cpgjax.biped.robustness.sample`, seed
``--seed``, :class:`~cpgjax.biped.robustness.Randomisation` defaults) are rolled out with the same
walker (``--family``, default hybrid, under ``--controller``, default the family's best measured
one, with the shipped searched gains, or the nominal ones with ``--gains nominal``: what
``cpgjax robustness`` runs) four ways:

* **mjx shipped**: MJX with the shipped settings (``cpgjax/biped/biped.xml``, which
  :mod:`cpgjax.biped.model` explains: Newton, pyramidal cones, the 4 sole spheres colliding);
* **mjx defaults**: MJX at MuJoCo's defaults (:func:`cpgjax.biped.model.default_settings`:
  Newton 100 / 50, elliptic cones, every leg geom colliding);
* **c defaults**: C MuJoCo (float64) at those defaults, the controller, CPG and feedback still run
  in JAX around each C step (:func:`cpgjax.biped.model.c_physics`): a closed-loop replay, not a
  replay of MJX's torques (which would drift away from any state it did not produce);
* **c shipped**: C MuJoCo at the shipped settings (separates the engine from the settings).

A way is ``ENGINE SETTINGS``, the engine ``mjx`` or ``c`` and the settings ``shipped``,
``defaults`` or one of :data:`cpgjax.biped.model.DEFAULT_PARTS` (``solver``, ``cones``,
``contacts``): the shipped model with that one of MuJoCo's defaults restored, to find which part
of the cheap settings moves the outcome (``--ways "c shipped,c solver,c cones,c contacts,c defaults"``),
or ``newtonK``: the shipped model with ``K`` Newton iterations (the line search kept at 6), to
find how many the shipped walkers need (``--ways "c defaults,c newton2,c newton4,c newton8"``).

For each pair it reports the disagreement in fall outcome (the share of scenarios that fell in
one and not the other) with its Wilson 95 % interval and McNemar's exact test of the split
(:func:`cpgjax.biped.robustness.paired`), each way's fall rate (Wilson 95 %), its falls under
pushes up to 100 N and its median time of a fall, and for the scenarios both walked the median
absolute difference of the distance walked. The question
of the issue: is ``mjx shipped`` vs ``c defaults`` within the sampling error of ``mjx defaults``
vs ``c defaults``?

    python benchmarks/bench_biped_solver.py --n 512 --batch 256 \
        --ways "mjx shipped,c shipped,c solver,c cones,c contacts,c defaults"
    python benchmarks/bench_biped_solver.py --n 1024 --batch 1024 --json solver.json   # GPU
    python benchmarks/bench_biped_solver.py --n 512 --batch 256 --ways "mjx shipped,c shipped" --x64
    python benchmarks/bench_biped_solver.py --n 128 --controller open --gains nominal   # the first check's walker

``--x64`` runs MJX in float64 too (the module sets float32 otherwise, so an environment's
``JAX_ENABLE_X64`` does not reach it).
"""

from __future__ import annotations

import argparse
import itertools
import os
import re
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402
from common import environment, report, write_json  # noqa: E402

jax.config.update("jax_enable_x64", False)

import numpy as np  # noqa: E402

from cpgjax.biped import feedback, model, optimise, robustness, walker  # noqa: E402

WAYS = ("mjx shipped", "mjx defaults", "c defaults", "c shipped")
ENGINES = ("mjx", "c")
SETTINGS = ("shipped", "defaults", *model.DEFAULT_PARTS)
#: the MuJoCo defaults each setting restores
PARTS = {"shipped": (), "defaults": model.DEFAULT_PARTS} | {part: (part,) for part in model.DEFAULT_PARTS}
NEWTON = re.compile(r"newton([1-9][0-9]*)")  # the shipped model with K Newton iterations


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=128, help="scenarios (default: %(default)s)")
    p.add_argument("--batch", type=int, default=64, help="scenarios per batch (default: %(default)s)")
    p.add_argument("--duration", type=float, default=8.0, help="simulated seconds (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default: %(default)s)")
    p.add_argument("--family", default="hybrid", choices=optimise.FAMILIES)
    p.add_argument(
        "--controller",
        choices=tuple(walker.CONTROLLERS),
        help="the feedback pathways (default: the family's best measured controller, optimise.best_controller)",
    )
    p.add_argument("--gains", default="searched", choices=optimise.GAINS, help="(default: %(default)s)")
    p.add_argument(
        "--ways",
        default=",".join(WAYS),
        help=f"comma list of ENGINE SETTINGS, ENGINE in {ENGINES}, SETTINGS in {SETTINGS} or newtonK"
        " (K Newton iterations) (default: %(default)s)",
    )
    p.add_argument(
        "--x64",
        action="store_true",
        help="run everything in float64, MJX too (C MuJoCo always is): separates MJX's float32 from its engine",
    )
    p.add_argument("--json", help="write the figures to this JSON file")
    return p.parse_args(argv)


def settings_model(settings: str):
    """The C model a way's SETTINGS name (module docstring), or None where they name none."""
    newton = NEWTON.fullmatch(settings)
    if newton:
        m = model.default_settings(parts=())
        m.opt.iterations = int(newton[1])
        return m
    return model.default_settings(parts=PARTS[settings]) if settings in PARTS else None


def _known(way: str) -> bool:
    engine, _, settings = way.partition(" ")
    return engine in ENGINES and settings_model(settings) is not None


def outcomes(way: str, table: dict, args) -> dict:
    """Every scenario of ``table`` rolled out the ``way`` (module docstring), in batches."""
    engine, settings = way.split()
    c_model = settings_model(settings)
    mx = model.put_model(c_model)
    physics = model.c_physics(c_model) if engine == "c" else model.step
    estimator = feedback.estimator() if walker.entrains(args.controller) else None
    base = optimise.walker_for(args.family, args.controller, args.gains)
    n_steps = round(args.duration / float(c_model.opt.timestep))
    run = jax.jit(lambda w: walker.outcome(walker.rollout(mx, w, n_steps, estimator=estimator, physics=physics)[0], w))
    fell, distance, t_fall = [], [], []
    t0 = time.perf_counter()
    for start in range(0, args.n, args.batch):
        rows = np.arange(start, min(start + args.batch, args.n))
        padded = np.concatenate([rows, np.full(args.batch - rows.size, rows[-1])])
        batch = robustness.walkers(base, {k: v[padded] for k, v in table.items()})
        out = run(batch)
        fell.append(np.asarray(out.fell)[: rows.size])
        distance.append(np.asarray(out.distance_m)[: rows.size])
        t_fall.append(np.asarray(out.t_fall)[: rows.size])
    wall = time.perf_counter() - t0
    fell, distance, t_fall = np.concatenate(fell), np.concatenate(distance), np.concatenate(t_fall)
    k = int(fell.sum())
    low = table["push_force_n"] <= robustness.LOW_PUSH_N
    median_t = float(np.median(t_fall[fell])) if k else None
    print(
        f"  {way}: fall rate {k / args.n:.3f} {robustness.wilson(k, args.n)}, under pushes up to"
        f" {robustness.LOW_PUSH_N:g} N {int(fell[low].sum())} of {int(low.sum())}, median fall at"
        f" {'-' if median_t is None else f'{median_t:.2f}'} s ({wall:.0f} s)",
        flush=True,
    )
    return {
        "fell": fell,
        "distance_m": distance,
        "wall_s": wall,
        "falls_up_to_100n": int(fell[low].sum()),
        "median_t_fall_s": median_t,
    }


def compare(a: dict, b: dict) -> dict:
    both = ~a["fell"] & ~b["fell"]
    gap = np.abs(a["distance_m"] - b["distance_m"])[both]
    split = robustness.paired(a["fell"], b["fell"])
    differ, n = split["only_a"] + split["only_b"], a["fell"].size
    return {
        "disagreement": differ / n,
        "disagreement_wilson95": robustness.wilson(differ, n),
        "fell_only_first": split["only_a"],
        "fell_only_second": split["only_b"],
        "z": split["z"],
        "p": split["p"],
        "both_walked": int(both.sum()),
        "median_distance_gap_m": float(np.median(gap)) if gap.size else None,
    }


def main(argv=None) -> int:
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", args.x64)  # before the model and the scenarios are built
    if args.controller is None:
        args.controller = optimise.best_controller(args.family)
    ways = [w.strip() for w in args.ways.split(",")]
    unknown = [w for w in ways if not _known(w)]
    if unknown:
        raise SystemExit(
            f"bench_biped_solver: unknown ways {unknown}; a way is ENGINE SETTINGS, of {ENGINES} and"
            f" {SETTINGS} or newtonK"
        )
    env = environment(
        n=args.n,
        batch=args.batch,
        duration_s=args.duration,
        family=args.family,
        controller=args.controller,
        gains=args.gains,
        x64=args.x64,
    )
    table = robustness.sample(args.n, args.seed)
    results = {w: outcomes(w, table, args) for w in ways}
    rows = {}
    for a, b in itertools.combinations(ways, 2):
        rows[f"{a} vs {b}"] = compare(results[a], results[b])
        r = rows[f"{a} vs {b}"]
        interval = ", ".join(f"{x:.3f}" for x in r["disagreement_wilson95"])
        print(
            f"  {a} vs {b}: fall outcomes differ in {r['disagreement']:.3f} [{interval}] of scenarios"
            f" (fell with the first only {r['fell_only_first']}, the second only {r['fell_only_second']},"
            f" p {r['p']:.2g})"
        )
    figures = {
        "environment": env,
        "fall_rate": {w: float(results[w]["fell"].mean()) for w in ways},
        "fall_rate_wilson95": {w: robustness.wilson(int(results[w]["fell"].sum()), args.n) for w in ways},
        "wall_s": {w: results[w]["wall_s"] for w in ways},
        "falls_up_to_100n": {w: results[w]["falls_up_to_100n"] for w in ways},
        "pushes_up_to_100n": int(np.sum(table["push_force_n"] <= robustness.LOW_PUSH_N)),
        "median_t_fall_s": {w: results[w]["median_t_fall_s"] for w in ways},
        "pairs": rows,
    }
    if args.json:
        write_json(args.json, figures)
    report(env)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
