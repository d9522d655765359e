"""What PPO plugins see: a reward term's ``step`` dict and a critic feature's quantities (all float32, B envs).

Plain data, no JAX, so the lab's JAX-free plugin API document (navlab.lab.plugin_api) and the jailed
shape check (navlab.lab.plugin_check) read the same tables that navlab.sim.train.ppo fills.
"""

STEP_QUANTITIES = {
    "obs": "[B, 75] observation before the step", "next_obs": "[B, 75] observation after it",
    "command": "[B, 3] command applied (vx, vy, vyaw)", "prev_command": "[B, 3] the command before it",
    "goal_dist": "[B] metres to the goal before", "next_goal_dist": "[B] metres after",
    "reached": "[B] 1 if the goal was reached", "collided": "[B] 1 on a collision", "fell": "[B] 1 on a fall",
    "time_to_collision": "[B] seconds at the commanded velocity (≤ 10)", "stuck": "[B] 1 if barely moving",
}

#: A critic feature's quantities (navlab.sim.train.ppo.critic_quantities), from the true map: privileged
#: information the critic may read and the actor never does. M is the forest's tree capacity.
CRITIC_QUANTITIES = {
    "obs": "[B, 75] the observation the actor reads (raw: LiDAR is range / 10 m)",
    "clearance": "[B] metres from the robot's edge to the nearest obstacle surface (trunk or wall); < 0 touching",
    "tree_clearance": "[B] metres from the robot's edge to the nearest trunk",
    "wall_clearance": "[B] metres from the robot's edge to the nearest wall",
    "nearest_tree": "[B, 2] the nearest trunk's centre in the body frame (m; x forward, y left)",
    "trees": "[B, M, 2] every trunk centre in the body frame (m)",
    "tree_mask": "[B, M] 1 for a real trunk, 0 for padding",
    "goal_dist": "[B] metres to the goal",
    "waypoints": "[B, 10, 2] the planner's waypoints in the body frame (m); ppo-privileged only",
}
