"""One flat buffer per parameter set.

The model's parameters (and their gradients) become views into one contiguous float32
tensor, so parameters and gradients go on the wire as one frame without a per-tensor loop,
arrive with one memcpy, and the learner's optimizer steps one tensor.

The buffers live on the model's device. On the CPU ``numpy()`` is a view; on a GPU (the
learner's ``--device cuda``) it is a copy into a host buffer, made on each call, and gradients
arrive through ``set_grad``.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import torch
from torch import nn


class FlatParams:
    """Rebinds ``model``'s parameters and gradients as views of two flat buffers."""

    def __init__(self, model: nn.Module):
        params = [p for p in model.parameters()]
        self.numel = sum(p.numel() for p in params)
        self.device = params[0].device if params else torch.device("cpu")
        self.data = torch.zeros(self.numel, dtype=torch.float32, device=self.device)
        self.grad = torch.zeros(self.numel, dtype=torch.float32, device=self.device)
        self.on_host = self.device.type == "cpu"
        # a GPU's parameters reach numpy through this (pinned, so the copy is one DMA)
        self.host = self.data if self.on_host else torch.empty(
            self.numel, dtype=torch.float32, pin_memory=torch.cuda.is_available())
        offset = 0
        for p in params:
            n = p.numel()
            self.data[offset:offset + n].copy_(p.data.reshape(-1))
            p.data = self.data[offset:offset + n].view_as(p)
            p.grad = self.grad[offset:offset + n].view_as(p)
            offset += n
        self.params = params

    def numpy(self) -> np.ndarray:
        """The parameters as numpy: a view on the CPU, else a fresh host copy (copy it
        before keeping it either way)."""
        if not self.on_host:
            self.host.copy_(self.data)
        return self.host.numpy()

    def grad_numpy(self) -> np.ndarray:
        """The gradients as a numpy view (no copy); workers' buffers are on the CPU."""
        if not self.on_host:
            raise RuntimeError("grad_numpy() is a view of a CPU buffer: use set_grad")
        return self.grad.numpy()

    def set_grad(self, grad: np.ndarray) -> None:
        """Copy a flat gradient (a worker's, or a combination of them) into the buffer."""
        if self.on_host:
            np.copyto(self.grad.numpy(), grad, casting="same_kind")
        else:
            self.grad.copy_(torch.from_numpy(np.ascontiguousarray(grad, np.float32)))

    def load(self, flat: np.ndarray) -> None:
        """Copy a received flat parameter vector in."""
        if self.on_host:
            np.copyto(self.data.numpy(), flat, casting="same_kind")
        else:
            self.data.copy_(torch.from_numpy(np.ascontiguousarray(flat, np.float32)))

    def zero_grad(self) -> None:
        """Zero the gradient buffer in place (the views must stay bound, so no set_to_none)."""
        self.grad.zero_()

    def views_intact(self) -> bool:
        """True while every parameter and gradient still lives in the flat buffers."""
        base, gbase = self.data.data_ptr(), self.grad.data_ptr()
        size = self.numel * 4
        return all(p.grad is not None
                   and 0 <= p.data_ptr() - base < size and 0 <= p.grad.data_ptr() - gbase < size
                   for p in self.params)


def model_signature(model: nn.Module, extra: dict | None = None) -> str:
    """A short hash of parameter names and shapes (plus ``extra``) naming the architecture."""
    layout = [[name, list(p.shape)] for name, p in model.named_parameters()]
    text = json.dumps({"params": layout, "extra": extra or {}}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
