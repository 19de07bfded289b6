"""The fitting engine: recovery of known cycles, phase alignment, gradients, batches, the job."""

import csv
import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cpgjax as cj
from cpgjax import fit as F
from cpgjax.gait import GaitCycle, normative_gait, paper_targets

SMALL = F.FitConfig(samples=64, steps=40, chunks=2, settle_periods=10)


def sine_target(name, amplitude, offset, period, harmonic=0.0):
    pct = 100 * np.arange(64) / 64
    wt = 2 * np.pi * pct / 100
    hip = offset + amplitude * np.cos(wt) + harmonic * np.cos(2 * wt + 0.5)
    return GaitCycle(name=name, percent=pct, angles={"hip": hip}, sd=None, period_s=period, source="test", meta={})


def test_fit_recovers_a_cycle_generated_by_the_model():
    # the truth: one hybrid oscillator (Hebisch's relation: a circle of radius A, period 2 pi / Omega)
    truth = sine_target("truth", 20.0, 5.0, 1.2)
    start = F.extended_model(sine_target("start", 15.0, 0.0, 1.0), harmonics=1)
    model = dataclasses.replace(start, period=1.2)
    result = F.fit(model, truth, config=F.FitConfig(samples=64, steps=600, chunks=6, learning_rate=0.02))
    net = result.network_at(0)
    assert result.status[0] in (F.FitStatus.CONVERGED, F.FitStatus.NOT_CONVERGED), F.FitStatus(int(result.status[0]))
    assert float(result.rms_deg[0, 0]) < 0.05
    assert float(net.offset[0]) == pytest.approx(5.0, abs=0.05)
    # Omega, p and q trade off against each other (q is free, Hebisch's relation need not hold):
    # the cycle's frequency and amplitude are what the data identify
    assert float(net.Omega[0]) == pytest.approx(2 * np.pi / 1.2, rel=2e-2)
    cycle = result.cycles[0, :, 0]
    assert 0.5 * float(cycle.max() - cycle.min()) == pytest.approx(20.0, abs=0.1)
    assert float(result.cycle_period[0]) == pytest.approx(1.2, rel=1e-2)


def test_aligned_errors_do_not_see_a_time_shift():
    tgt = paper_targets(n=64).array()
    model = np.roll(tgt, 5, axis=0) + 0.3
    base, _ = F.aligned_errors(jnp.asarray(model), jnp.asarray(tgt))
    for k in (0, 17, 40):
        shifted, _ = F.aligned_errors(jnp.asarray(model), jnp.asarray(np.roll(tgt, k, axis=0)))
        np.testing.assert_allclose(shifted, base, rtol=1e-5)
    # a shift between samples (Fourier shift by 0.37 of a sample) is found too
    f = np.fft.rfft(tgt, axis=0)
    frac = np.fft.irfft(f * np.exp(-2j * np.pi * np.arange(f.shape[0]) * 0.37 / 64)[:, None], 64, axis=0)
    mse, _ = F.aligned_errors(jnp.asarray(frac), jnp.asarray(tgt))
    assert float(jnp.max(mse)) < 1e-8
    np.testing.assert_allclose(base, 0.09, rtol=1e-4)  # only the 0.3 deg offset remains


def test_loss_gradient_matches_finite_differences(x64):
    tgt = paper_targets(n=64)
    model = F.paper_model(tgt, samples=64)
    problem = F._problem(model, tgt.array(), np.abs(model.y0) + 1.0)
    u = F._encode(model.network, jnp.asarray(model.y0), model.period, problem)
    u = jax.tree.map(lambda x: x + 0.01, u)  # away from the optimum
    config = F.FitConfig(samples=64)

    def loss(u):
        return F._loss(u, model.network, problem, config)

    grads = jax.jit(jax.grad(loss))(u)
    f = jax.jit(loss)
    rng = np.random.default_rng(0)
    for key in ("eps0", "p1", "Omega0", "offset1", "c_product0", "y0", "log_period", "switch_phase"):
        g = np.asarray(grads[key]).ravel()
        idx = int(np.argmax(np.abs(g))) if key != "y0" else int(rng.integers(g.size))
        h = 1e-6
        bump = np.zeros(g.size)
        bump[idx] = h
        up = {**u, key: u[key] + bump.reshape(np.shape(u[key]))}
        down = {**u, key: u[key] - bump.reshape(np.shape(u[key]))}
        fd = (float(f(up)) - float(f(down))) / (2 * h)
        assert g[idx] == pytest.approx(fd, rel=1e-4, abs=1e-7), key


