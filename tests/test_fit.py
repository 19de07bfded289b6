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
from helpers import data_dir

import cpgjax as cj
from cpgjax import fit as F
from cpgjax.gait import GaitCycle, load_fukuchi, normative_gait, paper_targets

SMALL = F.FitConfig(samples=64, steps=40, chunks=2, settle_periods=10)


def sine_target(name, amplitude, offset, period, harmonic=0.0):
    pct = 100 * np.arange(64) / 64
    wt = 2 * np.pi * pct / 100
    hip = offset + amplitude * np.cos(wt) + harmonic * np.cos(2 * wt + 0.5)
    return GaitCycle(name=name, percent=pct, angles={"hip": hip}, sd=None, period_s=period, source="test", meta={})


@pytest.mark.slow  # 20 s of CPU (2-core machine, shared)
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


@pytest.mark.slow  # 40 s of CPU (2-core machine, shared)
def test_a_segmented_fit_recovers_the_cycle_too():
    truth = sine_target("truth", 20.0, 5.0, 1.2)
    model = dataclasses.replace(F.extended_model(sine_target("start", 15.0, 0.0, 1.0), harmonics=1), period=1.2)
    config = F.FitConfig(samples=64, steps=600, chunks=6, learning_rate=0.02, segments=4)
    result = F.fit(model, truth, config=config)
    assert result.y0.shape == (1,) + model.y0.shape  # the first segment's start: the state fitted
    assert float(result.rms_deg[0, 0]) < 0.05  # scored on the steady-state cycle from there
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


def _paper_loss(segments, remat=False):
    """The paper model's loss on its own targets (64 samples) as a function of its variables,
    and variables a little away from the optimum (with segments, the others start on the
    design's orbit)."""
    tgt = paper_targets(n=64)
    model = F.paper_model(tgt, samples=64)
    problem = F._problem(model, tgt.array(), np.abs(model.y0) + 1.0)
    u = F._encode(model.network, jnp.asarray(model.y0), model.period, problem)
    if segments > 1:
        orbit = F._states(model.network, jnp.asarray(model.y0).reshape(-1), model.period / 64, 48)
        u["starts"] = orbit[16::16].reshape((3,) + model.y0.shape) / problem.state_scale[None]
    config = F.FitConfig(samples=64, segments=segments, remat=remat)

    def loss(u):
        return F._loss(u, model.network, problem, config)

    return loss, jax.tree.map(lambda x: x + 0.01, u)


@pytest.mark.slow  # 38 s of CPU a case (2-core machine, shared)
@pytest.mark.parametrize("segments", [1, 4])
def test_loss_gradient_matches_finite_differences(x64, segments):
    loss, u = _paper_loss(segments)
    keys = ["eps0", "p1", "Omega0", "offset1", "c_product0", "y0", "log_period", "switch_phase"]
    keys += ["starts"] if segments > 1 else []
    grads = jax.jit(jax.grad(loss))(u)
    f = jax.jit(loss)
    rng = np.random.default_rng(0)
    for key in keys:
        g = np.asarray(grads[key]).ravel()
        idx = int(np.argmax(np.abs(g))) if key not in ("y0", "starts") else int(rng.integers(g.size))
        h = 1e-6
        bump = np.zeros(g.size)
        bump[idx] = h
        up = {**u, key: u[key] + bump.reshape(np.shape(u[key]))}
        down = {**u, key: u[key] - bump.reshape(np.shape(u[key]))}
        fd = (float(f(up)) - float(f(down))) / (2 * h)
        assert g[idx] == pytest.approx(fd, rel=1e-4, abs=1e-7), key


