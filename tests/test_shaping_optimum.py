"""experiments/bench/shaping_optimum.py (CPU): the discounted sum against a loop, the round
walker's path against the geodesic table and the walls, the two walkers on three ant_maze
goals, and bad input as one line with exit code 2."""

from pathlib import Path

import numpy as np
import pytest

import envs
from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
FAR, CORNER, NEAR = (-3.0, 17.0), (15.0, 17.0), (3.0, 1.0)


@pytest.fixture(scope="module")
def script():
    return load_script(ROOT / "experiments" / "bench" / "shaping_optimum.py", "shaping_optimum")


@pytest.fixture(scope="module")
def maze():
    return envs.make("ant_maze")


def test_discounted_return_is_the_sum_with_the_last_reward_held(script):
    rng = np.random.default_rng(0)
    rewards, gamma = rng.normal(size=50).astype(np.float32), 0.9
    # The held tail, summed far enough out that the rest is below float32's resolution.
    tail = np.concatenate([rewards, np.full(2000, rewards[-1])])
    expected = sum(gamma ** t * r for t, r in enumerate(tail.astype(np.float64)))
    assert float(script.discounted_return(rewards, gamma)) == pytest.approx(expected, rel=1e-5)


def test_the_round_path_goes_round_the_wall_at_the_tables_length(script, maze):
    table = maze.geodesic_table()
    start = np.zeros(2, np.float32)
    waypoints = script.shortest_polyline(table, start, np.array(FAR, np.float32))
    np.testing.assert_allclose(waypoints[0], start)
    np.testing.assert_allclose(waypoints[-1], FAR)
    length = np.linalg.norm(np.diff(waypoints, axis=0), axis=-1).sum()
    # The U's way round is ≈ 16 + 16 + 19 = 51 (to x = 16 and back); the table's metric the same.
    assert length == pytest.approx(float(table.distance(start, np.array(FAR))), abs=1.5)
    assert length > 40
    # Every point along it is in free space (it never cuts through the middle bar).
    points = script.along(waypoints, 0.1, int(length / 0.1) + 1)
    inside = [bool(maze.is_feasible(p)) or np.linalg.norm(p) < 1.0 for p in points]
    assert all(inside)
    assert points[:, 0].max() > 12.0  # it went round the bar's end at x = 12


def test_dense_euclidean_loses_the_far_arm_and_geodesic_does_not(script, maze):
    goals = np.array([FAR, CORNER, NEAR], np.float32)
    _, round_, straight, reached, lengths = script.compare(maze, 0.98, 0.12, "dense",
                                                           "euclidean", goals)
    # The straight walker reaches the near goal and the corner (it slides along the start
    # corridor's top wall to the bar's end, then climbs), and stops at the wall below the far
    # one, where it earns more than the walk round: the far goal is lost at γ 0.98.
    assert reached.tolist() == [False, True, True]
    assert straight[0] > round_[0]
    assert round_[2] == pytest.approx(straight[2], abs=1.0)  # one way there: the same return
    # Measured along the corridors no goal pays for standing at the wall.
    assert lengths[2] == pytest.approx(np.linalg.norm(NEAR), abs=0.3)  # taut: the line
    assert lengths[0] > 38.0  # round the bar
    _, round_g, straight_g, _, _ = script.compare(maze, 0.98, 0.12, "dense", "geodesic", goals)
    assert np.all(round_g[:2] > straight_g[:2])
    # A long enough horizon makes the far goal worth the walk under the Euclidean reward too.
    _, round_l, straight_l, _, _ = script.compare(maze, 0.995, 0.12, "dense", "euclidean",
                                               goals[:1])
    assert round_l[0] > straight_l[0]


@pytest.mark.parametrize("argv, words", [
    (["--gammas", "1.0"], "--gammas must each be in (0, 1)"),
    (["--gammas", "x"], "--gammas must be comma-separated numbers"),
    (["--speed", "-1"], "--speed must be a positive number"),
    (["--rewards", "dense,hot"], "--rewards: hot not allowed"),
    (["--env", "nope"], "is not an env"),
])
def test_bad_input_is_one_line_and_exit_2(script, argv, words, capsys):
    assert script.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err
