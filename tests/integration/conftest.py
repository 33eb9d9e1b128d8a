"""Fixtures shared by the integration tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.integration.procs import ProcGroup


@pytest.fixture
def procs() -> Iterator[ProcGroup]:
    """The test's child processes, each stopped by PID at the end (the network fault tests, whose
    processes must stop before their namespaces go, define their own after the rig)."""
    group = ProcGroup()
    try:
        yield group
    finally:
        group.close()
