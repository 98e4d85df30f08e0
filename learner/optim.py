"""Optimizers over the one flat parameter vector the learner holds.

``SharedRMSProp`` is the A3C paper's RMSProp (Mnih et al. 2016, section 8): one set of
statistics shared by every worker's gradients, with epsilon inside the square root:

    g <- alpha * g + (1 - alpha) * d^2,     theta <- theta - lr * d / sqrt(g + eps)

``Adam`` is Kingma & Ba's, bias-corrected, identical to ``torch.optim.Adam`` with default
betas. Both are a handful of in-place ops on one tensor, so a step costs the same for any
model size, and creating them does not pull in torch.compile machinery (the first
``torch.optim`` optimizer in a process imports torch._dynamo, close to a second here).
"""

from __future__ import annotations

import math
from typing import Any

import torch


class SharedRMSProp:
    """RMSProp with epsilon inside the square root, as in the A3C paper (and TensorFlow's), or
    outside it (``eps_inside=False``: ``d / (sqrt(g) + eps)``, as ``torch.optim.RMSprop``)."""

    def __init__(self, numel: int, alpha: float, eps: float, eps_inside: bool = True,
                 device: torch.device | None = None):
        self.alpha = alpha
        self.eps = eps
        self.eps_inside = eps_inside
        self.square_avg = torch.zeros(numel, device=device)
        self.steps = 0
        self._tmp = torch.empty(numel, device=device)

    def step(self, param: torch.Tensor, grad: torch.Tensor, lr: float,
             scale: float = 1.0) -> None:
        """One step on ``scale * grad`` (a clipped gradient, without writing it scaled)."""
        self.square_avg.mul_(self.alpha).addcmul_(grad, grad,
                                                  value=(1.0 - self.alpha) * scale * scale)
        if self.eps_inside:  # a multiply by rsqrt: 0.3 ms of this step's 2.4 less than a
            # divide by sqrt on a Pong model's 1.2M parameters (one core, AVX2)
            torch.add(self.square_avg, self.eps, out=self._tmp).rsqrt_()
            param.addcmul_(grad, self._tmp, value=-lr * scale)
        else:
            torch.sqrt(self.square_avg, out=self._tmp).add_(self.eps)
            param.addcdiv_(grad, self._tmp, value=-lr * scale)
        self.steps += 1

    def state_dict(self) -> dict[str, Any]:
        return {"kind": "rmsprop", "square_avg": self.square_avg, "steps": self.steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.square_avg.copy_(state["square_avg"])
        self.steps = int(state["steps"])


class Adam:
    """Adam with bias correction (betas 0.9, 0.999)."""

    def __init__(self, numel: int, eps: float, betas: tuple[float, float] = (0.9, 0.999),
                 device: torch.device | None = None):
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.exp_avg = torch.zeros(numel, device=device)
        self.exp_avg_sq = torch.zeros(numel, device=device)
        self.steps = 0
        self._tmp = torch.empty(numel, device=device)

    def step(self, param: torch.Tensor, grad: torch.Tensor, lr: float,
             scale: float = 1.0) -> None:
        """One step on ``scale * grad`` (a clipped gradient, without writing it scaled)."""
        self.steps += 1
        if scale == 1.0:
            self.exp_avg.lerp_(grad, 1.0 - self.beta1)
        else:
            self.exp_avg.mul_(self.beta1).add_(grad, alpha=(1.0 - self.beta1) * scale)
        self.exp_avg_sq.mul_(self.beta2).addcmul_(grad, grad,
                                                  value=(1.0 - self.beta2) * scale * scale)
        bias1 = 1.0 - self.beta1 ** self.steps
        bias2 = 1.0 - self.beta2 ** self.steps
        torch.sqrt(self.exp_avg_sq, out=self._tmp).div_(math.sqrt(bias2)).add_(self.eps)
        param.addcdiv_(self.exp_avg, self._tmp, value=-lr / bias1)

    def state_dict(self) -> dict[str, Any]:
        return {"kind": "adam", "exp_avg": self.exp_avg, "exp_avg_sq": self.exp_avg_sq,
                "steps": self.steps}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.steps = int(state["steps"])


Optimizer = SharedRMSProp | Adam


def make_optimizer(name: str, numel: int, *, rms_alpha: float, rms_eps: float,
                   adam_eps: float, rms_eps_inside: bool = True,
                   device: torch.device | None = None) -> Optimizer:
    """The learner's optimizer by name ('rmsprop' or 'adam'), its statistics on ``device``."""
    if name == "adam":
        return Adam(numel, adam_eps, device=device)
    return SharedRMSProp(numel, rms_alpha, rms_eps, rms_eps_inside, device=device)


def slice_state(state: dict[str, Any], lo: int, hi: int) -> dict[str, Any]:
    """An optimizer's state for the slice [lo, hi) of the flat vector (a learner shard's)."""
    return {k: v[lo:hi].clone() if isinstance(v, torch.Tensor) else v for k, v in state.items()}


def join_states(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The whole vector's optimizer state from its shards' slices, in order (the step count is
    the first's, the head's)."""
    first = parts[0]
    return {k: torch.cat([p[k].cpu() for p in parts]) if isinstance(v, torch.Tensor) else v
            for k, v in first.items()}