@pytest.mark.xdist_group("fit_batch")  # test_sharding compares its shapes on 8 devices
def test_batch_equals_one_by_one_and_a_failing_lane_is_flagged():
    targets = [sine_target("a", 20.0, 3.0, 1.0, 3.0), sine_target("b", 12.0, -2.0, 1.3, 2.0)]
    models = [F.extended_model(t, harmonics=2) for t in targets]
    broken = dataclasses.replace(
        models[1], network=eqx.tree_at(lambda n: n.Omega, models[1].network, models[1].network.Omega * 1e4)
    )
    batch = F.fit([models[0], models[1], broken], targets + [targets[1]], names=["a", "b", "bad"], config=SMALL)
    assert batch.names == ("a", "b", "bad")
    assert batch.status[2] in (F.FitStatus.NON_FINITE, F.FitStatus.NO_STABLE_CYCLE)
    assert np.all(np.isfinite(batch.rms_deg[:2]))
    assert list(batch.iterations[:2]) == [SMALL.steps] * 2
    if batch.status[2] == F.FitStatus.NON_FINITE:
        assert batch.iterations[2] < SMALL.steps
    for i in range(2):
        single = F.fit(models[i], targets[i], config=SMALL)
        np.testing.assert_allclose(batch.rms_deg[i], single.rms_deg[0], rtol=1e-3, atol=1e-4)
        np.testing.assert_allclose(batch.y0[i], single.y0[0], rtol=1e-3, atol=1e-3)
        assert batch.status[i] == single.status[0]


def test_paper_model_starts_from_the_papers_design():
    tgt = paper_targets()
    model = F.paper_model(tgt)
    ref = cj.paper_cpg()
    for half in ("negative", "positive"):
        for key in ("p", "q", "Omega", "offset"):
            np.testing.assert_allclose(
                getattr(getattr(model.network, half), key), getattr(getattr(ref, half), key), rtol=1e-5, atol=1e-6
            )
    assert float(model.network.switch_phase) == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(model.y0, cj.paper_initial_state(), atol=1e-6)
    bound = F.model_class_bound(tgt, ("theta3", "theta9", "theta12"))
    assert max(bound.values()) < 1e-3  # the paper's targets are in its own waveform family
    family = F.knee_family(tgt.resample(128).array(["theta3"])[:, 0])
    np.testing.assert_allclose(family["amplitude"], (-29.0, -10.0), atol=1e-3)


def test_bad_input_is_refused():
    tgt = paper_targets()
    with pytest.raises(ValueError, match=r"has no joint.*'ankle'"):
        F.paper_model(tgt, ("theta9", "ankle"))
    with pytest.raises(ValueError, match="not joints of the paper's CPG"):
        F.paper_model(normative_gait(), ("hip", "ankle"))
    with pytest.raises(ValueError, match="2 models for 1 targets"):
        F.fit([F.paper_model(tgt)] * 2, [tgt])
    with pytest.raises(ValueError, match="harmonics must be an integer >= 1, got 0"):
        F.extended_model(tgt, harmonics=0)
    with pytest.raises(ValueError, match="steps=7 must be a multiple of chunks=2"):
        F.FitConfig(steps=7, chunks=2)
    with pytest.raises(ValueError, match="learning_rate must be > 0, got -1"):
        F.FitConfig(learning_rate=-1)
    with pytest.raises(ValueError, match="paper's CPG has no joint 'ankle'"):
        F.model_class_bound(normative_gait(), ("ankle",))


def _write_targets(folder: Path, n: int) -> None:
    folder.mkdir()
    for i in range(n):
        pct = np.arange(0, 101, 4.0)
        hip = (10 + i) * np.cos(2 * np.pi * pct / 100) + 2 * np.cos(4 * np.pi * pct / 100)
        np.savetxt(folder / f"t{i}.csv", np.stack([pct, hip], 1), delimiter=",", header="percent,hip", comments="")


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_fit_job_resumes_after_sigkill(tmp_path):
    names = [f"t{i}" for i in range(6)]
    _write_targets(tmp_path / "data", len(names))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "cpgjax.cli", "fit", "--data", str(tmp_path / "data"), "--format", "csv"]
    cmd += ["--joints", "hip", "--batch-size", "1", "--steps", "10", "--out", str(out)]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results = out / "results.csv"
    deadline = time.time() + 300
    while not (results.exists() and _rows(results)):
        if time.time() > deadline or proc.poll() is not None:
            proc.kill()
            pytest.fail(f"no finished row within 300 s (exit code {proc.poll()})")
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait() == -signal.SIGKILL  # killed mid-run, not finished
    assert not (out / "summary.json").exists()
    before = _rows(results)
    # every row on disk at the kill is a whole one, with its batch's .npz beside it
    for row in before:
        assert row["name"] in names and np.isfinite(float(row["rms_hip_deg"]))
        assert (out / "fits" / f"extended_{row['name']}.npz").exists()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    after = _rows(results)
    assert sorted(r["name"] for r in after) == names
    assert after[: len(before)] == before  # finished targets are neither redone nor lost
    assert len(list((out / "fits").glob("*.npz"))) == len(names)
    summary = (out / "summary.json").read_text()
    assert '"rms_deg"' in summary and '"design_rms_deg"' in summary and '"wall_time_s"' in summary


def test_fit_command_errors_name_the_problem(tmp_path, capsys):
    from cpgjax.cli import main

    with pytest.raises(SystemExit):
        main(["fit", "--data", str(tmp_path / "missing"), "--format", "csv", "--out", str(tmp_path)])
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["fit", "--data", str(tmp_path), "--out", str(tmp_path)])
    assert "--data needs --format" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["fit", "--data", str(tmp_path), "--format", "csv", "--model", "nope", "--out", str(tmp_path)])
    assert "no *.csv files" in capsys.readouterr().err
