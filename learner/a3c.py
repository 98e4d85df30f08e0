"""A3C's learner half: apply each worker's gradient the moment it arrives.

One optimizer over the flat parameter vector holds the statistics all workers share (the A3C
paper's shared RMSProp, see learner.optim). The rule never touches sockets; the server hands
it arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from a3c.config import TrainConfig
from a3c.models import ActorCritic
from a3c.params import FlatParams
from learner.optim import make_optimizer


@dataclass
class Applied:
    """The outcome of one gradient: applied or dropped, and why."""

    applied: bool
    staleness: int
    grad_norm: float = 0.0
    lr: float = 0.0
    reason: str = ""


def clip_grad_norm(grad: torch.Tensor, max_norm: float) -> float:
    """Scale ``grad`` in place to at most ``max_norm`` (0: no clipping); the norm before."""
    norm = float(torch.linalg.vector_norm(grad))
    if max_norm > 0 and norm > max_norm:
        grad.mul_(max_norm / (norm + 1e-6))
    return norm


class A3CRule:
    """Holds the global model and optimizer; one optimizer step per accepted gradient."""

    def __init__(self, model: ActorCritic, cfg: TrainConfig):
        self.model = model
        self.cfg = cfg
        self.flat = FlatParams(model)
        self.optimizer = make_optimizer(cfg.optimizer, self.flat.numel, rms_alpha=cfg.rms_alpha,
                                        rms_eps=cfg.rms_eps, adam_eps=cfg.adam_eps)
        self.version = 0

    @property
    def numel(self) -> int:
        return self.flat.numel

    def params(self) -> np.ndarray:
        """The current flat parameters (a view: copy before the next step if kept)."""
        return self.flat.numpy()

    def learning_rate(self, progress: float) -> float:
        """Linear annealing to 0 over the step budget (``progress`` in [0, 1])."""
        if not self.cfg.lr_anneal:
            return self.cfg.lr
        return self.cfg.lr * max(0.0, 1.0 - progress)

    def apply(self, grad: np.ndarray, version: int, progress: float) -> Applied:
        """Apply a flat gradient computed at parameter ``version`` unless it is too stale."""
        staleness = self.version - version
        if staleness < 0:
            return Applied(False, staleness, reason="future")
        if staleness > self.cfg.max_staleness:
            return Applied(False, staleness, reason="stale")
        np.copyto(self.flat.grad_numpy(), grad)
        norm = clip_grad_norm(self.flat.grad, self.cfg.max_grad_norm)
        lr = self.learning_rate(progress)
        # Updating the flat buffer in place moves every model parameter (they are views).
        with torch.no_grad():
            self.optimizer.step(self.flat.data, self.flat.grad, lr)
        self.version += 1
        return Applied(True, staleness, norm, lr)

    def state_dict(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "version": self.version}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.version = int(state["version"])
