"""Small scale: the permutation-invariant set-encoder auxiliary (privileged PPO) vs its matched control.

    python benchmarks/designs/set_encoder_aux.py [--episodes 100] [--total-steps N] [--control-json J]

Writes benchmarks/results/design_set_encoder_aux.json (see privileged_ppo.py). One seed: indicative only.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from privileged_ppo import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main("set_encoder_aux", "permutation-invariant set-encoder auxiliary", "set_encoder_aux.py",
                          {"network.auxiliary": [{"name": "set-encoder", "weight": 0.1, "params": {"width": 64}}]}))
