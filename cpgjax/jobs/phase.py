"""The ``cpgjax phase`` job: train the phase estimator on the first part of a stream, estimate online over the rest.

Writes ``DIR/phase.csv`` (time, the reference phase where events are given, the fused phase of
both fusions, each sensor's phase, the Kalman cadence), figures like Heliot & Espiau's Figs. 5-7,
and ``DIR/summary.json``: ``phase_error.fused`` and ``phase_error.<sensor>`` (``rms_pct``,
``median_abs_pct``, counted from ``SETTLE_STRIDES`` strides after the start of the test part,
when events are given), the same with convergence times and smoothness for the other fusion and
the baselines (online and causal: the heel-strike timer on the heel-strike sensor, an EKF on
(phase, phase rate) over the sensors, an adaptive-frequency Hopf oscillator per sensor; offline
and non-causal: a Hilbert phase per sensor), per sensor its ``status`` (``"ok"`` or
``"dropped: <reason>"``) and fitted model, and ``latency_us_per_sample``: the median call of the
compiled online update (:func:`cpgjax.phase.realtime`, one sample per call from Python and the
phase read back, as a controller would).

Without ``--data`` it runs on the built-in synthetic walk (:func:`builtin_stream`): thigh and
shank inclination and the composite pressure from Winter's normative curves, a change from
natural to fast cadence, noise, drift and a dropout of the pressure signal.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import UsageError
from ..gait.reference import PhaseTrajectory
from ..gait.streams import SensorStream, load_events_csv, load_gaitpdb, load_stream_csv, synthetic_walk
from ..phase import metrics as M
from ..phase.baselines import (
    AdaptiveHopf,
    adaptive_hopf_phases,
    ekf_phases,
    gait_event_timer,
    heel_strike_timer,
    hilbert_phase,
    phase_ekf,
    timer_phases,
)
from ..phase.estimator import FUSIONS, estimate, inline_cpu_dispatch, realtime, train_estimator
from ..phase.fusion import confidence_weights, hopf_from_statistics, kalman_from_statistics
from ..phase.sensor import cycle_templates
from ..plot.phase import figures
from . import machine_info, run_job

SETTLE_STRIDES = 2  # errors are counted from this many (median training) strides after the test part starts
BUILTIN_DURATION_S = 90.0
LATENCY_SAMPLES = 2000
FORMATS = ("csv", "gaitpdb")
#: the foot-load sensors of a format, whose contacts and foot-offs are fused as gait events; the
#: first is the reference foot's (its onsets are the reference events), which the timer reads
HEEL_STRIKE_SENSORS = {"gaitpdb": ("right_force", "left_force")}
#: how each baseline runs: the offline Hilbert phase sees the whole recording
BASELINES = {
    "heel_strike_timer": "online, causal: time since the last detected heel strike over the mean of the last 3 strides",
    "gait_event_timer": "online, causal: the heel-strike timer restarted at every gait event the fusion reads"
    " (each foot's contacts and foot-offs), at the event's phase learnt on the training part",
    "ekf": "online, causal: EKF on (phase, phase rate), each sensor read through its mean training stride",
    "adaptive_hopf": "online, causal: adaptive-frequency Hopf oscillator per sensor",
    "hilbert": "offline, non-causal reference: phase of the analytic signal of the whole recording",
}
TIMERS = ("heel_strike_timer", "gait_event_timer")  # baselines that need gait events


@dataclasses.dataclass(frozen=True)
class PhaseRun:
    """What the job computed (for the figures and the summary)."""

    stream: SensorStream
    train: SensorStream
    test: SensorStream
    sensors: tuple[str, ...]
    training: object
    estimates: dict  # fusion name -> Estimate over the test part
    fusion: str
    baselines: dict  # "adaptive_hopf" / "hilbert" -> (T_test, S) phases
    reference: np.ndarray | None  # (T_test,) or None
    speed_change_s: float | None
    summary: dict


def builtin_stream() -> tuple[SensorStream, float]:
    """The built-in walk and the time (s) of its speed change: 90 s at 100 Hz, natural cadence
    then fast from 54 s (4 s ramp), 2 % noise, 1 deg drift, pressure missing over 70-73 s."""
    stream = synthetic_walk(BUILTIN_DURATION_S, dropout={"pressure": [(70.0, 73.0)]}, seed=0)
    return stream, 0.6 * BUILTIN_DURATION_S


def _adaptive_hopf(stream: SensorStream, train: SensorStream, omega: float) -> np.ndarray:
    """The adaptive-frequency Hopf baseline per sensor: driven by the sensor's signal normalised
    on the training part, run over the whole stream (its phase offset aligned to the reference on
    the training part); ``(T_test, S)`` gait phases."""
    trained = train.array(stream.sensors)
    drive = (stream.array() - np.nanmean(trained, 0)) / np.nanstd(trained, 0)
    phases = adaptive_hopf_phases(AdaptiveHopf(omega0=omega), stream.t, drive)
    return _aligned_test(np.asarray(phases, float), train)


def _aligned_test(phases: np.ndarray, train: SensorStream) -> np.ndarray:
    """Phases over the whole stream ``(T, S)`` (train, then test), shifted by their circular mean offset to the
    training reference over its second half (if events exist), test rows returned."""
    n = train.t.size
    if train.events is not None and train.events.size >= 2:
        ref = train.reference_phase()
        half = slice(n // 2, n)
        phases = phases - np.array([M.align_offset(phases[half, k], ref[half]) for k in range(phases.shape[1])])
    return np.mod(phases[n:], 2 * np.pi)


def _latency_us(est, test: SensorStream, sensors) -> float:
    """The median time per call of the compiled online update, a numpy row in and the phase read
    back, over up to ``LATENCY_SAMPLES`` rows, best of three passes, in microseconds."""
    rt = realtime(est)
    rows = np.column_stack([test.t, test.array(sensors)])[:LATENCY_SAMPLES].astype(np.float32)
    best = math.inf
    for _ in range(3):
        state = rt.init(rows[0, 0], rows[0, 1:])
        times = np.empty(rows.shape[0])
        for i, row in enumerate(rows):
            start = time.perf_counter()
            state, out = rt.step(state, row)
            np.asarray(out)[0]  # the phase back on the host, as a controller reads it
            times[i] = time.perf_counter() - start
        best = min(best, float(np.median(times)))
    return best * 1e6


def _report(t, phase, reference, *, after: float, change: float | None, stride_s: float | None = None) -> dict:
    """:func:`cpgjax.phase.metrics.evaluate` from ``after`` on, convergence timed from the test
    part's start, ``settled_s`` over one training stride (NaN as None, for JSON)."""
    out = M.evaluate(t, phase, reference, after=after, start=float(t[0]), speed_change=change, stride_s=stride_s)
    return {k: None if math.isnan(v) else v for k, v in out.items()}


