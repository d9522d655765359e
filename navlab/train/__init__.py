"""navlab's training core: shared trainer machinery and the offline trainers (BC, trajectory, IQL)."""
