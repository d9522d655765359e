"""The shipped example profile (``kkanbu/profiles/example.json``) and its loader."""

from __future__ import annotations

import json
from importlib import resources
from typing import TYPE_CHECKING

from .models import ImportResult

if TYPE_CHECKING:
    from .store import KkanbuStore

EXAMPLE_NAME = "example"


def example_data() -> dict:
    return json.loads(resources.files("kkanbu").joinpath("profiles/example.json").read_text("utf-8"))


def load_example(store: "KkanbuStore", name: str = EXAMPLE_NAME) -> ImportResult:
    """Load the example researcher profile as profile ``name`` (``nodrift kkanbu load-example``);
    ``ProfileExistsError`` when it is already there."""
    return store.import_(example_data(), name=name)
