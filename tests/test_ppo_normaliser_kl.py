"""experiments/bench/ppo_normaliser_kl.py: a tiny run of its table, and bad input as one line
and exit code 2."""

from pathlib import Path

import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    return load_script(ROOT / "experiments" / "bench" / "ppo_normaliser_kl.py",
                       "ppo_normaliser_kl")


def test_table_rows(bench, capsys):
    assert bench.main(["--env", "point_nd", "--num-envs", "8", "--period", "5",
                       "--periods", "3"]) == 0
    rows = [line.split("|") for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and line[2].isdigit()]
    assert [int(r[1]) for r in rows] == [1, 2, 3]
    kl, clipped = float(rows[0][2]), float(rows[0][3])
    # The first fold moves the statistics from (0, 1) to the data's: the policy moves with it.
    assert kl > 0.0 and 0.0 <= clipped <= 1.0


@pytest.mark.parametrize("argv, message", [
    (["--env", "foo"], "--env must be one of ant_maze, free_ant, point_maze, point_nd"),
    (["--periods", "0"], "--periods must be >= 1"),
])
def test_bad_input(bench, capsys, argv, message):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1
