"""What an expert-layer plugin sees of one step: the keys of its ``quantities`` dict (float32, ONE env).

Plain data, no JAX, so the lab's JAX-free plugin API document (navlab.lab.plugin_api) reads the same
table that navlab.sim.expert.expert_quantities fills. The expert is privileged: it sees the trees.
"""

EXPERT_QUANTITIES = {
    "obs": "[75] the observation the student will see at this step",
    "command": "[3] the expert's command before any layer (vx, vy, vyaw)",
    "pose": "[3] the robot's world pose (x m, y m, yaw rad)",
    "goal_dist": "[] metres to the goal", "goal_bearing": "[] radians to the goal in the body frame (+ = left)",
    "nearest_dist": "[] clearance to the nearest tree: centre distance minus tree and robot radii (m; ≤ 0 is "
                    "contact; 1000 when there is none)",
    "nearest_bearing": "[] radians to that tree in the body frame (0 = straight ahead, + = left)",
    "trees_body": "[M, 2] every tree centre in the body frame (x forward, y left; m)",
    "tree_mask": "[M] 1 for a real tree, 0 for padding",
}