@pytest.mark.slow  # 25 s of CPU a case (2-core machine, shared)
@pytest.mark.parametrize("segments", [1, 4])
def test_forward_mode_and_remat_give_the_reverse_gradient(x64, segments):
    loss, u = _paper_loss(segments)
    value, grads = jax.jit(jax.value_and_grad(loss))(u)
    scale = max(float(jnp.max(jnp.abs(g))) for g in jax.tree.leaves(grads) if g.size)
    remat_loss, _ = _paper_loss(segments, remat=True)
    for other in (F._GRADIENTS["forward"](loss), jax.value_and_grad(remat_loss)):
        o_value, o_grads = jax.jit(other)(u)
        assert float(o_value) == pytest.approx(float(value), rel=1e-12)
        assert jax.tree.structure(o_grads) == jax.tree.structure(grads)
        for key in grads:
            np.testing.assert_allclose(o_grads[key], grads[key], rtol=1e-8, atol=1e-10 * scale, err_msg=key)


def test_remat_keeps_only_the_states_for_the_backward_pass():
    def stored(remat):  # arrays the loss's forward loop stacks for the backward pass
        loss, u = _paper_loss(1, remat=remat)
        scans = [e for e in jax.make_jaxpr(jax.grad(loss))(u).jaxpr.eqns if e.primitive.name == "scan"]
        assert len(scans) == 2  # the loop forward, then its transpose
        return len(scans[0].outvars)

    assert stored(True) <= 6 < 100 < stored(False)


@pytest.mark.slow  # 25 s of CPU (2-core machine, shared)
def test_a_fit_in_forward_mode_takes_the_same_steps():
    truth = sine_target("truth", 20.0, 5.0, 1.2)
    model = dataclasses.replace(F.extended_model(sine_target("start", 15.0, 0.0, 1.0), harmonics=1), period=1.2)
    reverse = F.fit(model, truth, config=SMALL)
    forward = F.fit(model, truth, config=dataclasses.replace(SMALL, gradient="forward"))
    np.testing.assert_allclose(forward.history, reverse.history, rtol=1e-4)
    np.testing.assert_allclose(forward.y0, reverse.y0, rtol=1e-3)  # float32 Adam: rounding differs
    assert float(forward.history[0, -1]) < float(forward.history[0, 0])  # the steps went somewhere


def test_segments_shoot_the_same_orbit_in_pieces(x64):
    tgt = paper_targets(n=64)
    model = F.paper_model(tgt, samples=64)
    problem = F._problem(model, tgt.array(), np.abs(model.y0) + 1.0)
    net, y0 = model.network, jnp.asarray(model.y0)
    whole, end = F._orbit_errors(net, y0, model.period, problem, 64)
    orbit = np.asarray(F._states(net, y0.reshape(-1), model.period / 64, 64)).reshape((65,) + y0.shape)
    starts = jnp.asarray(orbit[:-1:16])  # four segments from the states the single shot passes
    pieces, ends = F._segment_errors(net, starts, model.period, problem, 64)
    np.testing.assert_allclose(pieces, whole, rtol=1e-10)
    np.testing.assert_allclose(ends[:-1], starts[1:], atol=1e-10)  # each segment ends at the next start
    np.testing.assert_allclose(ends[-1], end, atol=1e-10)
    # the optimiser's variables start the segments on the orbit from the state the fit begins at
    config = dataclasses.replace(SMALL, samples=64, segments=4)
    cycle = F._cycles(
        jax.tree.map(lambda x: jnp.asarray(x)[None], net), y0[None], jnp.asarray([model.period]), config, None
    )
    u = F._start_variables(
        jax.tree.map(lambda x: jnp.asarray(x)[None], net),
        jnp.asarray(cycle.state, jnp.float64),
        jnp.asarray(cycle.period, jnp.float64),
        jax.tree.map(lambda x: jnp.asarray(x)[None], problem),
        config,
    )
    assert u["starts"].shape == (1, 3) + y0.shape
    state, period = jnp.asarray(cycle.state[0], jnp.float64), float(cycle.period[0])
    on_cycle = np.asarray(F._states(net, state.reshape(-1), period / 64, 48)).reshape((49,) + y0.shape)
    np.testing.assert_allclose(np.asarray(u["starts"][0]) * problem.state_scale, on_cycle[16::16], rtol=1e-6)


