"""`cpgjax continuation`: its arguments, and (slow) a small run of the job with its files and the
1:2 tongue checked against the brute-force grid and the closed-form edges of the fold."""

import csv
import json

import jax
import numpy as np
import pytest

from cpgjax import cli
from cpgjax.errors import UsageError
from cpgjax.jobs import continuation as job

PARAM = "Omega[0],Omega[2]"
SECOND = "c_product[0,1],c_product[2,1]"


def _args(*extra):
    return cli.build_parser().parse_args(["continuation", "--param", PARAM, *extra])


@pytest.mark.parametrize(
    "extra, match",
    [
        ((), "give --range"),
        (("--range", "1.9", "2.1", "--range", "0", "1"), "needs --second"),
        (("--range", "1.9", "2.1", "--second", SECOND), "its own --range"),
    ],
)
def test_bad_ranges_are_usage_errors(extra, match):
    with pytest.raises(UsageError, match=match):
        job.main(_args(*extra))


def test_bad_settings_name_their_value():
    with pytest.raises(UsageError, match="A < B"):
        job.compute(param=PARAM, value_range=(2.1, 1.9))
    with pytest.raises(UsageError, match="--network"):
        job.compute(param=PARAM, value_range=(1.9, 2.1), network="hybrid")
    with pytest.raises(UsageError, match="--points"):
        job.compute(param=PARAM, value_range=(1.9, 2.1), points=1)


def test_bad_parameter_paths_are_usage_errors():
    with pytest.raises(UsageError, match="Omegas"):
        job.compute(param="Omegas[0]", value_range=(1.9, 2.1), network="negative")
    with pytest.raises(UsageError, match="must contain the paper's value"):
        job.compute(param=PARAM, value_range=(2.1, 2.2), network="negative")


def test_harmonic_balance_inverts_the_design():
    # the network is designed by harmonic balance to Table 2's amplitudes: the forward balance
    # at the design frequency gives them back
    from cpgjax.presets import TABLE_2, paper_cpg

    net = paper_cpg().negative
    A = np.asarray(TABLE_2["half_1"]["amplitude"])
    got = np.asarray(job.harmonic_balance_amplitudes(net, 1.0, np.float32(A * 1.1)))
    np.testing.assert_allclose(got, A, rtol=1e-5)  # float32, as a user calls it
    with jax.enable_x64(True):  # as the job calls it
        got = np.asarray(job.harmonic_balance_amplitudes(net, 1.0, A * 1.1))
    np.testing.assert_allclose(got, A, rtol=1e-6)


@pytest.mark.slow
def test_the_tongue_of_the_smooth_half(tmp_path):
    out = tmp_path / "tongue"
    argv = ["continuation", "--param", PARAM, "--range", "1.985", "2.015", "--second", SECOND, "--range"]
    argv += ["0.0005", "0.002", "--network", "negative", "--points", "40", "--rows", "3", "--grid", "6"]
    argv += ["--periods", "60", "--out", str(out), "--devices", "1"]
    assert cli.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert {"bifurcation_diagram.png", "multipliers.png", "tongue.png", "branch.csv"} <= set(summary["figures"])
    kinds = [b["kind"] for b in summary["bifurcations"]]
    assert kinds.count("fold") >= 2  # the locked cycles' closed curve turns at both edges of the tongue
    t = summary["tongue"]
    lower, upper = np.asarray(t["lower"]), np.asarray(t["upper"])
    assert np.all(lower < 2.0) and np.all(upper > 2.0)
    # the tongue widens with the coupling, roughly in proportion (first order in the forcing)
    width = upper - lower
    assert np.all(np.diff(width) > 0)
    np.testing.assert_allclose(width / np.asarray(t["rows"]), width[-1] / t["rows"][-1], rtol=0.2)
    # two-parameter continuation: each edge a curve of folds from one bound of the coupling to
    # the other, through the rows' edges (rows 1 and 3 were not its start; linear interpolation
    # between the curve's points)
    curves = t["fold_curves"]
    assert t["tongue_from"] == "fold curves"
    for side, row_edges in (("lower", lower), ("upper", upper)):
        c = curves[side]
        assert c["ends"] == ["BOUND", "BOUND"]
        np.testing.assert_allclose([c["second"][0], c["second"][-1]], [0.0005, 0.002], rtol=1e-9)
        np.testing.assert_allclose(np.interp(t["rows"], c["second"], c["first"]), row_edges, atol=2e-5)
    assert t["rows_vs_fold_curves_max_abs"] < 2e-5
    # 6 x 6 grid, 60 periods: slips near the edges are too slow to see in so short a run (measured
    # 0.78 here; the notebook's 16 x 16 grid over 200 periods agrees at 99%)
    assert t["agreement_with_grid"] > 0.7
    rows = list(csv.DictReader((out / "branch.csv").open()))
    assert len(rows) == sum(b["points"] for b in summary["branches"])
