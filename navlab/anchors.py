"""The five paradigm streams and their anchor configurations (the parent of every first card).

Each stream has a paper-scale anchor (ARCHITECTURE.md §4, paper appendix B) and a small one that
trains in minutes on a CPU; a workspace's parent names one as ``anchor:<stream>`` or
``anchor:<stream>@small``. Trainer fields are overrides of the paradigm's defaults.
"""

from __future__ import annotations

from navlab.workspace import DatasetSpec, ExperimentConfig, WorkspaceError

STREAMS = {
    "pil-control": "pil-control",
    "pil-trajectory": "pil-trajectory",
    "iql": "iql",
    "ppo": "ppo",
    "ppo-privileged": "ppo-privileged",
}
PAPER_TRANSITIONS = 8_650_000
SMALL_TRANSITIONS = 60_000

# Steps and batch sizes of appendix B (paper) and of a CPU run of minutes (small).
_TRAINER = {
    ("pil-control", "paper"): {"steps": 600_000, "batch_size": 512},
    ("pil-control", "small"): {"steps": 3_000, "batch_size": 256, "warmup_steps": 300},
    ("pil-trajectory", "paper"): {"steps": 600_000, "batch_size": 1024},
    ("pil-trajectory", "small"): {"steps": 3_000, "batch_size": 256, "warmup_steps": 300},
    ("iql", "paper"): {"steps": 600_000, "batch_size": 256},
    ("iql", "small"): {"steps": 3_000, "batch_size": 256, "warmup_steps": 100},
    ("ppo", "paper"): {"total_steps": 500_000_000, "num_envs": 512},
    ("ppo", "small"): {"total_steps": 400_000, "num_envs": 64},
    ("ppo-privileged", "paper"): {"total_steps": 500_000_000, "num_envs": 512},
    ("ppo-privileged", "small"): {"total_steps": 400_000, "num_envs": 64},
}


def parse_anchor(ref: str) -> tuple[str, str]:
    """'anchor:ppo@small' -> ('ppo', 'small'); the scale defaults to 'paper'."""
    body = ref.removeprefix("anchor:")
    stream, _, scale = body.partition("@")
    scale = scale or "paper"
    if stream not in STREAMS or scale not in ("paper", "small"):
        raise WorkspaceError(f"unknown anchor {ref!r}; anchors are 'anchor:<stream>[@small]' with stream one of "
                             f"{', '.join(STREAMS)}")
    return stream, scale


def anchor_config(stream: str, scale: str = "paper") -> ExperimentConfig:
    """The anchor configuration of `stream` at `scale` ('paper' or 'small')."""
    stream, scale = parse_anchor(f"anchor:{stream}@{scale}")
    offline = STREAMS[stream] in ("pil-control", "pil-trajectory", "iql")
    transitions = PAPER_TRANSITIONS if scale == "paper" else SMALL_TRANSITIONS
    return ExperimentConfig(
        stream=stream,
        paradigm=STREAMS[stream],
        dataset=DatasetSpec(transitions=transitions if offline else 1000),
        trainer=dict(_TRAINER[(stream, scale)]),
    )
