"""Sweep tests (CPU): a vmapped sweep equals the runs done one by one, compiles once, N and Z
swept by masking equal the unmasked runs, bad grids are one-line errors, sharding over two
(fake) devices with padding gives the one-device result, the sweep directory's contents, each
run's checkpoints (restored, evaluated, resumed alone), and a diverging grid point."""

import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rerl_jax import sweep
from rerl_jax.cli import env_defaults
from rerl_jax.config import ConfigError
from rerl_jax.train import make_train

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # tiny C: memory-size warning

ROOT = Path(__file__).resolve().parents[1]
# TINY of tests/test_train.py as flags (N = 2, Z = 2): 2 chunks of 2 iterations of 8 envs.
TINY = ["--env", "point_nd", "--method", "rerl", "--num-envs", "8", "--total-env-steps", "3200",
        "--num-regions", "2", "--region-capacity", "6", "--top-z", "2",
        "--updates-per-env-step", "0.004",
        "--batch-size", "16", "--iterations-per-chunk", "2", "--ddpg.actor-hidden", "16",
        "--ddpg.critic-hidden", "16"]
BETAS = [0.5, 2.0]
TOL = dict(rtol=2e-4, atol=2e-5)


def single_run(trainer, seed, hp):
    """One run as `rerl-jax train --seed SEED` does it: rows of metrics (last iteration of each
    chunk) and eval success, and the final runner state."""
    init_key, eval_key = jax.random.split(jax.random.PRNGKey(seed))
    runner = trainer.init(init_key, hp)
    rows = []
    for chunk in range(trainer.num_iterations // trainer.cfg.iterations_per_chunk):
        runner, metrics = trainer.train_chunk(runner, hp)
        result = trainer.evaluate(runner, jax.random.fold_in(eval_key, chunk))
        row = {name: float(values[-1]) for name, values in metrics.items()}
        row.update(eval_success=float(result.success_rate),
                   eval_final_distance=float(result.final_distance))
        rows.append(row)
    return rows, runner


def assert_rows_close(rows, expected, keys=None):
    assert len(rows) == len(expected)
    for row, ref in zip(rows, expected, strict=True):
        for name in keys or ref:
            np.testing.assert_allclose(row[name], ref[name], **TOL, err_msg=name)


def traced_once(make):
    """make_train whose trainer's functions raise if traced twice (chex.assert_max_traces)."""
    def wrapped(cfg):
        trainer = make(cfg)
        return trainer._replace(
            init_fn=chex.assert_max_traces(trainer.init_fn, n=1),
            train_chunk_fn=chex.assert_max_traces(trainer.train_chunk_fn, n=1),
            evaluate_fn=chex.assert_max_traces(trainer.evaluate_fn, n=1))
    return wrapped


@pytest.fixture(scope="module")
def tiny_trainer():
    """The trainer of TINY (N = 2, Z = 2), compiled once for every single-run reference."""
    return make_train(sweep.parse_sweep(TINY).cfg)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """2 values of β x 2 seeds as one sweep, compiled once (assert_max_traces); checkpoints
    after every chunk."""
    path = tmp_path_factory.mktemp("sweep") / "out"
    command = sweep.parse_sweep([*TINY, "--seeds", "2", "--grid", f"beta={BETAS}",
                                 "--sweep-dir", str(path), "--quiet", "--checkpoint-every", "1"])
    result = sweep.run_sweep(command, make_train=traced_once(make_train))
    return command, result


def test_sweep_equals_runs_one_by_one(swept, tiny_trainer):
    command, result = swept
    trainer = tiny_trainer
    assert trainer.cfg == command.cfg
    assert [p.params for p in result.points] == [{"beta": b} for b in BETAS]
    assert result.seeds == [0, 1]
    for point, seed_rows in zip(result.points, result.rows, strict=True):
        assert point.hp.rerl.beta == point.params["beta"]
        for seed, rows in zip(result.seeds, seed_rows, strict=True):
            expected, _ = single_run(trainer, seed, point.hp)
            assert_rows_close(rows, expected)
    # The runs differ from each other (seeds and β really vary along the sweep axis).
    finals = [r[0][-1]["critic_loss"] for r in result.rows] + [result.rows[0][1][-1]["critic_loss"]]
    assert len(set(finals)) == 3


def test_sweep_directory_contents(swept):
    _, result = swept
    root = result.path
    meta = json.loads((root / "sweep.json").read_text())
    assert meta["grid"] == {"beta": BETAS} and meta["seeds"] == [0, 1]
    assert meta["base_config"]["num_envs"] == 8 and meta["num_runs"] == 4
    run_dirs = sorted(p.name for p in (root / "runs").iterdir())
    assert run_dirs == ["p00_beta=0.5_s0", "p00_beta=0.5_s1", "p01_beta=2_s0", "p01_beta=2_s1"]
    from rerl_jax.rundir import RunDir

    run = RunDir.open(root / "runs" / "p01_beta=2_s1")
    assert run.config().hp.rerl.beta == 2.0 and run.config().seed == 1
    assert run.extra["sweep"]["params"] == {"beta": 2.0}
    assert_rows_close(run.rows(), result.rows[1][1], keys=["success", "eval_success"])
    assert [r["env_steps"] for r in run.rows()] == [1600, 3200]
    assert {"chunk", "iteration", "wall_clock", "eval_success", "critic_loss"} <= set(
        run.rows()[0])  # the rows of `rerl-jax train`
    snapshots = run.snapshots()
    assert [c for c, _ in snapshots] == [1, 2]
    assert snapshots[-1][1]["goals"].shape == (8, 2) and "eval_success_per_goal" in snapshots[-1][1]
    assert (run.path / "plots" / "learning_curve.png").exists()
    with open(root / "summary.csv") as f:
        summary = list(csv.DictReader(f))
    assert list(summary[0]) == ["point", "point_label", "beta", "seeds", "diverged",
                                "final_success_mean", "final_success_std", "auc_success_mean",
                                "auc_success_std"]
    assert [row["point_label"] for row in summary] == ["beta=0.5", "beta=2"]
    assert all(row["seeds"] == "2" and row["diverged"] == "0" for row in summary)
    finals = [r[-1]["eval_success"] for r in result.rows[0]]
    np.testing.assert_allclose(float(summary[0]["final_success_mean"]), np.mean(finals),
                               rtol=1e-6)
    assert (root / "plots" / "success.png").stat().st_size > 0
    assert (root / "plots" / "beta.png").stat().st_size > 0


RUN_NAMES = ["p00_beta=0.5_s0", "p00_beta=0.5_s1", "p01_beta=2_s0", "p01_beta=2_s1"]


def test_each_run_dir_has_checkpoints_of_its_slice(swept):
    """Every run directory holds checkpoints 1 and 2 (--checkpoint-every 1) with the host
    counters of `rerl-jax train`; the eval path restores them, and the restored state is that
    run's slice of the final sweep state."""
    from rerl_jax.checkpoint import Checkpointer
    from rerl_jax.inspect_run import load_latest
    from rerl_jax.rundir import RunDir

    _, result = swept
    trainer = None
    for r, name in enumerate(RUN_NAMES):
        run = RunDir.open(result.path / "runs" / name)
        want = jax.tree.map(lambda x: np.asarray(x[r]), result.state)  # noqa: B023
        if trainer is None:  # `rerl-jax eval`'s own loader on the first run
            trainer, runner, host = load_latest(run)
        else:  # the same template (shapes do not depend on seed or HParams values)
            ckpt = Checkpointer(run.path / "checkpoints", read_only=True)
            assert ckpt.all_steps() == [1, 2]
            runner, host = ckpt.restore(jax.eval_shape(
                trainer.init_fn, jax.random.PRNGKey(0), run.config().hp))
            ckpt.close()
        assert host["chunk"] == 2 and host["env_steps"] == 3200 and host["wall_clock"] > 0
        chex.assert_trees_all_equal(jax.tree.map(np.asarray, runner), want)
        # The run's own config rebuilds it: its seed and HParams, the sweep's allocation.
        assert run.config().hp == result.points[r // 2].hp and run.config().seed == r % 2


def test_resume_one_run_of_a_sweep(swept, tmp_path):
    """`rerl-jax train --resume` continues one run of the sweep alone: from checkpoint 1 it
    redoes chunk 2 and reaches the sweep's final state of that run."""
    from rerl_jax import cli
    from rerl_jax.checkpoint import Checkpointer
    from rerl_jax.inspect_run import load_latest
    from rerl_jax.rundir import RunDir

    _, result = swept
    path = tmp_path / "run"
    shutil.copytree(result.path / "runs" / RUN_NAMES[3], path)
    shutil.rmtree(path / "checkpoints" / "2")
    assert cli.main(["train", "--resume", str(path), "--quiet", "--no-plots"]) == 0
    ckpt = Checkpointer(path / "checkpoints", read_only=True)
    assert ckpt.all_steps() == [1, 2]
    ckpt.close()
    _, runner, host = load_latest(RunDir.open(path))
    assert host["chunk"] == 2
    want = jax.tree.map(lambda x: np.asarray(x[3]), result.state.learner)
    chex.assert_trees_all_close(jax.tree.map(np.asarray, runner.learner), want, **TOL)
    rows = RunDir.open(path).rows()
    assert [r["chunk"] for r in rows] == [1, 2]
    assert_rows_close(rows, result.rows[1][1], keys=["success", "eval_success", "critic_loss"])


def test_diverging_point_does_not_stop_the_others(swept, tiny_trainer, tmp_path, capsys):
    """critic_lr = 1e30 goes NaN; the sweep finishes, the healthy point equals the fixture's
    run (β = 0.5, seed 0), summary.csv counts the diverged seed and leaves it out of the mean,
    the output names the run, and only the healthy run has a (final-only) checkpoint."""
    from rerl_jax.checkpoint import Checkpointer

    _, ref = swept
    lr = tiny_trainer.cfg.hp.ddpg.critic_lr
    path = tmp_path / "div"
    command = sweep.parse_sweep([*TINY, "--grid", "beta=[0.5]", "--grid",
                                 f"critic_lr=[{lr},1e30]", "--sweep-dir", str(path), "--quiet",
                                 "--no-plots"])
    result = sweep.run_sweep(command)
    out = capsys.readouterr().out
    bad_name = "p01_beta=0.5_critic_lr=1e+30_s0"
    lines = [line for line in out.splitlines() if "diverged:" in line]
    assert len(lines) == 1 and bad_name in lines[0] and "iteration" in lines[0], out
    assert "1 run(s) diverged" in out.splitlines()[-1]
    assert result.diverged[0] == [None] and result.diverged[1][0] is not None
    keys = [k for k in ref.rows[0][0][0] if k != "wall_clock"]
    assert_rows_close(result.rows[0][0], ref.rows[0][0], keys=keys)  # healthy: unchanged
    with open(path / "summary.csv") as f:
        summary = list(csv.DictReader(f))
    assert [row["diverged"] for row in summary] == ["0", "1"]
    np.testing.assert_allclose(float(summary[0]["final_success_mean"]),
                               ref.rows[0][0][-1]["eval_success"], **TOL)
    assert summary[1]["final_success_mean"] == "nan"
    healthy = Checkpointer(path / "runs" / f"p00_beta=0.5_critic_lr={lr:g}_s0" / "checkpoints",
                           read_only=True)
    assert healthy.all_steps() == [2]  # default: only after the last chunk
    assert Checkpointer(path / "runs" / bad_name / "checkpoints",
                        read_only=True).all_steps() == []


def test_sigterm_stops_a_sweep_with_checkpoints_and_each_run_resumes(tmp_path, monkeypatch,
                                                                     capsys):
    """The sweep shares `rerl-jax train`'s host loop: a SIGTERM mid-sweep finishes the chunk,
    checkpoints every run, exits 143 naming how to continue, and a run goes on by itself."""
    import signal

    from rerl_jax import cli
    from rerl_jax.checkpoint import Checkpointer
    from rerl_jax.rundir import RunDir

    path = tmp_path / "stopped"
    log = RunDir.log

    def log_then_sigterm(self, row):
        log(self, row)
        if row["chunk"] == 1 and self.path.name.endswith("_s1"):  # the last run's first row
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(RunDir, "log", log_then_sigterm)
    assert cli.main(["sweep", *TINY, "--seeds", "2", "--sweep-dir", str(path), "--quiet",
                     "--no-plots"]) == 143
    err = capsys.readouterr().err
    assert "stopped by SIGTERM after chunk 1/2" in err and "--resume" in err, err
    runs = sorted((path / "runs").iterdir())
    assert len(runs) == 2 and not (path / "summary.csv").exists()
    for run in runs:
        assert Checkpointer(run / "checkpoints", read_only=True).all_steps() == [1]
        assert [row["chunk"] for row in RunDir.open(run).rows()] == [1]
    monkeypatch.setattr(RunDir, "log", log)
    assert cli.main(["train", "--resume", str(runs[1]), "--quiet", "--no-plots"]) == 0
    assert [row["chunk"] for row in RunDir.open(runs[1]).rows()] == [1, 2]


def test_final_and_auc():
    rows = [{"env_steps": 100, "eval_success": 0.0}, {"env_steps": 200},
            {"env_steps": 300, "eval_success": 1.0}, {"env_steps": 500, "eval_success": 1.0}]
    final, auc = sweep.final_and_auc(rows)
    assert final == 1.0
    assert auc == pytest.approx((0.5 * 200 + 1.0 * 200) / 400)


def test_masked_n_and_z_equal_unmasked_runs(tiny_trainer):
    """Allocated N = 4, Z = 3 with active_regions = 2, active_top_z = 2 is the run with N = 2,
    Z = 2: same learner, metrics, eval and regions' contents (shape-independent draws)."""
    small = tiny_trainer.cfg
    assert (small.num_regions, small.top_z) == (2, 2)
    big = dataclasses.replace(small, num_regions=4, top_z=3,
                              hp=small.hp.set(**{"rerl.active_regions": 2, "rerl.active_top_z": 2}))
    rows_small, runner_small = single_run(tiny_trainer, 3, small.hp)
    rows_big, runner_big = single_run(make_train(big), 3, big.hp)
    assert_rows_close(rows_big, rows_small)  # every metric of the small run, region0/1 included
    for row in rows_big:
        assert row["region2/size"] == row["region3/size"] == 0.0
        assert row["region2/prob"] == row["region3/prob"] == 0.0
    chex.assert_trees_all_close(runner_big.learner, runner_small.learner, **TOL)
    active = jax.tree.map(lambda x: x[:2], runner_big.memory)
    chex.assert_trees_all_close(active, runner_small.memory, **TOL)
    np.testing.assert_array_equal(runner_big.proposal.region_ids, runner_small.proposal.region_ids)
    assert int(runner_small.memory.count.sum()) == 4 * 8  # every env's episode was stored


def _pad_regions(tree, total):
    """Append empty regions (zeros, invalid) to every (N, ...) array of a memory / goal state."""
    return jax.tree.map(lambda x: np.concatenate(
        [x, np.zeros((total - x.shape[0], *x.shape[1:]), x.dtype)]), tree)


@pytest.mark.parametrize("goal_mode", ["per_env", "per_region"])
@pytest.mark.parametrize("first", [True, False])
def test_masked_proposer_equals_smaller_proposer(goal_mode, first):
    """rerl.propose with N = 4, Z = 4 allocated and N′ = 2, Z′ = 2 active equals propose with
    N = 2, Z = 2, inactive regions' stale goals marked valid included (they must be ignored)."""
    from rerl_jax import memory as mem
    from rerl_jax.config import TrainConfig
    from rerl_jax.methods import GoalState, ProposerContext, Tasks, rerl
    from rerl_jax.types import Trajectory

    rng = np.random.default_rng(0)
    b, t, g, o, cap = 8, 6, 2, 3, 5
    f32 = lambda *shape: np.float32(rng.normal(size=shape))  # noqa: E731
    traj = Trajectory(obs=f32(b, t + 1, o), actions=f32(b, t, 2), achieved=f32(b, t + 1, g),
                      goal=f32(b, g), anti_goal=f32(b, g), target=f32(b, g), start=f32(b, g),
                      bootstrap_value=f32(b))
    small_mem = mem.insert(mem.RegionMemory.create(2, cap, t, o, 2, g), traj,
                           jnp.array([0, 1, 0, 1, 1, 0, 0, 1]), gamma=0.9, threshold=0.5)
    small_mem = jax.tree.map(np.asarray, small_mem)
    small_goals = GoalState(region_goals=f32(2, g), region_goal_valid=np.array([True, True]))
    big_goals = _pad_regions(small_goals, 4)
    big_goals = big_goals.replace(region_goals=np.concatenate([small_goals.region_goals,
                                                                f32(2, g)]),
                                  region_goal_valid=np.ones(4, bool))  # stale, to be ignored
    tasks = Tasks(targets=jnp.asarray(f32(b, g)), starts=jnp.asarray(f32(b, g)))
    value_fn = lambda obs, goals, anti: jnp.sum(obs, -1) + jnp.sum(goals - anti, -1)  # noqa
    base = TrainConfig(num_envs=b, goal_mode=goal_mode, top_z=2, num_regions=2)

    def propose(cfg, n, memory, goal_state):
        ctx = ProposerContext(cfg=cfg, num_regions=n, threshold=0.5, key_resolution=0.5)
        return jax.jit(lambda m, gs, hp: rerl.propose(
            ctx, m, gs, tasks, jax.random.PRNGKey(5), hp, 0.3, jnp.bool_(first), value_fn))(
            memory, goal_state, cfg.hp)

    small = propose(base, 2, small_mem, small_goals)
    big_cfg = dataclasses.replace(base, num_regions=4, top_z=4,
                                  hp=base.hp.set(**{"rerl.active_regions": 2,
                                                    "rerl.active_top_z": 2}))
    big = propose(big_cfg, 4, _pad_regions(small_mem, 4), big_goals)
    (p_small, gs_small, m_small), (p_big, gs_big, m_big) = small, big
    np.testing.assert_array_equal(p_big.region_ids, p_small.region_ids)
    assert set(np.asarray(p_big.region_ids)) == {0, 1}
    for name in ("goals", "anti_goals", "targets"):
        np.testing.assert_allclose(getattr(p_big, name), getattr(p_small, name), **TOL)
    np.testing.assert_allclose(p_big.region_probs[:2], p_small.region_probs, **TOL)
    np.testing.assert_array_equal(p_big.region_probs[2:], 0.0)
    chex.assert_trees_all_close(jax.tree.map(lambda x: x[:2], gs_big), gs_small, **TOL)
    chex.assert_trees_all_close(jax.tree.map(lambda x: x[:2], m_big), m_small, **TOL)


def test_grid_over_n_and_z_allocates_the_largest_and_masks():
    command = sweep.parse_sweep([*TINY, "--grid", "num_regions=[2,4]", "--grid", "top_z=[1,3]"])
    alloc, points = sweep.expand_grid(command.cfg, command.axes())
    assert (alloc.num_regions, alloc.top_z) == (4, 3)
    assert [(p.hp.rerl.active_regions, p.hp.rerl.active_top_z) for p in points] == [
        (2, 1), (2, 3), (4, 1), (4, 3)]
    assert points[1].label == "num_regions=2,top_z=3"


def test_spec_file_and_command_line_axes(tmp_path):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"env": "point_nd", "method": "rerl", "seeds": 3,
                                "grid": {"beta": [1, 2], "lipschitz": [1, 5]},
                                "config": {"num_envs": 8, "hp": {"alpha": 0.5}}}))
    command = sweep.parse_sweep(["--spec", str(spec), "--grid", "lipschitz=[2]"])
    assert command.seeds == 3 and command.cfg.num_envs == 8 and command.cfg.hp.rerl.alpha == 0.5
    assert [(a.name, a.values) for a in command.axes()] == [("beta", (1.0, 2.0)),
                                                            ("lipschitz", (2.0,))]


