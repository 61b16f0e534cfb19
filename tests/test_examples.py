"""The plug-in examples of docs/EXTENDING.md (experiments/examples/) run: a user's maze (its
walls hold, its door lets the point through), a goal proposer and an off-policy learner, trained
together through `make_train`; each script's command line answers bad input in one line."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from rerl_jax import methods, train
from rerl_jax.config import DDPGConfig, TrainConfig
from tests.scripts import load_script

EXAMPLES = Path(__file__).resolve().parents[1] / "experiments" / "examples"


def _load(name: str):
    return load_script(EXAMPLES / f"{name}.py", f"example_{name}")


@pytest.fixture(scope="module")
def examples():
    """Import the examples (each registers its plug-in), and unregister them afterwards."""
    loaded = {name: _load(name) for name in ("two_rooms", "uniform_goals", "ddpg_no_target")}
    yield loaded
    del envs.ENVS["two_rooms"]
    del methods.PRESETS["uniform_goals"], methods.PRESETS["uniform_goals_ppo"]
    del methods.PROPOSERS["uniform_goals"]
    del train.OFF_POLICY_AGENTS["ddpg_no_target"], train.LEARNERS["ddpg_no_target"]


def test_two_rooms_walls_hold_and_the_door_lets_the_point_through(examples):
    env = envs.make("two_rooms")
    assert env.episode_length == 200 and env.goal_size == 2
    feasible = jax.vmap(env.is_feasible)(jnp.array([[0.0, 3.0], [0.0, -3.0], [0.0, 0.0],
                                                    [-3.0, 0.0], [3.0, 3.0], [-2.0, 2.0]]))
    np.testing.assert_array_equal(feasible, [False, False, True, True, True, True])
    goals = env.eval_goals()
    in_wall = (np.abs(goals[:, 0]) < 0.5) & (np.abs(goals[:, 1]) > 1.0)
    assert len(goals) > 60 and not in_wall.any()

    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 2))
    np.testing.assert_allclose(state.pipeline_state.q[:, 0], -3.0, atol=0.11)  # left room
    ps = state.pipeline_state  # env 0 in line with the door, env 1 with the wall
    q = ps.q.at[:, :2].set(jnp.array([[-3.0, 0.0], [-3.0, 3.0]]))
    state = state.replace(pipeline_state=ps.replace(q=q, qpos=q, qd=jnp.zeros_like(ps.qd),
                                                    qvel=jnp.zeros_like(ps.qd)))
    step = jax.jit(jax.vmap(env.step))
    push_right = jnp.array([[1.0, 0.0], [1.0, 0.0]])
    xs = []
    for _ in range(40):  # 0.3 per step: 12 units if nothing stops it
        state = step(state, push_right)
        xs.append(np.asarray(state.pipeline_state.q[:, 0]))
    xs = np.stack(xs)
    assert xs[-1, 0] > 4.0  # through the door, across the right room
    assert xs[:, 1].max() <= -0.5 - 0.2 + 0.05  # the sphere (radius 0.2) stops at the wall


def test_the_examples_train_together(examples):
    cfg = TrainConfig(env="two_rooms", method="uniform_goals", learner="ddpg_no_target",
                      num_envs=8, total_env_steps=8 * 200 * 2, region_capacity=8, batch_size=16,
                      updates_per_env_step=0.002, iterations_per_chunk=2,
                      ddpg=DDPGConfig(actor_hidden=(16,), critic_hidden=(16,)))
    trainer = train.make_train(cfg)
    assert (trainer.method.name, trainer.learner_name) == ("uniform_goals+ddpg_no_target",
                                                           "ddpg_no_target")
    runner = trainer.init(jax.random.PRNGKey(0), cfg.hp)
    runner, metrics = trainer.train_chunk(runner, cfg.hp)
    assert all(np.isfinite(np.asarray(v)).all() for k, v in metrics.items()
               if not k.startswith("region"))
    low, high = envs.make("two_rooms").goal_bounds()
    goals = np.asarray(runner.proposal.goals)
    assert (goals >= low).all() and (goals <= high).all() and np.std(goals) > 1.0  # spread out
    assert not np.allclose(goals, runner.proposal.targets)  # scored against g*, not its goal
    for online, target in ((runner.learner.actor_params, runner.learner.target_actor_params),
                           (runner.learner.critic_params, runner.learner.target_critic_params)):
        for a, b in zip(jax.tree.leaves(online), jax.tree.leaves(target), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-6)  # τ = 1: targets are the online nets
    result = trainer.evaluate(runner, jax.random.PRNGKey(1))
    assert 0.0 <= float(result.success_rate) <= 1.0
    ppo_method, learner = train.resolve_method(TrainConfig(env="two_rooms",
                                                           method="uniform_goals_ppo"))
    assert (ppo_method.learner, learner) == ("ppo", "ppo")


def test_an_example_script_answers_bad_input_in_one_line(examples, capsys):
    """Its own process (the command line a user types), then the other two scripts' flags
    in-process through the CLI their `__main__` calls."""
    proc = subprocess.run([sys.executable, str(EXAMPLES / "two_rooms.py"), "--method", "magic"],
                          capture_output=True, text=True, timeout=300)
    err = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert proc.returncode == 2 and len(err) == 1 and "Traceback" not in proc.stderr, (
        proc.stderr[-2000:])
    assert "unknown method 'magic'" in err[0]
    from rerl_jax import cli  # noqa: PLC0415

    for argv, words in ((["--method", "uniform_goals", "--proposer", "sr"],
                         "proposer sr runs with the learners ppo; method uniform_goals's"),
                        (["--learner", "ddpg_no_target", "--method", "sr"],
                         "proposer sr runs with the learners ppo; --learner is 'ddpg_no_target'")):
        assert cli.main(["train", "--env", "point_nd", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and words in err, err
