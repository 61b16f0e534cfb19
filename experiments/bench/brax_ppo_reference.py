"""brax's own PPO on the task g* (issue 14's reference): what PPO alone reaches on an env.

brax's `ppo.train` learns the env's tasks directly — every episode conditioned on the target g*
its reset drew and on ḡ = φ(s_0), no generated goals — under the reward `rerl_ppo` runs on that
env (experiments/configs/<env>.json: the paper's §2 reward −d(s, g) on the ants since session
36, HER's sparse reward on point_maze), with `rerl_ppo`'s PPO settings there (B, unroll, unrolls
per update, minibatches, epochs, lr, entropy, γ, GAE λ, clip, grad clip, reward scaling, hidden
widths, the control cost `hp.ppo.action_cost`). brax's wrappers end an
episode at T and put an env that hit a terminal (a fallen ant) back at its first state under
the same task (its auto-reset; `rerl_ppo` does the same, `ppo.restart_on_terminal`). The step
that ends in a terminal is paid r + γ·V_fail, the pessimistic value of the reward as the
trainer's PPO pays it (`memory.failure_reward`), since brax does not bootstrap past it; without
that, Eq. 2's negative rewards make falling pay. The control cost c·‖a‖² comes off every
step, and c·A per step off that V_fail, as `rerl_jax.train.ppo_step_labels` does.

Eval success is the trainer's own (`rerl_jax.evaluate`: the env's eval goals, deterministic
actions, g = g*, ḡ = φ(s_0)), after every epoch of --eval-every-steps env steps. The seeds run
one after the other: the first for --minutes of training, the others for as many epochs, so
their evals share env steps; a point's wall-clock is the seeds' mean. Compile (brax's first two
epochs less the later ones' time, and the eval's first call) is left out, as learning_speed.py
leaves it out. Outputs, in learning_speed.py's formats (its table, curves.csv, plot):
learning_speed.json, curves.csv and success_vs_wallclock.png in --out, the variant named
`brax_ppo` and its method `brax_ppo`.

    python3 experiments/bench/brax_ppo_reference.py --env free_ant --minutes 7 --seeds 3

Beside other runs on one GPU, each seed is its own process (--first-seed K --seeds 1, meeting
the others at --barrier as learning_speed.py's do), and `--merge DIR ... --out DIR` joins them
into one result; gpu_learning.sh's job "ENV brax_ppo ref MINUTES" does both (3 seeds).

Bad input: one line on stderr, exit code 2, nothing written.
"""

import argparse
import contextlib
import dataclasses
import functools
import json
import math
import os
import sys
import time
from pathlib import Path

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE, os.path.dirname(os.path.dirname(HERE))]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import learning_speed  # noqa: E402  (its outputs, summary and table)
import numpy as np  # noqa: E402
from brax.envs.base import Wrapper  # noqa: E402

from rerl_jax import memory  # noqa: E402
from rerl_jax.evaluate import make_evaluate  # noqa: E402
from rerl_jax.methods.rerl import REWARDS  # noqa: E402
from rerl_jax.rundir import config_to_dict  # noqa: E402
from rerl_jax.types import FALL_FIELDS  # noqa: E402

NAME = "brax_ppo"
MAX_EPOCHS = 100_000  # brax needs a total; the budget (or the first seed's epochs) stops it
# brax's training epoch compiles at its first call and again at its second (its state comes
# back with another sharding: JAX_LOG_COMPILES, jax 0.10 on the CPU), so the clock replaces the
# first two epochs' times by the later ones' median.
COMPILED_EPOCHS = 2


class InputError(Exception):
    """Bad command-line input: a one-line message, exit code 2."""


