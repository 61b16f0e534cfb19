"""experiments/bench/brax_ppo_reference.py (CPU): the task wrapper brax's PPO learns through
against a numpy reference (obs, Eq. 2 / sparse reward, the pessimistic value at a terminal),
the curve's clock, bad input, and a tiny end-to-end run in learning_speed.py's formats."""

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax.types import FALL_FIELDS
from tests.scripts import load_script

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ref():
    return load_script(ROOT / "experiments" / "bench" / "brax_ppo_reference.py",
                       "brax_ppo_reference")


def _eq2(achieved, goal, anti, threshold):
    d_goal = np.linalg.norm(achieved - goal)
    return 1.0 if d_goal <= threshold else min(0.0, -d_goal + np.linalg.norm(achieved - anti))


def test_goal_task_appends_the_task_and_pays_eq2_less_the_control_cost(ref):
    import envs
    from rerl_jax.methods.rerl import REWARDS

    env = envs.make("point_nd")
    cost = 0.25
    task = ref.GoalTask(env, REWARDS["eq2"][0], 0.99, "floor", 0.0, cost)
    assert task.observation_size == env.observation_size + 2 * env.goal_size
    state = jax.jit(task.reset)(jax.random.PRNGKey(3))
    step = jax.jit(task.step)
    target, start = np.asarray(state.info["target"]), np.asarray(state.info["start"])
    rng = np.random.default_rng(0)
    for _ in range(6):
        action = jnp.asarray(rng.uniform(-1, 1, env.action_size), jnp.float32)
        inner = env.step(state.replace(obs=state.obs[:env.observation_size]), action)
        state = step(state, action)
        np.testing.assert_allclose(np.asarray(state.obs),
                                   np.concatenate([np.asarray(inner.obs), target, start]),
                                   rtol=1e-6)
        achieved = np.asarray(env.achieved_goal(state))
        assert float(state.reward) == pytest.approx(
            _eq2(achieved, target, start, env.goal_threshold)
            - cost * float(np.sum(np.asarray(action) ** 2)), abs=1e-5)
        assert float(state.done) == 0.0  # the point envs never terminate


@pytest.mark.parametrize("reward, floor, cost", [("eq2", "minus_d_goal_start", 0.0),
                                                 ("sparse", -1.0, 0.0), ("eq2", "", 0.5)])
def test_goal_task_pays_the_pessimistic_value_at_the_first_terminal(ref, reward, floor, cost):
    """An ant in a torso-height range it is never in falls at its first step: that step is paid
    r + γ·(r_fail − c·A)/(1 − γ), r_fail the reward's floor under (g*, φ(s_0)) (−d(g*, φ(s_0))
    for Eq. 2, −1 for the sparse reward), c the control cost (zero actions pay none of it
    themselves); a step taken already fallen gets r alone."""
    import envs
    from rerl_jax.methods.rerl import REWARDS

    env = envs.make("free_ant", episode_length=20, healthy_z_min=4.0, healthy_z_max=5.0)
    gamma = 0.98
    task = ref.GoalTask(env, REWARDS[reward][0], gamma, "floor", 0.0, cost)
    state = jax.jit(task.reset)(jax.random.PRNGKey(0))
    target, start = np.asarray(state.info["target"]), np.asarray(state.info["start"])
    zero, step = jnp.zeros(env.action_size), jax.jit(task.step)
    fallen = step(state, zero)
    assert float(fallen.done) == 1.0
    achieved = np.asarray(env.achieved_goal(fallen))
    r = (_eq2(achieved, target, start, env.goal_threshold) if reward == "eq2" else
         (0.0 if np.linalg.norm(achieved - target) <= env.goal_threshold else -1.0))
    r_fail = -np.linalg.norm(target - start) if reward == "eq2" else floor
    r_fail -= cost * env.action_size
    assert float(fallen.reward) == pytest.approx(r + gamma * r_fail / (1 - gamma), rel=1e-5)
    again = step(fallen, zero)  # brax's auto-reset would restart it; here it stays down
    achieved = np.asarray(env.achieved_goal(again))
    r = (_eq2(achieved, target, start, env.goal_threshold) if reward == "eq2" else -1.0)
    assert float(again.reward) == pytest.approx(r, abs=1e-5)


def _run(epoch_s, eval_s, steps_per_epoch=100):
    points = [{"env_steps": k * steps_per_epoch, "eval_s": e,
               "result": SimpleNamespace(success_rate=k / 10, final_distance=1.0,
                                         terminated=0.0, action_saturation=0.0,
                                         fell_before_success=0.0, fell_after_success=0.0,
                                         **{name: float("nan") for name in FALL_FIELDS[2:]})}
              for k, e in enumerate(eval_s)]
    return {"points": points, "epoch_s": epoch_s}


