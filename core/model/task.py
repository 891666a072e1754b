"""Task decomposition as data (paper eq. 1 and 14; docs/model.md 'Task decomposition').

A TOML file lists the subtasks in order with their active primary contacts and the
properties first estimated in each; it is validated against ``schemas/task.schema.json`` and
then checked for meaning (every needed property estimated earlier, every estimate producible
by the subtask's contacts). A malformed file raises :class:`TaskFileError` naming the entry.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema

from propid.core.errors import TaskFileError
from propid.core.model.properties import Contact
from propid.core.model.regressors import DERIVED, MODELS


@dataclass(frozen=True)
class SubtaskSpec:
    """One subtask: ``index`` 1-based; ``fitted`` are the contacts whose unknowns are
    estimated here (R²/χ² or σ test), ``checked`` those fully known (residual test)."""

    index: int
    name: str
    contacts: tuple[Contact, ...]
    estimates: tuple[str, ...]
    fitted: tuple[Contact, ...]
    checked: tuple[Contact, ...]

    @property
    def has_contact(self) -> bool:
        return bool(self.contacts)


@dataclass(frozen=True)
class TaskDecomposition:
    """An ordered sequence of subtasks (paper eq. 1)."""

    name: str
    description: str
    subtasks: tuple[SubtaskSpec, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the same shape as the task file)."""
        return {
            "name": self.name,
            "description": self.description,
            "subtask": [
                {
                    "index": s.index,
                    "name": s.name,
                    "contacts": [c.value for c in s.contacts],
                    "estimates": list(s.estimates),
                }
                for s in self.subtasks
            ],
        }

    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.subtasks)

    def only_adds_contacts(self, i: int) -> bool:
        """Subtask ``i + 1`` (0-based) keeps every contact of subtask ``i`` and adds some, as
        2-contact insertion does to 1-contact insertion: its data also fit subtask ``i``."""
        subs = self.subtasks
        return (
            i + 1 < len(subs)
            and bool(subs[i].contacts)
            and set(subs[i].contacts) <= set(subs[i + 1].contacts)
        )

    @cached_property
    def contactful(self) -> tuple[bool, ...]:
        """Per subtask (0-based): it has contacts."""
        return tuple(s.has_contact for s in self.subtasks)

    def next_contact_subtask(self, i: int) -> int | None:
        """The first subtask with contacts after ``i`` (0-based), None if there is none."""
        return self._next_contact[i]

    def first_contact_subtask(self) -> int:
        """The first subtask with contacts (0-based): where a new cycle starts."""
        return self.contactful.index(True)

    def release_after(self, i: int) -> int | None:
        """The contact-free subtask that ends subtask ``i``'s run when nothing is left to
        estimate before it (contact subtasks without estimates skipped), or None."""
        return self._release[i]

    @cached_property
    def _next_contact(self) -> tuple[int | None, ...]:
        n, has = len(self.subtasks), self.contactful
        return tuple(next((j for j in range(i + 1, n) if has[j]), None) for i in range(n))

    @cached_property
    def _release(self) -> tuple[int | None, ...]:
        subs, has = self.subtasks, self.contactful
        out: list[int | None] = []
        for i in range(len(subs)):
            j = i + 1
            while j < len(subs) and has[j] and not subs[j].estimates:
                j += 1
            out.append(j if j < len(subs) and not has[j] else None)
        return tuple(out)


def _schema() -> dict[str, Any]:
    text = resources.files("propid.schemas").joinpath("task.schema.json").read_text()
    return json.loads(text)


def _entry(err: jsonschema.ValidationError) -> str:
    path = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err.absolute_path)
    return path.lstrip(".") or "<top level>"


def parse_task(data: dict[str, Any], source: str = "<task>") -> TaskDecomposition:
    """Validate a task mapping (schema, then meaning) and build the decomposition."""
    validator = jsonschema.Draft202012Validator(_schema())
    errors = sorted(validator.iter_errors(data), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        raise TaskFileError(f"{source}: entry {_entry(e)}: {e.message}")
    known: set[str] = set()
    specs: list[SubtaskSpec] = []
    seen: set[str] = set()
    for i, st in enumerate(data["subtask"]):
        where = f"{source}: entry subtask[{i}] ({st['name']!r})"
        if st["name"] in seen:
            raise TaskFileError(f"{where}: duplicate subtask name")
        seen.add(st["name"])
        contacts = tuple(Contact(c) for c in st["contacts"])
        wanted = tuple(st["estimates"])
        if not contacts and wanted:
            raise TaskFileError(f"{where}: estimates {list(wanted)} without any contact")
        again = sorted(set(wanted) & known)
        if again:
            raise TaskFileError(f"{where}: {again} already estimated by an earlier subtask")
        fitted, checked, produced = [], [], set()
        for c in contacts:
            m = MODELS[c]
            mine = set(m.estimates) & set(wanted)
            if mine:
                if mine != set(m.estimates):
                    missing = sorted(set(m.estimates) - mine)
                    raise TaskFileError(f"{where}: contact {c.value} also estimates {missing}")
                lacking = sorted(set(m.needs) - known)
                if lacking:
                    raise TaskFileError(
                        f"{where}: contact {c.value} needs {lacking} estimated earlier"
                    )
                fitted.append(c)
                produced |= mine
            else:
                lacking = sorted(set(m.residual_needs) - known)
                if lacking:
                    raise TaskFileError(
                        f"{where}: contact {c.value} is not fitted here and needs {lacking} "
                        "estimated earlier"
                    )
                checked.append(c)
        for key in wanted:
            if key in produced:
                continue
            if key in DERIVED and set(DERIVED[key][0]) <= known | produced:
                produced.add(key)
                continue
            raise TaskFileError(f"{where}: no contact of this subtask estimates {key!r}")
        known |= produced
        specs.append(
            SubtaskSpec(i + 1, st["name"], contacts, wanted, tuple(fitted), tuple(checked))
        )
    if specs[0].has_contact:
        raise TaskFileError(f"{source}: entry subtask[0]: the first subtask must be contact-free")
    return TaskDecomposition(data["name"], data.get("description", ""), tuple(specs))


#: Where the packaged default task lives (package, resource), as archives name it.
DEFAULT_TASK = ("propid.core.model", "tasks/peg_in_hole.toml")


def default_task_text() -> str:
    """The packaged default task file's TOML text."""
    return resources.files(DEFAULT_TASK[0]).joinpath(DEFAULT_TASK[1]).read_text()


def load_task(path: str | Path | None = None) -> TaskDecomposition:
    """Load a task file (TOML); ``None`` → the packaged ``core/model/tasks/peg_in_hole.toml``."""
    if path is None:
        text = default_task_text()
        source = "peg_in_hole.toml"
    else:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise TaskFileError(f"{p}: cannot read task file: {exc}") from exc
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TaskFileError(f"{source}: not valid TOML: {exc}") from exc
    return parse_task(data, source)
