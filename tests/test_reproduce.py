"""`cpgjax reproduce`: the paper's results, the figures and summary.json."""

import json
import math

import numpy as np
import pytest

import cpgjax as cj
from cpgjax import biped, cli
from cpgjax.presets import PAPER_NAMES, TABLE_1, TABLE_2

pytestmark = [pytest.mark.xdist_group("reproduce"), pytest.mark.slow]  # one worker runs the reproduction


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reproduce")
    assert cli.main(["reproduce", "--out", str(folder)]) == 0
    return folder


@pytest.fixture(scope="module")
def summary(out):
    return json.loads((out / "summary.json").read_text())


def test_figures_are_written(out, summary):
    names = {
        "fig3_4_hybrid_oscillator.png",
        "fig6_joint_angles.png",
        "fig7_limit_cycles.png",
        "recovery.png",
        "fig10_stick_diagram.png",
    }
    assert set(summary["figures"]) == names
    for name in names:
        assert (out / name).stat().st_size > 20_000  # a real plot, not an empty canvas


def test_design_in_summary_is_the_closed_form(summary):
    for key in ("half_1", "half_2"):
        table = TABLE_2[key]
        closed = cj.paper_design(
            A3=table["amplitude"][0],
            A9=table["amplitude"][1],
            A12=table["amplitude"][2],
            theta3o=table["offset"][0],
            theta9o=table["offset"][1],
            theta12o=table["offset"][2],
            **TABLE_1,
        )
        for quantity in ("p", "q", "Omega"):
            got = [summary["design"][key][quantity][name] for name in PAPER_NAMES]
            np.testing.assert_allclose(got, np.asarray(getattr(closed, quantity)), rtol=1e-5)


def test_steady_state_matches_the_harmonic_balance_targets(summary):
    """The accuracy the first-harmonic balance reaches for the paper's CPG, measured on the
    steady-state cycle (rms 0.48 / 0.18 / 0.28 deg, max 0.85 / 0.31 / 0.52 deg), with a margin."""
    steady = summary["steady_state"]
    bounds = {"theta3": (0.6, 1.0), "theta9": (0.25, 0.4), "theta12": (0.4, 0.65)}
    for name, (rms, worst) in bounds.items():
        assert steady[name]["rms_error_deg"] < rms
        assert steady[name]["max_error_deg"] < worst
        # every joint locks to the hip's period, 2 pi / omega (eqs. 24, 27, 30)
        assert steady[name]["period_s"] == pytest.approx(2 * math.pi, rel=1e-4)


def test_recovery_example_returns_to_the_paper_values(summary):
    """Section 6: from (-3, 40, 3) deg at rest, 'after some cycles' (3, 50, -3) deg."""
    rec = summary["recovery"]
    assert rec["start_deg"] == {"theta3": -3.0, "theta9": 40.0, "theta12": 3.0}
    for name, expected in zip(PAPER_NAMES, (3.0, 50.0, -3.0), strict=True):
        assert rec["end_deg"][name] == pytest.approx(expected, abs=0.15)
    # 'returns after a small number of periods' (Fig. 7)
    cycles = rec["time_to_within_1deg_cycles"]
    assert cycles > 1.0 and cycles < 10.0  # measured: 5.65 cycles


def test_step_length_is_the_papers(summary):
    assert summary["step_length_m"] == pytest.approx(0.63, abs=0.01)


def test_hybrid_oscillator_cycle_is_the_circle_of_hebisch(summary):
    """With Hebisch's relation the damping depends on x^2 + x'^2 only: eps=p=delta=q=Omega=1 makes
    x'' = x' (2 - x^2 - x'^2) - x, whose limit cycle is exactly the circle of radius sqrt(2),
    period 2 pi."""
    hybrid = summary["hybrid_oscillator"]
    assert hybrid["amplitude"] == pytest.approx(math.sqrt(2), rel=1e-3)
    assert hybrid["period_s"] == pytest.approx(2 * math.pi, rel=1e-3)


def test_step_length_kinematics():
    """Double support with straight-ish knees: each thigh at theta9 / 2 from the vertical."""
    angles = np.array([0.0, 50.0, 0.0])
    expected = 2 * (biped.FEMUR_M + biped.TIBIA_M) * math.sin(math.radians(25.0))
    assert float(biped.step_length(angles)) == pytest.approx(expected, rel=1e-6)
    pose = biped.pose(np.array([30.0, 0.0, -30.0]))
    # knee flexion folds the shank back: the ankle is behind the knee and above the straight-leg ankle
    assert float(pose.ankle_a[0]) < float(pose.knee_a[0])
    assert float(pose.ankle_a[1]) > -(biped.FEMUR_M + biped.TIBIA_M)


def test_bad_cli_input():
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--omega", "-1"])
    with pytest.raises(SystemExit):
        cli.main(["unknown"])
