"""Integration tier: real processes over real loopback sockets (seconds each; the longer ones
also marked slow)."""

from __future__ import annotations

from pathlib import Path

import pytest

HERE = Path(__file__).parent


def pytest_collection_modifyitems(items):
    # the hook sees every collected test: mark this folder's
    for item in (i for i in items if HERE in i.path.parents):
        item.add_marker(pytest.mark.integration)
