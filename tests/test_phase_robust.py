"""The phase estimator on bad recordings (issue 15, item 1): every stage gives a result or a named
error, never NaN and never a traceback.

- training: unusable channels (constant, dead, mostly missing, too few strides) are dropped with a
  :class:`SensorDroppedWarning` naming the sensor and the reason; a model whose fit fails (a NaN
  Floquet multiplier, as on a real recording) is dropped too; with none left,
  :class:`PhaseTrainingError` says why each failed;
- online: hand-made corruptions (a constant or dead channel, clipping, spikes, slow drift, a 5 s
  gap, irregular sampling, 50 and 200 Hz, a stride period change of +-30 %) and hypothesis'
  combinations of them give finite phases in [0, 2 pi) and a cadence.

The trained estimator is one module fixture (one worker, ``xdist_group``); the online cases share
one compiled length (``N`` samples)."""

import copy
import dataclasses
import types

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import cpgjax.limit_cycle as lc
import cpgjax.phase.estimator as E
from cpgjax.errors import CpgjaxError, UsageError
from cpgjax.gait import synthetic_walk
from cpgjax.oscillators import AsymmetricVdPParams, asymmetric_van_der_pol
from cpgjax.phase import PhaseTrainingError, SensorDroppedWarning, estimate, train_estimator
from cpgjax.phase.sensor import _model_failure, isochron_map

SENSORS = ("thigh", "shank", "pressure")
N = 1200  # samples of every online case: one compiled length


def _training_signals(seconds=30.0, seed=0):
    walk = synthetic_walk(seconds, cadence="natural", seed=seed)
    x = walk.array(SENSORS)
    extra = np.column_stack([np.full(walk.t.size, 3.5), np.zeros(walk.t.size)])  # constant, dead
    return walk, np.column_stack([x, extra]), (*SENSORS, "constant", "dead")


@pytest.fixture(scope="module")
def trained():
    walk, x, names = _training_signals()
    with pytest.warns(SensorDroppedWarning) as record:
        est, training = train_estimator(walk.t, x, names, events=walk.events, strike_sensors=("pressure",))
    return est, training, [str(w.message) for w in record]


@pytest.mark.slow
@pytest.mark.xdist_group("robust")
def test_training_drops_unusable_channels(trained):
    est, training, messages = trained
    assert est.names == SENSORS
    assert training.status["constant"] == "dropped: constant signal (3.5)"
    assert training.status["dead"] == "dropped: constant signal (0)"
    assert all(training.status[s] == "ok" for s in SENSORS)
    assert any("'constant' dropped: constant signal" in m for m in messages)
    assert any("'dead' dropped" in m for m in messages)
    onset, offset = training.strike  # the pressure's onsets and offsets, two gait events
    assert (onset["edge"], offset["edge"]) == ("onset", "offset") and onset["sensor"] == offset["sensor"] == "pressure"
    assert onset["detections"] >= 20 and offset["detections"] >= 20
    # the composite's onset is not exactly the heel strike: its spread is learnt (about 0.33 rad)
    assert 0 < onset["sigma_rad"] < 0.6 and abs(onset["offset_rad"]) < np.pi
    assert est.strike_channel == (2, 2) and est.strike_sign == (1.0, -1.0)


@pytest.mark.slow
@pytest.mark.xdist_group("robust")
def test_gait_events_are_phase_measurements(trained):
    """With the continuous sensors made uninformative (SD 100 rad), only the pressure's onsets and
    offsets inform the fusion: on a new walk the fused phase follows the reference within 0.05 rad
    RMS with both, is worse with the onsets alone (SD 0.33 rad against the offsets' 0.05) and
    drifts without any (measured: 0.021, 0.069, 0.25 rad); ``with_events`` keeps the events
    asked for."""
    est, _, _ = trained
    walk = synthetic_walk(30.0, cadence="natural", seed=3)
    blind = dataclasses.replace(est, fusion=dataclasses.replace(est.fusion, sigma=100.0 + 0 * est.fusion.sigma))
    reference = walk.reference_phase()
    late = (walk.t > 5.0) & np.isfinite(reference)
    rms = {}
    for events in ((0, 1), (0,), ()):
        phase = np.asarray(estimate(blind.with_events(events), walk.t, walk.array(SENSORS)).phase)
        rms[events] = float(np.sqrt(np.mean(np.angle(np.exp(1j * (phase - reference)))[late] ** 2)))
    assert rms[0, 1] < 0.05 and rms[0, 1] < 0.5 * rms[0,] and rms[0,] < 0.5 * rms[()], rms
    only = est.with_events((1,))
    assert only.strike_channel == (2,) and only.strike_sign == (-1.0,) and only.strike_offset.shape == (1,)
    assert est.with_events(()).strike is None
    with pytest.raises(ValueError, match=r"\(5,\) are not all indices of the 2 gait events"):
        est.with_events((5,))


