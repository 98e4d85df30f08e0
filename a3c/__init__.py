"""Shared code of every process: config, models, losses, wire, checkpoints, CLI."""

from typing import Any

__all__ = ["train", "load_policy"]


def __getattr__(name: str) -> Any:
    """``from a3c import train, load_policy`` (imported on first use: the CLI's light
    modules, which import this package, stay free of torch)."""
    if name in ("train", "load_policy", "Policy", "TrainResult", "TrainError"):
        from a3c.app import api  # start-up cost: the CLI's light modules import this package

        return getattr(api, name)
    raise AttributeError(f"module 'a3c' has no attribute {name!r}")
