"""The learner's SIGINT/SIGTERM handler: what a signal does at each point of a stopping run."""

from __future__ import annotations

import os
import signal
from types import SimpleNamespace

import pytest

from learner.main import _install_signal_handlers


class Stop:
    def __init__(self, reason: str | None) -> None:
        self.reason = reason

    def request(self, reason: str) -> None:
        self.reason = reason


@pytest.fixture
def restore_handlers():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def test_the_first_signal_stops_a_running_run_gracefully(restore_handlers):
    server = SimpleNamespace(stop=Stop(None))
    signals = _install_signal_handlers(server)  # type: ignore[arg-type]
    os.kill(os.getpid(), signal.SIGTERM)
    assert server.stop.reason == "interrupted" and not signals.skip_evaluation


def test_a_signal_while_a_run_stops_for_its_budget_skips_the_evaluation_not_the_summary(
        restore_handlers):
    # e.g. a tuner pruning a run as its budget runs out: no exception in the checkpoint write
    server = SimpleNamespace(stop=Stop("budget"))
    signals = _install_signal_handlers(server)  # type: ignore[arg-type]
    os.kill(os.getpid(), signal.SIGTERM)
    os.kill(os.getpid(), signal.SIGINT)
    assert signals.skip_evaluation and server.stop.reason == "budget"


def test_a_signal_during_the_final_evaluation_ends_it(restore_handlers):
    server = SimpleNamespace(stop=Stop("target"))
    signals = _install_signal_handlers(server)  # type: ignore[arg-type]
    signals.interruptible = True
    with pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), signal.SIGINT)
