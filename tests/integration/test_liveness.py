"""Liveness settings that cannot fight each other, and patience that ends when it says."""

from __future__ import annotations

import re
import time

import pytest

from a3c.config.settings import validate
from a3c.errors import UserError
from tests.helpers import cli, config, free_port


def test_sync_timeout_must_be_shorter_than_heartbeat_timeout_for_synchronous_algos():
    for algo, extra in (("a2c", {}), ("ppo", {"asynchronous": False})):
        with pytest.raises(UserError, match="--sync-timeout .* must be shorter"):
            validate(config(algo=algo, sync_timeout=10.0, heartbeat_timeout=10.0, **extra))
        validate(config(algo=algo, sync_timeout=5.0, heartbeat_timeout=10.0, **extra))
    validate(config(algo="a3c", sync_timeout=10.0, heartbeat_timeout=10.0))  # not read
    validate(config(algo="a2c"))  # the defaults do not coincide


@pytest.mark.slow
def test_a_worker_gives_up_when_its_patience_ends():
    """--give-up-after 3 with the default request timeout and backoff (it took 22.6 s)."""
    t0 = time.monotonic()
    proc = cli("worker", "--connect", f"tcp://127.0.0.1:{free_port()}", "--give-up-after", "3",
               timeout=60)
    wall = time.monotonic() - t0
    assert proc.returncode == 2, proc.stderr
    waited = float(re.search(r"for ([\d.]+)s; giving up", proc.stderr).group(1))
    assert 2.9 <= waited <= 3.6, proc.stderr
    assert wall < 3.0 + 6.0  # and the process ends then (the rest is Python's start-up)
