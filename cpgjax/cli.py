"""The ``cpgjax`` command."""

from __future__ import annotations

import argparse
import json
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cpgjax", description="Central pattern generators in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="reproduce the results of Pina Filho & Dutra (figures + summary.json)")
    rep.add_argument("--out", default="cpgjax-out", help="output folder (default: %(default)s)")
    rep.add_argument("--omega", type=float, default=1.0, help="gait frequency in rad/s (default: %(default)s)")
    args = parser.parse_args(argv)
    if args.command == "reproduce":
        if not args.omega > 0:
            parser.error(f"--omega must be > 0 rad/s, got {args.omega}")
        from .reproduce import run

        summary = run(args.out, omega=args.omega)
        brief = {k: summary[k] for k in ("steady_state", "recovery", "step_length_m", "runtime_s")}
        print(json.dumps(brief, indent=2))
        print(f"figures and summary.json written to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
