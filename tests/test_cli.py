"""CLI: bad input gets one line on stderr and exit code 2; a tiny run trains and logs."""

import json
import subprocess
import sys

import pytest

from rerl_jax.cli import CONFIG_DIR, main

BAD_INPUTS = [
    (["train", "--env", "nowhere"], "unknown env 'nowhere'; known: ant_maze"),
    (["train", "--env", "point_nd", "--method", "magic"], "unknown method 'magic'; known:"),
    (["train", "--hp.ddpg.actor-lr", "-1"], "hp.ddpg.actor_lr must be >= 0, got -1"),
    (["train", "--hp.actor_lr=-2"], "hp.ddpg.actor_lr must be >= 0, got -2"),  # the old name
    (["train", "--hp.rerl.beta", "0"], "hp.rerl.beta must be > 0"),
    (["train", "--total-env-steps", "-5"], "total_env_steps must be an integer >= 1, got -5"),
    (["train", "--num-regions", "0"], "num_regions must be an integer >= 1, got 0"),
    (["train", "--top-z", "0"], "top_z must be an integer >= 1, got 0"),
    (["train", "--num-envs", "0"], "num_envs must be an integer >= 1, got 0"),
    (["train", "--num-envs", "3", "--num-regions", "5"], "num_envs (3) must be >= num_regions"),
    (["train", "--env", "point_nd", "--env-kwargs", "n_dims=1"], "n_dims"),
    (["train", "--env", "point_nd", "--env-kwargs", "colour=red"], "colour"),
    (["train", "--updates-per-env-step", "0"], "updates_per_env_step must be > 0, got 0"),
    (["train", "--proposer", "magic"], "unknown proposer 'magic'; known: goalgan, her, hgg"),
    (["train", "--method", "rerl_ppo", "--proposer", "hgg"],
     "proposer hgg runs with the learners ddpg, td3; method rerl_ppo's learner is 'ppo'"),
    (["train", "--method", "sr", "--learner", "td3"], "proposer sr runs with the learners ppo"),
    (["fly"], "unknown command 'fly'; known: train, eval, play, plot"),
    (["train", "--keep-checkpoints", "0"], "keep-checkpoints must be an integer >= 1, got 0"),
]