def test_the_loop_compiles_beside_the_start_search(caplog):
    """fit lowers the optimiser's loop, its first loss and the final check for the design's
    variables, and compiles them in another thread while it finds the start: this thread then
    finds them in jit's cache. (A stand-in of other types, a weakly typed leaf for one, would make
    this thread compile them again.)"""
    model = F.extended_model(sine_target("start", 15.0, 0.0, 1.0), harmonics=2)
    config = dataclasses.replace(SMALL, steps=4, settle_periods=2)
    caplog.set_level("WARNING")
    with jax.log_compiles(True):  # thread-local: the other thread's compilations are not logged
        F.fit(model, sine_target("truth", 20.0, 5.0, 1.2), config=config)
    here = [r.getMessage() for r in caplog.records if "XLA compilation of" in r.getMessage()]
    assert any("_find" in m for m in here), here  # what this thread compiles itself is logged
    assert not [m for m in here if any(f"jit({f})" in m for f in ("_begin", "_run_chunk", "_fit_errors"))], here


@pytest.mark.slow  # 56 s of CPU (2-core machine, shared)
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
    with pytest.raises(ValueError, match="samples=64 must be a multiple of segments=5"):
        F.FitConfig(samples=64, segments=5)
    with pytest.raises(ValueError, match="gradient must be one of .*, got 'backward'"):
        F.FitConfig(gradient="backward")
    with pytest.raises(ValueError, match="remat must be True or False, got 'yes'"):
        F.FitConfig(remat="yes")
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
    # the resumed process reads the killed one's compiled code from a persistent cache
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "xla")}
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
        main(["fit", "--data", str(tmp_path), "--format", "csv", "--out", str(tmp_path)])
    assert "no *.csv files" in capsys.readouterr().err
    _write_targets(tmp_path / "data", 1)  # data that loads: the model check is what stops it
    with pytest.raises(SystemExit) as stop:
        main(["fit", "--data", str(tmp_path / "data"), "--format", "csv", "--model", "nope", "--out", str(tmp_path)])
    assert stop.value.code == 2
    assert "--model must be one of ('paper', 'extended'), got 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "results.csv").exists() and not (tmp_path / "config.json").exists()


def test_fourier_rms_is_the_power_above_k_harmonics():
    wt = 2 * np.pi * np.arange(64) / 64
    curves = np.stack([3 + 3 * np.cos(wt) + 2 * np.cos(3 * wt + 0.4) + np.sin(5 * wt), 4 * np.cos(2 * wt)], 1)
    # closed forms: a harmonic of amplitude a has RMS a / sqrt(2); harmonics are orthogonal
    np.testing.assert_allclose(F.fourier_rms(curves, (3, 1)), [1 / np.sqrt(2), 4 / np.sqrt(2)], rtol=1e-12)
    np.testing.assert_allclose(F.fourier_rms(curves, (1, 2)), [np.sqrt(5 / 2), 0.0], atol=1e-12)
    np.testing.assert_allclose(F.fourier_rms(curves, (0, 0))[0], np.std(curves[:, 0]), rtol=1e-12)
    np.testing.assert_allclose(F.fourier_truncation(curves, (5, 2)), curves, atol=1e-12)
    with pytest.raises(ValueError, match="one integer >= 0 per joint"):
        F.fourier_rms(curves, (1,))
    # the models' sizes: the extended model's harmonics per joint, the paper's knee at twice the hip
    assert F.extended_model(normative_gait(), harmonics=3).harmonics == (3, 3, 3)
    assert F.paper_model(normative_gait()).harmonics == (1, 2)


