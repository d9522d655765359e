"""The streams' anchor configurations (the parent of every first card): each stream starts from its base
paradigm's anchor (`navlab.lab.streams`).

Each stream has a paper-scale anchor (docs/architecture.md §8; the paper's appendix B), a small one that
trains in minutes on a CPU, and a tiny one for tests (seconds of training; the evaluation sweep is
the pinned one at every scale). A workspace's parent names one as ``anchor:<stream>`` or
``anchor:<stream>@small`` / ``@tiny``. Trainer fields are overrides of the paradigm's defaults.
"""

from __future__ import annotations

from navlab.lab.streams import STREAMS  # stream -> its base paradigm, whose anchor it starts from
from navlab.lab.workspace import WITH_DATASET, DatasetSpec, ExperimentConfig, WorkspaceError
SCALES = ("paper", "small", "tiny")
TRANSITIONS = {"paper": 8_650_000, "small": 60_000, "tiny": 10_000}

# Steps and batch sizes of appendix B (paper) and of a CPU run of minutes (small).
_TRAINER = {
    ("pil-control", "paper"): {"steps": 600_000, "batch_size": 512},
    ("pil-control", "small"): {"steps": 3_000, "batch_size": 256, "warmup_steps": 300},
    ("pil-trajectory", "paper"): {"steps": 600_000, "batch_size": 1024},
    ("pil-trajectory", "small"): {"steps": 3_000, "batch_size": 256, "warmup_steps": 300},
    ("iql", "paper"): {"steps": 600_000, "batch_size": 256},
    ("iql", "small"): {"steps": 3_000, "batch_size": 256, "warmup_steps": 100},
    ("pil-control", "tiny"): {"steps": 300, "batch_size": 128, "warmup_steps": 30},
    ("pil-trajectory", "tiny"): {"steps": 300, "batch_size": 128, "warmup_steps": 30},
    ("iql", "tiny"): {"steps": 300, "batch_size": 128, "warmup_steps": 30},
    ("ppo", "tiny"): {"total_steps": 50_000, "num_envs": 32},
    ("ppo-privileged", "tiny"): {"total_steps": 50_000, "num_envs": 32},
    ("ppo", "paper"): {"total_steps": 500_000_000, "num_envs": 512},
    ("ppo", "small"): {"total_steps": 400_000, "num_envs": 64},
    ("ppo-privileged", "paper"): {"total_steps": 500_000_000, "num_envs": 512},
    ("ppo-privileged", "small"): {"total_steps": 400_000, "num_envs": 64},
    # DAgger (privileged-teacher distillation): BC on the expert's demonstrations, then rounds in
    # which the β-mixture of expert and student drives the privileged env and the expert (A* + Pure
    # Pursuit, privileged) labels every state the student visits; `steps` is each round's BC fit.
    # Paper scale follows PIL control's appendix-B network and batch; the appendix has no DAgger
    # table. β0 is 0.5, not Ross et al.'s 1: the first student is already BC on D_0, so a
    # pure-expert round would only add more expert states. Small trains in ~30 s on 2 CPU cores.
    ("dagger", "paper"): {"steps": 100_000, "batch_size": 512, "rounds": 5, "episodes_per_round": 512,
                          "beta0": 0.5},
    ("dagger", "small"): {"steps": 600, "batch_size": 256, "warmup_steps": 100, "rounds": 2,
                          "episodes_per_round": 16, "beta0": 0.5},
    ("dagger", "tiny"): {"steps": 100, "batch_size": 128, "warmup_steps": 10, "rounds": 1,
                         "episodes_per_round": 4, "beta0": 0.5},
}


# Demonstrations of every anchor that learns from them: the executed command carries Gaussian noise
# (std vx 0.3 m/s, vy 0, vyaw 0.5 rad/s) while labels stay the expert's (DART). On clean expert
# data a PIL-control student copies its own command history and drifts into trees (composite 34.0 at
# paper scale on an H100; 84.6 with this noise); PIL trajectory rose from 51.4 to 67.4 and DAgger from
# 45.6 to 83.6 with it (3 seeds each; benchmarks/README.md, "The anchor table at paper scale").
DART_NOISE = (0.3, 0.0, 0.5)
ANCHOR_ACTION_NOISE = {p: DART_NOISE for p in ("pil-control", "pil-trajectory", "iql", "dagger")}


def parse_anchor(ref: str) -> tuple[str, str]:
    """'anchor:ppo@small' -> ('ppo', 'small'); the scale defaults to 'paper'."""
    body = ref.removeprefix("anchor:")
    stream, _, scale = body.partition("@")
    scale = scale or "paper"
    if stream not in STREAMS or scale not in SCALES:
        raise WorkspaceError(f"unknown anchor {ref!r}; anchors are 'anchor:<stream>[@small|@tiny]' with stream one "
                             f"of {', '.join(STREAMS)}")
    return stream, scale


def anchor_config(stream: str, scale: str = "paper") -> ExperimentConfig:
    """The anchor configuration of `stream` at `scale` ('paper', 'small' or 'tiny')."""
    stream, scale = parse_anchor(f"anchor:{stream}@{scale}")
    paradigm = STREAMS[stream]
    offline = paradigm in WITH_DATASET
    transitions = TRANSITIONS[scale]
    return ExperimentConfig(
        stream=stream,
        paradigm=paradigm,
        dataset=DatasetSpec(transitions=transitions if offline else 1000,
                            action_noise=ANCHOR_ACTION_NOISE.get(paradigm, (0.0, 0.0, 0.0))),
        trainer=dict(_TRAINER[(paradigm, scale)]),
    )