def compute(
    *,
    data: str | Path | None = None,
    time_col: str = "time",
    sensors: Sequence[str] | None = None,
    events: str | Path | None = None,
    train_fraction: float = 0.4,
    fusion: str = "kalman",
    format: str | None = None,
    heel_strikes: Sequence[str] | str | None = None,
    stream: SensorStream | None = None,
) -> PhaseRun:
    """Load (or build) the stream, train, estimate online over the test part, evaluate.

    ``format``: ``"csv"`` (default) or ``"gaitpdb"`` (:func:`cpgjax.gait.load_gaitpdb`);
    ``heel_strikes``: the foot-load sensors (names, or one comma-separated string) whose onsets
    (heel strikes) and offsets (foot-offs) are gait events of the fusion, the first the reference
    foot's, read by the heel-strike timer baseline (default the format's, ``right_force`` and
    ``left_force`` for gaitpdb; ``"none"``: without);
    ``stream``: a :class:`SensorStream` instead of ``data``."""
    t_start = time.perf_counter()
    if fusion not in FUSIONS:
        raise UsageError(f"phase: --fusion must be one of {FUSIONS}, got {fusion!r}")
    if format is not None and format not in FORMATS:
        raise UsageError(f"phase: --format must be one of {FORMATS}, got {format!r}")
    if format is not None and data is None:
        raise UsageError("phase: --format needs --data")
    if not 0 < train_fraction < 1:
        raise UsageError(f"phase: --train-fraction must lie in (0, 1), got {train_fraction}")
    if stream is not None:
        change, data = None, data or f"stream {stream.name}"
    elif data is None:
        if events is not None:
            raise UsageError("phase: --events needs --data (the built-in walk has its own)")
        stream, change = builtin_stream()
        if sensors is not None:
            unknown = [name for name in sensors if name not in stream.signals]
            if unknown:
                raise UsageError(
                    f"phase: --sensors {unknown} are not in the built-in walk ({', '.join(stream.sensors)})"
                )
            stream = dataclasses.replace(
                stream, signals={s: stream.signals[s] for s in sensors}, units={s: stream.units[s] for s in sensors}
            )
    elif format == "gaitpdb":
        stream, change = load_gaitpdb(data), None
        if events is not None:
            stream = dataclasses.replace(stream, events=load_events_csv(events))
        if sensors is not None:
            unknown = [name for name in sensors if name not in stream.signals]
            if unknown:
                raise UsageError(f"phase: --sensors {unknown} are not in a gaitpdb walk ({', '.join(stream.sensors)})")
            stream = dataclasses.replace(
                stream, signals={s: stream.signals[s] for s in sensors}, units={s: stream.units[s] for s in sensors}
            )
    else:
        stream, change = load_stream_csv(data, time_col=time_col, sensors=sensors, events=events), None
    if heel_strikes is None:
        heel_strikes = tuple(s for s in HEEL_STRIKE_SENSORS.get(format or "csv", ()) if s in stream.signals)
    elif heel_strikes == "none":
        heel_strikes = ()
    else:
        heel_strikes = tuple(heel_strikes.split(",")) if isinstance(heel_strikes, str) else tuple(heel_strikes)
        unknown = [s for s in heel_strikes if s not in stream.signals]
        if unknown or not heel_strikes:
            raise UsageError(
                f"phase: --heel-strikes {unknown or heel_strikes} are not sensors ({', '.join(stream.sensors)})"
            )
    return _compute_stream(stream, change, data, train_fraction, fusion, heel_strikes, t_start)


