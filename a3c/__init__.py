"""What every process shares, in layers (each imports only those beneath it; pyproject.toml's
import-linter contract): ``app`` (CLI, API, launcher, zygote, Ray backend) above ``learner``
and ``workers``, then ``acting``, then ``nn``, ``runs`` and ``losses``, then ``config``,
``wire``, ``envs`` and ``errors``."""

from typing import Any

__all__ = ["train", "load_policy", "tune"]


def __getattr__(name: str) -> Any:
    """``from a3c import train, load_policy, tune`` (imported on first use: the CLI's light
    modules, which import this package, stay free of torch)."""
    if name in ("train", "load_policy", "tune", "Policy", "TrainResult", "TuneResult",
                "TrainError"):
        from a3c.app import api  # start-up cost: the CLI's light modules import this package

        return getattr(api, name)
    raise AttributeError(f"module 'a3c' has no attribute {name!r}")
