"""The ``cpgjax walk`` and ``cpgjax robustness`` jobs: outputs, summaries, resuming and bad input."""

import csv
import json

import numpy as np
import pytest

from cpgjax.biped import feedback, model, optimise, robustness, walker
from cpgjax.biped.robustness import Randomisation
from cpgjax.cli import main
from cpgjax.jobs import robustness as robustness_job
from cpgjax.sharding import batch_mesh

pytestmark = [pytest.mark.xdist_group("biped"), pytest.mark.slow]


def test_walk_job_writes_the_summary_and_figures(tmp_path, capsys):
    out = tmp_path / "walk"
    assert main(["walk", "--out", str(out), "--duration", "5", "--controller", "open"]) == 0
    printed = json.loads(capsys.readouterr().out)
    summary = json.loads((out / "summary.json").read_text())
    for key in ("controller", "fell", "duration_s", "distance_m", "step_length_m", "speed_m_s"):
        assert printed[key] == summary[key]
    assert summary["controller"] == "open" and summary["gains_source"] == "searched"
    searched = optimise.searched_parameters("hybrid", "open")
    assert summary["stride_period_s"] == pytest.approx(searched["period_s"], rel=1e-6)
    assert summary["gains"]["trunk_kd"] == pytest.approx(searched["trunk_kd"], rel=1e-6)
    assert summary["fell"] is False and summary["duration_s"] == pytest.approx(5.0, abs=0.01)
    assert summary["paper_step_length_m"] == 0.63
    assert {"stick_diagram.png", "joint_angles.png"} <= set(summary["figures"])
    with (out / "walk.csv").open() as f:
        rows = list(csv.DictReader(f))
    t, x, load_a, load_b = (np.asarray([float(r[k]) for r in rows]) for k in ("t_s", "x_m", "load_a_n", "load_b_n"))
    # the trunk starts at x = 0 (walker.reset); the speed is its travel in walk.csv over the time
    assert len(rows) == 250 and x[-1] == pytest.approx(summary["distance_m"], abs=1e-3)
    assert summary["speed_m_s"] == pytest.approx(x[-1] / t[-1], rel=1e-3)
    # the step length: the trunk's travel between the first and the last heel strike of the
    # measured part (a foot's load rising through 25 N in walk.csv, 50 Hz, after at least 0.1 s
    # below it: a heel that bounces on touchdown strikes once) over the steps between them,
    # against the summary's mean distance between the ankles at heel strikes
    strikes = []
    for load in (load_a, load_b):
        rises = np.flatnonzero((load[1:] > 25.0) & (load[:-1] <= 25.0)) + 1
        strikes += [i for i in rises if t[i] >= 2.0 and i >= 5 and (load[i - 5 : i] <= 25.0).all()]
    strikes = sorted(strikes)
    assert len(strikes) >= 4 and summary["steps"] >= len(strikes) - 2
    per_step = (x[strikes[-1]] - x[strikes[0]]) / (len(strikes) - 1)
    assert summary["step_length_m"] == pytest.approx(per_step, rel=0.08)


def test_walk_rejects_a_short_duration_and_unknown_controllers(capsys):
    with pytest.raises(SystemExit):
        main(["walk", "--duration", "1"])
    assert "duration_s must be > 2.0 s, got 1.0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["robustness", "--controller", "feedback"])
    assert exit_.value.code == 2 and "invalid choice: 'feedback'" in capsys.readouterr().err


def test_importing_the_biped_prints_nothing_without_warp():
    """MJX's "Failed to import warp" lines are dropped where Warp is not installed."""
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec("warp") is not None:
        pytest.skip("Warp is installed here: MJX's messages about it then go to stderr")
    done = subprocess.run([sys.executable, "-c", "import cpgjax.biped"], capture_output=True, text=True, check=True)
    assert "warp" not in done.stdout.lower() + done.stderr.lower()


def scenario(lines, index: str) -> list[list[str]]:
    """The rows of one scenario in results.csv lines, by oscillator."""
    return sorted((row for row in csv.reader(lines) if row[0] == index), key=lambda row: row[1])