@pytest.mark.slow
@pytest.mark.xdist_group("robust")
def test_a_failed_model_is_dropped(trained, monkeypatch):
    """The issue's crash: one sensor's fit came out with a NaN leading multiplier. Here the fit
    reports that failure for the shank: it is dropped with its reason, the others train."""
    real = E.fit_sensors

    def failing(*args, **kwargs):
        fit = real(*args, **kwargs)
        failure = list(fit.failure)
        failure[1] = "leading Floquet multiplier is NaN"
        return dataclasses.replace(fit, failure=tuple(failure))

    monkeypatch.setattr(E, "fit_sensors", failing)
    walk, x, _ = _training_signals()
    with pytest.warns(SensorDroppedWarning, match="'shank' dropped: leading Floquet multiplier is NaN"):
        est, training = train_estimator(walk.t, x[:, :3], SENSORS, events=walk.events)
    assert est.names == ("thigh", "pressure") and training.fit.model.rms.shape == (2,)
    out = estimate(est, walk.t[:N], x[:N, [0, 2]])
    assert np.all(np.isfinite(np.asarray(out.phase)))


def test_no_usable_sensor_is_a_named_error():
    t = np.arange(0, 20, 0.01)
    x = np.column_stack([np.full(t.size, 2.0), np.zeros(t.size), np.full(t.size, np.nan), np.sin(t)])
    x[: int(0.6 * t.size), 3] = np.nan
    with pytest.warns(SensorDroppedWarning), pytest.raises(PhaseTrainingError) as info:
        train_estimator(t, x, ("a", "b", "c", "d"), events=np.arange(0.5, 20, 1.1))
    message = str(info.value)
    assert "no usable sensor" in message
    assert "a: constant signal (2)" in message and "b: constant signal (0)" in message
    assert "c: 100 % of its training samples are missing" in message
    assert "d: 60 % of its training samples are missing" in message
    assert isinstance(info.value, CpgjaxError) and not isinstance(info.value, UsageError)


def test_too_few_strides_is_a_named_error():
    """One stride (two events) in the training part: no template for any sensor; without events, a
    walk of 2 s gives no phase zero."""
    walk = synthetic_walk(3.0, cadence="natural", seed=1)
    with pytest.warns(SensorDroppedWarning), pytest.raises(PhaseTrainingError, match="need at least 3 events"):
        train_estimator(walk.t, walk.array(SENSORS), SENSORS, events=np.array([0.0, 1.14]))
    short = walk.window(0.0, 2.0)
    with pytest.raises(PhaseTrainingError, match="no events given and none found"):
        train_estimator(short.t, short.array(SENSORS), SENSORS)


def _vdp_cycle(mu=1.0):
    params = AsymmetricVdPParams(mu=mu, b=0.2, omega0=2 * np.pi)
    return params, lc.find_limit_cycle(lc.Field(asymmetric_van_der_pol, params), np.array([2.0, 0.0]), period=1.0)


def test_model_checks_name_the_failure():
    _, cycle = _vdp_cycle()
    bank = types.SimpleNamespace(
        orbit=np.asarray(cycle.orbit)[None], found=np.array([True]), period=np.asarray(cycle.period)[None]
    )
    history = np.zeros((1, 3))
    readout = np.asarray(cycle.orbit)[None, :, 0]
    mult = float(np.abs(cycle.leading_multiplier))
    assert _model_failure(0, bank, np.array([mult]), float(cycle.period), history, readout) is None
    assert "is NaN" in _model_failure(0, bank, np.array([np.nan]), 1.0, history, readout)
    assert ">= 1" in _model_failure(0, bank, np.array([1.2]), 1.0, history, readout)
    assert "diverged" in _model_failure(0, bank, np.array([mult]), 1.0, history + np.nan, readout)
    nan_orbit = types.SimpleNamespace(orbit=bank.orbit * np.nan, found=bank.found, period=bank.period)
    assert _model_failure(0, nan_orbit, np.array([mult]), 1.0, history, readout) == "non-finite cycle"
    lost = types.SimpleNamespace(orbit=bank.orbit, found=np.array([False]), period=bank.period)
    assert "no oscillation" in _model_failure(0, lost, np.array([mult]), 1.0, history, readout)
    assert "% off" in _model_failure(0, bank, np.array([mult]), 2 * float(cycle.period), history, readout)