def test_a_fit_is_converged_only_when_every_check_passes():
    config = F.FitConfig(steps=10, chunks=5)
    good = {
        "history": np.array([[9.0, 4.0, 2.0, 1.5, 1.2, 1.2]]),
        "plateau": np.array([True]),
        "iterations": np.array([10]),
        "rms": np.array([[0.5, 1.0]]),
        "design_rms": np.array([[1.0, 1.0]]),
        "cycle_period": np.array([1.0]),
        "target_period": np.array([1.0]),
        "multiplier": np.array([0.5]),
    }

    def status(**change):
        args = {**good, **{k: np.asarray(v) for k, v in change.items()}}
        code, reason = F._status(*args.values(), config)
        return F.FitStatus(int(code[0])), reason[0]

    assert status() == (F.FitStatus.CONVERGED, "")
    code, why = status(history=[[9.0, 4.0, 2.0, 1.5, np.nan, np.nan]], iterations=[7])
    assert code == F.FitStatus.NON_FINITE and "after 7 iterations" in why
    code, why = status(cycle_period=[1.05])
    assert code == F.FitStatus.NO_STABLE_CYCLE and "5.0 % off the target's 1 s" in why
    code, why = status(multiplier=[1.01])
    assert code == F.FitStatus.NO_STABLE_CYCLE and "Floquet multiplier 1.01" in why
    code, why = status(rms=[[1.2, 1.0]])  # sqrt((1.44 + 1) / 2) = 1.105 > 1: worse than the start
    assert code == F.FitStatus.WORSE_THAN_START and "1.105 deg is above the harmonic-balance start's 1 deg" in why
    assert status(rms=[[1.0, 1.004]])[0] == F.FitStatus.CONVERGED  # within float32 noise of the start
    code, why = status(plateau=[False], history=[[9.0, 4.0, 2.0, 1.5, 1.3, 1.2]])
    assert code == F.FitStatus.NOT_CONVERGED and "fell by 0.1 deg^2" in why


# --- the job: settings, baselines, strict summaries, failures ------------------------------------

JOB_STEPS = ["--steps", "10", "--validate", "subjects"]
TARGETS = ["t0", "t1", "t2"]


def _harmonic_hip(i: int, wt: np.ndarray) -> np.ndarray:
    return (10 + i) * np.cos(wt) + 2 * np.cos(2 * wt) + 0.5 * np.cos(6 * wt + i)


def _write_harmonic_targets(folder: Path, n: int = 3) -> None:
    """Hip curves with a 6th harmonic of 0.5 deg: the 4-harmonic truncation misses exactly it."""
    folder.mkdir(parents=True)
    pct = np.arange(0, 101, 2.0)
    wt = 2 * np.pi * pct / 100
    for i in range(n):
        hip = _harmonic_hip(i, wt)
        np.savetxt(folder / f"t{i}.csv", np.stack([pct, hip], 1), delimiter=",", header="percent,hip", comments="")


def _fit_cli(*args):
    from cpgjax.cli import main

    return main(["fit", *map(str, args)])


@pytest.fixture(scope="module")
def csv_job(tmp_path_factory):
    root = tmp_path_factory.mktemp("fit_job")
    _write_harmonic_targets(root / "data")
    out = root / "out"
    code = _fit_cli("--data", root / "data", "--format", "csv", "--joints", "hip", *JOB_STEPS, "--out", out)
    return root, out, code


@pytest.mark.slow  # the shared csv_job fixture runs the job on 6 lanes, the longest setup here
@pytest.mark.xdist_group("fit_job")
def test_fit_job_summary_is_strict_json_with_the_baselines(csv_job):
    from test_summaries import strict_loads

    root, out, code = csv_job
    assert code == 0
    summary = strict_loads((out / "summary.json").read_text())
    config = strict_loads((out / "config.json").read_text())
    assert config["data"] == str((root / "data").resolve()) and config["joints"] == ["hip"]
    assert config["fit"]["steps"] == 10 and config["model"] == "extended" and config["validate"] == "subjects"
    population = [f"population_without_{t}" for t in TARGETS]
    assert [e["name"] for e in summary["targets"]] == TARGETS + population
    for entry in summary["targets"][:3]:
        assert entry["fourier_harmonics"] == {"hip": 4}
        # the baseline against its closed form: the 6th harmonic's RMS, 0.5 / sqrt(2)
        assert entry["fourier_rms_deg"]["hip"] == pytest.approx(0.5 / np.sqrt(2), rel=1e-6)
        assert entry["improvement_deg"]["hip"] == pytest.approx(
            entry["design_rms_deg"]["hip"] - entry["rms_deg"]["hip"], abs=1e-6
        )
        assert entry["converged"] == (entry["status"] == "CONVERGED")
        assert (entry["reason"] == "") == entry["converged"]
    assert sum(summary["status_counts"].values()) == 6
    assert {"fit_0_extended_cycles.png", "fit_0_extended_rms.png"} <= set(summary["figures"])


