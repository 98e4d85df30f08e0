"""``a3c export``: a trained policy out of Python, as ONNX (onnxruntime, TensorRT, a browser)
or TorchScript (libtorch, C++).

The exported graph is one step of the model, batched:

    inputs   the observation (``obs``, or one input per key of a Dict or Tuple observation,
             named as ``envs.spaces`` names its leaves: ``pos``, ``task.0``; the action mask
             is ``action_mask``, and forbidden actions come out at -1e9), then ``h`` and ``c``
             (the LSTM state, zeros at an episode's start) for a recurrent policy
    outputs  ``logits`` (Discrete, MultiDiscrete side by side, MultiBinary), or ``mean`` and
             ``log_std`` (Box; a squashed policy's mean is before the tanh), or ``q_values``
             (dqn); then ``value``; then ``h_out`` and ``c_out`` for a recurrent policy

Every input and output has a leading batch axis of any size. Each input has the dtype of its
space (an image uint8, a Discrete int64, a MultiBinary int8, a Box its own).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from a3c.acting.episodes import load_model
from a3c.errors import UserError
from a3c.nn.heads import GaussianHead
from a3c.nn.models import ActorCritic, Model, QNetwork
from envs import env_info
from envs.spaces import PackedBox

OPSET = 17


class Step(nn.Module):
    """One batched step of a model with named, typed inputs and outputs (see the module)."""

    def __init__(self, model: Model, space: gym.Space):
        super().__init__()
        if not isinstance(model, ActorCritic | QNetwork):
            raise UserError(f"a3c export takes actor-critics and Q networks, not "
                            f"{type(model).__name__} (qlearn's table: read it from the "
                            f"checkpoint)")
        self.model = model
        self.space = space
        self.leaves = list(space.leaves) if isinstance(space, PackedBox) else []
        self.recurrent = bool(getattr(model, "recurrent", False))
        head = model.policy if isinstance(model, ActorCritic) else None
        self.gaussian = isinstance(head, GaussianHead)

    def input_names(self) -> list[str]:
        names = [leaf.name for leaf in self.leaves] or ["obs"]
        return names + (["h", "c"] if self.recurrent else [])

    def output_names(self) -> list[str]:
        if isinstance(self.model, QNetwork):
            head = ["q_values"]
        else:
            head = ["mean", "log_std"] if self.gaussian else ["logits"]
        return head + ["value"] + (["h_out", "c_out"] if self.recurrent else [])

    def examples(self, batch: int = 2) -> tuple[torch.Tensor, ...]:
        """Inputs of the right shapes and dtypes (a sampled observation per row)."""
        if self.leaves:
            assert isinstance(self.space, PackedBox)
            self.space.structure.seed(0)
            unpacked = self.space.unpack(np.stack([self.space.pack(self.space.structure.sample())
                                                   for _ in range(batch)]))
            obs = [torch.from_numpy(np.ascontiguousarray(unpacked[leaf.name]).astype(
                leaf_dtype(self.space, leaf.name))) for leaf in self.leaves]
        else:
            self.space.seed(0)
            obs = [torch.from_numpy(np.stack([self.space.sample() for _ in range(batch)]))]
        if isinstance(self.model, ActorCritic) and self.recurrent:
            size = self.model.lstm_size
            obs += [torch.zeros(batch, size), torch.zeros(batch, size)]
        return tuple(obs)

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        n = len(self.leaves) or 1
        if self.leaves:
            dtype = torch.uint8 if self.space.dtype == np.uint8 else torch.float32
            obs = torch.cat([x.reshape(x.shape[0], -1).to(dtype) for x in inputs[:n]], -1)
        else:
            obs = inputs[0]
        state = (inputs[n], inputs[n + 1]) if self.recurrent else None
        scores, value, next_state = self.model.step(obs, state)
        head = self.model.policy if isinstance(self.model, ActorCritic) else None
        if isinstance(head, GaussianHead):
            mean, log_std = head._split(scores)
            out: tuple[torch.Tensor, ...] = (mean, log_std)
        else:
            out = (scores,)
        out = (*out, value)
        if self.recurrent:
            assert next_state is not None
            out = (*out, *next_state)
        return out


def leaf_dtype(space: PackedBox, name: str) -> np.dtype:
    """The dtype an exported input of leaf ``name`` takes: its space's."""
    sub: Any = space.structure
    for key in next(leaf.path for leaf in space.leaves if leaf.name == name):
        sub = sub[key]
    return np.dtype(sub.dtype)


def export(checkpoint: str, *, onnx: str | None = None, torchscript: str | None = None,
           env: str | None = None) -> Step:
    """Write the policy of ``checkpoint`` as ONNX and/or TorchScript; the exported module."""
    if not onnx and not torchscript:
        raise UserError("say what to write: --onnx FILE and/or --torchscript FILE")
    model, cfg, _ = load_model(checkpoint, env)
    info = env_info(env or cfg.env, cfg.env_kwargs)
    step = Step(model.cpu().eval(), info.observation_space).eval()
    examples = step.examples()
    names = step.input_names()
    if onnx:
        _need("onnx", "export")
        Path(onnx).parent.mkdir(parents=True, exist_ok=True)
        axes = {name: {0: "batch"} for name in names + step.output_names()}
        with warnings.catch_warnings():
            # the TorchScript-based exporter: its graph of these models is what onnxruntime
            # runs; the torch.export-based one needs onnxscript and takes 5 s for the same
            warnings.simplefilter("ignore")
            torch.onnx.export(step, examples, onnx, input_names=names,
                              output_names=step.output_names(), dynamic_axes=axes,
                              opset_version=OPSET, dynamo=False)
    if torchscript:
        Path(torchscript).parent.mkdir(parents=True, exist_ok=True)
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.jit.trace(step, examples, check_trace=False).save(torchscript)
    return step


def _need(module: str, extra: str) -> None:
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise UserError(f"exporting ONNX needs the {module} package: pip install "
                        f"'a3c-zmq[{extra}]'")