def test_isochron_map_with_a_nan_multiplier_is_a_value_error():
    """The issue's traceback: int(ceil(log(1e-3) / log(NaN))) in isochron_map."""
    params, cycle = _vdp_cycle()
    broken = copy.copy(cycle)
    object.__setattr__(broken, "multipliers", np.asarray(cycle.multipliers) * np.nan)
    with pytest.raises(ValueError, match="leading multiplier is nan"):
        isochron_map(params, broken, grid=8)


# --- the online stage -------------------------------------------------------------------------------


def _test_walk(rate_hz=100.0, seed=3, cadence="natural"):
    walk = synthetic_walk(N / rate_hz, rate_hz=rate_hz, cadence=cadence, seed=seed)
    return walk.t[:N], walk.array(SENSORS)[:N].copy(), walk.true_phase[:N]


def _corrupt(kind, t, x, k, rng):
    span = np.ptp(x[:, k])
    if kind == "constant":
        x[:, k] = x[0, k]
    elif kind == "dead":
        x[:, k] = 0.0
    elif kind == "clip":
        lo, hi = np.percentile(x[:, k], [30, 70])
        x[:, k] = np.clip(x[:, k], lo, hi)
    elif kind == "spikes":
        hit = rng.random(t.size) < 0.02
        x[hit, k] += rng.choice([-1, 1], hit.sum()) * 1e6 * span
    elif kind == "drift":
        x[:, k] += span * (t - t[0]) / 60.0  # a range per minute
    elif kind == "gap":
        x[(t > t[0] + 3) & (t < t[0] + 8), k] = np.nan
    elif kind == "nan":
        x[rng.random(t.size) < 0.3, k] = np.nan
    return x


def _check(est, t, x):
    out = estimate(est, t, x)
    phase, omega = np.asarray(out.phase), np.asarray(out.omega)
    assert np.all(np.isfinite(phase)) and np.all((phase >= 0) & (phase < 2 * np.pi))
    assert np.all(np.isfinite(omega))
    assert np.all(np.isfinite(np.asarray(out.phases)))
    return phase


def _rms_pct(phase, true, t, after):
    err = np.angle(np.exp(1j * (phase - true)))[t > after]
    return 100 * np.sqrt(np.mean(err**2)) / (2 * np.pi)


CASES = ["constant", "dead", "clip", "spikes", "drift", "gap", "irregular", "50hz", "200hz", "period+30", "period-30"]


@pytest.mark.slow
@pytest.mark.xdist_group("robust")
@pytest.mark.parametrize("case", CASES)
def test_online_hand_made_cases(trained, case):
    """Each case gives finite phases; with one sensor corrupted (or the whole stream resampled or
    re-paced) the fused phase stays within 10 % RMS of the truth after 3 s."""
    est = trained[0]
    rng = np.random.default_rng(0)
    rate = {"50hz": 50.0, "200hz": 200.0}.get(case, 100.0)
    cadence = {"period+30": [(0.0, 0.875), (6.0, 0.875 / 1.3)], "period-30": [(0.0, 0.875), (6.0, 0.875 / 0.7)]}
    t, x, true = _test_walk(rate, cadence=cadence.get(case, "natural"))
    if case == "irregular":
        keep = np.sort(rng.choice(t.size, N // 2, replace=False))
        t2, x2, true2 = _test_walk(50.0, seed=3)  # the same walk sampled twice as densely, then thinned
        t, x, true = t2, x2, true2
        x[np.setdiff1d(np.arange(N), keep)] = np.nan  # all sensors missing at half the samples, at random
    elif case not in ("50hz", "200hz", "period+30", "period-30"):
        x = _corrupt(case, t, x, 2 if case in ("constant", "dead", "gap") else 0, rng)
    phase = _check(est, t, x)
    assert _rms_pct(phase, true, t, t[0] + 3.0) < 10.0


@pytest.mark.slow
@pytest.mark.xdist_group("robust")
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    kinds=st.lists(
        st.sampled_from(["none", "constant", "dead", "clip", "spikes", "drift", "gap", "nan"]), min_size=3, max_size=3
    ),
    rate=st.sampled_from([50.0, 100.0, 200.0]),
    jitter=st.floats(0.0, 0.9),
    seed=st.integers(0, 10**6),
)
def test_online_fuzz(trained, kinds, rate, jitter, seed):
    """Any mix of corruptions, one per sensor, at any rate and sampling jitter: finite phases."""
    est = trained[0]
    rng = np.random.default_rng(seed)
    t, x, _ = _test_walk(rate, seed=seed % 7)
    dt = np.diff(t, prepend=t[0] - 1 / rate) * (1 + jitter * rng.uniform(-1, 1, t.size))
    t = t[0] + np.cumsum(dt)  # irregular but increasing (jitter < 1)
    for k, kind in enumerate(kinds):
        x = _corrupt(kind, t, x, k, rng)
    _check(est, t, x)
