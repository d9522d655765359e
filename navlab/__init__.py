"""navlab: the forest-navigation lab's simulation core in pure-functional JAX.

Public API (see each module's docstring for shapes and specs):
    make_env(config) -> NavEnv                     env.reset(key) -> State, env.step(state, action) -> State
    default_config() -> EnvConfig                  make_body(name) -> Body
    make_expert(env) -> act(state) -> command
    evaluate(policy_fn, params, ...) -> EvalResult evaluate_expert(...) -> EvalResult
    generate_expert_dataset(n, out_dir, ...) -> manifest   load_dataset(dir) -> dict of arrays
    render_episode(...) -> PNG path
"""

from navlab.bodies import body_names, make_body
from navlab.config import (EVAL_DENSITIES, EnvConfig, ExpertConfig, PlannerConfig, default_config,
                           default_expert_config, default_planner_config)
from navlab.env import NavEnv, State, make_env
from navlab.errors import NavlabError

__all__ = ["EVAL_DENSITIES", "EnvConfig", "ExpertConfig", "NavEnv", "NavlabError", "PlannerConfig",
           "State", "body_names", "default_config", "default_expert_config", "default_planner_config",
           "evaluate", "evaluate_expert", "generate_expert_dataset", "load_dataset", "make_body",
           "make_env", "make_expert", "render_episode"]


def __getattr__(name):  # lazy: keep `import navlab` light
    if name in ("evaluate", "evaluate_expert", "EvalResult", "composite"):
        from navlab import evaluation
        return getattr(evaluation, name)
    if name in ("generate_expert_dataset", "load_dataset"):
        from navlab import datasets
        return getattr(datasets, name)
    if name == "make_expert":
        from navlab.expert import make_expert
        return make_expert
    if name == "render_episode":
        from navlab.render import render_episode
        return render_episode
    raise AttributeError(name)