def _aligned_rms_brute_force(curve: np.ndarray, target: np.ndarray, shifts: int = 4096) -> float:
    """The least RMS over a dense grid of time shifts (Fourier interpolation): an independent check
    of the job's phase-aligned errors."""
    m = curve.size
    f = np.fft.rfft(curve)
    k = np.arange(f.size)
    best = min(
        np.sqrt(np.mean((np.fft.irfft(f * np.exp(2j * np.pi * k * s), m) - target) ** 2))
        for s in np.arange(shifts) / shifts
    )
    return float(best)


@pytest.mark.slow  # the shared csv_job fixture runs the job on 6 lanes, the longest setup here
@pytest.mark.xdist_group("fit_job")
def test_fit_job_validates_on_left_out_subjects(csv_job):
    from test_summaries import strict_loads

    _, out, _ = csv_job
    summary = strict_loads((out / "summary.json").read_text())
    rms = {e["name"]: e["rms_deg"]["hip"] for e in summary["targets"]}
    validation = summary["validation"]
    assert validation["kind"] == "subjects" and validation["skipped"] == []
    assert [c["name"] for c in validation["checks"]] == TARGETS
    wt = 2 * np.pi * np.arange(128) / 128
    curves = np.stack([_harmonic_hip(i, wt) for i in range(3)])
    for i, check in enumerate(validation["checks"]):
        assert check["own_fit_in_sample_rms_deg"]["hip"] == pytest.approx(rms[f"t{i}"], rel=1e-6)
        assert check["training_fit_in_sample_rms_deg"]["hip"] == pytest.approx(
            rms[f"population_without_t{i}"], rel=1e-6
        )
        # the baseline: the mean of the two other curves as the prediction of the left-out one
        others = np.mean(np.delete(curves, i, axis=0), axis=0)
        expected = _aligned_rms_brute_force(others, curves[i])
        assert check["training_mean_curve_rms_deg"]["hip"] == pytest.approx(expected, rel=1e-3, abs=1e-4)
        # the triangle inequality (shifts compose): out of sample, the population network is within
        # its in-sample error of the baseline's
        out_of_sample = check["training_fit_out_of_sample_rms_deg"]["hip"]
        in_sample = check["training_fit_in_sample_rms_deg"]["hip"]
        assert expected - in_sample - 1e-3 <= out_of_sample <= expected + in_sample + 1e-3
    median = validation["median"]["training_mean_curve_rms_deg"]["hip"]
    assert median == pytest.approx(np.median([c["training_mean_curve_rms_deg"]["hip"] for c in validation["checks"]]))


@pytest.mark.slow  # the shared csv_job fixture runs the job on 6 lanes, the longest setup here
@pytest.mark.xdist_group("fit_job")
def test_fit_job_resumes_the_same_settings_and_refuses_others(csv_job, monkeypatch, capsys):
    root, out, _ = csv_job
    before = _rows(out / "results.csv")
    monkeypatch.setattr(F, "fit", lambda *a, **k: pytest.fail("a resumed run refitted a finished target"))
    args = ["--data", root / "data", "--format", "csv", "--joints", "hip", *JOB_STEPS, "--out", out]
    assert _fit_cli(*args) == 0
    assert _rows(out / "results.csv") == before
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:  # the stale-results case of issue 17: other settings, same --out
        _fit_cli("--data", root / "data", "--format", "csv", "--joints", "hip", "--steps", "20", "--out", out)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "holds a run with other settings (fit:" in err and "'steps': 10" in err and "'steps': 20" in err
    assert _rows(out / "results.csv") == before


