"""GoalGAN baseline (Florensa et al. 2018, "Automatic Goal Generation for Reinforcement Learning
Agents"; the paper's AutoGG): a least-squares GAN proposes Goals of Intermediate Difficulty
(GOID), goals whose success rate under the current policy lies in [R_min, R_max].

A round is `goalgan.iterations_per_round` iterations on one goal set of M = B // attempts_per_goal
goals (env b acts on goal b mod M). After each round, inside the compiled iteration (the
`observe` hook):

  1. label: a goal's success rate over the round's episodes (`Episode.reached_goal` of the envs
     that acted on it); y = 1 iff it was attempted and R_min ≤ rate ≤ R_max;
  2. train the GAN as the authors' code does: D on batches of labelled goals (target 2y − 1)
     and as many generated ones (target −1); G toward D(G(z)) = generator_target;
     outer_iters × (discriminator_iters D steps, then generator_iters G steps), Adam;
  3. replay: each goal with y = 1 enters a ring buffer of R past GOID goals if it is farther
     than replay_min_distance from every goal already there (the authors' StateCollection);
  4. the next goal set: (1 − old_goal_fraction)·M new goals — the generator's samples plus
     Gaussian noise, clipped to the env's goal box (`sampler = generator`), or the candidates
     the discriminator puts in GOID, D(g) > 0 (`sampler = rejection`, the paper's E.3) — and
     the rest drawn uniformly from the replay buffer (new goals while it is empty).

The first iteration acts on the tasks' own g* with the untrained policy (the authors' short
random phase), and its `observe` pre-trains the GAN on that episode's live achieved states, all
labelled good (their "smart init"). Goals enter the networks normalised as (g − centre)/width of
the goal box, as the authors normalise. Success is scored against g*, evaluation conditions on
g*. Every GAN step count is traced (a `while_loop`), so a vmapped sweep pays for the steps that
run, not for both sides of a branch. Readings: docs/ALGORITHM.md §19.
"""

import dataclasses
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from rerl_jax.goals import sparse_reward
from rerl_jax.methods.base import Method, Proposal
from rerl_jax.networks import MLP

# ----------------------------------------------------------------------------- networks


class Generator(nn.Module):
    """G(z): (..., noise) -> (..., G) in (−1, 1), a goal normalised as (g − centre)/width."""

    goal_size: int
    hidden_sizes: Sequence[int]
    activation: str = "relu"

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden_sizes, self.goal_size, self.activation,
                            nn.initializers.truncated_normal(0.05), name="mlp")(z))


class Discriminator(nn.Module):
    """D(g): (..., G) normalised goals -> (...): ≈ +1 for GOID goals, ≈ −1 otherwise."""

    hidden_sizes: Sequence[int]
    activation: str = "relu"

    @nn.compact
    def __call__(self, goal: jax.Array) -> jax.Array:
        return MLP(self.hidden_sizes, 1, self.activation,
                   nn.initializers.truncated_normal(0.02), name="mlp")(goal)[..., 0]


# ----------------------------------------------------------------------------- kernels


def lsgan_discriminator_loss(real_scores, labels, fake_scores) -> jax.Array:
    """The authors' LSGAN discriminator loss: mean over the real and the generated batch
    together of (2y − 1 − D(g))² and (−1 − D(G(z)))². Shapes (K,), (K,), (K',) -> ()."""
    real = jnp.square(2.0 * labels - 1.0 - real_scores)
    fake = jnp.square(-1.0 - fake_scores)
    return jnp.concatenate([real, fake]).mean()


def lsgan_generator_loss(fake_scores, target) -> jax.Array:
    """mean (D(G(z)) − target)², target = goalgan.generator_target. (K',) -> ()."""
    return jnp.square(fake_scores - target).mean()


def goid_labels(attempts, successes, r_min, r_max) -> jax.Array:
    """(M,) attempts and successes of each goal -> (M,) float 1.0 iff attempted and
    R_min ≤ successes / attempts ≤ R_max (Florensa et al.'s GOID)."""
    rate = successes / jnp.maximum(attempts, 1.0)
    return ((attempts > 0) & (rate >= r_min) & (rate <= r_max)).astype(jnp.float32)


