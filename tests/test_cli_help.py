"""Every command's and every benchmark's --help prints its usage and exits 0 (a help string with
a bare "%" once made `hexdrake bench --help` raise a TypeError)."""

import contextlib
import io

import pytest

from hexdrake.cli import BENCHES, COMMANDS, main


def _help(argv):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as e:
        main(argv)
    return e.value.code, out.getvalue()


@pytest.mark.parametrize(
    "argv",
    [["--help"], ["bench", "--help"]]
    + [[name, "--help"] for name in COMMANDS]
    + [["bench", name, "--help"] for name in BENCHES],
    ids=lambda argv: " ".join(argv),
)
def test_help_prints_usage(argv):
    code, text = _help(argv)
    assert code == 0
    assert text.startswith("usage: hexdrake")


def test_bench_help_lists_every_benchmark_with_its_percent_sign():
    code, text = _help(["bench", "--help"])
    assert code == 0
    for name in BENCHES:
        assert name in text
    assert "time to 95 % coverage" in text


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bench", "explore", "--scenario", "nosuch"], "no scenario named 'nosuch'"),
        (["bench", "sharing", "--scenario", "nosuch"], "no scenario named 'nosuch'"),
        (["bench", "explore", "--scenario", "tiny", "--time-limit", "-5"], "--time-limit"),
        (["bench", "sharing", "--scenario", "tiny", "--time-limit", "-1"], "--time-limit"),
    ],
)
def test_benchmarks_refuse_a_bad_scenario_or_time_limit_with_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bench", "planning", "--size", "5"], "argument --size: must be at least 50, got 5"),
        (["bench", "planning", "--repeats", "0"], "argument --repeats: must be at least 1"),
        (["bench", "mapping", "--points", "0"], "argument --points: must be at least 1000"),
        (["bench", "mapping", "--tiles", "4,x"], "argument --tiles: must be a whole number"),
        (["walk", "--seed", "-1"], "argument --seed: must be at least 0, got -1"),
        (["walk", "--realtime", "-1"], "argument --realtime: must be a finite number >= 0"),
        (["explore", "--scenario", "tiny", "--realtime-rate", "nan"], "--realtime-rate: must be"),
    ],
)
def test_a_bad_number_is_refused_by_the_parser_naming_its_flag(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_tile_sizes_parse():
    from hexdrake.commands import tile_sizes

    assert tile_sizes("4, 8,16") == [4, 8, 16] and tile_sizes("") == [] and tile_sizes(" ") == []


def test_a_command_s_description_keeps_its_lines():
    code, text = _help(["operator", "--help"])
    assert code == 0
    # the command table of the docstring, one command form a line (argparse's default
    # formatter ran it into the paragraph after it)
    assert "\n  pause | resume | save | clear | return [wait] | quit\n" in text


def test_version_is_the_package_s_version(capsys):
    import tomllib
    from pathlib import Path

    with open(Path(__file__).parents[1] / "pyproject.toml", "rb") as f:
        version = tomllib.load(f)["project"]["version"]
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"hexdrake {version}"
