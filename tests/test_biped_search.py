"""The CMA-ES gait search (cpgjax.biped.optimise) and the ``cpgjax search`` job: it improves on
held-out scenarios, resumes, and refuses other settings. One compiled batch shape (8 candidates x 2
scenarios = 16 lanes of 1 s) serves every test here."""

import dataclasses
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cpgjax.biped import feedback, model, optimise
from cpgjax.biped import walker as W
from cpgjax.biped.robustness import Randomisation, paired, wilson
from cpgjax.cli import main
from cpgjax.jobs import search as search_job

pytestmark = [pytest.mark.xdist_group("biped"), pytest.mark.slow]

HORIZON_S = 1.0
POPULATION, SCENARIOS = 8, 2
#: pushes from 0.3 s so that a 1 s horizon meets them
EARLY = Randomisation(after_s=0.3, force=(0.0, 150.0))


def test_wilson_interval_matches_its_closed_form():
    # Wilson (1927): 0 of 10 gives [0, z^2 / (n + z^2)]; 5 of 10 is symmetric about 1/2
    z = 1.959964
    assert wilson(0, 10) == pytest.approx([0.0, z * z / (10 + z * z)], abs=1e-9)
    low, high = wilson(5, 10)
    assert low == pytest.approx(1 - high) and low == pytest.approx(0.2366, abs=1e-4)
    assert wilson(0, 0) is None


def test_paired_counts_the_discordant_scenarios_with_mcnemars_exact_p():
    # 3 scenarios fell with a only, 1 with b only: z = 2 / 2, p = 2 (1 + 4) / 16 (binomial, n = 4)
    one = paired([1, 1, 1, 0, 0, 1], [0, 0, 0, 0, 1, 1])
    assert one == {"only_a": 3, "only_b": 1, "z": 1.0, "p": pytest.approx(0.625)}
    # 0 against 10: p = 2 / 2^10
    assert paired(np.zeros(10), np.ones(10))["p"] == pytest.approx(2 / 1024)
    assert paired([0, 1], [1, 0]) == {"only_a": 1, "only_b": 1, "z": 0.0, "p": 1.0}
    assert paired([0, 0], [0, 0])["p"] == 1.0
    with pytest.raises(ValueError, match=r"shapes \(2,\) and \(3,\)"):
        paired([0, 1], [0, 1, 1])


def test_space_and_walker_check_their_names():
    assert set(optimise.space("closed")) >= {"reset", "entrain", "reflex_ankle_pitch", "hip_kp", "period_s"}
    assert "entrain" not in optimise.space("reset")
    with pytest.raises(ValueError, match="controller must be one of"):
        optimise.space("feedback")
    with pytest.raises(ValueError, match="family must be one of"):
        optimise.base_walker("hopf", "open")


def test_every_controller_s_candidates_make_a_batch_of_the_same_types():
    """evaluate's one compiled rollout serves every controller's search: two controllers' batches
    differ in their values alone (a weakly typed default gain, left as a Python number where the
    other controller searches it, would compile the rollout again)."""
    from cpgjax.biped import robustness

    table = robustness.sample(2, 0)

    def avals(controller):
        base = W.with_controller(W.default_walker(), controller)
        box = optimise.space(controller)
        lanes = {k: np.repeat([low, high], 2) for k, (low, high) in box.items()}
        batch = robustness.walkers(optimise.with_parameters(base, lanes), {k: np.tile(v, 2) for k, v in table.items()})
        leaves, tree = jax.tree.flatten(batch)
        return tree, [(x.shape, x.dtype, x.weak_type) for x in leaves]

    first = avals("open")
    for controller in W.CONTROLLERS:
        assert avals(controller) == first, controller