def test_the_curve_counts_the_compiled_epochs_as_the_later_ones_median(ref):
    """brax compiles in its first two epochs: the clock counts each as the later epochs'
    median; evals after the one before training are on the clock; a point's wall_s is the
    seeds' mean."""
    assert ref.COMPILED_EPOCHS == 2
    assert ref.training_s([]) == 0.0 and ref.training_s([50.0, 30.0]) == 80.0
    assert ref.epoch_times([50.0, 30.0, 2.0, 4.0, 3.0]) == [3.0, 3.0, 2.0, 4.0, 3.0]
    assert ref.training_s([50.0, 30.0, 2.0, 4.0, 3.0]) == 2 * 3.0 + 9.0
    runs = [_run([50.0, 30.0, 2.0, 3.0], [9.0, 1.0, 1.0, 1.0, 1.0]),
            _run([40.0, 20.0, 4.0, 6.0, 5.0], [8.0, 1.0, 1.0, 1.0, 1.0, 1.0])]
    curve = ref.curve_from_seeds(runs)
    assert [p["eval"] for p in curve] == [0, 1, 2, 3, 4]  # cut to the fewer evals
    assert [p["env_steps"] for p in curve] == [0, 100, 200, 300, 400]
    # epochs as counted: seed 0 [2.5, 2.5, 2, 3], seed 1 [5, 5, 4, 6, 5]; plus one eval each
    np.testing.assert_allclose([p["wall_s"] for p in curve],
                               [0.0, (3.5 + 6) / 2, (7 + 12) / 2, (10 + 17) / 2, (14 + 24) / 2])
    assert curve[2]["success"] == [0.2, 0.2] and curve[0]["fall_time"] == [None, None]
    with pytest.raises(RuntimeError, match="different env steps"):
        ref.curve_from_seeds([runs[0], _run([1.0, 1.0], [0.0, 1.0, 1.0], steps_per_epoch=7)])


def test_merge_joins_side_by_side_runs_seed_by_seed(ref, tmp_path, capsys):
    """--merge: the runs' seeds in one result (curve cut to the fewest evals, per-seed lists
    joined, env steps/s summed); a folder without a result is one line and exit 2."""
    import learning_speed

    folders = []
    for seed, epochs in [(0, [5.0, 5.0, 1.0, 1.0]), (1, [6.0, 6.0, 2.0])]:
        run = _run(epochs, [1.0] * (len(epochs) + 1))
        curve = ref.curve_from_seeds([run])
        result = {"name": "brax_ppo", "method": "brax_ppo", "seeds": [seed], "complete": True,
                  "device_kind": "cpu", "compile_s": 10.0, "curve": curve,
                  **learning_speed.summarise(curve, len(curve) - 1, 4.0, 2.0, 1)}
        folders.append(tmp_path / f"s{seed}")
        folders[-1].mkdir()
        learning_speed.write_data(folders[-1], {"env": "point_nd"}, [result])
    out = tmp_path / "merged"
    assert ref.main(["--merge", *map(str, folders), "--out", str(out)]) == 0
    (merged,) = json.loads((out / "learning_speed.json").read_text())["variants"]
    assert merged["seeds"] == [0, 1] and len(merged["curve"]) == 4
    assert merged["curve"][3]["success"] == [0.3, 0.3]
    assert merged["env_steps_per_s"] == pytest.approx(400 / 4.0 + 300 / 4.0)  # each its own
    assert "| brax_ppo | brax_ppo | cpu | 2 |" in capsys.readouterr().out
    assert ref.main(["--merge", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "no brax_ppo_reference result there" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["--env", "moon"], "unknown env 'moon'"),
    (["--seeds", "0"], "--seeds and --eval-every-steps must be >= 1"),
    (["--env", "point_nd", "--num-envs", "5"], "does not split into 16 minibatches"),
    (["--env", "point_nd", "--hidden", "64,x"], "--hidden must be a comma list of widths"),
])
def test_bad_input_is_one_line_and_exit_2_with_nothing_written(ref, tmp_path, capsys, argv,
                                                               message):
    out = tmp_path / "out"
    assert ref.main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not out.exists()


def test_tiny_run_writes_learning_speed_outputs(ref, tmp_path, capsys):
    """One seed of brax's PPO on point_nd, epochs of one update each (at least three): eval
    lines, the table and learning_speed.py's files, with the run's config (rerl_ppo's on the
    env) recorded."""
    out = tmp_path / "out"
    code = ref.main(["--env", "point_nd", "--seeds", "1", "--num-envs", "16", "--hidden", "16",
                     "--minutes", "0.001", "--eval-every-steps", "1", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "[brax_ppo seed 0] eval   3 |" in printed
    assert "| brax_ppo | brax_ppo | cpu | 1 |" in printed
    data = json.loads((out / "learning_speed.json").read_text())
    (result,) = data["variants"]
    import envs
    from rerl_jax.cli import env_defaults

    # --eval-every-steps 1 rounds up to one update: B · the update period of rerl_ppo's config.
    update = 16 * env_defaults("point_nd", "rerl_ppo").ppo.update_period(
        envs.make("point_nd").episode_length)
    # The budget (0.06 s) stops it after brax's two compiling epochs and at least one more;
    # an epoch of under 20 ms (a fast machine) gives a fourth (session 38's fresh clone did).
    steps = [p["env_steps"] for p in result["curve"]]
    assert len(steps) >= 4 and steps == [k * update for k in range(len(steps))]
    assert result["config"]["method"] == "rerl_ppo" and result["config"]["num_envs"] == 16
    rows = list(csv.DictReader((out / "curves.csv").open()))
    assert len(rows) == len(steps) and {r["variant"] for r in rows} == {"brax_ppo"}
    assert 0.0 <= float(rows[-1]["success"]) <= 1.0
    assert (out / "success_vs_wallclock.png").stat().st_size > 0
