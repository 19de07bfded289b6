"""The speed-modulated CPG: the Fourier baseline, network_at, recovery of a known modulation, the
job's table and its named errors."""

import csv
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import data_dir

from cpgjax import fit as F
from cpgjax import modulation as M
from cpgjax.cli import main as cli_main
from cpgjax.errors import UsageError
from cpgjax.gait import GaitCycle
from cpgjax.jobs import fit as job

SPEEDS = (0.6, 0.9, 1.2, 1.5)


def hip_cycle(subject, speed, offset, amplitude=20.0, m=32, harmonic=0.0):
    wt = 2 * np.pi * np.arange(m) / m
    hip = offset + amplitude * np.cos(wt) + harmonic * np.cos(2 * wt + 0.5)
    return GaitCycle(
        name=f"{subject}_{speed}",
        percent=100 * np.arange(m) / m,
        angles={"hip": hip},
        sd=None,
        period_s=None,
        source="test",
        meta={"subject": subject, "speed_mps": speed},
    )


def test_polynomial_fit_and_fourier_interpolation_are_exact_for_polynomial_coefficients():
    rng = np.random.default_rng(0)
    m, speeds = 64, np.asarray([0.7, 1.0, 1.3, 1.8])
    wt = 2 * np.pi * np.arange(m) / m
    a, b = rng.normal(size=(2, 4, 2))  # per joint: mean and 3 harmonics' amplitude, linear in speed

    def curves(v):
        return np.stack([sum((a[k, j] + b[k, j] * v) * np.cos(k * wt + 0.3 * k) for k in range(4)) for j in (0, 1)], -1)

    cyc = np.stack([curves(v) for v in speeds])
    for left in range(4):  # interpolation (1, 2) and extrapolation (0, 3)
        predicted = M.fourier_interpolation(cyc, speeds, left, harmonics=(3, 3))
        np.testing.assert_allclose(predicted, cyc[left], atol=1e-10)
        # the curve of the left-out speed is not used
        other = cyc.copy()
        other[left] += 100.0
        np.testing.assert_allclose(M.fourier_interpolation(other, speeds, left, harmonics=(3, 3)), predicted)
    # fewer harmonics drop the rest, as the truncation does; quadratic coefficients need degree 2
    truncated = M.fourier_interpolation(cyc, speeds, 1, harmonics=(1, 2))
    np.testing.assert_allclose(truncated, F.fourier_truncation(cyc[1], (1, 2)), atol=1e-10)
    quad = cyc + (speeds**2)[:, None, None] * np.cos(wt)[None, :, None]
    assert np.max(np.abs(M.fourier_interpolation(quad, speeds, 1, (3, 3)) - quad[1])) > 0.01
    np.testing.assert_allclose(M.fourier_interpolation(quad, speeds, 1, (3, 3), degree=2), quad[1], atol=1e-9)
    np.testing.assert_allclose(M.polynomial_fit(speeds, 2 - 3 * speeds, 1), [2.0, -3.0], atol=1e-12)
    with pytest.raises(ValueError, match="left_out=4"):
        M.fourier_interpolation(cyc, speeds, 4, (3, 3))


def _modulated(speed_slope=0.3):
    """A SpeedModulated built by hand from one design: offset and Omega linear in speed."""
    cycle = hip_cycle("s", 1.0, 5.0)
    model = F.extended_model(cycle, ("hip",), harmonics=1, samples=32)
    problem = F._problem(model, F._curves(cycle, ("hip",), 32), np.abs(model.y0) + 1.0)
    u = F._encode(model.network, jnp.asarray(model.y0), jnp.asarray(model.period), problem)
    coef = {k: jnp.stack([v, jnp.full_like(v, speed_slope)]) for k, v in u.items() if k != "y0"}
    y0 = jnp.stack([u["y0"], jnp.zeros_like(u["y0"])])
    net = M.SpeedModulated(coef, y0, model.network, problem, jnp.asarray(1.0), jnp.asarray(0.5), ("hip",))
    return net, model, u


def test_network_at_is_the_polynomial_and_jits_and_vmaps():
    net, model, u = _modulated()
    speeds = jnp.asarray([0.5, 1.0, 1.7])
    for v in speeds:
        x = (float(v) - 1.0) / 0.5
        n, y0, period = net.network_at(v)
        # offsets in units of 10 deg, Omega on a log scale with step 0.05 (cpgjax.fit's parametrisation)
        np.testing.assert_allclose(n.offset, model.network.offset + 10 * 0.3 * x, rtol=1e-5)
        np.testing.assert_allclose(n.Omega, model.network.Omega * np.exp(0.05 * 0.3 * x), rtol=1e-5)
        np.testing.assert_allclose(period, model.period * np.exp(0.05 * 0.3 * x), rtol=1e-5)
        np.testing.assert_allclose(y0, model.y0, rtol=1e-5)
    batched = jax.jit(jax.vmap(net.network_at))(speeds)
    for i, v in enumerate(speeds):
        one = net.network_at(v)
        for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(jax.tree.map(lambda x, i=i: x[i], batched)), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-6)
    grad = jax.grad(lambda v: net.network_at(v)[0].offset[0])(1.2)
    assert float(grad) == pytest.approx(10 * 0.3 / 0.5, rel=1e-5)


