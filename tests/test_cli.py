"""The ``cpgjax`` command: usage errors, named errors and internal errors are told apart."""

import pytest

from cpgjax import cli
from cpgjax.errors import CpgjaxError
from cpgjax.jobs import reproduce


def _raise(err):
    def main(args):
        raise err

    return main


def test_a_bug_in_a_job_is_an_internal_error_not_a_usage_error(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(reproduce, "main", _raise(RuntimeError("cannot convert float NaN to integer")))
    assert cli.main(["reproduce", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err == (
        "cpgjax reproduce: internal error (RuntimeError): cannot convert float NaN to integer"
        " (--debug shows the traceback)\n"
    )
    with pytest.raises(RuntimeError, match="NaN"):
        cli.main(["--debug", "reproduce", "--out", str(tmp_path)])


def test_a_named_error_shows_its_class(monkeypatch, capsys, tmp_path):
    class SensorModelError(CpgjaxError):
        pass

    monkeypatch.setattr(reproduce, "main", _raise(SensorModelError("no usable sensor: thigh (NaN cycle)")))
    assert cli.main(["reproduce", "--out", str(tmp_path)]) == 1
    assert capsys.readouterr().err.startswith("cpgjax reproduce: SensorModelError: no usable sensor: thigh (NaN cycle)")


def test_a_bad_argument_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["reproduce", "--omega", "-1"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: cpgjax") and "--omega must be > 0 rad/s, got -1.0" in err


def test_every_command_is_a_job_module():
    parser = cli.build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    assert set(commands) == {"reproduce", "recovery", "fit", "phase", "walk", "robustness", "search", "continuation"}
    for name in commands:
        module = __import__(f"cpgjax.jobs.{name}", fromlist=["main"])
        assert callable(module.main) and callable(module.run)


def test_the_biped_choices_are_the_packages():
    """The parser names the controllers and parameter sets itself (parsing imports no MJX)."""
    from cpgjax.biped import optimise, walker

    assert cli.CONTROLLER_CHOICES == tuple(walker.CONTROLLERS) and cli.GAINS_CHOICES == optimise.GAINS