def test_the_searched_mean_beats_the_initial_mean_on_held_out_scenarios():
    """A search from a trunk without control (it falls within the horizon) over the trunk's gains."""
    base = W.default_walker()
    box = {"trunk_kp": (0.0, 1500.0), "trunk_kd": (0.0, 150.0)}
    start = {"trunk_kp": 30.0, "trunk_kd": 3.0}
    cma = optimise.CMA(box, POPULATION, start, std_init=0.3, seed=0)
    rows = [
        optimise.run_generation(
            [cma], base, g, scenarios=SCENARIOS, horizon_s=HORIZON_S, randomisation=EARLY, seeds=[0]
        )[0]
        for g in range(4)
    ]
    assert [r["generation"] for r in rows] == [0, 1, 2, 3]
    final = cma.current_mean()
    table = optimise.held_out(POPULATION * SCENARIOS // 2, EARLY)
    candidates = {k: np.asarray([start[k], final[k]]) for k in box}
    out = optimise.evaluate(base, candidates, table, horizon_s=HORIZON_S, randomisation=EARLY)
    initial_score, final_score = out["score"].mean(axis=1)
    assert final_score > initial_score + 0.1
    assert out["fell"][1].mean() < out["fell"][0].mean()
    # the held-out rows are none of the generations' rows
    for g in range(4):
        seen = optimise.robustness.sample(SCENARIOS, g, EARLY)["push_force_n"]
        assert not np.isin(table["push_force_n"], seen).any()


def test_search_job_resumes_its_generations_and_refuses_other_settings(tmp_path, capsys):
    settings = dict(
        families="hybrid",
        controllers="open",
        population=POPULATION,
        scenarios=SCENARIOS,
        horizon_s=HORIZON_S,
        held_out=POPULATION * SCENARIOS // 2,
        randomisation=EARLY,
        progress=False,
    )
    resumed, fresh = tmp_path / "resumed", tmp_path / "fresh"
    first = search_job.run(resumed, generations=1, **settings)
    assert first["searches"]["hybrid-open"]["computed_generations_this_run"] == 1
    again = search_job.run(resumed, generations=2, **settings)
    assert again["searches"]["hybrid-open"]["computed_generations_this_run"] == 1
    whole = search_job.run(fresh, generations=2, **settings)
    history = [json.loads((d / "hybrid-open" / "history.json").read_text()) for d in (resumed, fresh)]
    for a, b in zip(*history, strict=True):  # the resumed search is the uninterrupted one
        assert a["mean"] == pytest.approx(b["mean"], rel=1e-5) and a["best_score"] == pytest.approx(b["best_score"])
    assert again["table"] == whole["table"]
    row = whole["table"][0]
    assert (row["family"], row["controller"]) == ("hybrid", "open")
    assert whole["settings"]["model"] == model.fingerprint()  # a search is refused after the biped changes
    held = whole["searches"]["hybrid-open"]["held_out"]["final"]
    assert held["fall_rate_wilson95"] == wilson(round(held["fall_rate"] * held["scenarios"]), held["scenarios"])
    assert "search.png" in whole["figures"]
    # searched.json: the final mean with its held-out figures, in the form the package ships
    shipped = json.loads((fresh / "searched.json").read_text())
    one = shipped["sets"]["hybrid"]["open"]
    assert one["parameters"] == whole["searches"]["hybrid-open"]["final_mean"] and one["generations"] == 2
    assert [row["best_score"] for row in one["convergence"]] == [row["best_score"] for row in history[1]]
    assert one["held_out"]["fall_rate"] == held["fall_rate"] and shipped["settings"] == whole["settings"]
    with pytest.raises(Exception, match="population: 8 there, 10 now"):
        search_job.run(resumed, generations=2, **dict(settings, population=10))
    # another controller into the same folder (as a process beside the first would): its own search;
    # then a run over both computes nothing and reuses both held-out evaluations
    side = search_job.run(fresh, generations=2, **dict(settings, controllers="reset"))
    assert side["searches"]["hybrid-reset"]["computed_generations_this_run"] == 2
    both = search_job.run(fresh, generations=2, **dict(settings, controllers="open,reset"))
    assert both["table"] == whole["table"] + side["table"]
    for name, before in (("hybrid-open", whole), ("hybrid-reset", side)):
        run = both["searches"][name]
        assert run["computed_generations_this_run"] == 0
        assert run["held_out_s"] == before["searches"][name]["held_out_s"]
    assert set(json.loads((fresh / "searched.json").read_text())["sets"]["hybrid"]) == {"open", "reset"}


def test_restarts_are_independent_searches_met_by_one_held_out_set(tmp_path):
    """Two restarts of 4 candidates: one batch of 2 x 4 x 2 lanes per generation (the compiled
    shape of the other tests), resumed together; the kept one fell least on the shared held-out rows."""
    settings = dict(
        families="hybrid",
        controllers="open",
        population=POPULATION // 2,
        scenarios=SCENARIOS,
        horizon_s=HORIZON_S,
        held_out=POPULATION,
        restarts=2,
        randomisation=EARLY,
        progress=False,
    )
    first = search_job.run(tmp_path, generations=1, **settings)
    assert first["searches"]["hybrid-open"]["computed_generations_this_run"] == 2  # a generation of each
    second = search_job.run(tmp_path, generations=2, **settings)
    run = second["searches"]["hybrid-open"]
    assert run["computed_generations_this_run"] == 2
    histories = [
        json.loads((tmp_path / "hybrid-open" / name).read_text()) for name in ("history.json", "history-1.json")
    ]
    assert [len(h) for h in histories] == [2, 2]
    assert histories[0][0]["mean"] != histories[1][0]["mean"]  # seeds 0 and 1: other candidates, other scenarios
    held = run["held_out"]
    assert [one["seed"] for one in held["restarts"]] == [0, 1]
    assert [one["parameters"] for one in held["restarts"]] == [h[-1]["mean"] for h in histories]
    rates = [one["fall_rate"] for one in held["restarts"]]
    chosen = held["chosen_restart"]
    assert rates[chosen] == min(rates) and held["final"] == held["restarts"][chosen]
    assert run["final_mean"] == held["restarts"][chosen]["parameters"]
    # every set met the same rows: the per-scenario outcomes in the folder have one length
    kept = json.loads((tmp_path / "hybrid-open" / "held_out.json").read_text())["evaluation"]
    assert {len(one["fell"]) for one in [kept["initial"], *kept["restarts"]]} == {POPULATION}
    assert second["table"][0]["restart_fall_rates"] == rates
    shipped = json.loads((tmp_path / "searched.json").read_text())["sets"]["hybrid"]["open"]
    assert [one["seed"] for one in shipped["restarts"]] == [0, 1] and shipped["parameters"] == run["final_mean"]
    again = search_job.run(tmp_path, generations=2, **settings)["searches"]["hybrid-open"]
    assert again["computed_generations_this_run"] == 0 and again["held_out_s"] == run["held_out_s"]


def test_the_kept_restart_fell_least_then_scored_highest():
    restarts = [
        {"fall_rate": 0.2, "mean_score": 0.9},
        {"fall_rate": 0.1, "mean_score": 0.5},
        {"fall_rate": 0.1, "mean_score": 0.6},
    ]
    assert search_job._chosen(restarts) == 2


def test_the_shipped_searched_sets_cover_every_family_and_controller_inside_their_boxes():
    shipped = optimise.searched()
    assert shipped["settings"]["held_out"] >= 512 and shipped["settings"]["randomisation"] == json.loads(
        json.dumps(dataclasses.asdict(Randomisation()))
    )
    # the entraining sets were searched with the estimator that ships beside them
    assert shipped["settings"]["estimator"] == feedback.fingerprint()
    for family in optimise.FAMILIES:
        assert set(shipped["sets"][family]) == set(W.CONTROLLERS)
        for controller, one in shipped["sets"][family].items():
            box = optimise.space(controller)
            assert set(one["parameters"]) == set(box)
            for k, v in one["parameters"].items():
                assert box[k][0] <= v <= box[k][1], (family, controller, k)
            held = one["held_out"]
            assert held["scenarios"] == shipped["settings"]["held_out"]
            assert [row["generation"] for row in one["convergence"]] == list(range(one["generations"]))
            fell = round(held["fall_rate"] * held["scenarios"])
            assert held["fall_rate_wilson95"] == pytest.approx(wilson(fell, held["scenarios"]))
        rates = {c: one["held_out"]["fall_rate"] for c, one in shipped["sets"][family].items()}
        assert rates[optimise.best_controller(family)] == min(rates.values())


def test_the_searched_walker_carries_its_set():
    values = optimise.searched_parameters("vdp", "reflex")
    walker = optimise.searched_walker("vdp", "reflex")
    nominal = optimise.walker_for("vdp", "reflex", "nominal")
    assert float(walker.omega) == pytest.approx(2 * np.pi / values["period_s"], rel=1e-6)
    assert float(walker.speed) == pytest.approx(values["speed"], rel=1e-6)
    for k in ("hip_kp", "reflex_hip_pitch", "reflex_speed"):
        assert float(getattr(walker.gains, k)) == pytest.approx(values[k], rel=1e-6)
    assert float(walker.gains.reflex) == 1.0 and float(walker.gains.entrain) == 0.0  # the controller's switches
    # the nominal walker: the nominal period and Gains(), the same CPG re-timed
    assert float(nominal.omega) == pytest.approx(2 * np.pi / 1.375) and float(nominal.gains.hip_kp) == 414.0
    assert walker.cpg_state.shape == nominal.cpg_state.shape and walker.strike_states.shape == (2, 2, 3)
    assert optimise.searched_walker("hybrid").gains.reset == W.CONTROLLERS[optimise.best_controller()]["reset"]
    with pytest.raises(ValueError, match="gains must be one of .* got 'tuned'"):
        optimise.walker_for("hybrid", "open", "tuned")
    with pytest.raises(ValueError, match="family must be one of"):
        optimise.best_controller("hopf")


def test_every_shipped_set_walks_unpushed():
    """The shipped sets still walk under this code: each family's five controllers on the nominal
    body, 10 s without a push, in one batch of 15."""
    names = [(f, c) for f in optimise.FAMILIES for c in W.CONTROLLERS]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *[optimise.searched_walker(f, c) for f, c in names])
    steps = round(10.0 / float(model.load_model().opt.timestep))
    mx, estimator = model.put_model(), feedback.estimator()
    result = jax.jit(lambda b: W.outcome(W.rollout(mx, b, steps, estimator=estimator)[0], b))(batch)
    fell = [name for name, f in zip(names, np.asarray(result.fell), strict=True) if f]
    assert not fell and np.all(np.asarray(result.duration_s) > 9.9)
    assert np.all((np.asarray(result.speed_m_s) > 0.5) & (np.asarray(result.speed_m_s) < 2.0))


def test_search_cli_rejects_unknown_families(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["search", "--family", "hopf", "--out", str(tmp_path / "bad")])
    assert exit_.value.code == 2
    assert "family 'hopf' is not 'all' or a comma list of hybrid, vdp, rayleigh" in capsys.readouterr().err


def test_a_missing_evosax_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "evosax.algorithms", None)  # import evosax.algorithms now fails
    with pytest.raises(optimise.MissingExtra, match=r"pip install 'cpgjax\[search\]'"):
        optimise.CMA({"hip_kp": (100.0, 800.0)}, 4, {"hip_kp": 400.0})
