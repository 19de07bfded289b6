"""The ``cpgjax phase`` job on a stream CSV and on a gaitpdb walk: outputs, summary (its errors
recomputed from phase.csv against a reference built here from the events) and errors."""

import csv
import json
import subprocess
import sys

import jax
import numpy as np
import pytest
from helpers import data_dir

from cpgjax.cli import main
from cpgjax.gait import load_gaitpdb, synthetic_walk, write_events_csv, write_stream_csv
from cpgjax.phase import SensorDroppedWarning, inline_cpu_dispatch


def _reference(t, events):
    """The reference phase, built independently: 2 pi k + 2 pi (t - e_k) / (e_(k+1) - e_k)."""
    k = np.searchsorted(events, t, side="right") - 1
    inside = (k >= 0) & (k < len(events) - 1)
    kk = np.clip(k, 0, len(events) - 2)
    frac = (t - events[kk]) / (events[kk + 1] - events[kk])
    return np.where(inside, 2 * np.pi * frac, np.nan)


def _errors_from_csv(rows, column, events, after):
    """RMS and median absolute error (% of the stride) of ``column`` of phase.csv from ``after`` on."""
    t = np.array([float(r["time_s"]) for r in rows])
    x = np.array([float(r[column]) if r[column] else np.nan for r in rows])
    err = np.angle(np.exp(1j * (x - _reference(t, events))))
    pct = 100 * np.abs(err[(t >= after) & np.isfinite(err)]) / (2 * np.pi)
    return float(np.sqrt(np.mean(pct**2))), float(np.median(pct))


@pytest.fixture(scope="module")
def walk_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("walk")
    stream = synthetic_walk(40.0, dropout={"shank": [(30.0, 31.0)]}, seed=3)
    return stream, write_stream_csv(stream, folder / "walk.csv"), write_events_csv(stream.events, folder / "events.csv")


@pytest.mark.slow  # fast tier: under 5 min on the 2-core CI machine
def test_phase_job_on_a_csv_stream(walk_files, tmp_path, capsys):
    stream, data, events = walk_files
    out = tmp_path / "out"
    argv = ["phase", "--data", str(data), "--events", str(events), "--train-fraction", "0.5", "--fusion", "hopf"]
    argv += ["--out", str(out)]
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    summary = json.loads((out / "summary.json").read_text())
    assert printed["phase_error"] == summary["phase_error"]
    assert set(summary["phase_error"]) == {"fused", "thigh", "shank", "pressure"}
    with (out / "phase.csv").open() as f:
        rows = list(csv.DictReader(f))
    after = summary["counted_from_s"]
    for name, column in (("fused", "fused_hopf"), ("thigh", "phase_thigh"), ("pressure", "phase_pressure")):
        rms, median = _errors_from_csv(rows, column, stream.events, after)
        assert summary["phase_error"][name]["rms_pct"] == pytest.approx(rms, rel=2e-3)  # phase.csv: 6 digits
        assert summary["phase_error"][name]["median_abs_pct"] == pytest.approx(median, rel=2e-3, abs=2e-3)
    rms, _ = _errors_from_csv(rows, "fused_kalman", stream.events, after)
    assert summary["comparison"]["fused_kalman"]["rms_pct"] == pytest.approx(rms, rel=2e-3)
    assert summary["fusion"] == "hopf" and summary["phase_error"]["fused"] == summary["comparison"]["fused_hopf"]
    assert summary["phase_error"]["fused"]["rms_pct"] < 5.0  # percent of the stride; it lags after the speed change
    assert summary["comparison"]["fused_kalman"]["rms_pct"] < 3.0
    assert summary["phase_error"]["fused"]["rms_pct"] < summary["phase_error"]["shank"]["rms_pct"]
    assert {"fused_kalman", "fused_hopf", "adaptive_hopf.thigh", "hilbert.pressure"} <= set(summary["comparison"])
    # three timed passes over min(samples, 2000) calls fit inside the job's own run time, and a
    # jitted call from Python costs at least a microsecond
    passes = 3 * min(summary["test"]["samples"], 2000)
    latency = summary["latency_us_per_sample"]
    assert latency * passes <= 1e6 * summary["compute_s"]  # the timed passes fit in the job's run
    assert latency >= 1.0  # no faster than a jitted call from Python can return
    assert summary["sensors"]["thigh"]["status"] == "ok" and summary["heel_strikes"] is None
    assert "non-causal" in summary["baselines"]["hilbert"] and "heel_strike_timer" not in summary["baselines"]
    assert "ekf" in summary["comparison"] and "heel_strike_timer" not in summary["comparison"]
    assert all(entry["converged"] for entry in summary["sensors"].values())
    assert summary["training"]["phase_zero"] == "events"
    assert {"phase_single_sensor.png", "phase_fusion.png", "phase_time_scaling.png"} <= set(summary["figures"])
    assert len(rows) == summary["test"]["samples"]
    assert {"time_s", "reference", "fused_kalman", "fused_hopf", "phase_thigh"} <= set(rows[0])
    during = [r for r in rows if 30.2 < float(r["time_s"]) < 30.8]
    assert during and all(r["phase_shank"] == "" for r in during)  # a missing sensor has no phase
    assert all(r["fused_kalman"] != "" and r["fused_hopf"] != "" for r in during)  # the fusion goes on
    assert float(rows[-1]["time_s"]) == pytest.approx(stream.t[-1])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--data", "{data}", "--sensors", "thigh,elbow"], "GaitDataError: "),
        (["--data", "{data}", "--train-fraction", "1.5"], "train-fraction must lie in"),
        (["--events", "{data}"], "--events needs --data"),
        (["--data", "{data}.missing"], "GaitDataError: "),
        (["--sensors", "thigh,elbow"], "['elbow'] are not in the built-in walk"),
        (["--format", "gaitpdb"], "--format needs --data"),
        (["--data", "{data}", "--heel-strikes", "toe"], "--heel-strikes ['toe'] are not sensors"),
        (["--data", "{data}", "--format", "gaitpdb"], "GaitDataError: "),
    ],
)
def test_phase_job_errors(walk_files, tmp_path, capsys, args, message):
    """Bad arguments exit 2 with the usage line; bad data exit 1 with the named error, never as usage."""
    _, data, _ = walk_files
    argv = ["phase", "--out", str(tmp_path / "out"), *(a.format(data=data) for a in args)]
    if message.startswith("GaitDataError"):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert err.startswith("cpgjax phase: GaitDataError: ") and "usage:" not in err
    else:
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_phase_job_without_a_usable_sensor_is_a_named_error(tmp_path, capsys):
    """Constant and empty channels: PhaseTrainingError (exit 1, its class and every reason), not a
    usage error or an internal one; the warnings name the sensors dropped."""
    t = np.arange(0, 20, 0.01)
    data = tmp_path / "flat.csv"
    data.write_text("time,a,b\n" + "".join(f"{x:.2f},1.5,{'' if i % 2 else 0}\n" for i, x in enumerate(t)))
    with pytest.warns(SensorDroppedWarning) as record:
        assert main(["phase", "--data", str(data), "--out", str(tmp_path / "out")]) == 1
    messages = [str(w.message) for w in record]
    assert any("sensor 'a' dropped: constant signal (1.5)" in m for m in messages)
    assert any("sensor 'b' dropped: constant signal (0)" in m for m in messages)
    err = capsys.readouterr().err
    assert err.startswith("cpgjax phase: PhaseTrainingError: phase training: no usable sensor (a: constant signal")
    assert "b: constant signal (0)" in err and "usage:" not in err