@pytest.mark.parametrize("grid, words", [
    ("foo=[1,2]", ["foo", "unknown", "sweepable"]),
    ("num_envs=[8,16]", ["num_envs", "static", "sweepable"]),
    ("beta=[]", ["beta", "empty"]),
    ("beta=[1,x]", ["beta", "'x'"]),
    ("beta=[1,-1]", ["beta", "> 0"]),
    ("gamma=[0.9,1.5]", ["gamma", "[0, 1)"]),
    ("active_regions=[1,9]", ["active_regions", "[0, 2]"]),
    ("num_regions=[2,2.5]", ["num_regions", "integer"]),
    ("beta", ["beta", "NAME=[V1,V2,...]"]),
])
def test_bad_grid_is_one_line_error_naming_the_field(grid, words, capsys):
    assert sweep.main([*TINY, "--grid", grid]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err, err
    for word in words:
        assert word in err, err


def test_a_grid_point_gets_the_checks_of_a_run(capsys):
    """Each point passes make_train's checks, not only the range checks: sr refuses PPO's
    control cost from a grid as it does from the command line."""
    assert sweep.main([*TINY, "--method", "sr", "--grid", "ppo.action_cost=[0,0.1]"]) == 2
    err = capsys.readouterr().err.strip()
    assert "grid point ppo.action_cost=0.1" in err and "sr labels its episodes" in err, err
    assert "\n" not in err


def test_n_cannot_be_swept_without_regions(capsys):
    assert sweep.main([*TINY, "--method", "her", "--grid", "num_regions=[1,2]"]) == 2
    assert "no regions" in capsys.readouterr().err


def test_two_devices_with_padding_equal_one_device(swept, tmp_path):
    """3 runs (β = 0.5, seeds 0..2) over 2 fake CPU devices: padded to 4, sharded 2 + 2; seeds 0
    and 1 match the one-device sweep of the fixture."""
    path = tmp_path / "two"
    script = (
        "import jax, sys; from rerl_jax import sweep\n"
        "assert jax.device_count() == 2\n"
        f"code = sweep.main({[*TINY, '--seeds', '3', '--grid', 'beta=[0.5]']!r} + "
        f"['--sweep-dir', {str(path)!r}, '--quiet', '--no-plots'])\n"
        "sys.exit(code)\n")
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    meta = json.loads((path / "sweep.json").read_text())
    assert (meta["num_devices"], meta["num_runs"], meta["num_slots"]) == (2, 3, 4)
    from rerl_jax.rundir import RunDir

    _, result = swept
    for seed in (0, 1):
        rows = RunDir.open(path / "runs" / f"p00_beta=0.5_s{seed}").rows()
        assert_rows_close(rows, result.rows[0][seed], keys=[
            "success", "eval_success", "critic_loss", "actor_loss", "final_distance"])
    assert len(list((path / "runs").iterdir())) == 3  # the padding run wrote nothing
    # Checkpoints (default: after the last chunk) of slices on either device: seeds 0 and 1 on
    # device 0 equal the one-device sweep's; seed 2 (device 1, next to the padding) restores.
    from rerl_jax.inspect_run import load_latest

    for seed in (0, 1, 2):
        _, runner, host = load_latest(RunDir.open(path / "runs" / f"p00_beta=0.5_s{seed}"))
        assert host["chunk"] == 2
        if seed < 2:
            want = jax.tree.map(lambda x: np.asarray(x[seed]), result.state.learner)  # noqa: B023
            chex.assert_trees_all_close(jax.tree.map(np.asarray, runner.learner), want, **TOL)


def test_invalid_run_count_is_rejected():
    with pytest.raises(ConfigError, match="seeds"):
        sweep.parse_sweep([*TINY, "--seeds", "0"])


def test_paper_sweep_specs_parse():
    """Every ready config of experiments/sweeps/ parses and validates, its method sections
    included (nothing is compiled)."""
    from rerl_jax.train import check_config  # noqa: PLC0415

    specs = sorted(sweep.SPEC_DIR.glob("*.json"))
    assert len(specs) >= 30
    for spec in specs:
        command = sweep.parse_sweep(["--spec", spec.stem, "--num-envs", "16"])
        check_config(command.cfg)
        assert command.seeds == 12, spec.name
        alloc, points = sweep.expand_grid(command.cfg, command.axes())
        if spec.stem.startswith("curves_point_nd"):  # curves_point_nd<N>_<method>
            assert f"n_dims={spec.stem.split('_')[2][-1]}" in command.cfg.env_kwargs, spec.name
        if spec.stem.startswith("ablation_N"):
            assert alloc.num_regions == 9 and len(points) == 5
        if command.cfg.method in ("rerl", "rerl_ppo"):
            # The paper's figures run the paper's readings, not point_maze's target_share 0.5
            # or free_ant's 1.0 for PPO learners.
            assert command.cfg.hp.rerl.target_share == 0.0, spec.name
            # Eq. 2 (D.2), not the HER reward or §2 reward the env configs give some learners
            assert command.cfg.rerl.reward == "eq2", spec.name
            assert command.cfg.rerl.after_goal == "stay", spec.name  # Algorithm 2 as written
    assert env_defaults("point_maze").hp.rerl.target_share == 0.5
    # free_ant: PPO's envs all on their own task (RESULTS session 31: 0.377 against 0.103 at
    # 11 M env steps on an H100); the off-policy rerl keeps the paper's 0.
    assert [env_defaults("free_ant", m).hp.rerl.target_share for m in ("rerl_ppo", "rerl")] == [
        1.0, 0.0]
    # The ants' rerl_ppo under the paper's §2 reward (1 on success, else −d(s, g)), not Eq. 2:
    # 0.830 ± 0.058 against 0.322 ± 0.297 on the free ant, 5 seeds in one call, and 0.158 against
    # 0.015 on ant_maze at 3.5 min (RESULTS session 36); the off-policy rerl keeps HER's reward.
    for env in ("free_ant", "ant_maze"):
        assert [env_defaults(env, m).rerl.reward for m in ("rerl_ppo", "rerl")] == [
            "dense", "sparse"], env
    assert env_defaults("point_maze").hp.gamma == 0.995  # 1 − 1/T, measured (RESULTS session 12)
    # λ 0.01: the episodic term at 0.1 was 90% of the critic's loss (RESULTS session 14).
    assert env_defaults("point_maze").hp.episodic_weight == 0.01
    assert env_defaults("point_nd").hp.episodic_weight == 0.01  # RESULTS session 15, N = 2..6
    # 10-step targets for the off-policy learners only (RESULTS sessions 16, 18); PPO keeps GAE.
    assert [env_defaults("point_maze", m).n_step for m in ("rerl", "her", "rerl_ppo")] == [
        10, 10, 1]
    # With them HER's reward lifts rerl's plateau (0.882 → 1.0; RESULTS session 16); rerl_ppo
    # takes it too since session 27 (0.65 against 0.50 at 1.95 M steps, its on_policy object).
    assert [env_defaults("point_maze", m).rerl.reward for m in ("rerl", "rerl_ppo")] == [
        "sparse", "sparse"]
    # Off-policy rerl acts on g* once it has reached its goal (RESULTS session 18); PPO can't.
    assert [env_defaults("point_maze", m).rerl.after_goal for m in ("rerl", "rerl_ppo")] == [
        "target", "stay"]
    beta = sweep.parse_sweep(["--spec", "ablation_beta_ant_maze"]).axes()[0]
    assert beta.values[-1] == float("inf")


def test_non_empty_sweep_dir_is_refused(tmp_path, capsys):
    (tmp_path / "old.txt").write_text("x")
    assert sweep.main([*TINY, "--sweep-dir", str(tmp_path)]) == 2
    assert "not empty" in capsys.readouterr().err


def test_sweep_evaluates_each_run_with_its_own_hyperparameters(monkeypatch):
    """Evaluation acts with each run's traced hp, not the static cfg.hp. Power: a DDPG whose
    action is scaled by hp.ddpg.action_l2, so 0 keeps every eval episode at its start."""
    from rerl_jax import train  # noqa: PLC0415

    agent = train.OFF_POLICY_AGENTS["ddpg"]

    def act(state, obs, goal, anti_goal, key, hp, deterministic):
        return hp.ddpg.action_l2 * agent.act(state, obs, goal, anti_goal, key, hp, deterministic)

    monkeypatch.setitem(train.OFF_POLICY_AGENTS, "ddpg", agent._replace(act=act))
    cfg = sweep.parse_sweep(TINY).cfg
    program = sweep.compile_sweep(cfg, 2)
    hps = [cfg.hp.set(**{"ddpg.action_l2": v}) for v in (0.0, 1.0)]
    init_keys, eval_keys, hp_batch = program.place(sweep.stack_runs(hps, [0, 0],
                                                                    program.num_slots))
    runners = program.init(init_keys, hp_batch)
    result = program.evaluate(runners, eval_keys, program.place(np.int32(0)), hp_batch)
    for r, hp in enumerate(hps):
        runner = jax.tree.map(lambda x, r=r: x[r], runners)
        alone = program.trainer.evaluate(runner, jax.random.fold_in(eval_keys[r], 0), hp)
        np.testing.assert_allclose(result.final_distance[r], alone.final_distance, rtol=1e-5)
    assert abs(float(result.final_distance[0]) - float(result.final_distance[1])) > 1e-3
