"""navlab's exceptions: `NavlabError` is the root of every error navlab raises on purpose, in both
layers (the lab layer's errors derive from it). Messages quote the bad value and say what would be
valid: an LLM agent reads them."""


class NavlabError(Exception):
    """Base class of every error navlab raises on purpose."""


class ConfigError(NavlabError, ValueError):
    """A configuration value is outside its valid range."""


class DensityError(ConfigError):
    """An obstacle density is outside (0, 0.5] trees per square metre."""


class EpisodesError(ConfigError):
    """An episode count is not a positive integer."""


class UnknownBodyError(NavlabError, KeyError):
    """A body name is not in the body registry."""

    def __str__(self) -> str:  # KeyError would quote the message again
        return str(self.args[0]) if self.args else ""


class PolicyError(NavlabError, ValueError):
    """A policy function has the wrong signature or returns the wrong shape or dtype."""


class DatasetError(NavlabError, ValueError):
    """A dataset directory, manifest or chunk is missing, truncated or fails its hash check, or its
    arrays lack a key or have the wrong shape, dtype or size."""


class PlannerError(NavlabError):
    """The privileged planner could not produce what was asked (e.g. too few solvable episodes)."""


class Go1PolicyError(NavlabError):
    """The Go1 locomotion policy file is missing, truncated, corrupt, mis-shaped or fails its hash."""


class CommandRangeError(NavlabError, ValueError):
    """A velocity command is outside the envelope's ranges (vx [0, 1.5], vy [-0.6, 0.6], vyaw [-1.2, 1.2])."""


class TrainingError(NavlabError):
    """A training run or its checkpoints failed (the configuration and the data were valid)."""


class NonFiniteLossError(TrainingError, FloatingPointError):
    """The loss became NaN or infinite; the run stopped and the last good state was kept."""


class CheckpointError(TrainingError):
    """A checkpoint file is unreadable, corrupted or fails its content hash."""


class CheckpointMismatchError(CheckpointError):
    """A checkpoint was written for a different network or config than the one loading it."""