class _Stop(Exception):  # noqa: N818  (control flow out of brax's loop, not an error)
    """Raised from brax's per-epoch callback when the seed's run is over."""


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="free_ant")
    parser.add_argument("--seeds", type=int, default=3, help="seeds, run one after the other")
    parser.add_argument("--minutes", type=float, default=7.0,
                        help="training wall-clock of the first seed (compile not counted)")
    parser.add_argument("--eval-every-steps", type=int, default=2_048_000,
                        help="env steps per epoch (rounded up to whole updates), an eval after "
                             "each")
    parser.add_argument("--num-envs", type=int, default=None,
                        help="B (default: rerl_ppo's on the env; cpu_num_envs on a CPU)")
    parser.add_argument("--reward", default=None, choices=tuple(REWARDS),
                        help="the task's reward (default: the one rerl_ppo runs on the env)")
    parser.add_argument("--hidden", default=None,
                        help="comma list of hidden widths, policy and value (default: "
                             "rerl_ppo's)")
    parser.add_argument("--first-seed", type=int, default=None,
                        help="seed of the first run (default: the config's); processes that "
                             "share a GPU each take one seed, then --merge joins them")
    parser.add_argument("--out", default=None,
                        help="output folder (default runs/brax-ppo-<env>-<time>)")
    parser.add_argument("--merge", nargs="+", default=None, metavar="DIR",
                        help="instead of training: join these runs' outputs (one seed each, "
                             "run side by side) into --out as one result of all their seeds")
    for flag, kind, default in [("--barrier", str, None), ("--barrier-size", int, 1),
                                ("--barrier-timeout", float, 300.0)]:
        parser.add_argument(flag, type=kind, default=default,
                            help="as learning_speed.py's: start training with the processes "
                                 "that share the GPU")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.minutes <= 0 or args.eval_every_steps < 1:
        raise InputError("--seeds and --eval-every-steps must be >= 1 and --minutes > 0, got "
                         f"{args.seeds}, {args.eval_every_steps}, {args.minutes}")
    if args.merge is not None and args.out is None:
        raise InputError("--merge needs --out, the folder of the joined result")
    return args