def train_part(stream: SensorStream, train_fraction: float, fusion: str, heel_strikes: Sequence[str]):
    """The training stage of the job on the first ``train_fraction`` of ``stream``:
    ``(train, test, estimator, training)``."""
    try:
        train, test = stream.split(train_fraction)
    except ValueError as err:
        raise UsageError(f"phase: --train-fraction {train_fraction} leaves no data on one side ({err})") from None
    est, training = train_estimator(
        train.t,
        train.array(stream.sensors),
        stream.sensors,
        events=None if train.events is None or train.events.size < 3 else train.events,
        fusion=fusion,
        strike_sensors=heel_strikes,
    )
    return train, test, est, training


def _compute_stream(
    stream, change, data, train_fraction, fusion, heel_strikes, t_start, trained=None, latency: bool = True
) -> PhaseRun:
    """Train (or take ``trained``, :func:`train_part`'s result on this stream's training part),
    estimate over the test part with the fusions and the baselines, and evaluate."""
    given = stream.sensors
    train, test, est, training = (
        train_part(stream, train_fraction, fusion, heel_strikes) if trained is None else trained
    )
    sensors = est.names
    other = (
        hopf_from_statistics(training.statistics) if fusion == "kalman" else kalman_from_statistics(training.statistics)
    )
    estimators = {fusion: est, FUSIONS[1 - FUSIONS.index(fusion)]: dataclasses.replace(est, fusion=other)}
    samples = test.array(sensors)
    estimates = {name: estimate(e, test.t, samples) for name, e in estimators.items()}
    omega = float(np.median(training.statistics.omega))
    hilbert = np.stack([hilbert_phase(stream.signals[s]) for s in sensors], -1)
    baselines = {"adaptive_hopf": _adaptive_hopf(stream, train, omega), "hilbert": _aligned_test(hilbert, train)}
    mean, spread = zip(
        *(cycle_templates(train.t, train.array(s)[:, None], training.events)[:2] for s in sensors), strict=True
    )
    ekf = phase_ekf(np.concatenate(mean), np.concatenate(spread), training.period_s)
    online = {"ekf": np.asarray(ekf_phases(ekf, test.t, samples), float)}
    if heel_strikes:
        foot = heel_strikes[0]
        timer = heel_strike_timer(train.signals[foot], training.period_s)
        online["heel_strike_timer"] = np.asarray(timer_phases(timer, test.t, test.signals[foot]), float)
    if est.strike is not None:
        timer = gait_event_timer(est.strike, est.strike_offset, training.period_s)
        online["gait_event_timer"] = np.asarray(timer_phases(timer, test.t, est.event_signals(samples)), float)
    latency = _latency_us(est, test, sensors) if latency else None
    has_events = test.events is not None and test.events.size >= 2
    reference = test.reference_phase() if has_events else None
    after = float(test.t[0] + SETTLE_STRIDES * training.period_s)
    model = training.fit.model
    weights = confidence_weights(training.statistics.sigma)
    dropped = {s: {"status": training.status[s]} for s in given if s not in sensors}
    summary = {
        "data": "built-in synthetic walk" if data is None else str(data),
        "sensors": {
            **{
                s: {
                    "status": training.status.get(s, "ok"),
                    "mu": float(model.oscillator.mu[k]),
                    "b": float(model.oscillator.b[k]),
                    "omega0_rad_s": float(model.oscillator.omega0[k]),
                    "offset": float(model.offset[k]),
                    "scale": float(model.scale[k]),
                    "unit": stream.units.get(s, ""),
                    "fit_rms": float(model.rms[k]),
                    "start_rms": float(training.fit.start_rms[k]),
                    "floquet_multiplier": float(training.fit.multiplier[k]),
                    "converged": bool(training.fit.converged[k]),
                    "isochron_error": float(model.isochron.error[k]),
                    "phase_offset_rad": float(model.phase_offset[k]),
                    "observer_gain_rad_s": float(est.gain[k]),
                    "sigma_rad": float(training.statistics.sigma[k]),
                    "hopf_weight": float(weights[k]),
                }
                for k, s in enumerate(sensors)
            },
            **dropped,
        },
        "heel_strikes": None if training.strike is None else training.strike,
        "baselines": {k: v for k, v in BASELINES.items() if k in online or k not in TIMERS},
        "training": {
            "t0_s": float(train.t[0]),
            "t1_s": float(train.t[-1]),
            "strides": training.strides,
            "period_s": training.period_s,
            "phase_zero": "events"
            if train.events is not None and train.events.size >= 3
            else f"{sensors[0]} crossings",
        },
        "test": {"t0_s": float(test.t[0]), "t1_s": float(test.t[-1]), "samples": int(test.t.size)},
        "fusion": fusion,
        "latency_us_per_sample": latency,
        "cpu_dispatch": "asynchronous" if jax.config.read("jax_cpu_enable_async_dispatch") else "inline",
    }
    if reference is not None:

        def report(*args, **kwargs):
            return _report(*args, **kwargs, stride_s=training.period_s)

        fused = estimates[fusion]
        single = np.where(np.asarray(fused.ready), np.asarray(fused.phases), np.nan)  # a sensor counts while ready
        summary["phase_error"] = {
            "fused": report(test.t, np.asarray(fused.phase), reference, after=after, change=change),
            **{s: report(test.t, single[:, k], reference, after=after, change=change) for k, s in enumerate(sensors)},
        }
        summary["comparison"] = {
            **{
                f"fused_{name}": report(test.t, np.asarray(e.phase), reference, after=after, change=change)
                for name, e in estimates.items()
            },
            **{name: report(test.t, phases, reference, after=after, change=change) for name, phases in online.items()},
            **{
                f"{kind}.{s}": report(test.t, phases[:, k], reference, after=after, change=change)
                for kind, phases in baselines.items()
                for k, s in enumerate(sensors)
            },
        }
        summary["counted_from_s"] = after
        summary["speed_change_s"] = change
        trajectory = PhaseTrajectory.from_normative("natural", joints=("knee",))
        driven = np.asarray(trajectory.angles(jnp.asarray(fused.phase)))[:, 0]
        wanted = np.asarray(trajectory.angles(jnp.asarray(np.nan_to_num(reference))))[:, 0]
        used = (test.t >= after) & np.isfinite(reference)
        summary["time_scaling"] = {"knee_reference_rms_deg": float(np.sqrt(np.mean((driven - wanted)[used] ** 2)))}
    summary["machine"] = machine_info()
    summary["compute_s"] = time.perf_counter() - t_start
    return PhaseRun(
        stream=stream,
        train=train,
        test=test,
        sensors=sensors,
        training=training,
        estimates=estimates,
        fusion=fusion,
        baselines={**baselines, **online},
        reference=reference,
        speed_change_s=change,
        summary=summary,
    )


