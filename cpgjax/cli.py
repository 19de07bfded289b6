"""The ``cpgjax`` command: parses the arguments and hands them to the job of the same name in
``cpgjax.jobs``. :func:`build_parser` is the one description of the options (the docs' CLI
reference is generated from it)."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from .errors import CpgjaxError, UsageError

#: the biped controllers (cpgjax.biped.walker.CONTROLLERS, named here so that parsing imports no MJX)
CONTROLLER_CHOICES = ("open", "reset", "entrain", "reflex", "closed")
CONTROLLER_HELP = (
    "the CPG's feedback: open loop, phase reset at heel strike, entrainment by estimated phase, phase-dependent"
    " reflexes, or all three (default: the best measured, cpgjax.biped.optimise.best_controller())"
)
GAINS_CHOICES = ("searched", "nominal")
GAINS_HELP = (
    "the controller's parameters: the shipped search's final mean for each family and controller"
    " (cpgjax.biped.optimise.searched), or the nominal Gains() defaults (default: %(default)s)"
)


def _batch_options() -> argparse.ArgumentParser:
    """The options of the batch jobs (fit, recovery, robustness): devices and multi-host runs."""
    batch = argparse.ArgumentParser(add_help=False)
    group = batch.add_argument_group("devices")
    group.add_argument("--devices", type=int, help="split batches over the first N devices (default: all of them)")
    group.add_argument(
        "--distributed",
        action="store_true",
        help="join a multi-host run (jax.distributed.initialize), every host running this same command",
    )
    group.add_argument("--coordinator", help="with --distributed: host:port of process 0 (default: from the scheduler)")
    group.add_argument("--num-processes", type=int, help="with --distributed: the number of processes")
    group.add_argument("--process-id", type=int, help="with --distributed: this process's index, 0 first")
    return batch


def build_parser() -> argparse.ArgumentParser:
    """The ``cpgjax`` parser, with one sub-command per job."""
    parser = argparse.ArgumentParser(prog="cpgjax", description="Central pattern generators in JAX.")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)
    batch = _batch_options()
    rep = sub.add_parser("reproduce", help="reproduce the results of Pina Filho & Dutra (figures + summary.json)")
    rep.add_argument("--out", default="cpgjax-out", help="output folder (default: %(default)s)")
    rep.add_argument("--omega", type=float, default=1.0, help="gait frequency in rad/s (default: %(default)s)")
    rec = sub.add_parser(
        "recovery",
        parents=[batch],
        help="limit cycles, Floquet multipliers and recovery: hybrid vs van der Pol vs Rayleigh",
    )
    rec.add_argument("--out", default="cpgjax-recovery", help="output folder (default: %(default)s)")
    rec.add_argument("--ensemble", type=int, default=512, help="perturbations per system (default: %(default)s)")
    rec.add_argument(
        "--periods", type=int, default=60, help="periods simulated per perturbation (default: %(default)s)"
    )
    rec.add_argument("--seed", type=int, default=0, help="seed of the perturbation ensemble (default: %(default)s)")
    fit = sub.add_parser(
        "fit", parents=[batch], help="fit CPG networks to gait data (without --data: the built-in normative gait)"
    )
    fit.add_argument("--data", help="a file or folder of gait data (default: built-in Winter curves)")
    fit.add_argument("--format", choices=("winter", "fukuchi", "csv", "c3d"), help="format of --data")
    fit.add_argument("--joints", help="comma-separated joints to fit, e.g. hip,knee,ankle (default: all)")
    fit.add_argument("--model", default="extended", help="paper or extended (default: %(default)s)")
    fit.add_argument("--unit", default="deg", help="angle unit of csv data: deg or rad (default: %(default)s)")
    fit.add_argument(
        "--side", default="R", choices=("R", "L"), help="the leg of fukuchi and c3d data (default: %(default)s)"
    )
    fit.add_argument("--batch-size", type=int, default=256, help="targets per batch (default: %(default)s)")
    fit.add_argument("--steps", type=int, help="optimiser iterations (default: FitConfig's)")
    fit.add_argument(
        "--validate",
        choices=("subjects", "strides"),
        help="subjects: also fit each subject's population network (the mean of the others) and score it on the"
        " one left out; strides (c3d data): k-fold over each trial's strides; beside the in-sample errors",
    )
    fit.add_argument(
        "--across",
        choices=("speed",),
        help="speed: per subject, one network whose parameters are linear in walking speed, scored"
        " leave-one-speed-out beside the per-speed fits and Fourier-coefficient interpolation",
    )
    fit.add_argument("--out", default="cpgjax-fit", help="output folder (default: %(default)s)")
    ph = sub.add_parser(
        "phase", help="online gait-phase estimation from cyclic sensors (without --data: a built-in synthetic walk)"
    )
    ph.add_argument("--data", help="a stream CSV: a time column and sensor columns (format: docs/phase.md)")
    ph.add_argument(
        "--format",
        choices=("csv", "gaitpdb"),
        help="format of --data: csv (default) or gaitpdb (a PhysioNet gaitpdb walk, e.g. GaCo01_01.txt)",
    )
    ph.add_argument(
        "--heel-strikes",
        metavar="SENSOR[,SENSOR]",
        help="foot-load sensors whose onsets (heel strikes) and offsets (foot-offs) are fused as gait events;"
        " the first, the reference foot's, runs the timer baseline"
        " (default: right_force,left_force for gaitpdb, none otherwise; 'none' disables)",
    )
    ph.add_argument("--time-col", default="time", help="the time column, seconds (default: %(default)s)")
    ph.add_argument("--sensors", help="comma-separated sensor columns (default: every other column)")
    ph.add_argument("--events", help="a CSV with a 'time' column of heel strikes (phase 0) of the reference leg")
    ph.add_argument(
        "--train-fraction", type=float, default=0.4, help="share of the stream to train on (default: %(default)s)"
    )
    ph.add_argument("--fusion", default="kalman", choices=("kalman", "hopf"), help="fusion (default: %(default)s)")
    ph.add_argument("--out", default="cpgjax-phase", help="output folder (default: %(default)s)")
    wk = sub.add_parser("walk", help="the nominal CPG-driven gait of the MJX biped (stick diagram, summary.json)")
    wk.add_argument("--out", default="cpgjax-walk", help="output folder (default: %(default)s)")
    wk.add_argument("--duration", type=float, default=30.0, help="simulated seconds (default: %(default)s)")
    wk.add_argument("--controller", choices=CONTROLLER_CHOICES, help=CONTROLLER_HELP)
    wk.add_argument("--gains", choices=GAINS_CHOICES, default="searched", help=GAINS_HELP)
    rb = sub.add_parser(
        "robustness", parents=[batch], help="fall rates of MJX bipeds under pushes: hybrid vs van der Pol vs Rayleigh"
    )
    rb.add_argument("--n", type=int, default=512, help="scenarios, each run with 3 CPGs (default: %(default)s)")
    rb.add_argument(
        "--out", default="cpgjax-robustness", help="output folder, resumed if it exists (default: %(default)s)"
    )
    rb.add_argument("--seed", type=int, default=0, help="seed of the scenarios (default: %(default)s)")
    rb.add_argument("--batch-size", type=int, default=256, help="scenarios per MJX batch (default: %(default)s)")
    rb.add_argument("--duration", type=float, default=8.0, help="simulated seconds per rollout (default: %(default)s)")
    rb.add_argument("--controller", choices=CONTROLLER_CHOICES, help=CONTROLLER_HELP)
    rb.add_argument("--gains", choices=GAINS_CHOICES, default="searched", help=GAINS_HELP)
    sr = sub.add_parser(
        "search", parents=[batch], help="CMA-ES over a biped controller per oscillator family (needs cpgjax[search])"
    )
    sr.add_argument(
        "--family", default="hybrid", help="hybrid, vdp, rayleigh, a comma list or all (default: %(default)s)"
    )
    sr.add_argument(
        "--controller",
        default="open",
        help="open, reset, entrain, reflex, closed, a comma list or all (default: %(default)s)",
    )
    sr.add_argument("--out", default="cpgjax-search", help="output folder, resumed if it exists (default: %(default)s)")
    sr.add_argument("--population", type=int, default=16, help="CMA-ES population, even (default: %(default)s)")
    sr.add_argument("--generations", type=int, default=8, help="generations (default: %(default)s)")
    sr.add_argument(
        "--restarts",
        type=int,
        default=1,
        help="independent searches per family and controller, restart r with seed + r, one batch per generation;"
        " the one that falls least on the held-out scenarios is kept (default: %(default)s)",
    )
    sr.add_argument("--scenarios", type=int, default=4, help="push scenarios per candidate (default: %(default)s)")
    sr.add_argument("--horizon", type=float, default=6.0, help="simulated seconds per rollout (default: %(default)s)")
    sr.add_argument("--held-out", type=int, default=64, help="held-out scenarios (default: %(default)s)")
    sr.add_argument("--seed", type=int, default=0, help="seed of CMA-ES and the scenarios (default: %(default)s)")
    ct = sub.add_parser(
        "continuation",
        parents=[batch],
        help="branches of the paper's CPG cycle, their bifurcations and the 1:2 Arnold tongue",
    )
    ct.add_argument("--param", required=True, help="the parameter path, e.g. 'negative.Omega[0],positive.Omega[0]'")
    ct.add_argument(
        "--range",
        nargs=2,
        type=float,
        action="append",
        metavar=("A", "B"),
        help="the range of --param (and, given twice, of --second)",
    )
    ct.add_argument("--second", help="a second parameter path: the tongue over its --range C D")
    ct.add_argument(
        "--network", default="switched", help="switched, negative or positive (one half, smooth) (default: %(default)s)"
    )
    ct.add_argument("--points", type=int, default=100, help="points per branch (default: %(default)s)")
    ct.add_argument("--rows", type=int, default=8, help="values of --second continued (default: %(default)s)")
    ct.add_argument("--grid", type=int, default=16, help="brute-force grid per side (default: %(default)s)")
    ct.add_argument("--periods", type=int, default=100, help="periods per grid simulation (default: %(default)s)")
    ct.add_argument("--out", default="cpgjax-continuation", help="output folder (default: %(default)s)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``cpgjax ARGV``. Bad arguments exit 2 with the usage line; a named error of the toolkit
    exits 1 with its class and message; anything else exits 1 as an internal error."""
    parser = build_parser()
    args = parser.parse_args(argv)
    job = importlib.import_module(f"cpgjax.jobs.{args.command}")
    try:
        brief = job.main(args)
    except UsageError as err:
        parser.error(str(err))
    except Exception as err:
        if args.debug:
            raise
        kind = type(err).__name__ if isinstance(err, CpgjaxError) else f"internal error ({type(err).__name__})"
        print(f"cpgjax {args.command}: {kind}: {err} (--debug shows the traceback)", file=sys.stderr)
        return 1
    print(json.dumps(brief, indent=2))
    print(f"figures and summary.json written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
