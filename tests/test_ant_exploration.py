"""experiments/bench/ant_exploration.py: a tiny run of its table (free_ant, 4 envs, 20 steps),
and bad input as one line and exit code 2."""

from pathlib import Path

import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    return load_script(ROOT / "experiments" / "bench" / "ant_exploration.py", "ant_exploration")


def test_table_rows(bench, capsys):
    assert bench.main(["--num-envs", "4", "--steps", "20", "--noise", "0",
                       "--random-probs", "0,1"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 0 |")]
    # A zero actor without noise stands: no env ends, every step is live (ENVIRONMENTS.md:
    # no flip under zero actions from the joints-only reset).
    assert rows[0].split("|")[2:6] == [" 0 ", " 0.00 ", " 20 ", " 1.00 "]
    ended, live, share = (float(v) for v in rows[1].split("|")[3:6])
    assert 0.0 <= ended <= 1.0 and 1 <= live <= 20 and share == pytest.approx(live / 20, abs=0.01)


@pytest.mark.parametrize("argv, message", [
    (["--env", "point_maze"], "--env must be one of free_ant, ant_maze"),
    (["--random-probs", "1.5"], "--random-probs must be numbers in [0, 1]"),
    (["--noise", "a"], "--noise must be a comma list of numbers"),
    (["--steps", "0"], "--num-envs and --steps must be >= 1"),
])
def test_bad_input(bench, capsys, argv, message):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1
