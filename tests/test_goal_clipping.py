"""experiments/bench/goal_clipping.py (the goal normaliser's clip share over training) and the
goal statistics ant_maze's env file gives the off-policy learners."""

from pathlib import Path

import numpy as np
import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    return load_script(ROOT / "experiments" / "bench" / "goal_clipping.py", "goal_clipping")


def test_clipped_share_against_a_python_loop(bench):
    rng = np.random.default_rng(0)
    goals = np.round(rng.uniform(-20, 20, size=(200, 3)), 1)
    goals[100:] = goals[:100]  # duplicates collapse to the same input
    mean, std = rng.normal(size=3), rng.uniform(0.5, 4.0, size=3)
    clipped, distinct = bench.clipped_share(goals, mean, std, 5.0)
    inputs, past = set(), 0
    for goal in goals:
        z = [(g - m) / s for g, m, s in zip(goal, mean, std, strict=True)]
        past += any(abs(v) > 5.0 for v in z)
        inputs.add(tuple(round(min(max(v, -5.0), 5.0), 4) for v in z))
    assert clipped == pytest.approx(past / len(goals))
    assert distinct == len(inputs) <= 100


def test_tiny_run_prints_a_row_per_chunk(bench, capsys):
    argv = ["--env", "point_nd", "--method", "her", "--stats", "trained", "--num-envs", "8",
            "--batch-size", "16", "--chunks", "2", "--iterations", "1"]
    assert bench.main(argv) == 0
    rows = [line for line in capsys.readouterr().out.splitlines()
            if line.startswith("| trained |")]
    assert len(rows) == 2
    clipped, distinct = (float(v) for v in rows[-1].split("|")[4:6])
    # point_nd's desired goals span its eval goals, so trained statistics clip none of them.
    assert clipped == 0.0 and distinct >= 1


@pytest.mark.parametrize("argv, message", [
    (["--stats", "visited"], "--stats must be a comma list of achieved, trained"),
    (["--method", "rerl_ppo"], "--method must use an off-policy learner (ddpg, td3)"),
    (["--chunks", "0"], "--chunks must be >= 1"),
    (["--env", "nope"], "unknown env 'nope'"),
])
def test_bad_input(bench, capsys, argv, message):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1


def test_ant_maze_learners_take_trained_goal_statistics():
    """ant_maze's env file (session 33): every run there normalises goals by the goals it trains
    on (DDPG-kind learners through its off_policy object, PPO through on_policy); the other
    envs keep each learner's own default."""
    from rerl_jax.cli import env_defaults  # noqa: PLC0415

    for method in ("her", "rerl", "hgg", "goalgan_ddpg"):
        assert env_defaults("ant_maze", method).ddpg.goal_stats_from == "trained", method
    assert env_defaults("ant_maze", "her", "td3").td3.goal_stats_from == "trained"
    for method in ("rerl_ppo", "sr", "goalgan"):  # its on_policy object, for PPO's normaliser
        cfg = env_defaults("ant_maze", method)
        assert (cfg.ppo.goal_stats_from, cfg.ddpg.goal_stats_from) == ("trained", "achieved")
    for env in ("free_ant", "point_maze", "point_nd"):
        assert env_defaults(env, "her").ddpg.goal_stats_from == "achieved", env
        assert env_defaults(env, "rerl_ppo").ppo.goal_stats_from == "achieved", env