def replay_append(replay, valid, pointer, goals, accept, min_distance):
    """Add the accepted goals (M, G) one by one to the ring buffer replay (R, G) / valid (R,) /
    pointer (), each only if farther than min_distance from every goal in it (those added
    before it included). Returns (replay, valid, pointer, added (M,) bool)."""

    def add(carry, item):
        replay, valid, pointer = carry
        goal, ok = item
        gaps = jnp.sqrt(jnp.sum(jnp.square(replay - goal), axis=-1))
        far = jnp.all(jnp.where(valid, gaps > min_distance, True))
        take = ok & far
        replay = jnp.where(take, replay.at[pointer].set(goal), replay)
        valid = valid.at[pointer].set(valid[pointer] | take)
        pointer = jnp.where(take, (pointer + 1) % replay.shape[0], pointer)
        return (replay, valid, pointer), take

    (replay, valid, pointer), added = jax.lax.scan(add, (replay, valid, pointer),
                                                   (goals, accept > 0))
    return replay, valid, pointer, added


def rejection_select(candidates, scores, num: int):
    """The first `num` candidates (K, G) with D(g) > 0 (scores (K,)), in order; where fewer are
    accepted the rest are the first rejected ones. Returns (goals (num, G), shortfall () the
    share of the num that had to be filled with rejected candidates)."""
    accepted = scores > 0
    order = jnp.argsort(~accepted, stable=True)[:num]
    shortfall = jnp.maximum(num - accepted.sum(), 0) / num
    return candidates[order], shortfall.astype(jnp.float32)


# ----------------------------------------------------------------------------- state


@struct.dataclass
class GAN:
    generator: Any  # flax params of Generator
    discriminator: Any  # flax params of Discriminator
    generator_opt: Any  # optax state
    discriminator_opt: Any


@struct.dataclass
class GoalGANState:
    """GoalGAN's proposer state in the runner carry."""

    gan: GAN
    goals: jax.Array  # (M, G) the round's goal set
    attempts: jax.Array  # (M,) episodes on each goal so far this round
    successes: jax.Array  # (M,) of them reaching it
    round_step: jax.Array  # () int32 iterations done in this round
    ready: jax.Array  # () bool: pre-trained, `goals` holds a goal set (false before iteration 1)
    replay: jax.Array  # (R, G) past GOID goals (ring buffer)
    replay_valid: jax.Array  # (R,) bool
    replay_pointer: jax.Array  # () int32 next slot
    key: jax.Array  # PRNG key of the GAN's noise and sampling
    stats: dict  # {name: ()} the last GAN round's diagnostics (metrics goalgan/<name>); 0
    # before there is one (never NaN: NaN metrics stop a run as diverged)