def write_phase_csv(run: PhaseRun, path: Path) -> Path:
    """``phase.csv``: per test sample the time (s), the reference phase (if any), both fused phases,
    the Kalman cadence (rad/s) and each sensor's phase, all in rad."""
    columns = {"time_s": run.test.t}
    if run.reference is not None:
        columns["reference"] = run.reference
    for name, e in run.estimates.items():
        columns[f"fused_{name}"] = np.asarray(e.phase)
    columns["omega_kalman_rad_s"] = np.asarray(run.estimates["kalman"].omega)
    main = run.estimates[run.fusion]
    for k, s in enumerate(run.sensors):
        columns[f"phase_{s}"] = np.where(np.asarray(main.ready[:, k]), np.asarray(main.phases[:, k]), np.nan)
    with path.open("w", newline="", encoding="utf-8") as file:
        writer = csv.writer(file, lineterminator="\n")
        writer.writerow(columns)
        for row in zip(*columns.values(), strict=True):
            writer.writerow(["" if not math.isfinite(x) else f"{x:.6g}" for x in row])
    return path


def run(out: str | Path, **kwargs) -> dict:
    """Run the job (:func:`compute`'s keywords), write ``phase.csv``, the figures and ``summary.json``."""

    def compute_and_write(**kw):
        result = compute(**kw)
        write_phase_csv(result, Path(out) / "phase.csv")
        return result

    return run_job(compute_and_write, figures, out, **kwargs)


def main(args) -> dict:
    """``cpgjax phase``: the summary's headline keys. The CPU computations run inline
    (:func:`~cpgjax.phase.inline_cpu_dispatch`), as in a control loop, so that the measured
    latency is a controller's."""
    inline_cpu_dispatch()
    summary = run(
        args.out,
        data=args.data,
        time_col=args.time_col,
        sensors=args.sensors.split(",") if args.sensors else None,
        events=args.events,
        train_fraction=args.train_fraction,
        fusion=args.fusion,
        format=args.format,
        heel_strikes=args.heel_strikes,
    )
    return {k: summary[k] for k in ("phase_error", "latency_us_per_sample", "runtime_s") if k in summary}
