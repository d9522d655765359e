"""What a PPO plugin reward term sees of one step: the keys of its ``step`` dict (all float32, B envs).

Plain data, no JAX, so the lab's JAX-free plugin API document (navlab.lab.plugin_api) reads the same
table that navlab.sim.train.ppo fills.
"""

STEP_QUANTITIES = {
    "obs": "[B, 75] observation before the step", "next_obs": "[B, 75] observation after it",
    "command": "[B, 3] command applied (vx, vy, vyaw)", "prev_command": "[B, 3] the command before it",
    "goal_dist": "[B] metres to the goal before", "next_goal_dist": "[B] metres after",
    "reached": "[B] 1 if the goal was reached", "collided": "[B] 1 on a collision", "fell": "[B] 1 on a fall",
    "time_to_collision": "[B] seconds at the commanded velocity (≤ 10)", "stuck": "[B] 1 if barely moving",
}