def test_speed_errors_name_the_subject_and_the_value():
    good = [hip_cycle("S1", v, 0.0) for v in SPEEDS]
    missing = [*good[:3], hip_cycle("S1", None, 0.0)]
    with pytest.raises(ValueError, match=r"cycle 'S1_None' of subject 'S1' has no walking speed"):
        M.fit_across_speed(missing)
    with pytest.raises(ValueError, match=r"subject 'S1' has 2 speed\(s\) \[0.6, 0.9\]"):
        M.fit_across_speed(good[:2])
    with pytest.raises(ValueError, match="repeated speeds"):
        M.fit_across_speed([*good[:3], hip_cycle("S1", 0.6, 1.0)])
    with pytest.raises(ValueError, match="degree"):
        M.fit_across_speed(good[:3], degree=2)
    with pytest.raises(ValueError, match="FitConfig.segments must be 1, got 4"):
        M.fit_across_speed(good, config=F.FitConfig(samples=32, segments=4))
    with pytest.raises(UsageError, match=r"--across speed: .*subject 'S2' has 2 speed"):
        job.speed_groups([*good, hip_cycle("S2", 1.0, 0.0), hip_cycle("S2", 1.3, 0.0)])
    with pytest.raises(SystemExit) as exit_:
        cli_main(["fit", "--across", "speed"])  # no --data: a usage error (exit 2)
    assert exit_.value.code == 2


@pytest.mark.slow  # 30-50 s of CPU, mostly compilation (2-core machine, shared)
def test_a_known_linear_modulation_is_recovered_and_predicts_the_left_out_speed():
    # the truth: a hip cycle whose offset is linear in speed (a hybrid oscillator's exact circle)
    offset = lambda v: -4.0 + 10.0 * v  # noqa: E731
    cycles = [hip_cycle("S", v, offset(v)) for v in SPEEDS]
    config = F.FitConfig(samples=32, steps=60, chunks=2, settle_periods=10, learning_rate=0.02)
    one = lambda c, j, samples: F.extended_model(c, j, harmonics=1, samples=samples)  # noqa: E731
    result = M.fit_across_speed(cycles, joints=("hip",), model=one, left_out=2, config=config)
    assert result.trained.tolist() == [True, True, False, True]
    assert result.reasons == ("",) * 4
    # the left-out speed (interpolation) is predicted, not only the fitted ones
    assert float(result.rms_deg[2, 0]) < 0.02
    # the per-speed designs lie on the truth here, so their regression on speed (the start) is
    # exact too: the joint optimisation must keep it (float32 noise), at the left-out speed as well
    assert np.all(result.rms_deg[:, 0] < 0.02) and np.all(result.start_rms_deg[:, 0] < 0.02)
    for v in (*SPEEDS, 1.8):  # 1.8 m/s: extrapolation
        net, y0, period = result.network_at(v)
        assert float(net.offset[0]) == pytest.approx(offset(v), abs=0.3)
        assert float(period) == pytest.approx(F.DEFAULT_PERIOD, rel=1e-2)
    # network_at a fitted speed reproduces the joint fit's cycle (an independent limit-cycle search)
    net, y0, period = result.network_at(SPEEDS[0])
    cycle = F._cycles(net, y0, period, config, None)
    curve = np.asarray(cycle.orbit[:, 0, :]) @ np.asarray(result.model.readout).T
    mse, _ = F.aligned_errors(jnp.asarray(curve, jnp.float32), jnp.asarray(result.cycles[0], jnp.float32))
    assert float(np.sqrt(mse[0])) < 0.05


@pytest.mark.slow  # about a minute of CPU: per-speed fits, 5 modulated fits, the Fourier baseline
def test_across_speed_job_writes_its_table_resumes_and_refuses_other_settings(tmp_path):
    source = data_dir("fukuchi2018_angles")
    data = tmp_path / "data"
    data.mkdir()
    for f in [*sorted(source.glob("WBDS01walkT*ang.txt")), source / "speeds_unverified.csv"]:
        shutil.copy(f, data)
    out = tmp_path / "out"
    kwargs = dict(data=data, fmt="fukuchi", model="extended", joints=("hip",), across="speed", progress=False)
    summary = job.run(out, steps=4, **kwargs)
    with (out / job.ACROSS_RESULTS).open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["left_out"], r["kind"]) for r in rows] == [
        ("WBDS01_T02_R", "extrapolation"),
        ("WBDS01_T04_R", "interpolation"),
        ("WBDS01_T06_R", "interpolation"),
        ("WBDS01_T08_R", "extrapolation"),
    ]
    speeds = [float(r["speed_mps"]) for r in rows]
    assert speeds == sorted(speeds) and speeds[0] == pytest.approx(0.67)
    for r in rows:  # every column has a value; the per-speed fits come from results.csv
        for key in ("modulated_rms_deg", "fourier_interpolation_rms_deg", "per_speed_fit_rms_deg"):
            assert 0 < float(r[key]) < 30, (key, r)
    across = summary["across_speed"]
    assert across["median"]["rows"] == 4
    assert across["target_met"] == (
        across["median"]["modulated_rms_deg"] <= across["median"]["fourier_interpolation_rms_deg"]
    )
    strict = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert strict["across_speed"]["median"] == across["median"]
    assert (out / "fits" / "modulated_extended_WBDS01.npz").exists()
    # the same settings resume (nothing refitted, the same table); other settings are refused
    again = job.run(out, steps=4, **kwargs)
    assert again["across_speed"]["median"] == across["median"]
    with pytest.raises(UsageError, match="other settings"):
        job.run(out, steps=6, **kwargs)