@pytest.mark.multidevice
def test_robustness_study_resumes_on_eight_devices_and_refuses_other_settings(tmp_path):
    out = tmp_path / "study"
    settings = {"n": 4, "batch_size": 3, "duration_s": 1.0, "randomisation": Randomisation(after_s=0.3)}
    first = robustness_job.run(out, progress=False, **settings)
    assert first["n"] == 4 and first["rollouts"] == 12 and first["computed_rollouts_this_run"] == 12
    assert set(first["fall_rate_by_oscillator"]) == {"hybrid", "vdp", "rayleigh"}
    # the defaults: the hybrid's best measured controller, each family with its own searched set,
    # on the search's held-out scenarios
    best = optimise.best_controller()
    assert first["settings"]["controller"] == best and first["settings"]["gains"] == "searched"
    assert first["settings"]["parameters"]["vdp"] == optimise.searched_parameters("vdp", best)
    assert (first["settings"]["estimator"] is None) == (not walker.entrains(best))
    held = optimise.held_out(4, settings["randomisation"])
    with (out / "results.csv").open() as f:
        hybrid = sorted((r for r in csv.DictReader(f) if r["oscillator"] == "hybrid"), key=lambda r: int(r["index"]))
    np.testing.assert_allclose([float(r["push_force_n"]) for r in hybrid], held["push_force_n"], rtol=1e-6)
    one = first["by_oscillator"]["hybrid"]
    assert one["fall_rate_wilson95"] == robustness.wilson(round(4 * one["fall_rate"]), 4)
    low = held["push_force_n"] <= 100.0
    assert one["pushes_up_to_100n"] == int(low.sum())
    assert {"fall_rate_sweeps.png", "fall_rate_map.png"} <= set(first["figures"])
    lines = (out / "results.csv").read_text().splitlines()
    assert len(lines) == 13
    # the fall rates, against the rows of results.csv
    rows = list(csv.DictReader(lines))
    fell = {k: [int(r["fell"]) for r in rows if r["oscillator"] == k] for k in ("hybrid", "vdp", "rayleigh")}
    assert first["fall_rate"] == pytest.approx(sum(map(sum, fell.values())) / 12)
    for k, v in fell.items():
        assert first["fall_rate_by_oscillator"][k] == pytest.approx(sum(v) / 4)
    # the families paired on the same scenarios, against the rows
    for key, one in first["paired"].items():
        a, b = (np.asarray(fell[k], bool) for k in key.split("-"))
        assert (one["only_a"], one["only_b"]) == (int((a & ~b).sum()), int((b & ~a).sum()))
    assert set(first["paired"]) == {"hybrid-vdp", "hybrid-rayleigh", "vdp-rayleigh"}
    # an interrupted study: the rows of scenario 3 never reached the file; it is redone sharded
    # over 8 devices (one batch of 3 x 3 lanes, padded to 16)
    kept = [line for line in lines if not line.startswith("3,")]
    (out / "results.csv").write_text("\n".join(kept) + "\n")
    again = robustness_job.run(out, progress=False, mesh=batch_mesh(), **settings)
    assert again["computed_rollouts_this_run"] == 3 and again["rollouts"] == 12
    resumed = (out / "results.csv").read_text().splitlines()
    assert resumed[: len(kept)] == kept  # what was saved stays as it was
    # and the redone scenario is the same, to the sharded run's rounding
    redone, original = (scenario(rows, "3") for rows in (resumed[len(kept) :], lines))
    assert [row[1] for row in redone] == [row[1] for row in original]
    numbers = [np.asarray([row[2:] for row in rows], float) for rows in (redone, original)]
    np.testing.assert_allclose(*numbers, rtol=1e-5, atol=1e-4)
    assert again["fall_rate_by_oscillator"] == first["fall_rate_by_oscillator"]
    with pytest.raises(ValueError, match="n: 4 there, 5 now"):
        robustness_job.run(out, progress=False, **dict(settings, n=5))
    other = "reset" if best != "reset" else "open"
    with pytest.raises(ValueError, match=f"controller: '{best}' there, '{other}' now"):
        robustness_job.run(out, progress=False, **dict(settings, controller=other))
    with pytest.raises(ValueError, match="gains: 'searched' there, 'nominal' now"):
        robustness_job.run(out, progress=False, **dict(settings, gains="nominal"))
    assert (out / "results.csv").read_text().splitlines() == resumed
    # two studies compared scenario by scenario; not two on other scenarios
    assert robustness_job.compare(out, out)["vdp"] == {"only_a": 0, "only_b": 0, "z": 0.0, "p": 1.0}
    other_seed = tmp_path / "other-seed"
    other_seed.mkdir()
    (other_seed / "results.csv").write_text((out / "results.csv").read_text())
    config = json.loads((out / "config.json").read_text())
    (other_seed / "config.json").write_text(json.dumps(dict(config, seed=1)))
    with pytest.raises(ValueError, match="scenarios differ in seed: 0 in .*, 1 in "):
        robustness_job.compare(out, other_seed)


def test_an_entraining_study_refuses_to_resume_after_its_estimator_or_biped_model_changed(tmp_path, monkeypatch):
    out = tmp_path / "study"
    settings = {"n": 1, "duration_s": 0.5, "controller": "entrain", "randomisation": Randomisation(after_s=0.3)}
    first = robustness_job.run(out, progress=False, **settings)
    for name, source in (("estimator", feedback), ("model", model)):  # retrained; its solver or body edited
        assert first["settings"][name] == source.fingerprint()
        with monkeypatch.context() as patch:
            patch.setattr(source, "fingerprint", lambda: "changed")
            with pytest.raises(ValueError, match=f"{name}: '[0-9a-f]{{64}}' there, 'changed' now"):
                robustness_job.run(out, progress=False, **settings)
    assert robustness_job.run(out, progress=False, **settings)["computed_rollouts_this_run"] == 0
