"""experiments/bench/fall_anatomy.py: its numpy analysis against hand counts and a Python loop,
and its bad input (one line, exit 2). The end-to-end run on a saved learner is in
test_learning_speed_bench.py (point_nd: nothing falls)."""

import math
from pathlib import Path

import numpy as np
import pytest

from tests.scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def fa():
    return load_script(ROOT / "experiments" / "bench" / "fall_anatomy.py", "fall_anatomy")


def test_first_falls_and_recurrence_against_hand_counts(fa):
    done = np.array([[0, 0, 1, 1], [0, 0, 0, 0], [0, 0, 0, 1]], np.float32)
    fell, k = fa.first_falls(done)
    assert fell.tolist() == [True, False, True] and k.tolist() == [2, 4, 3]
    # K = 4 goals x E = 2: goal 0 fell twice, goal 1 once. p = 3/8; 2 goals with a fall
    # against 4 · (1 − (5/8)²) were they independent; the top tenth (one goal) holds 2 of 3.
    by_goal = np.array([[1, 1], [0, 1], [0, 0], [0, 0]], bool)
    got = fa.recurrence(by_goal)
    assert got["rate"] == 3 / 8 and got["goals_with_falls"] == 2
    assert got["goals_with_falls_if_random"] == pytest.approx(4 * (1 - (5 / 8) ** 2))
    assert got["top_share"] == pytest.approx(2 / 3)
    assert math.isnan(fa.recurrence(np.zeros((4, 2), bool))["top_share"])


def test_before_fall_against_a_python_loop(fa):
    rng = np.random.default_rng(3)
    num, steps, window = 12, 20, 4
    values = rng.normal(size=(num, steps))
    fell = rng.uniform(size=num) < 0.5
    k = np.where(fell, rng.integers(1, steps + 1, size=num), steps + 1)
    got = fa.before_fall({"speed": values, "height": values}, fell, k, window)
    for name, reduce in (("speed", np.mean), ("height", np.max)):
        fallen, upright = [], []
        for b in range(num):
            if not fell[b]:
                continue
            lo, hi = max(k[b] - window, 0), k[b]
            fallen.append(reduce(values[b, lo:hi]))
            upright.append(np.mean([reduce(values[u, lo:hi]) for u in range(num) if not fell[u]]))
        assert got[name]["fell"] == pytest.approx(np.mean(fallen))
        assert got[name]["upright"] == pytest.approx(np.mean(upright))
    none = fa.before_fall({"speed": values}, np.zeros(num, bool), k, window)
    assert math.isnan(none["speed"]["fell"]) and math.isnan(none["speed"]["upright"])


def test_step_features_read_the_ants_observation(fa):
    """One state: torso at z 0.4 with velocity (3, 4, 9) and angular velocity (1, 2, −2),
    tilted 90° about x (quaternion (cos 45°, sin 45°, 0, 0): up axis z = 0); action (1, −0.5)."""
    obs = np.zeros((1, 2, 29))
    obs[0, 0, 2] = 0.4
    obs[0, 0, 3:7] = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]
    obs[0, 0, 15:18] = [3, 4, 9]
    obs[0, 0, 18:21] = [1, 2, -2]
    got = fa.step_features(obs, np.array([[[1.0, -0.5]]]))
    assert got["speed"][0, 0] == pytest.approx(5.0) and got["height"][0, 0] == 0.4
    assert got["tilt_rate"][0, 0] == pytest.approx(math.sqrt(5)) and got["yaw_rate"][0, 0] == 2
    assert got["up_z"][0, 0] == pytest.approx(0.0, abs=1e-12)
    assert got["action_sq"][0, 0] == 1.25 and got["saturated"][0, 0] == 0.5


def test_anatomy_counts_falls_before_success(fa):
    rng = np.random.default_rng(4)
    obs, actions = rng.normal(size=(4, 6, 29)), rng.uniform(-1, 1, size=(4, 5, 3))
    done = np.zeros((4, 6))
    done[0, 3:] = 1  # fell, no success
    done[1, 5:] = 1  # fell after reaching g*
    success = np.array([0, 1, 1, 0])
    got = fa.anatomy(obs, actions, done, success, num_goals=2, window=2)
    assert got["fell"] == 0.5 and got["fell_before_success"] == 0.25 and got["success"] == 0.5
    assert got["fall_time_quartiles"][1] == pytest.approx(np.median([3 / 5, 5 / 5]))
    assert got["recurrence"]["goals_with_falls"] == 1  # both falls are goal 0's episodes


@pytest.mark.parametrize("args, message", [
    (["--learner", "/nonexistent.npz"], "no such file"),
    (["--learner", __file__, "--policy", "greedy"], "--policy takes"),
    (["--learner", __file__, "--episodes-per-goal", "0"], "must be >= 1"),
    (["--learner", __file__], "is not a learning_speed.py --save-learner file"),
])
def test_bad_input_is_one_line_and_exit_2(fa, capsys, args, message):
    assert fa.main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
