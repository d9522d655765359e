"""kkanbu — the research-taste oracle as a typed knowledge graph (library; knows nothing of MCP).

Start with ``KkanbuStore(path)``, then ``store.of_who(name)`` for a ``Profile``; every MCP tool maps
to one call on the store or the profile (docs/architecture.md §6, and the docstrings).
"""

from .config import KkanbuConfig
from .errors import *  # noqa: F401,F403
from .errors import KkanbuError
from .example import load_example
from .llm import (CallableGenerator, DeterministicGenerator, GenerationReply, GenerationRequest,
                  Generator, OpenAICompatGenerator, PresampledGenerator)
from .models import EdgeSpec, NodeSpec, NodeType, RelationType
from .profile import Profile
from .store import KkanbuStore

__all__ = ["KkanbuStore", "Profile", "KkanbuConfig", "KkanbuError", "load_example", "NodeSpec",
           "EdgeSpec", "NodeType", "RelationType", "Generator", "GenerationRequest",
           "GenerationReply", "CallableGenerator", "PresampledGenerator", "OpenAICompatGenerator",
           "DeterministicGenerator"]
