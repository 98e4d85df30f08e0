"""Fixtures for every tier (the helpers they use are in tests/helpers.py)."""

from __future__ import annotations

import pytest

from tests.helpers import free_port


@pytest.fixture
def port() -> int:
    return free_port()
