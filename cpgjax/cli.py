"""The ``cpgjax`` command."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile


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


def _mesh(args: argparse.Namespace, parser: argparse.ArgumentParser):
    """Join the multi-host run if asked; the mesh of the chosen devices (None for one device).
    Processes other than 0 write their copy of the outputs to a temporary folder."""
    launch = (args.coordinator, args.num_processes, args.process_id)
    if args.distributed:
        if args.devices is not None:
            parser.error("--devices splits a one-host run; a --distributed run uses every device of every host")
        from .sharding import initialize

        initialize(*launch)
    elif any(x is not None for x in launch):
        parser.error("--coordinator, --num-processes and --process-id need --distributed")
    import jax

    from .sharding import batch_mesh

    count = len(jax.devices()) if args.devices is None else args.devices
    if not 1 <= count <= len(jax.devices()):
        parser.error(f"--devices must be in 1..{len(jax.devices())} (this machine's devices), got {count}")
    if jax.process_index() > 0:
        args.out = tempfile.mkdtemp(prefix=f"cpgjax-process{jax.process_index()}-")
    return None if count == 1 else batch_mesh(count)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cpgjax", description="Central pattern generators in JAX.")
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
    fit.add_argument("--format", choices=("winter", "fukuchi", "csv"), help="format of --data")
    fit.add_argument("--joints", help="comma-separated joints to fit, e.g. hip,knee,ankle (default: all)")
    fit.add_argument("--model", default="extended", help="paper or extended (default: %(default)s)")
    fit.add_argument("--unit", default="deg", help="angle unit of csv data: deg or rad (default: %(default)s)")
    fit.add_argument("--batch-size", type=int, default=256, help="targets per batch (default: %(default)s)")
    fit.add_argument("--steps", type=int, help="optimiser iterations (default: FitConfig's)")
    fit.add_argument("--out", default="cpgjax-fit", help="output folder (default: %(default)s)")
    ph = sub.add_parser(
        "phase", help="online gait-phase estimation from cyclic sensors (without --data: a built-in synthetic walk)"
    )
    ph.add_argument("--data", help="a stream CSV: a time column and sensor columns (format: README)")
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
    wk.add_argument("--contact-reset", action="store_true", help="reset the CPG's phase at heel strikes")
    wk.add_argument(
        "--search", type=int, default=0, metavar="K", help="first search the gains for K iterations (default: none)"
    )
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
    rb.add_argument("--contact-reset", action="store_true", help="reset the CPGs' phase at heel strikes")
    args = parser.parse_args(argv)
    mesh = _mesh(args, parser) if args.command in ("fit", "recovery", "robustness") else None
    if args.command in ("walk", "robustness"):
        try:
            if args.command == "walk":
                from .walk_job import run

                summary = run(
                    args.out, duration_s=args.duration, contact_reset=args.contact_reset, search_iterations=args.search
                )
                keys = ("fell", "duration_s", "distance_m", "step_length_m", "speed_m_s", "runtime_s")
            else:
                from .robustness_job import run

                summary = run(
                    args.out,
                    n=args.n,
                    seed=args.seed,
                    batch_size=args.batch_size,
                    duration_s=args.duration,
                    contact_reset=args.contact_reset,
                    mesh=mesh,
                )
                keys = ("n", "rollouts", "fall_rate", "fall_rate_by_oscillator", "runtime_s")
        except ValueError as err:
            parser.error(str(err))
        brief = {k: summary[k] for k in keys}
    elif args.command == "phase":
        from .phase_job import run

        try:
            summary = run(
                args.out,
                data=args.data,
                time_col=args.time_col,
                sensors=args.sensors.split(",") if args.sensors else None,
                events=args.events,
                train_fraction=args.train_fraction,
                fusion=args.fusion,
            )
        except ValueError as err:
            parser.error(str(err))
        brief = {k: summary[k] for k in ("phase_error", "latency_us_per_sample", "runtime_s") if k in summary}
    elif args.command == "fit":
        from .fit_job import run

        if args.batch_size < 1 or (args.steps is not None and args.steps < 1):
            parser.error("--batch-size and --steps must be >= 1")
        try:
            summary = run(
                args.out,
                data=args.data,
                fmt=args.format,
                joints=args.joints.split(",") if args.joints else None,
                model=args.model,
                unit=args.unit,
                batch_size=args.batch_size,
                steps=args.steps,
                mesh=mesh,
            )
        except ValueError as err:
            parser.error(str(err))
        brief = {k: summary[k] for k in ("targets", "wall_time_s")}
    elif args.command == "reproduce":
        if not args.omega > 0:
            parser.error(f"--omega must be > 0 rad/s, got {args.omega}")
        from .reproduce import run

        summary = run(args.out, omega=args.omega)
        brief = {k: summary[k] for k in ("steady_state", "recovery", "step_length_m", "runtime_s")}
    else:
        for key in ("ensemble", "periods"):
            if getattr(args, key) < 1:
                parser.error(f"--{key} must be >= 1, got {getattr(args, key)}")
        from .recovery_study import run

        summary = run(args.out, ensemble=args.ensemble, periods=args.periods, seed=args.seed, mesh=mesh)
        brief = {k: summary[k] for k in ("comparisons", "findings", "runtime_s")}
        brief["cpg"] = {k: v for k, v in summary["cpg"].items() if k != "comparisons"}
    print(json.dumps(brief, indent=2))
    print(f"figures and summary.json written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
