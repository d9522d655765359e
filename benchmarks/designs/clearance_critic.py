"""Small scale: the critic-only nearest-obstacle clearance descriptor (privileged PPO) vs its matched control.

    python benchmarks/designs/clearance_critic.py [--episodes 100] [--total-steps N]

Writes benchmarks/results/design_clearance_critic.json (see privileged_ppo.py). One seed: indicative only.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from privileged_ppo import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main("clearance_critic", "critic-only nearest-obstacle clearance descriptor", "clearance_critic.py",
                          {"critic_features": [{"name": "nearest-clearance", "params": {"scale_m": 2.0}}]}))
