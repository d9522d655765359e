"""Our Go1 joystick task (``navlab.sim.locomotion.joystick.JoystickEnv``) as a Brax environment, so Brax's
own PPO trainer (``brax.training.agents.ppo.train``) trains it beside our ``LocoTrainer``.

    install_jax_shims()                                   # first (peers.common): brax 0.14.2 needs a function jax 0.10 hid
    env = BraxGo1Env()                                    # Playground-style flat floor, 1000-step episodes
    make_policy, params, _ = ppo.train(env, ..., episode_length=env.episode_length,
                                       wrap_env_fn=env.wrap_for_training,
                                       network_factory=partial(make_ppo_networks, policy_obs_key="state",
                                                               value_obs_key="privileged_state"))
    action_fn = brax_action_fn(make_policy, params)       # obs [..., 48] -> action [..., 12], for report.py

What matches our locomotion trainer (navlab.sim.locomotion.train.LocoTrainer), so both arms optimise one task:
- the environment: ``JoystickEnv(default_joystick_config())`` itself, one env per Brax env (Brax's
  VmapWrapper maps it): the same MJX model, PD substeps, command sampling at reset and resampling every
  500 steps, observation noise, fall test;
- the observations: ``obs = {"state": the 48 noisy proprioceptive values, "privileged_state": the 61 critic
  values}``; Brax's networks read them through ``policy_obs_key="state"`` and ``value_obs_key=
  "privileged_state"``, the asymmetric actor-critic ours is (actor on 48, critic on 61);
- the reward: the env's own ``reward`` (Playground's terms, clipped at 0, times dt), reward scaling 1 in
  both; the terms are Brax ``metrics`` (``reward/<term>``, ``err/*``, ``fall``: our env's ``METRIC_KEYS``);
- the action: the policy's action is clipped to [-1, 1] by ``JoystickEnv.step`` (standing pose + 0.5 ·
  action), as ours clips its sampled action; deterministic evaluation takes the distribution's mode;
- episodes: 1000 steps (20 s). Our env ends an episode on a fall or at 1000 steps and resets *in place*,
  inside ``step``, onto a freshly sampled episode (new heading, joint noise and command, drawn from the
  env's own key). Brax's ``EpisodeWrapper`` is kept for its bookkeeping (``info["steps"]``,
  ``info["truncation"]``, episode metrics) with the same 1000 steps: its counter and our env's ``t`` start
  at 0 on every reset and advance together. The env hands Brax ``done`` = a fall only, EpisodeWrapper adds
  the 1000th step, so its ``done`` and ``truncation`` are exactly our env's ``done`` and ``truncated`` (a
  fall on step 1000 is a termination in both). Brax's stock
  ``AutoResetWrapper`` is NOT used: it would overwrite our fresh episode with each env's first one (the
  same heading, command sequence and noise key replayed for the whole run). :class:`InPlaceAutoReset`
  takes its place and does only the rest of its job: zero ``done`` before the step and restart the
  episode counter where the previous step ended one. So both arms reset the same way, with the same
  cost (one vmapped ``reset`` per step, selected with ``where``, inside our env).
- the optimiser: both Adam at a constant 3e-4 after a global-norm clip of 1 over policy and value together;
  4 epochs of minibatches of equal size (one unroll per env per update).

What cannot match (Brax's trainer as it is, not a change of ours):
- truncation: ours bootstraps a truncated step with the critic's value of the terminal critic observation
  (r + γ V(s_T), ``final_critic_obs``); Brax's GAE zeroes the truncated step's TD error and cuts the trace
  there (``truncation_mask``; its ``bootstrap_on_timeout`` would bootstrap with V(s_t), not V(s_T), and is
  off, as in Playground). One step in 1000 of each surviving episode;
- GAE: Brax recomputes advantages per minibatch with the current value network inside its loss, and its
  minibatches are whole unroll segments; ours computes GAE once per rollout and shuffles transitions;
- observation normalisation: both running mean / std of the actor and critic inputs, updated with each
  rollout before the update; ours floors the std at 1e-2, Brax's (``running_statistics``) at 1e-6;
- the policy head: Brax's Gaussian (``distribution_type="normal"``, state-independent log-std from
  std e^-1, as ours starts) has an unbounded mean; ours squashes the mean with tanh; initialisers differ
  (Brax: lecun_uniform; ours: ``navlab.sim.nets.mlp_init``, last actor layer scaled by 0.01);
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base
from brax.envs import wrappers as brax_wrappers

from navlab.sim.locomotion.joystick import JoystickConfig, JoystickEnv, default_joystick_config

OBS_KEY, CRITIC_KEY = "state", "privileged_state"


class BraxGo1Env(brax_base.Env):
    """``JoystickEnv`` behind Brax's ``Env`` interface (one environment; Brax vmaps it).

    ``State.pipeline_state`` holds our JoystickState; ``obs`` the dict {"state" [48], "privileged_state"
    [61]}; ``reward`` and ``metrics`` our env's; ``done`` 1.0 where the robot fell (EpisodeWrapper adds the
    1000-step end; either way the next state is already a fresh episode: our env resets in place)."""

    def __init__(self, config: JoystickConfig | None = None):
        self.loco = JoystickEnv(config or default_joystick_config())

    @property
    def episode_length(self) -> int:
        return self.loco.config.episode_steps

    @property
    def observation_size(self) -> dict:
        return {OBS_KEY: (self.loco.observation_size,), CRITIC_KEY: (self.loco.critic_observation_size,)}

    @property
    def action_size(self) -> int:
        return self.loco.action_size

    @property
    def backend(self) -> str:
        return "navlab-mjx"

    def _wrap(self, s: Any, info: dict) -> brax_base.State:
        # done: a fall only; EpisodeWrapper adds the 1000-step end as its truncation (its ``truncation`` is
        # 1 - done on that step, so passing our done, which includes the truncation, would make it terminal)
        fell = s.done & ~s.truncated
        return brax_base.State(pipeline_state=s, obs={OBS_KEY: s.obs, CRITIC_KEY: s.critic_obs}, reward=s.reward,
                               done=fell.astype(jnp.float32), metrics=dict(s.metrics), info=info)

    def reset(self, rng: jax.Array) -> brax_base.State:
        return self._wrap(self.loco.reset(rng), {})

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        return self._wrap(self.loco.step(state.pipeline_state, action), state.info)

    def wrap_for_training(self, env: brax_base.Env, episode_length: int = 1000, action_repeat: int = 1,
                          randomization_fn: Any = None) -> brax_base.Wrapper:
        """Brax's VmapWrapper and EpisodeWrapper, then :class:`InPlaceAutoReset` in place of its
        AutoResetWrapper (``wrap_env_fn``'s arguments)."""
        if randomization_fn is not None:
            raise ValueError("BraxGo1Env has no domain randomisation; pass randomization_fn=None")
        if episode_length != self.episode_length or action_repeat != 1:
            raise ValueError(f"episode_length {episode_length} / action_repeat {action_repeat}: the env's own "
                             f"episodes are {self.episode_length} steps of one action (pass env.episode_length)")
        env = brax_wrappers.training.EpisodeWrapper(brax_wrappers.training.VmapWrapper(env), episode_length,
                                                    action_repeat)
        return InPlaceAutoReset(env)


class InPlaceAutoReset(brax_base.Wrapper):
    """Brax's AutoResetWrapper for an env that resets itself: clear ``done`` before the step and restart
    EpisodeWrapper's step counter where the last step ended an episode; the state is left as the env
    returned it (already a fresh episode)."""

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        if "steps" in state.info:
            state.info.update(steps=jnp.where(state.done > 0, jnp.zeros_like(state.info["steps"]),
                                              state.info["steps"]))
        return self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)


def brax_action_fn(make_policy: Callable, params: Any) -> Callable[[jax.Array], jax.Array]:
    """Brax's deterministic policy as ``action_fn(obs [..., 48]) -> action [..., 12]`` in [-1, 1]
    (``params``: the (normalizer, policy, value) tuple ``ppo.train`` returns), for
    ``navlab.sim.locomotion.report.evaluate_tracking``. The critic input is zeros (the policy reads
    only "state")."""
    policy = make_policy(params, deterministic=True)

    def action_fn(obs):
        critic = jnp.zeros(obs.shape[:-1] + (JoystickEnv.critic_observation_size,), obs.dtype)
        act, _ = policy({OBS_KEY: obs, CRITIC_KEY: critic}, jax.random.PRNGKey(0))
        return jnp.clip(act, -1.0, 1.0)

    return action_fn
