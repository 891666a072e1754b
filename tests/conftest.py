"""Test tiers (pytest markers, declared in pyproject.toml).

``processes``: the test starts real propid processes — given automatically to every test that
uses the ``start_service`` fixture or a module marked so; ``slow``: long simulated batches;
``faults``, ``netns``: the fault-injection and network-namespace suites. ``make test-fast``
deselects all four; ``make test`` (the README's and CI's command) runs everything.
"""

from __future__ import annotations

import pytest

#: Fixtures that start real processes.
_PROCESS_FIXTURES = {"start_service"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if _PROCESS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.processes)