def goal_set_size(cfg) -> tuple[int, int]:
    """(M goals in a round's set, of which old ones from the replay buffer)."""
    num_goals = max(1, cfg.num_envs // cfg.goalgan.attempts_per_goal)
    return num_goals, min(num_goals - 1, round(cfg.goalgan.old_goal_fraction * num_goals))


STATS = ("goid_fraction", "discriminator_loss", "generator_loss", "replay_size",
         "rejection_shortfall", "feasible_goals", "rounds")


def build(cfg, goal_size: int, low, high, is_feasible):
    """GoalGAN's init_state, propose and observe for a run (the goal box [low, high] and the
    env's feasibility test fixed)."""
    gcfg = cfg.goalgan
    low, high = jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32)
    centre, width = (low + high) / 2, high - low
    generator = Generator(goal_size, gcfg.generator_hidden, gcfg.activation)
    discriminator = Discriminator(gcfg.discriminator_hidden, gcfg.activation)
    optimiser = optax.adam(gcfg.learning_rate)
    num_goals, num_old = goal_set_size(cfg)
    num_new = num_goals - num_old
    num_envs = cfg.num_envs
    goal_index = jnp.arange(num_envs) % num_goals  # env b acts on goal b mod M

    def normalise(goals):
        return (goals - centre) / width

    def init_state(ctx, goal_size_, key):
        del ctx, goal_size_
        key, g_key, d_key = jax.random.split(key, 3)
        gen = generator.init(g_key, jnp.zeros((1, gcfg.noise_size)))
        dis = discriminator.init(d_key, jnp.zeros((1, goal_size)))
        gan = GAN(generator=gen, discriminator=dis, generator_opt=optimiser.init(gen),
                  discriminator_opt=optimiser.init(dis))
        zeros = jnp.zeros(num_goals)
        return GoalGANState(
            gan=gan, goals=jnp.zeros((num_goals, goal_size)), attempts=zeros, successes=zeros,
            round_step=jnp.zeros((), jnp.int32), ready=jnp.zeros((), bool),
            replay=jnp.zeros((gcfg.replay_size, goal_size)),
            replay_valid=jnp.zeros(gcfg.replay_size, bool),
            replay_pointer=jnp.zeros((), jnp.int32), key=key,
            stats={name: jnp.zeros(()) for name in STATS})

    def generate(gan, key, num):
        """num goals (num, G): G(z) in goal units plus noise, clipped to the goal box."""
        z_key, noise_key = jax.random.split(key)
        z = jax.random.normal(z_key, (num, gcfg.noise_size))
        goals = centre + generator.apply(gan.generator, z) * width
        goals = goals + gcfg.goal_noise * jax.random.normal(noise_key, goals.shape)
        return jnp.clip(goals, low, high)

    def train(gan, data, labels, order, count, key, num_outer):
        """num_outer (traced) × (D steps, G steps) on the `count` rows of data (K, G) listed
        first in `order`. Returns (gan, last D loss, last G loss) (0 where none ran: the
        run's finiteness check reads NaN as divergence)."""
        batch = gcfg.gan_batch_size

        def d_step(gan, key):
            pick_key, z_key = jax.random.split(key)
            rows = order[jax.random.randint(pick_key, (batch,), 0, jnp.maximum(count, 1))]
            z = jax.random.normal(z_key, (batch, gcfg.noise_size))
            fake = generator.apply(gan.generator, z)

            def loss_fn(params):
                return lsgan_discriminator_loss(discriminator.apply(params, data[rows]),
                                                labels[rows], discriminator.apply(params, fake))

            loss, grads = jax.value_and_grad(loss_fn)(gan.discriminator)
            updates, opt = optimiser.update(grads, gan.discriminator_opt)
            return gan.replace(discriminator=optax.apply_updates(gan.discriminator, updates),
                               discriminator_opt=opt), loss

        def g_step(gan, key):
            z = jax.random.normal(key, (batch, gcfg.noise_size))

            def loss_fn(params):
                scores = discriminator.apply(gan.discriminator, generator.apply(params, z))
                return lsgan_generator_loss(scores, gcfg.generator_target)

            loss, grads = jax.value_and_grad(loss_fn)(gan.generator)
            updates, opt = optimiser.update(grads, gan.generator_opt)
            return gan.replace(generator=optax.apply_updates(gan.generator, updates),
                               generator_opt=opt), loss

        def outer(carry):
            gan, key, done, _, _ = carry
            key, d_key, g_key = jax.random.split(key, 3)
            gan, d_losses = jax.lax.scan(d_step, gan, jax.random.split(d_key,
                                                                       gcfg.discriminator_iters))
            gan, g_losses = jax.lax.scan(g_step, gan, jax.random.split(g_key,
                                                                       gcfg.generator_iters))
            return gan, key, done + 1, d_losses[-1], g_losses[-1]

        zero = jnp.zeros(())
        gan, _, _, d_loss, g_loss = jax.lax.while_loop(
            lambda carry: carry[2] < num_outer, outer, (gan, key, jnp.zeros((), jnp.int32),
                                                        zero, zero))
        return gan, d_loss, g_loss

    def next_goals(gan, replay, replay_valid, key):
        """A round's goal set (M, G) and the rejection shortfall ()."""
        new_key, old_key = jax.random.split(key)
        if gcfg.sampler == "rejection":
            candidates = generate(gan, new_key, gcfg.rejection_candidates * num_new)
            scores = discriminator.apply(gan.discriminator, normalise(candidates))
            new, shortfall = rejection_select(candidates, scores, num_new)
        else:
            new, shortfall = generate(gan, new_key, num_new), jnp.zeros(())
        if num_old == 0:
            return new, shortfall
        logits = jnp.where(replay_valid, 0.0, -jnp.inf)
        rows = jax.random.categorical(old_key, logits, shape=(num_old,))
        spare = generate(gan, jax.random.fold_in(new_key, 1), num_old)  # while the buffer is empty
        old = jnp.where(jnp.any(replay_valid), replay[rows], spare)
        return jnp.concatenate([new, old]), shortfall

    def propose(ctx, memory, state, tasks, key, hp, progress, first, value_fn):
        del ctx, key, hp, progress, first, value_fn
        goals = jnp.where(state.ready, state.goals[goal_index], tasks.targets)
        proposal = Proposal(
            region_ids=jnp.zeros(num_envs, jnp.int32), goals=goals,
            anti_goals=jnp.zeros_like(goals), targets=tasks.targets,
            temperature=jnp.zeros(()), region_probs=jnp.ones(1))
        return proposal, state, memory

    def observe(ctx, state, episode, proposal, hp):
        del ctx, proposal
        ready = state.ready
        attempts = state.attempts + jnp.zeros(num_goals).at[goal_index].add(1.0)
        successes = state.successes + jnp.zeros(num_goals).at[goal_index].add(
            episode.reached_goal.astype(jnp.float32))
        round_end = ready & (state.round_step + 1 >= gcfg.iterations_per_round)
        refresh = round_end | ~ready  # a new goal set after this iteration
        labels = goid_labels(attempts, successes, hp.goalgan.r_min, hp.goalgan.r_max)
        # The GAN's data: the round's goals (labelled), or the first episode's live achieved
        # states (all good) for the pre-training.
        traj = episode.trajectory
        achieved = traj.achieved.reshape(-1, goal_size)
        live = (jnp.ones(achieved.shape[0], bool) if traj.done is None
                else (traj.done == 0).reshape(-1))
        data = normalise(jnp.concatenate([state.goals, achieved]))
        data_labels = jnp.concatenate([labels, jnp.ones(achieved.shape[0])])
        use = jnp.concatenate([round_end & (attempts > 0), ~ready & live])
        order = jnp.argsort(~use, stable=True)
        num_outer = jnp.where(ready, jnp.where(round_end, gcfg.outer_iters, 0),
                              gcfg.pretrain_outer_iters)
        key, train_key, goals_key = jax.random.split(state.key, 3)
        gan, d_loss, g_loss = train(state.gan, data, data_labels, order, use.sum(), train_key,
                                    num_outer)
        replay, replay_valid, pointer, _ = replay_append(
            state.replay, state.replay_valid, state.replay_pointer, state.goals,
            labels * round_end, gcfg.replay_min_distance)
        goals, shortfall = next_goals(gan, replay, replay_valid, goals_key)
        goals = jnp.where(refresh, goals, state.goals)
        attempted = attempts > 0
        goid = (labels * attempted).sum() / jnp.maximum(attempted.sum(), 1)
        stats = {  # updated when a goal set is drawn, else the last round's
            "goid_fraction": jnp.where(round_end, goid, 0.0),  # 0 until a round has ended
            "discriminator_loss": d_loss, "generator_loss": g_loss,
            "replay_size": replay_valid.sum(),
            "rejection_shortfall": shortfall,
            "feasible_goals": jax.vmap(is_feasible)(goals).mean(),
            "rounds": state.stats["rounds"] + round_end,
        }
        stats = {name: jnp.where(refresh, value, state.stats[name]).astype(jnp.float32)
                 for name, value in stats.items()}
        zeros = jnp.zeros(num_goals)
        return state.replace(
            gan=gan, goals=goals, attempts=jnp.where(refresh, zeros, attempts),
            successes=jnp.where(refresh, zeros, successes),
            round_step=jnp.where(refresh, 0, state.round_step + 1).astype(jnp.int32),
            ready=jnp.ones((), bool), replay=replay, replay_valid=replay_valid,
            replay_pointer=pointer, key=key, stats=stats)

    return init_state, propose, observe