@pytest.mark.slow
def test_phase_job_on_a_gaitpdb_walk(tmp_path, capsys):
    """``cpgjax phase --data GaCo01_01.txt --format gaitpdb`` with no other flag (40 % training):
    every sensor trains, both feet's contacts and foot-offs are fused, the baselines run; the fused
    error recomputed from phase.csv matches the summary, stays under 3.5 % RMS (2.3 % measured at
    30 % training) and beats each single sensor and the offline Hilbert phase."""
    path = data_dir("physionet_gaitpdb") / "GaCo01_01.txt"
    out = tmp_path / "out"
    assert main(["phase", "--data", str(path), "--format", "gaitpdb", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert {s: v["status"] for s, v in summary["sensors"].items()} == dict.fromkeys(
        ("left_force", "right_force", "composite"), "ok"
    )
    gait_events = {(e["sensor"], e["edge"]): e for e in summary["heel_strikes"]}
    assert set(gait_events) == {(f, e) for f in ("right_force", "left_force") for e in ("onset", "offset")}
    assert all(e["detections"] >= 25 and 0 < e["sigma_rad"] < 0.3 for e in gait_events.values())
    # the learnt phases are a walk's (fractions of the right foot's stride): the right heel strike
    # at 0, the left at about a half, each foot off the ground at about 60 % of its own stride
    cycle = {k: np.mod(e["offset_rad"] / (2 * np.pi), 1) for k, e in gait_events.items()}
    assert min(cycle["right_force", "onset"], 1 - cycle["right_force", "onset"]) < 0.01
    assert abs(cycle["left_force", "onset"] - 0.5) < 0.05
    assert 0.55 < cycle["right_force", "offset"] < 0.68 and 0.05 < cycle["left_force", "offset"] < 0.18
    fused = summary["phase_error"]["fused"]
    with (out / "phase.csv").open() as f:
        rows = list(csv.DictReader(f))
    events = load_gaitpdb(path).events
    rms, median = _errors_from_csv(rows, "fused_kalman", events, summary["counted_from_s"])
    assert fused["rms_pct"] == pytest.approx(rms, rel=2e-3) and fused["median_abs_pct"] == pytest.approx(
        median, rel=5e-3
    )
    assert fused["rms_pct"] < 3.5
    comparison = summary["comparison"]
    assert {"heel_strike_timer", "gait_event_timer", "ekf", "fused_hopf", "hilbert.composite"} <= set(comparison)
    for s in ("left_force", "right_force", "composite"):
        assert fused["rms_pct"] < summary["phase_error"][s]["rms_pct"]
        assert fused["rms_pct"] < comparison[f"hilbert.{s}"]["rms_pct"]


def test_inline_cpu_dispatch_applies_before_the_first_computation():
    """In a fresh process it turns JAX's asynchronous CPU dispatch off; once the CPU backend runs
    (as in this test session) it changes nothing and says so."""
    script = (
        "import jax; from cpgjax.phase import inline_cpu_dispatch; "
        "print(inline_cpu_dispatch(), jax.config.read('jax_cpu_enable_async_dispatch'))"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["True", "False"]
    jax.numpy.zeros(1).block_until_ready()  # the backend runs
    assert jax.config.read("jax_cpu_enable_async_dispatch") and inline_cpu_dispatch() is False
    assert jax.config.read("jax_cpu_enable_async_dispatch")