def test_fit_job_unknown_joints_are_a_usage_error_listing_the_datas(capsys, tmp_path):
    root = tmp_path
    _write_harmonic_targets(root / "data")
    with pytest.raises(SystemExit) as stop:
        _fit_cli("--data", root / "data", "--format", "csv", "--joints", "hip,elbow", "--out", tmp_path / "o")
    assert stop.value.code == 2 and "no joint(s) 'elbow' in the data; it has hip" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _fit_cli("--data", root / "data", "--format", "csv", "--model", "paper", "--out", tmp_path / "o")
    assert "the paper model reads out hip and knee" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # CSV cycles keep no strides to fold
        _fit_cli("--data", root / "data", "--format", "csv", "--validate", "strides", "--out", tmp_path / "o")
    assert "--validate strides needs several strides per target (C3D input keeps them); 't0' has 0" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        _fit_cli("--validate", "subjects", "--out", tmp_path / "o")
    assert "--validate needs --data" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_a_curve_no_joint_can_make_is_refused_at_load_time(tmp_path, capsys):
    from cpgjax.gait import GaitDataError, load_csv

    _write_harmonic_targets(tmp_path / "data", 2)
    path = tmp_path / "data" / "t1.csv"
    lines = path.read_text().splitlines()
    lines[5] = "8.0,1e300"  # line 6 of the file: the 5th data row
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(GaitDataError, match=r"t1.csv: column 'hip': angle 1e\+300 deg at line 6 is beyond \+-360"):
        load_csv(path, unit="deg")
    assert _fit_cli("--data", tmp_path / "data", "--format", "csv", "--out", tmp_path / "out") == 1
    assert "GaitDataError" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_a_job_where_every_target_failed_exits_non_zero(tmp_path, monkeypatch, capsys):
    from test_summaries import strict_loads

    from cpgjax.jobs import fit as job

    def no_balance(target, joints=None):
        raise ValueError(f"no real harmonic balance for {target.name}")

    monkeypatch.setitem(F.MODELS, "extended", no_balance)
    _write_harmonic_targets(tmp_path / "data", 2)
    with pytest.raises(job.FitJobError, match=r"every one of the 2 target\(s\) failed .*DESIGN_FAILED"):
        job.run(tmp_path / "out", data=tmp_path / "data", fmt="csv", joints=["hip"], steps=10, progress=False)
    summary = strict_loads((tmp_path / "out" / "summary.json").read_text())  # NaN rows as null
    assert summary["status_counts"] == {"DESIGN_FAILED": 2}
    entry = summary["targets"][0]
    assert entry["rms_deg"] == {"hip": None} and entry["reason"] == "no real harmonic balance for t0"
    assert summary["non_finite"]["targets[0].rms_deg.hip"] == "nan"
    args = ["--data", tmp_path / "data", "--format", "csv", "--joints", "hip", "--steps", "10"]
    assert _fit_cli(*args, "--out", tmp_path / "out2") == 1
    assert "FitJobError: fit: every one of the 2 target(s) failed" in capsys.readouterr().err


@pytest.mark.slow
def test_the_paper_model_keeps_a_finite_gradient_where_the_other_half_cycles_set_is_stiff():
    """On this Fukuchi walk the loss was finite but its gradient NaN at the start: a lane that did
    not cross the switch still took (and discarded) a step with the other, stiff parameter set,
    whose overflow came back through ``where`` as ``0 * inf``. The fit must now run its steps."""
    target = load_fukuchi(data_dir("fukuchi2018_angles") / "WBDS01walkT02ang.txt")
    target = target[0] if isinstance(target, list | tuple) else target
    result = F.fit(F.paper_model(target), target, config=F.FitConfig(steps=10, chunks=1))
    assert int(result.iterations[0]) == 10
    assert F.FitStatus(int(result.status[0])) != F.FitStatus.NON_FINITE
    assert np.all(np.isfinite(result.loss)) and result.loss[0] <= result.history[0, 0]
