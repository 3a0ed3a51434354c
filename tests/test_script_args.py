"""``semcorr.bench.script_args``: a ``benchmarks/`` script's own flags, ``--``, then the bench's."""

from __future__ import annotations

import argparse

import pytest

from semcorr.bench.script_args import parse_script_args


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="script.py")
    parser.add_argument("--run", required=True)
    return parser


def test_the_flags_before_the_dashes_are_the_scripts_and_those_after_the_benchs():
    args, bench = parse_script_args(_parser(), ["--run", "R", "--", "mug-rack", "--run", "x", "--", "y"])
    assert args.run == "R" and bench == ["mug-rack", "--run", "x", "--", "y"]


@pytest.mark.parametrize("argv", [["--run", "R"], ["--run", "R", "--"]])
def test_no_task_after_the_dashes_is_refused_with_an_example(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_script_args(_parser(), argv, example="mug-pour --shots 1")
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert "give the bench run's task and flags after --, e.g. -- mug-pour --shots 1" in err
    assert "usage: script.py [-h] --run RUN -- TASK [bench flags]" in err


def test_a_bad_flag_of_the_script_is_the_parsers_error(capsys):
    with pytest.raises(SystemExit):
        parse_script_args(_parser(), ["--", "mug-rack"])  # --run is required
    assert "--run" in capsys.readouterr().err
