"""Our NavEnv as a Brax environment, so Brax's own PPO trainer (``brax.training.agents.ppo.train``) trains it.

    env = BraxNavEnv()                                    # kinematic body, training density 0.04
    make_policy, params, _ = ppo.train(env, ..., unroll_length=25, episode_length=env.episode_length,
                                       wrap_env_fn=functools.partial(env.wrap_for_training, refresh_every=25))
    install_jax_shims()                                   # first (peers.common): brax 0.14.2 needs a function jax 0.10 hid
    policy_fn = brax_policy_fn(make_policy)               # policy_fn(params, obs) -> command, for evaluate()

What matches our PPO trainer (navlab.sim.train.ppo.make_trainer), so both arms optimise one task:
- the environment: ``make_env(default_config())`` at the pinned training density 0.04, 50 Hz, 3000-step
  timeout; an episode ends on success, collision, fall or timeout, and a timeout is terminal
  (Brax's EpisodeWrapper is given the same 3000 steps, so it never truncates before our env ends);
- the reward: exactly the sum of ``ppo.transition_reward_terms`` under ``PPOConfig().rewards`` (goal 250,
  progress 50, collision −10, fall −50, smoothness −1), not the env's own ``state.reward``; the
  ``reward_scaling`` 0.01 is applied by Brax's trainer (``reward_scaling=``), as ours applies it;
- the action: the policy's unit-box action in [-1, 1]³ is clipped and mapped affinely onto the command box
  (``unit_to_command``), as our ``act`` does; deterministic evaluation uses the distribution's mode, as
  ours uses the mean;
- fresh episodes: every finished environment starts a newly sampled forest (:class:`FreshAutoReset`).
  Brax's stock ``AutoResetWrapper`` restarts each environment at the episode it was first reset to, so
  ``num_envs`` forests would be replayed for the whole run; ``wrap_for_training(stock_autoreset=True)``
  keeps it (a throughput bound for Brax: no reset is computed during training).

What cannot match (Brax's trainer as it is, not a change of ours):
- observation normalisation: off in both arms (``normalize_observations=False``): ours holds an identity
  normaliser (the observation is already scaled to O(1)); Brax's own is running Welford statistics;
- GAE: Brax recomputes advantages per minibatch with the current value network inside its loss, and its
  minibatches are whole unroll segments; ours computes GAE once per rollout and shuffles transitions;
- the policy head: Brax's Gaussian ("normal", state-independent log-std here) has an unbounded mean; ours
  squashes the mean with tanh and clips log-std; the networks' initialisers differ (Brax: lecun_uniform);
- the optimiser: both Adam after a global-norm clip of 0.5 over policy and value together; ours may add a
  warm-up / cosine schedule (off here: constant 3e-4, as Brax's);
- resets: both draw one pool of ``num_envs`` fresh episodes per 25 steps and select from it under
  ``lax.cond``; ours renews it at the start of each rollout, :class:`FreshAutoReset` every 25 env steps
  counted from its reset (Brax's unrolls are 25 steps too, so the same boundaries);
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base
from brax.envs import wrappers as brax_wrappers

from navlab.sim.config import default_config
from navlab.sim.env import make_env
from navlab.sim.nets import clip_command, unit_to_command
from navlab.sim.train import ppo as ppo_mod


#: ``ppo.transition_reward_terms``' terms, reported as Brax metrics (reset and step need the same keys)
REWARD_TERMS = ("goal", "progress", "collision", "fall", "smoothness")


class BraxNavEnv(brax_base.Env):
    """``navlab.sim.env.NavEnv`` behind Brax's ``Env`` interface (one environment; Brax vmaps it).

    ``State.pipeline_state`` holds our env State; ``obs`` its 75 values; ``reward`` our PPO trainer's reward
    before ``reward_scaling``; ``done`` 1.0 where the episode ended; ``metrics`` the scaled reward terms and
    ``success`` / ``collision`` (1.0 on the step an episode ended so).
    """

    def __init__(self, env_config: Any = None, rewards: ppo_mod.PPORewardScales | None = None):
        self.nav = make_env(env_config or default_config())
        # transition_reward_terms reads only the reward scales and stuck_speed of a PPOConfig
        self.ppo_config = ppo_mod.PPOConfig(rewards=rewards or ppo_mod.PPORewardScales())

    @property
    def episode_length(self) -> int:
        return self.nav.config.episode_steps

    @property
    def observation_size(self) -> int:
        return self.nav.observation_size

    @property
    def action_size(self) -> int:
        return self.nav.action_size

    @property
    def backend(self) -> str:
        return "navlab"

    def _wrap(self, s: Any, reward: jax.Array, metrics: dict) -> brax_base.State:
        return brax_base.State(pipeline_state=s, obs=s.obs, reward=reward, done=s.done.astype(jnp.float32),
                               metrics=metrics, info={})

    def _zero_metrics(self) -> dict:
        zero = jnp.zeros((), jnp.float32)
        names = [f"reward/{k}" for k in REWARD_TERMS]
        return {**{k: zero for k in names}, "success": zero, "collision": zero}

    def reset(self, rng: jax.Array) -> brax_base.State:
        return self._wrap(self.nav.reset(rng), jnp.zeros((), jnp.float32), self._zero_metrics())

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        s = state.pipeline_state
        nxt = self.nav.step(s, unit_to_command(jnp.clip(action, -1.0, 1.0)))
        one = lambda x: jax.tree_util.tree_map(lambda a: a[None], x)  # noqa: E731  (the terms are batched [B])
        terms = ppo_mod.transition_reward_terms(self.nav, one(s), one(nxt), None, self.ppo_config)
        terms = {k: v[0] for k, v in terms.items()}
        metrics = {**{f"reward/{k}": terms[k] for k in REWARD_TERMS},
                   "success": (nxt.outcome == ppo_mod.SUCCESS).astype(jnp.float32),
                   "collision": (nxt.outcome == ppo_mod.COLLISION).astype(jnp.float32)}
        out = self._wrap(nxt, sum(terms.values()), metrics)
        return out.replace(info=state.info)

    def wrap_for_training(self, env: brax_base.Env, episode_length: int = 1000, action_repeat: int = 1,
                          randomization_fn: Any = None, stock_autoreset: bool = False,
                          refresh_every: int = 25) -> brax_base.Wrapper:
        """Brax's training wrappers (Vmap, Episode) with :class:`FreshAutoReset` (its pool renewed every
        ``refresh_every`` steps: pass the unroll length) in place of its AutoResetWrapper
        (``stock_autoreset=True``: Brax's own). The leading arguments are ``wrap_env_fn``'s."""
        if randomization_fn is not None:
            raise ValueError("BraxNavEnv has no domain randomisation; pass randomization_fn=None")
        env = brax_wrappers.training.EpisodeWrapper(brax_wrappers.training.VmapWrapper(env), episode_length,
                                                    action_repeat)
        if stock_autoreset:
            return brax_wrappers.training.AutoResetWrapper(env)
        return FreshAutoReset(env, refresh_every)


class FreshAutoReset(brax_base.Wrapper):
    """Auto-reset onto newly sampled episodes drawn the way our trainer draws them (Brax's AutoResetWrapper
    restarts each environment at its first episode).

    Batched states only (outside VmapWrapper). ``info["reset_pool"]`` holds one fresh episode per environment
    (our env State, and its observation), renewed every ``refresh_every`` steps (the unroll length: one batch
    of resets per rollout, as ``ppo.make_trainer``'s reset pool); an environment that finishes continues with
    its pool episode, selected under ``lax.cond`` only on steps where one finished. Keys: ``info["reset_key"]``
    [B, 2], split on each renewal; every leaf is batched, as VmapWrapper maps all of them.
    """

    def __init__(self, env: brax_base.Env, refresh_every: int):
        super().__init__(env)
        self.refresh_every = refresh_every

    def _pool(self, keys: jax.Array) -> tuple[Any, jax.Array]:
        fresh = self.env.reset(keys)
        return fresh.pipeline_state, fresh.obs

    def reset(self, rng: jax.Array) -> brax_base.State:
        state = self.env.reset(rng)
        keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
        state.info["reset_key"] = keys
        state.info["reset_pool"] = self._pool(keys)
        state.info["pool_age"] = jnp.zeros(rng.shape[:-1], jnp.int32)
        return state

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        if "steps" in state.info:  # EpisodeWrapper's counter restarts with the episode, as in Brax's wrapper
            state.info.update(steps=jnp.where(state.done, jnp.zeros_like(state.info["steps"]), state.info["steps"]))
        age, keys, pool = state.info["pool_age"], state.info["reset_key"], state.info["reset_pool"]

        def renew():
            split = jax.vmap(jax.random.split)(keys)  # [B, 2, 2]
            return split[:, 0], self._pool(split[:, 1])

        keys, pool = jax.lax.cond((age[0] > 0) & (age[0] % self.refresh_every == 0), renew, lambda: (keys, pool))
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        done = state.done > 0

        def pick(a, b):
            return jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)

        pipeline_state, obs = jax.lax.cond(
            jnp.any(done), lambda: jax.tree_util.tree_map(pick, pool, (state.pipeline_state, state.obs)),
            lambda: (state.pipeline_state, state.obs))
        state.info.update(reset_key=keys, reset_pool=pool, pool_age=age + 1)
        return state.replace(pipeline_state=pipeline_state, obs=obs)


def brax_policy_fn(make_policy: Callable) -> Callable[[Any, jax.Array], jax.Array]:
    """Brax's deterministic inference fn as our ``policy_fn(params, obs [..., 75]) -> command [..., 3]``
    (``params``: the (normalizer, policy, value) tuple ``ppo.train`` returns)."""

    def policy_fn(params, obs):
        act, _ = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))
        return clip_command(unit_to_command(jnp.clip(act, -1.0, 1.0)))

    return policy_fn
