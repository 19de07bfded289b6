"""Phase estimation on real recordings: the targets of issue 15 as a table.

On every walk of ``../shared/data/physionet_gaitpdb/`` (insole forces of healthy adults walking
overground for 2 minutes, turning about every 25 s), the estimator is trained on the first 30 %
(``cpgjax phase --format gaitpdb --train-fraction 0.3``: the two feet's forces and eq. 12's
composite; each foot's contacts and foot-offs, from its force's onsets and offsets, as gait
events of the Kalman fusion) and scored on the rest, beside every baseline and single sensor,
on the recording and on three harder variants of its test part (the training part and the
trained estimator are the same):

- ``ramp``: a +-30 % speed ramp: the test part time-warped so that the walk plays at 0.7x speed
  at its start and 1.3x at its end (speed linear in time);
- ``missed``: 20 % of the right foot's heel strikes missed: its force (and the composite) drop
  out for 0.2 s around each of a random fifth of its heel strikes, so that the onset is never
  seen (seed 0);
- ``foot_lost``: the right foot's sensor lost for 10 s in the middle of the test part (its force
  and the composite NaN).

Then the gaitmap foot IMUs (left and right gyroscopes, the left foot's initial contacts as
events; no heel-strike sensor), trained on 50 % (the recording is short).

Everything is scored against the reference phase from the recording's own heel strikes (linear
in time between them), from 2 strides after the test part starts. The settings of the estimator
(the colored-noise measurement SD, the heel-strike SD floor, the timer's k = 3, the EKF's noise)
come from their stated reasons and the training part, not from these scores; the scores on the
five recordings are still in-sample for the design choices made while looking at them (see
``docs/phase.md``).

    python benchmarks/bench_phase_real.py                 # all five walks and gaitmap, ~10 min on 2 cores
    python benchmarks/bench_phase_real.py --quick         # one walk, no variants
    python benchmarks/bench_phase_real.py --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from cpgjax.gait import SensorStream, load_gaitmap, load_gaitpdb
from cpgjax.jobs.phase import HEEL_STRIKE_SENSORS, SETTLE_STRIDES, _compute_stream, _latency_us, train_part
from cpgjax.phase import estimate, inline_cpu_dispatch
from cpgjax.phase import metrics as M
from cpgjax.phase.fusion import kalman_from_statistics, phase_statistics

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TRAIN_FRACTION = 0.3
VARIANTS = ("recorded", "ramp", "missed", "foot_lost")
GAITMAP_SENSORS = ("left_gyr_y", "left_gyr_z", "right_gyr_y")
FEET = HEEL_STRIKE_SENSORS["gaitpdb"]


def _join(train: SensorStream, test: SensorStream) -> SensorStream:
    t = np.concatenate([train.t, test.t])
    signals = {s: np.concatenate([train.signals[s], test.signals[s]]) for s in train.sensors}
    events = np.concatenate([train.events, test.events])
    return dataclasses.replace(train, t=t, signals=signals, events=events)


def speed_ramp(test: SensorStream, low: float = 0.7, high: float = 1.3) -> SensorStream:
    """The test part time-warped: played at ``low`` x speed at its start and ``high`` x at its end,
    the speed linear in the new time, resampled at the original rate by linear interpolation; its
    events mapped through the same warp."""
    u0, u1 = test.t[0], test.t[-1]
    dt = float(np.median(np.diff(test.t)))
    span = u1 - u0
    # speed s(tau) = low + (high - low) tau / D over the new duration D:
    # u(tau) = u0 + low tau + (high - low) tau^2 / (2 D)
    duration = span / (0.5 * (low + high))
    tau = np.arange(0.0, duration, dt)
    u = u0 + low * tau + (high - low) * tau**2 / (2 * duration)
    u = u[u <= u1]
    tau = tau[: u.size]
    signals = {s: np.interp(u, test.t, v) for s, v in test.signals.items()}
    # invert u(tau) for the events (the quadratic's positive root)
    a, b = (high - low) / (2 * duration), low
    events = (-b + np.sqrt(b**2 + 4 * a * (test.events - u0))) / (2 * a)
    events = events[events <= tau[-1]]
    return dataclasses.replace(test, t=u0 + tau, signals=signals, events=u0 + events)


def missed_strikes(test: SensorStream, channels, fraction: float = 0.2, seed: int = 0) -> SensorStream:
    """``channels`` NaN over [-0.05, +0.15] s around a random ``fraction`` of the events."""
    rng = np.random.default_rng(seed)
    chosen = test.events[rng.random(test.events.size) < fraction]
    lost = np.zeros(test.t.size, bool)
    for e in chosen:
        lost |= (test.t >= e - 0.05) & (test.t <= e + 0.15)
    signals = {s: np.where(lost, np.nan, v) if s in channels else v for s, v in test.signals.items()}
    return dataclasses.replace(test, signals=signals)


def sensor_lost(test: SensorStream, channels, seconds: float = 10.0) -> SensorStream:
    """``channels`` NaN for ``seconds`` in the middle of the test part."""
    mid = 0.5 * (test.t[0] + test.t[-1])
    lost = (test.t >= mid - seconds / 2) & (test.t < mid + seconds / 2)
    signals = {s: np.where(lost, np.nan, v) if s in channels else v for s, v in test.signals.items()}
    return dataclasses.replace(test, signals=signals)


def score(stream: SensorStream, trained, heel_strikes) -> dict:
    run = _compute_stream(stream, None, stream.name, TRAIN_FRACTION, "kalman", heel_strikes, time.perf_counter(),
                          trained=trained, latency=False)  # fmt: skip
    s = run.summary
    row = {"fused": s["phase_error"]["fused"]}
    row.update({f"single.{k}": v for k, v in s["phase_error"].items() if k != "fused"})
    row.update(s["comparison"])
    row["convergence_strides"] = {
        k: (None if v.get("settled_s") is None else v["settled_s"] / run.training.period_s) for k, v in row.items()
    }
    return row


ABLATION = (  # label, statistics, colored R, gait events (indices of the trained ones: right contact,
    # right foot-off, left contact, left foot-off), q
    ("paper: regression stats, white R", "regression", False, (), 0.3),
    ("+ stats against the reference", "reference", False, (), 0.3),
    ("+ colored-noise R", "reference", True, (), 0.3),
    ("+ heel strikes fused", "reference", True, (0,), 0.3),
    ("+ q = 0.1 (chosen on training parts)", "reference", True, (0,), 0.1),
    ("+ both feet's contacts and foot-offs", "reference", True, (0, 1, 2, 3), 0.1),
)


def ablation(trained) -> dict:
    """The Kalman fusion's error on the test part as each change is added (no retraining: the
    sensor models and calibrations are the trained ones; the statistics and the gait events are
    switched): the paper's Sigma_2 by regression along cycles taken as white noise, then Sigma_2
    against the training reference, then the colored-noise SD, then the reference foot's heel
    strikes, all at the earlier q = 0.3; then the trained fusion's q (``fusion.TRAINED_Q``); then
    both feet's contacts and foot-offs (the job's default for gaitpdb)."""
    train, test, est, training = trained
    after = float(test.t[0] + SETTLE_STRIDES * training.period_s)
    reference = test.reference_phase()
    samples = test.array(est.names)
    out = {}
    for label, stats, colored, events, q in ABLATION:
        if events and (est.strike is None or max(events) >= len(est.strike_channel)):
            continue
        try:
            s = phase_statistics(train.t, training.phases) if stats == "regression" else training.statistics
        except ValueError as err:
            out[label] = {"error": str(err)}
            continue
        e = dataclasses.replace(est, fusion=kalman_from_statistics(s, q=q, colored=colored)).with_events(events)
        phase = np.asarray(estimate(e, test.t, samples).phase)
        r = M.evaluate(test.t, phase, reference, after=after, start=float(test.t[0]), stride_s=training.period_s)
        out[label] = {k: float(v) for k, v in r.items()}
    return out


def latency(trained) -> dict:
    """The compiled online update (``realtime``), one sample per call from Python and the phase
    read back (the job's measurement: median of 2000 calls, best of 3 passes), in microseconds, with
    the four gait events and without them."""
    _, test, est, _ = trained
    return {
        "with_gait_events_us": _latency_us(est, test, est.names),
        "without_gait_events_us": _latency_us(est.with_events(()), test, est.names),
    }


def evaluate_gaitpdb(path: Path, variants, time_it: bool = False) -> dict:
    stream = load_gaitpdb(path)
    trained = train_part(stream, TRAIN_FRACTION, "kalman", FEET)
    train, test = trained[0], trained[1]
    out = {"training": {"status": trained[3].status, "strike": trained[3].strike, "period_s": trained[3].period_s}}
    out["ablation"] = ablation(trained)
    if time_it:
        out["latency"] = latency(trained)
    for variant in variants:
        if variant == "recorded":
            part = test
        elif variant == "ramp":
            part = speed_ramp(test)
        elif variant == "missed":
            part = missed_strikes(test, ("right_force", "composite"))
        else:
            part = sensor_lost(test, ("right_force", "composite"))
        joined = _join(train, part)
        out[variant] = score(joined, (train, part, trained[2], trained[3]), FEET)
    return out


def evaluate_gaitmap() -> dict:
    stream = load_gaitmap(DATA / "gaitmap_example", foot="left")
    stream = dataclasses.replace(
        stream,
        signals={s: stream.signals[s] for s in GAITMAP_SENSORS},
        units={s: stream.units[s] for s in GAITMAP_SENSORS},
    )
    trained = train_part(stream, 0.5, "kalman", ())
    abl = ablation(trained)
    global TRAIN_FRACTION
    keep, TRAIN_FRACTION = TRAIN_FRACTION, 0.5
    try:
        return {"recorded": score(stream, trained, ()), "training": {"status": trained[3].status}, "ablation": abl}
    finally:
        TRAIN_FRACTION = keep


COLUMNS = ("fused", "fused_hopf", "heel_strike_timer", "gait_event_timer", "ekf")


def _fmt(x):
    return "  -  " if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:5.2f}"


def table(results: dict) -> str:
    lines = []
    for variant in VARIANTS:
        rows = {name: r[variant] for name, r in results.items() if variant in r}
        if not rows:
            continue
        singles = sorted({k for r in rows.values() for k in r if k.startswith("single.")})
        others = sorted({k for r in rows.values() for k in r if k.startswith(("adaptive_hopf.", "hilbert."))})
        cols = [c for c in COLUMNS if any(c in r for r in rows.values())] + singles + others
        lines.append(
            f"\n## {variant}: RMS % / median % of the stride (settled: strides from the test part's start until"
            " the error stays within 5 % for a stride)"
        )
        lines.append("| recording | " + " | ".join(cols) + " |")
        lines.append("|---" * (len(cols) + 1) + "|")
        means = {c: [] for c in cols}
        for name, r in rows.items():
            cells = []
            for c in cols:
                v = r.get(c)
                if v is None:
                    cells.append("-")
                    continue
                conv = r["convergence_strides"].get(c)
                cells.append(f"{_fmt(v['rms_pct'])} / {_fmt(v['median_abs_pct'])} ({_fmt(conv)})")
                means[c].append((v["rms_pct"], v["median_abs_pct"]))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append(
            "| **mean** | "
            + " | ".join(
                f"{np.mean([a for a, _ in m]):5.2f} / {np.mean([b for _, b in m]):5.2f}" if m else "-"
                for m in means.values()
            )
            + " |"
        )
    return "\n".join(lines)


def ablation_table(results: dict) -> str:
    lines = [
        "\n## ablation (recorded; fused Kalman, RMS % / median %)",
        "| recording | " + " | ".join(a[0] for a in ABLATION) + " |",
    ]
    lines.append("|---" * (len(ABLATION) + 1) + "|")
    for name, r in results.items():
        cells = []
        for label, *_ in ABLATION:
            v = r.get("ablation", {}).get(label, {})
            cells.append(
                f"{_fmt(v['rms_pct'])} / {_fmt(v['median_abs_pct'])}" if "rms_pct" in v else v.get("error", "-")[:40]
            )
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def targets(results: dict) -> list[str]:
    """Issue 15's targets, each said met or not, per recording."""
    out = []
    for name, r in results.items():
        if name.startswith("gaitmap"):
            rms = r["recorded"]["fused"]["rms_pct"]
            out.append(f"{name}: fused RMS {rms:.2f} % <= 3 %: {'met' if rms <= 3 else 'NOT met'}")
            continue
        for variant in VARIANTS:
            if variant not in r:
                continue
            v = r[variant]
            f, timer, events = v["fused"], v.get("heel_strike_timer"), v.get("gait_event_timer")
            checks = []
            if variant == "recorded":
                checks.append(("RMS <= 2.5 %", f["rms_pct"] <= 2.5))
                checks.append(("median <= 1.0 %", f["median_abs_pct"] <= 1.0))
                if timer:
                    checks.append(("RMS <= timer's", f["rms_pct"] <= timer["rms_pct"]))
                    checks.append(("median <= 1.5 x timer's", f["median_abs_pct"] <= 1.5 * timer["median_abs_pct"]))
                if events:  # not a target of the issue: the timer on the fusion's own events
                    checks.append(("RMS <= gait-event timer's", f["rms_pct"] <= events["rms_pct"]))
                conv = v["convergence_strides"]["fused"]
                checks.append(("settled (5 % for a stride) <= 3 strides", conv is not None and conv <= 3))
                late = f.get("convergence_s")
                checks.append(
                    (
                        "within 5 % for the rest of the walk after <= 3 strides",
                        late is not None and late <= 3 * r["training"]["period_s"],
                    )
                )
                rivals = [k for k in v if k.startswith(("single.", "hilbert."))]
                checks.append(
                    ("beats every single sensor and Hilbert", all(f["rms_pct"] < v[k]["rms_pct"] for k in rivals))
                )
            elif timer:
                checks.append(("RMS < timer's", f["rms_pct"] < timer["rms_pct"]))
                if events:
                    checks.append(("RMS < gait-event timer's", f["rms_pct"] < events["rms_pct"]))
            out.append(
                f"{name} {variant}: " + ", ".join(f"{label} {'met' if ok else 'NOT met'}" for label, ok in checks)
            )
    return out


def main(argv=None) -> int:
    inline_cpu_dispatch()  # the latency of a control loop (before any JAX computation)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="one walk (GaCo01_01), no variants, no gaitmap")
    parser.add_argument("--recordings", help="comma-separated stems (default: every walk in physionet_gaitpdb)")
    parser.add_argument("--no-gaitmap", action="store_true")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args(argv)
    folder = DATA / "physionet_gaitpdb"
    if not folder.is_dir():
        print(f"bench_phase_real: {folder} not found", file=sys.stderr)
        return 1
    stems = sorted(p.stem for p in folder.glob("*.txt") if p.stem != "SOURCE")
    if args.recordings:
        stems = args.recordings.split(",")
    if args.quick:
        stems = stems[:1]
    variants = ("recorded",) if args.quick else VARIANTS
    results = {}
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for stem in stems:
            t0 = time.perf_counter()
            results[stem] = evaluate_gaitpdb(folder / f"{stem}.txt", variants, time_it=stem == stems[0])
            print(f"{stem}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        if not (args.quick or args.no_gaitmap):
            results["gaitmap_left"] = evaluate_gaitmap()
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    print(table(results))
    print(ablation_table(results))
    first = results[stems[0]].get("latency")
    if first:
        print(
            f"\nlatency ({stems[0]}, 3 sensors, a sample per call): {first['with_gait_events_us']:.1f} us/sample with"
            f" the four gait events, {first['without_gait_events_us']:.1f} without"
        )
    print("\n## targets (issue 15)")
    print("\n".join(f"- {line}" for line in targets(results)))
    print(f"\ntotal {time.perf_counter() - start:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