def state_metrics(state: GoalGANState) -> dict:
    """The proposer's per-iteration metrics (the latest GAN round's)."""
    return {f"goalgan/{name}": value for name, value in state.stats.items()}


def configure(method, cfg):
    """Build the proposer for the run's env (its goal box and feasible set) and config."""
    from rerl_jax.train import make_env  # noqa: PLC0415 (train imports the methods)

    env = make_env(cfg)
    low, high = env.goal_bounds()
    init_state, propose, observe = build(cfg, env.goal_size, low, high, env.is_feasible)
    return dataclasses.replace(method, init_state=init_state, propose=propose, observe=observe)


def _unconfigured(*args, **kwargs):
    raise RuntimeError("goalgan's proposer is built by Method.configure(method, cfg) "
                       "(make_train does it)")


def _for_learner(method: Method, kind: str) -> Method:
    """With PPO the policy sees g only and nothing reads the memory; with DDPG (preset
    goalgan_ddpg) HER relabels the stored episodes and the networks keep their ḡ input."""
    return dataclasses.replace(method, policy_anti_goal=kind == "ddpg",
                               stores_episodes=kind == "ddpg")


GOALGAN = Method(
    name="goalgan",
    learner="ppo",
    propose=_unconfigured,
    reward=sparse_reward,
    reward_range=(-1.0, 0.0),
    uses_regions=False,
    episodic=False,
    description="PPO + GoalGAN: an LSGAN proposes goals of intermediate difficulty "
                "(success in [R_min, R_max]), replay of old GOID goals, sparse reward",
    eval_anti_goal="zero",
    policy_anti_goal=False,
    stores_episodes=False,
    init_state=_unconfigured,
    observe=_unconfigured,
    configure=configure,
    config_section="goalgan",
    state_metrics=state_metrics,
    learners=("ppo", "ddpg"),
    for_learner=_for_learner,
    proposes_in_groups=False,  # one goal set of M = B / attempts goals for all B envs
)