@pytest.mark.parametrize("argv,message", BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_is_one_line_and_exit_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err
    assert err.startswith("error: ") and message in err, err


def test_bad_input_process_has_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "rerl_jax", "train", "--hp.gamma", "1.5"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "hp.gamma must be in [0, 1), got 1.5" in proc.stderr


def test_tiny_training_run_prints_progress_and_writes_metrics(tmp_path, capsys):
    run_dir = tmp_path / "run"
    argv = ["train", "--env", "point_nd", "--method", "her", "--num-envs", "4",
            "--num-regions", "2", "--region-capacity", "4", "--total-env-steps", "800",
            "--batch-size", "8", "--updates-per-env-step", "0.01", "--iterations-per-chunk", "1",
            "--ddpg.actor-hidden", "8", "--ddpg.critic-hidden", "8", "--run-dir", str(run_dir)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "device: cpu" in out
    assert "[2/2] steps 800" in out and "eval" in out
    assert f"run directory {run_dir}" in out
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [row["env_steps"] for row in rows] == [400, 800]
    assert 0.0 <= rows[-1]["eval_success"] <= 1.0
    config = json.loads((run_dir / "config.json").read_text())["config"]
    assert config["method"] == "her" and config["num_envs"] == 4
    for name in ("metrics.csv", "checkpoints", "tb", "plots/learning_curve.png"):
        assert (run_dir / name).exists(), name
    # A second run into the same directory is refused, and the first run's files stay.
    assert main(argv) == 2
    assert "is not empty" in capsys.readouterr().err
    assert len((run_dir / "metrics.jsonl").read_text().splitlines()) == 2
    # Resuming a finished run does no more work and says where the run is.
    assert main(["train", "--resume", str(run_dir), "--quiet"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and out[0].startswith("done: point_nd/her 800 env steps")
    assert len((run_dir / "metrics.jsonl").read_text().splitlines()) == 2


def test_help_lists_commands(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("train", "eval", "play", "plot"):
        assert f"  {name} " in out


def test_commands_register_lazily(monkeypatch, capsys):
    import rerl_jax.cli as cli

    monkeypatch.setitem(cli.COMMANDS, "hello", cli.Command("say hello", "tests.test_cli",
                                                           "_parse_hello", "_run_hello"))
    assert main(["hello", "world"]) == 7
    assert capsys.readouterr().out == "hello world\n"


def _parse_hello(args):
    return args


def _run_hello(args):
    print("hello", *args)
    return 7


def test_hparams_by_section_and_the_old_flat_names():
    """HParams has a section per component; the flat names of before (old run directories'
    config.json, configs, flags) land in their sections."""
    from rerl_jax.config import (  # noqa: PLC0415
        HPARAM_ALIASES,
        ConfigError,
        HParams,
        config_from_dict,
        hparam_paths,
        resolve_hparam,
    )

    old = config_from_dict({"hp": {"gamma": 0.9, "beta": 2.0, "actor_lr": 0.5, "ppo_lr": 1e-4,
                                   "sr_epsilon": 3.0, "td3_noise_clip": 0.1, "hgg_c": 2.0,
                                   "goalgan_r_min": 0.2, "episodic_weight": 0.0}})
    hp = old.hp
    assert (hp.gamma, hp.rerl.beta, hp.ddpg.actor_lr, hp.ppo.lr) == (0.9, 2.0, 0.5, 1e-4)
    assert (hp.sr.epsilon, hp.td3.noise_clip, hp.hgg.c, hp.goalgan.r_min) == (3.0, 0.1, 2.0, 0.2)
    assert hp.episodic_weight == 0.0 and hp.ddpg.critic_lr == HParams().ddpg.critic_lr
    mixed = config_from_dict({"hp": {"beta": 2.0, "rerl": {"alpha": 0.5}}}).hp.rerl
    assert (mixed.alpha, mixed.beta) == (0.5, 2.0)
    assert sorted(set(HPARAM_ALIASES.values()) - set(hparam_paths())) == []  # every alias lands
    assert HParams().set(beta=3.0, **{"ppo.lr": 0.1}).get("rerl.beta") == 3.0
    assert HParams().set(**{"ppo.lr": 0.1}).ppo.lr == 0.1 and HParams().get("ppo_lr") == 1e-3
    with pytest.raises(ConfigError, match="unknown hyperparameter 'ppo.nope'; known: gamma"):
        resolve_hparam("ppo.nope")
    with pytest.raises(ConfigError, match=r"unknown field\(s\) \['nope'\] in config.hp.ppo"):
        config_from_dict({"hp": {"ppo": {"nope": 1}}})


def test_config_files_merge_nested_sections():
    """Per-env JSON and config.json sections (hp, ddpg, ppo, sr) merge field by field."""
    from rerl_jax.config import ConfigError, PPOConfig, TrainConfig, config_from_dict

    cfg = config_from_dict({"ppo": {"unroll_length": 20}, "hp": {"rerl": {"beta": 2.0}},
                            "ddpg": {"actor_hidden": [8]}})
    assert isinstance(cfg.ppo, PPOConfig) and cfg.ppo.unroll_length == 20
    assert cfg.ppo.num_minibatches == TrainConfig().ppo.num_minibatches  # untouched fields kept
    assert cfg.hp.rerl.beta == 2.0 and cfg.ddpg.actor_hidden == (8,)
    with pytest.raises(ConfigError, match=r"unknown field\(s\) \['nope'\] in config.ppo"):
        config_from_dict({"ppo": {"nope": 1}})
    with pytest.raises(ConfigError, match="config.hp must be a JSON object"):
        config_from_dict({"hp": 3})


def test_env_config_off_policy_section_reaches_only_off_policy_learners(tmp_path, monkeypatch):
    """An env JSON's "off_policy" object (fields PPO rejects, e.g. n_step) applies to methods
    whose learner learns from the memories — by method or --learner — and not to PPO's, so
    `train --method rerl_ppo` and `sweep` run on an env that sets it."""
    from rerl_jax import cli  # noqa: PLC0415
    from rerl_jax.config import ConfigError  # noqa: PLC0415
    from rerl_jax.sweep import command as sweep_command  # noqa: PLC0415

    (tmp_path / "point_nd.json").write_text(json.dumps(
        {"batch_size": 64, "off_policy": {"n_step": 4, "update_period": 2}}))
    monkeypatch.setattr(cli, "CONFIG_DIR", tmp_path)
    for method, learner, expected in [(None, None, 4), ("her", None, 4), ("hgg", None, 4),
                                      ("goalgan", "td3", 4), ("rerl_ppo", None, 1),
                                      ("sr", None, 1), ("rerl", "ppo", 1), ("magic", None, 1)]:
        cfg = cli.env_defaults("point_nd", method, learner)
        assert (cfg.batch_size, cfg.n_step) == (64, expected), (method, learner)
        assert cfg.update_period == (2 if expected == 4 else 0)
    assert cli.parse_train(["--env", "point_nd", "--method", "sr"]).cfg.n_step == 1
    assert cli.parse_train(["--env", "point_nd", "--method=her"]).cfg.n_step == 4
    assert cli.parse_train(["--env", "point_nd", "--n-step", "1"]).cfg.n_step == 1  # flags win
    sweep_cfg = sweep_command.parse_sweep(["--env", "point_nd", "--method", "rerl_ppo"]).cfg
    assert sweep_cfg.n_step == 1 and sweep_cfg.batch_size == 64
    # A method section in it reaches only the methods that read it: her takes the 5-step
    # targets of point_maze's file, not rerl's reward (make_train would refuse that).
    (tmp_path / "point_nd.json").write_text(json.dumps(
        {"off_policy": {"n_step": 4, "rerl": {"reward": "sparse"}}}))
    for method, n_step, reward in [("her", 4, "eq2"), ("goalgan_ddpg", 4, "eq2"),
                                   ("rerl", 4, "sparse"), ("rerl_ppo", 1, "eq2")]:
        cfg = cli.env_defaults("point_nd", method)
        assert (cfg.n_step, cfg.rerl.reward) == (n_step, reward), method
    (tmp_path / "point_nd.json").write_text(json.dumps({"off_policy": {"n_stp": 2}}))
    with pytest.raises(ConfigError, match=r"unknown field\(s\) \['n_stp'\] in point_nd.json off"):
        cli.env_defaults("point_nd", "her")


def test_env_config_on_policy_section_reaches_only_ppo_learners(tmp_path, monkeypatch):
    """The "on_policy" object is "off_policy"'s mirror: PPO learners take it, a method section
    in it only the methods that read that section."""
    from rerl_jax import cli  # noqa: PLC0415
    from rerl_jax.config import ConfigError  # noqa: PLC0415

    (tmp_path / "point_nd.json").write_text(json.dumps(
        {"off_policy": {"n_step": 4}, "on_policy": {"ppo": {"num_minibatches": 8},
                                                    "rerl": {"reward": "sparse"}}}))
    monkeypatch.setattr(cli, "CONFIG_DIR", tmp_path)
    default_minibatches = cli.TrainConfig().ppo.num_minibatches
    for method, learner, n_step, minibatches, reward in [
            ("rerl_ppo", None, 1, 8, "sparse"), ("sr", None, 1, 8, "eq2"),
            ("goalgan", None, 1, 8, "eq2"), ("rerl", "ppo", 1, 8, "sparse"),
            ("rerl", None, 4, default_minibatches, "eq2"),
            ("her", None, 4, default_minibatches, "eq2")]:
        cfg = cli.env_defaults("point_nd", method, learner)
        assert (cfg.n_step, cfg.ppo.num_minibatches, cfg.rerl.reward) == (
            n_step, minibatches, reward), (method, learner)
    (tmp_path / "point_nd.json").write_text(json.dumps({"on_policy": {"ppo": {"lr": 1}}}))
    with pytest.raises(ConfigError, match=r"point_nd.json on_policy"):
        cli.env_defaults("point_nd", "rerl_ppo")


def test_env_config_hp_method_sections_reach_only_their_methods(tmp_path, monkeypatch):
    """A method section of `hp` (hp.rerl, hp.hgg, hp.goalgan) reaches only the methods that
    read it, at the file's top level and in its learner objects alike, so goalgan's and sr's
    config.json on the free ant do not carry rerl_ppo's target share (session 31); the rest
    of hp (gamma, hp.ppo) reaches every method."""
    from rerl_jax import cli  # noqa: PLC0415

    (tmp_path / "point_nd.json").write_text(json.dumps({
        "hp": {"gamma": 0.9, "rerl": {"target_share": 0.5}, "hgg": {"c": 2.0}},
        "on_policy": {"hp": {"ppo": {"lr": 0.002}, "rerl": {"target_share": 1.0},
                             "goalgan": {"r_min": 0.2}}}}))
    monkeypatch.setattr(cli, "CONFIG_DIR", tmp_path)
    default = cli.TrainConfig().hp
    for method, share, c, r_min, lr in [
            ("rerl", 0.5, default.hgg.c, default.goalgan.r_min, default.ppo.lr),
            ("rerl_ppo", 1.0, default.hgg.c, default.goalgan.r_min, 0.002),
            ("her", 0.0, default.hgg.c, default.goalgan.r_min, default.ppo.lr),
            ("hgg", 0.0, 2.0, default.goalgan.r_min, default.ppo.lr),
            ("goalgan", 0.0, default.hgg.c, 0.2, 0.002),
            ("sr", 0.0, default.hgg.c, default.goalgan.r_min, 0.002)]:
        hp = cli.env_defaults("point_nd", method).hp
        assert (hp.gamma, hp.rerl.target_share, hp.hgg.c, hp.goalgan.r_min, hp.ppo.lr) == (
            0.9, share, c, r_min, lr), method
    # The committed free ant: rerl_ppo's share of 1 and no other method's.
    monkeypatch.setattr(cli, "CONFIG_DIR", CONFIG_DIR)
    assert {m: cli.env_defaults("free_ant", m).hp.rerl.target_share
            for m in ("rerl_ppo", "rerl", "goalgan", "sr", "her")} == {
        "rerl_ppo": 1.0, "rerl": 0.0, "goalgan": 0.0, "sr": 0.0, "her": 0.0}


@pytest.mark.parametrize(("env", "total"), [("free_ant", 50_000_000), ("ant_maze", 200_000_000)])
def test_the_ants_ppo_batch_is_4096_envs_in_32_minibatches(env, total):
    """The ants' PPO batch, chosen on the GPU (free ant session 39, ant_maze session 40;
    RESULTS.md): their on_policy objects give every PPO learner 4096 envs (32 on the CPU) in 32
    minibatches and a run long enough to learn at that batch (the free ant's 50 M, brax's ant
    budget; ant_maze's 200 M: 20 M ended at 0.05), and leave the off-policy learners at 1024
    (16 on the CPU) and 20 M; the CPU's batch passes the PPO checks too (B·unrolls a multiple
    of the minibatches)."""
    import dataclasses  # noqa: PLC0415

    from rerl_jax import cli  # noqa: PLC0415
    from rerl_jax.train import check_config  # noqa: PLC0415

    for method in ("rerl_ppo", "sr", "goalgan"):
        cfg = dataclasses.replace(cli.env_defaults(env, method), method=method)
        assert (cfg.num_envs, cfg.cpu_num_envs, cfg.ppo.num_minibatches, cfg.total_env_steps) == (
            4096, 32, 32, total), method
        check_config(dataclasses.replace(cfg, num_envs=cfg.cpu_num_envs))
    for method in ("her", "rerl"):
        cfg = cli.env_defaults(env, method)
        off_policy = (cfg.num_envs, cfg.cpu_num_envs, cfg.total_env_steps)
        assert off_policy == (1024, 16, 20_000_000), method


@pytest.mark.parametrize("env", sorted(path.stem for path in CONFIG_DIR.glob("*.json")))
def test_every_method_takes_the_committed_env_config(env):
    """The committed experiments/configs/<env>.json, with its off_policy part, passes every
    method's checks (train.validate and the method sections) — no env file may make a method
    refuse to start (a rerl-only setting in point_maze's off_policy object once did)."""
    import dataclasses  # noqa: PLC0415

    from rerl_jax import cli, methods  # noqa: PLC0415
    from rerl_jax.train import check_config  # noqa: PLC0415

    for name in methods.names():
        check_config(dataclasses.replace(cli.env_defaults(env, name), method=name))


def test_free_ant_restarts_a_fallen_ant_for_its_off_policy_learners():
    """free_ant's config turns off-policy restarts on (session 29: her 0.44 against 0.24 on
    an H200) for every method whose learner learns from the memories, and passes their
    restarts check; PPO methods keep their own switch (restart_on_terminal is a ConfigError
    for them)."""
    import dataclasses  # noqa: PLC0415

    from rerl_jax import cli, methods  # noqa: PLC0415
    from rerl_jax.train import LEARNERS, _check_restarts, make_env, resolve_method  # noqa: PLC0415

    kinds = {}
    for name in methods.names():
        cfg = dataclasses.replace(cli.env_defaults("free_ant", name), method=name)
        kind = LEARNERS[resolve_method(cfg)[1]]
        kinds[name] = kind
        assert cfg.restart_on_terminal == (kind == "ddpg"), name
        if cfg.restart_on_terminal:
            _check_restarts(cfg, make_env(cfg), kind)
    assert kinds["her"] == kinds["rerl"] == "ddpg" and kinds["rerl_ppo"] == "ppo"


def test_the_normaliser_config_is_one_section_shared_by_the_learners():
    from rerl_jax.config import (  # noqa: PLC0415
        ConfigError,
        DDPGConfig,
        NormaliserConfig,
        PPOConfig,
        TD3Config,
    )

    for cls in (DDPGConfig, TD3Config, PPOConfig):
        assert issubclass(cls, NormaliserConfig) and cls().norm_clip == 5.0
        for name in ("input_clip", "norm_clip", "norm_eps"):
            with pytest.raises(ConfigError, match=f"{name} must be > 0, got 0"):
                cls(**{name: 0.0})
