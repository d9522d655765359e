"""navlab: the forest-navigation lab. Two layers: `navlab.sim` (simulation and learning in
pure-functional JAX) and `navlab.lab` (workspaces, review, envelope, jobs; no JAX in servers).

Public API of the simulation layer (see each module's docstring for shapes and specs):
    make_env(config) -> NavEnv                     env.reset(key) -> State, env.step(state, action) -> State
    default_config() -> EnvConfig                  make_body(name) -> Body
    make_expert(env) -> act(state) -> command
    evaluate(policy_fn, params, ...) -> EvalResult evaluate_expert(...) -> EvalResult
    generate_expert_dataset(n, out_dir, ...) -> manifest   load_dataset(dir) -> dict of arrays
    render_episode(...) -> PNG path

Every name is imported on first use, so `import navlab` stays free of JAX.
"""

import importlib

_WHERE = {
    "body_names": "navlab.sim.bodies", "make_body": "navlab.sim.bodies",
    "EVAL_DENSITIES": "navlab.sim.config", "EnvConfig": "navlab.sim.config", "ExpertConfig": "navlab.sim.config",
    "PlannerConfig": "navlab.sim.config", "default_config": "navlab.sim.config", "default_expert_config": "navlab.sim.config",
    "default_planner_config": "navlab.sim.config",
    "NavEnv": "navlab.sim.env", "State": "navlab.sim.env", "make_env": "navlab.sim.env",
    "NavlabError": "navlab.sim.errors",
    "evaluate": "navlab.sim.evaluation", "evaluate_expert": "navlab.sim.evaluation", "EvalResult": "navlab.sim.evaluation",
    "composite": "navlab.sim.sweep",
    "generate_expert_dataset": "navlab.sim.datasets", "load_dataset": "navlab.sim.datasets",
    "make_expert": "navlab.sim.expert",
    "render_episode": "navlab.sim.render",
}
__all__ = sorted(_WHERE)


def __getattr__(name):
    if name not in _WHERE:
        raise AttributeError(f"module 'navlab' has no attribute {name!r}")
    return getattr(importlib.import_module(_WHERE[name]), name)
