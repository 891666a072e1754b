"""JSON Schemas (2020-12) of every propid message: ``<name>.schema.json`` in this package.

``load_schema("sample")`` returns the parsed schema; ``schema_names()`` lists what is here.
Add a message type by dropping ``<name>.schema.json`` beside the others.
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

_SUFFIX = ".schema.json"


def schema_names() -> list[str]:
    """Names of the schemas in this package, sorted (``raw_block``, ``sample``, ...)."""
    root = resources.files(__name__)
    return sorted(p.name[: -len(_SUFFIX)] for p in root.iterdir() if p.name.endswith(_SUFFIX))


@cache
def _load_text(name: str) -> str:
    path = resources.files(__name__).joinpath(name + _SUFFIX)
    if not path.is_file():
        raise KeyError(f"no schema {name!r}; known: {schema_names()}")
    return path.read_text(encoding="utf-8")


def load_schema(name: str) -> dict[str, Any]:
    """The schema ``name`` as a fresh dict (KeyError naming the known ones if absent)."""
    return json.loads(_load_text(name))


def schema_text(name: str) -> str:
    """The schema file's exact text (e.g. for an MCAP schema record)."""
    return _load_text(name)
