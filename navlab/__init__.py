"""navlab: the forest-navigation lab's simulation core in pure-functional JAX.

Public API (see each module's docstring for shapes and specs):
    make_env(config) -> NavEnv                     env.reset(key) -> State, env.step(state, action) -> State
    default_config() -> EnvConfig                  make_body(name) -> Body
    make_expert(env) -> act(state) -> command
    evaluate(policy_fn, params, ...) -> EvalResult evaluate_expert(...) -> EvalResult
    generate_expert_dataset(n, out_dir, ...) -> manifest   load_dataset(dir) -> dict of arrays
    render_episode(...) -> PNG path

Every name is imported on first use, so `import navlab.jobs` (servers, workers) stays free of JAX.
"""

import importlib

_WHERE = {
    "body_names": "navlab.bodies", "make_body": "navlab.bodies",
    "EVAL_DENSITIES": "navlab.config", "EnvConfig": "navlab.config", "ExpertConfig": "navlab.config",
    "PlannerConfig": "navlab.config", "default_config": "navlab.config", "default_expert_config": "navlab.config",
    "default_planner_config": "navlab.config",
    "NavEnv": "navlab.env", "State": "navlab.env", "make_env": "navlab.env",
    "NavlabError": "navlab.errors",
    "evaluate": "navlab.evaluation", "evaluate_expert": "navlab.evaluation", "EvalResult": "navlab.evaluation",
    "composite": "navlab.evaluation",
    "generate_expert_dataset": "navlab.datasets", "load_dataset": "navlab.datasets",
    "make_expert": "navlab.expert",
    "render_episode": "navlab.render",
}
__all__ = sorted(_WHERE)


def __getattr__(name):
    if name not in _WHERE:
        raise AttributeError(f"module 'navlab' has no attribute {name!r}")
    return getattr(importlib.import_module(_WHERE[name]), name)