def reference_config(args):
    """rerl_ppo's TrainConfig on the env with this run's overrides. Raises InputError."""
    import envs
    from rerl_jax.cli import env_defaults
    from rerl_jax.config import ConfigError

    if args.env not in envs.names():
        raise InputError(f"unknown env {args.env!r}; known: {', '.join(envs.names())}")
    cfg = env_defaults(args.env, "rerl_ppo")
    cpu = jax.devices()[0].platform == "cpu"
    num_envs = args.num_envs or (cfg.cpu_num_envs if cpu and cfg.cpu_num_envs else cfg.num_envs)
    ppo = cfg.ppo
    if args.hidden:
        try:
            hidden = tuple(int(h) for h in args.hidden.split(","))
        except ValueError:
            raise InputError(f"--hidden must be a comma list of widths, e.g. 256,256; got "
                             f"{args.hidden!r}") from None
        ppo = dataclasses.replace(ppo, policy_hidden=hidden, value_hidden=hidden)
    try:
        rerl = dataclasses.replace(cfg.rerl, reward=args.reward or cfg.rerl.reward)
        cfg = dataclasses.replace(cfg, method="rerl_ppo", num_envs=num_envs, ppo=ppo, rerl=rerl)
        from rerl_jax.train import check_config  # noqa: PLC0415

        check_config(cfg)
        horizon = envs.make(args.env, **cfg.env_overrides()).episode_length
        if cfg.ppo.brax_batch_size(num_envs, horizon) < 1 or (
                num_envs * (cfg.ppo.update_period(horizon) // cfg.ppo.unroll_length)
                % cfg.ppo.num_minibatches):
            raise ConfigError(f"B = {num_envs} does not split into "
                              f"{cfg.ppo.num_minibatches} minibatches of whole unrolls")
    except (ValueError, ConfigError) as err:
        raise InputError(str(err)) from None
    return cfg


class GoalTask(Wrapper):
    """The env as brax's PPO sees it: obs ‖ g* ‖ φ(s_0), and the task's reward.

    obs grows by 2·G (the target, then the start); reward is `reward_fn(φ(s_{t+1}), g*, φ(s_0),
    δ)` − cost·‖a‖², and the step that ends in a terminal adds γ·(failure_reward − cost·A)/(1 − γ),
    the return after it under the pessimistic rule of `memory.failure_reward` less the control
    cost's most (the trainer's PPO targets, `train.ppo_step_labels`). The rest is the env's;
    brax's training wrappers go around this one.
    """

    def __init__(self, env, reward_fn, gamma: float, terminal_value: str, penalty: float,
                 cost: float = 0.0):
        super().__init__(env)
        self.reward_fn, self.gamma = reward_fn, float(gamma)
        self.terminal_value, self.penalty = terminal_value, float(penalty)
        self.cost = float(cost)

    @property
    def observation_size(self) -> int:
        return self.env.observation_size + 2 * self.env.goal_size

    def _with_task(self, state):
        return jnp.concatenate([state.obs, state.info["target"], state.info["start"]], axis=-1)

    def reset(self, key):
        state = self.env.reset(key)
        return state.replace(obs=self._with_task(state), reward=jnp.zeros(()))

    def step(self, state, action):
        inner = state.replace(obs=state.obs[..., :self.env.observation_size])
        nxt = self.env.step(inner, action)
        achieved, target, start = (self.env.achieved_goal(nxt), nxt.info["target"],
                                   nxt.info["start"])
        reward = (self.reward_fn(achieved, target, start, self.env.goal_threshold)
                  - self.cost * jnp.sum(jnp.square(action)))
        fail = memory.failure_reward(  # the cost's most, c·A, as one more per-step penalty
            achieved, target, start, self.reward_fn, self.terminal_value,
            self.penalty + self.cost * self.env.action_size) / (1.0 - self.gamma)
        terminal = (nxt.done > 0) & (state.done == 0)
        reward = jnp.where(terminal, reward + self.gamma * fail, reward)
        return nxt.replace(obs=self._with_task(nxt), reward=reward.astype(jnp.float32))


def train_seed(cfg, env, seed: int, args, budget_s: float | None, epochs: int | None,
               say) -> dict:
    """One seed of brax's PPO, stopped after `budget_s` of training (compile left out) or after
    `epochs` epochs. Returns {"points": [{env_steps, eval_s, result}] (one per eval, the first
    before training), "epoch_s": each epoch's seconds (the first two hold brax's compiles)}."""
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo
    from train_throughput import _patch_brax_for_new_jax

    _patch_brax_for_new_jax()
    hp, pc, horizon = cfg.hp, cfg.ppo, env.episode_length
    task = GoalTask(env, REWARDS[cfg.rerl.reward][0], hp.gamma, cfg.terminal_value,
                    cfg.terminal_penalty, hp.ppo.action_cost)
    evaluate = make_evaluate(env, cfg.eval_episodes_per_goal, "start")
    run = {"points": [], "epoch_s": []}
    state = {"eval": None, "last": None}

    def on_epoch(step, make_policy, params):  # brax calls it before training and per epoch
        if state["last"] is not None:
            run["epoch_s"].append(time.perf_counter() - state["last"])
        if state["eval"] is None:
            @jax.jit
            def run_eval(params, key):
                act = make_policy(params, deterministic=True)
                policy = lambda obs, g, a, k: act(  # noqa: E731
                    jnp.concatenate([obs, g, a], axis=-1), k)[0]
                return evaluate(policy, key)
            state["eval"] = run_eval
        began = time.perf_counter()
        key = jax.random.fold_in(jax.random.PRNGKey(seed), len(run["points"]))
        # On the host: brax's params before training and after an epoch differ in sharding,
        # which would compile the eval again.
        res = jax.device_get(state["eval"](jax.device_get(params), key))
        run["points"].append({"env_steps": int(step), "result": res,
                              "eval_s": time.perf_counter() - began})
        say(f"[{NAME} seed {seed}] eval {len(run['points']) - 1:3d} | {int(step):>12,} env "
            f"steps | success {float(res.success_rate):.3f} | final distance "
            f"{float(res.final_distance):.2f} | flipped {float(res.terminated):.2f}")
        if args.barrier is not None:  # once, before training (brax compiles in epoch 1)
            learning_speed.wait_for_peers(args, say)
            args.barrier = None
        state["last"] = time.perf_counter()
        done = len(run["epoch_s"])
        if (epochs is not None and done >= epochs) or (
                budget_s is not None and done > COMPILED_EPOCHS
                and training_s(run["epoch_s"]) >= budget_s):
            raise _Stop

    update_steps = cfg.num_envs * pc.update_period(horizon)  # env steps of one PPO update
    per_epoch = -(-args.eval_every_steps // update_steps) * update_steps
    network = functools.partial(ppo_networks.make_ppo_networks,
                                policy_hidden_layer_sizes=tuple(pc.policy_hidden),
                                value_hidden_layer_sizes=tuple(pc.value_hidden))
    clip = hp.ppo.max_grad_norm if math.isfinite(hp.ppo.max_grad_norm) else None
    with contextlib.suppress(_Stop):
        ppo.train(environment=task, num_timesteps=per_epoch * MAX_EPOCHS,
                  episode_length=horizon, num_envs=cfg.num_envs,
                  unroll_length=pc.unroll_length,
                  batch_size=pc.brax_batch_size(cfg.num_envs, horizon),
                  num_minibatches=pc.num_minibatches,
                  num_updates_per_batch=pc.num_updates_per_batch,
                  learning_rate=hp.ppo.lr, entropy_cost=hp.ppo.entropy_cost,
                  discounting=hp.gamma, gae_lambda=hp.ppo.gae_lambda,
                  clipping_epsilon=hp.ppo.clip_epsilon, max_grad_norm=clip,
                  reward_scaling=hp.ppo.reward_scaling, normalize_observations=True,
                  num_evals=MAX_EPOCHS + 1, run_evals=False, seed=seed,
                  network_factory=network, policy_params_fn=on_epoch)
    return run


def epoch_times(epoch_s: list[float]) -> list[float]:
    """Each epoch's seconds of training: the first COMPILED_EPOCHS as the median of the later
    ones (as measured while there are none)."""
    later = list(epoch_s[COMPILED_EPOCHS:])
    if not later:
        return list(epoch_s)
    return [float(np.median(later))] * COMPILED_EPOCHS + later


def training_s(epoch_s: list[float]) -> float:
    return float(sum(epoch_times(epoch_s)))


def curve_from_seeds(runs: list[dict]) -> list[dict]:
    """learning_speed's curve (one point per eval, lists over seeds) from `train_seed`'s runs,
    cut to the fewest evals any seed made. A point's wall_s is the seeds' mean of training
    (`epoch_times` of the whole run) plus evaluations after the one at step 0, up to it."""
    count = min(len(run["points"]) for run in runs)
    curve = []
    for k in range(count):
        walls = [sum(epoch_times(run["epoch_s"])[:k])
                 + sum(p["eval_s"] for p in run["points"][1:k + 1]) for run in runs]
        results = [run["points"][k]["result"] for run in runs]
        steps = {run["points"][k]["env_steps"] for run in runs}
        if len(steps) != 1:
            raise RuntimeError(f"the seeds' eval {k} lies at different env steps: {steps}")
        curve.append({
            "eval": k, "wall_s": float(np.mean(walls)), "env_steps": steps.pop(),
            "success": [round(float(r.success_rate), 6) for r in results],
            "final_distance": [round(float(r.final_distance), 4) for r in results],
            "terminated": [round(float(r.terminated), 4) for r in results],
            "saturation": [round(float(r.action_saturation), 4) for r in results],
            **{name: [learning_speed._rounded(getattr(r, name)) for r in results]
               for name in FALL_FIELDS}})
    return curve


def summary(cfg, runs: list[dict], curve: list[dict], args, device_kind: str) -> dict:
    """The result dict of learning_speed.run_variant for these runs (its table and plot read
    it). The seeds ran one after the other: env steps/s is one run's, which is all of them."""
    epochs = len(curve) - 1
    train_s = float(np.mean([sum(epoch_times(run["epoch_s"])[:epochs]) for run in runs]))
    eval_s = float(np.mean([sum(p["eval_s"] for p in run["points"][1:epochs + 1])
                            for run in runs]))
    compile_s = float(np.mean([run["points"][0]["eval_s"] + sum(run["epoch_s"])
                               - training_s(run["epoch_s"]) for run in runs]))
    result = {"name": NAME, "overrides": {}, "method": NAME, "config": config_to_dict(cfg),
              "seeds": [cfg.seed + k for k in range(args.seeds)], "device_kind": device_kind,
              "budget_s": args.minutes * 60, "complete": True, "curve": curve,
              "compile_s": compile_s,
              **learning_speed.summarise(curve, epochs, train_s, eval_s, args.seeds)}
    result["env_steps_per_s"] = curve[-1]["env_steps"] / train_s if train_s > 0 else math.nan
    return result


def merge_results(results: list[dict]) -> dict:
    """One result of all seeds from runs that trained side by side (one seed or more each):
    the curve cut to the fewest evals, per-seed lists joined, wall_s the runs' mean, env steps/s
    their sum (they shared the device over the same span)."""
    count = min(len(r["curve"]) for r in results)
    curve = []
    for k in range(count):
        points = [r["curve"][k] for r in results]
        if len({p["env_steps"] for p in points}) != 1:
            raise RuntimeError(f"the runs' eval {k} lies at different env steps")
        point = {"eval": k, "wall_s": float(np.mean([p["wall_s"] for p in points])),
                 "env_steps": points[0]["env_steps"]}
        for name, value in points[0].items():
            if isinstance(value, list):
                point[name] = [v for p in points for v in p[name]]
        curve.append(point)
    seeds = [seed for r in results for seed in r["seeds"]]
    train_s = float(np.mean([r["train_s"] for r in results]))
    eval_s = float(np.mean([r["eval_s"] for r in results]))
    merged = {**results[0], "seeds": seeds, "curve": curve,
              "complete": all(r["complete"] for r in results),
              "compile_s": float(np.mean([r["compile_s"] for r in results])),
              **learning_speed.summarise(curve, count - 1, train_s, eval_s, len(seeds))}
    merged["env_steps_per_s"] = float(sum(r["env_steps_per_s"] for r in results))
    return merged


def merge(args) -> int:
    """--merge: join the runs in args.merge into args.out (exit 2 on a missing or bad run)."""
    results, meta = [], None
    for folder in args.merge:
        path = Path(folder) / "learning_speed.json"
        try:
            data = json.loads(path.read_text())
            results.append(data["variants"][0])
        except (OSError, ValueError, KeyError, IndexError) as err:
            print(f"error: --merge {folder}: no brax_ppo_reference result there ({err})",
                  file=sys.stderr)
            return 2
        meta = meta or data
    merged = merge_results(results)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {key: value for key, value in meta.items() if key != "variants"}
    meta["seeds"], meta["merged_from"] = len(merged["seeds"]), list(args.merge)
    learning_speed.write_data(out, meta, [learning_speed._json_safe(merged)])
    learning_speed.write_plot(out, meta["env"], [merged])
    print(f"brax PPO reference: {meta['env']}, {len(results)} runs side by side\n"
          + learning_speed.table([merged]), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Exit code 0, 2 on bad input (one line on stderr, nothing written)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parse_args(argv)
        if args.merge is not None:
            return merge(args)
        cfg = reference_config(args)
        out = Path(args.out or f"runs/brax-ppo-{args.env}-{time.strftime('%Y%m%d-%H%M%S')}")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"cannot create --out {out}: {err.strerror or err}") from None
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    import jaxlib

    from rerl_jax.rundir import provenance
    from rerl_jax.train import make_env

    say = lambda text: print(text, flush=True)  # noqa: E731
    device = jax.devices()[0]
    env = make_env(cfg)
    say(f"brax PPO reference: {args.env}, B = {cfg.num_envs}, reward {cfg.rerl.reward}, "
        f"{args.seeds} seeds, {args.minutes:g} min; {device.platform} ({device.device_kind}); "
        f"out {out}")
    runs, first_seed = [], cfg.seed if args.first_seed is None else args.first_seed
    cfg = dataclasses.replace(cfg, seed=first_seed)
    try:
        for seed in range(first_seed, first_seed + args.seeds):
            first = not runs  # the first seed sets the epochs by its budget, the others follow
            runs.append(train_seed(cfg, env, seed, args, args.minutes * 60 if first else None,
                                   None if first else len(runs[0]["epoch_s"]), say))
    finally:
        learning_speed.mark_compiled(args.barrier)  # a process that failed frees the others
    curve = curve_from_seeds(runs)
    result = summary(cfg, runs, curve, args, device.device_kind)
    meta = {"jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "device_kind": device.device_kind, "platform": device.platform, "env": args.env,
            "seeds": args.seeds, "minutes_per_variant": args.minutes,
            "eval_every_steps": args.eval_every_steps, "levels": list(learning_speed.LEVELS),
            "marks_min": list(learning_speed.MARKS_MIN),
            "provenance": provenance(["brax_ppo_reference.py", *argv])}
    learning_speed.write_data(out, meta, [learning_speed._json_safe(result)])
    learning_speed.write_plot(out, args.env, [result])
    say(f"\nbrax PPO reference: {args.env}; wall-clock = one seed's training + evals, compile "
        "excluded; the seeds ran one after the other\n" + learning_speed.table([result])
        + f"\nwrote {out}/learning_speed.json, curves.csv, success_vs_wallclock.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
