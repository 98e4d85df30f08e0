"""Unit tier: numerics against slow references, rules, protocol, registries and env families
(seconds, no processes beyond a learner served in a thread)."""

from __future__ import annotations

from pathlib import Path

import pytest

from learner.a3c import A3CRule
from tests.helpers import FakeWorker, serving

HERE = Path(__file__).parent


def pytest_collection_modifyitems(items):
    # the hook sees every collected test: mark this folder's
    for item in (i for i in items if HERE in i.path.parents):
        item.add_marker(pytest.mark.unit)


@pytest.fixture
def server(tmp_path, port):
    yield from serving(tmp_path, port, A3CRule, total_steps=10**9)


@pytest.fixture
def worker(server):
    w = FakeWorker(server.reporter.endpoint)
    yield w
    w.close()


