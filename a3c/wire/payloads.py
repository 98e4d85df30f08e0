"""What each payload carries: the tensors of gradients, rollouts and transitions, with their
dtypes and shapes, checked by the learner rules before anything touches the model.

The worker agents build these dicts (workers/agents.py); keeping the schema here, beside
neither half, means a new rollout-based algorithm validates its payload with
``check_rollout`` instead of inheriting it from PPO.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from a3c.wire.protocol import Message, ProtocolError, require

# rollouts: per step and env [T, N]; see a3c.losses for what each means
ROLLOUT_STEP_FIELDS = ("actions", "logp", "values", "rewards", "terminated", "dones", "mask")
# transitions: [T, N] between T+1 observations per env (see learner.replay)
TRANSITION_FIELDS = ("rewards", "terminated", "dones", "mask")


# the largest magnitude a continuous action may have on the wire: a Gaussian sample is near
# its mean, and anything this far out is a forgery or a diverged policy
MAX_ABS_ACTION = 1e6


@dataclass(frozen=True)
class ActionSpec:
    """How one env's stored actions travel (a3c.nn.heads makes one per head): their shape per
    env, their dtype, and for integer actions the exclusive upper bound of each component."""

    shape: tuple[int, ...] = ()
    dtype: str = "int64"
    high: np.ndarray | None = None  # int actions: each in [0, high); None: float, finite

    def check(self, actions: np.ndarray) -> None:
        """ProtocolError unless every action is in range (shapes are checked by ``require``)."""
        if not actions.size:
            return
        if self.high is None:
            if np.abs(actions).max() > MAX_ABS_ACTION:
                raise ProtocolError("body", f"actions beyond +/-{MAX_ABS_ACTION:g}")
        elif actions.min() < 0 or (actions >= self.high).any():
            raise ProtocolError("body", f"actions outside [0, {_bounds(self.high)})")


def _bounds(high: np.ndarray) -> str:
    return str(int(high)) if high.ndim == 0 else str(high.tolist())


def discrete_actions(n: int) -> ActionSpec:
    """The spec of a Discrete(n) space's actions (dqn, qlearn)."""
    return ActionSpec((), "int64", np.array(n))


@dataclass(frozen=True)
class RolloutSchema:
    """The shapes a rollout must have for one model and env."""

    obs_shape: tuple[int, ...]
    obs_dtype: str
    actions: ActionSpec
    lstm_size: int = 0  # > 0: the LSTM state at the chunk's start travels as h0, c0 [N, size]
    bootstrap_obs: bool = False  # the observation after the last step travels as last_obs


def check_gradients(msg: Message, numel: int) -> None:
    """A flat float32 gradient of the model's size."""
    require(msg, {"grad": (numel,)}, {"grad": "float32"})


def check_rollout(msg: Message, schema: RolloutSchema) -> tuple[int, int]:
    """Raise ProtocolError unless ``msg`` is a rollout of this schema; returns (T, N)."""
    obs = msg.tensors.get("obs")
    if obs is None or obs.ndim != 2 + len(schema.obs_shape):
        raise ProtocolError("shape", "a rollout needs obs [T, N, *obs_shape]")
    t_len, n = obs.shape[:2]
    if t_len < 1 or n < 1:
        raise ProtocolError("shape", "an empty rollout")
    shapes: dict[str, tuple[int, ...]] = {
        "obs": (t_len, n, *schema.obs_shape), "last_value": (n,),
        **{k: (t_len, n) for k in ROLLOUT_STEP_FIELDS},
        "actions": (t_len, n, *schema.actions.shape)}
    dtypes = {"obs": schema.obs_dtype, "actions": schema.actions.dtype, "last_value": "float32",
              **{k: "float32" for k in ROLLOUT_STEP_FIELDS if k != "actions"}}
    if schema.lstm_size:
        shapes.update({"h0": (n, schema.lstm_size), "c0": (n, schema.lstm_size)})
        dtypes.update({"h0": "float32", "c0": "float32"})
    if schema.bootstrap_obs:
        shapes["last_obs"] = (n, *schema.obs_shape)
        dtypes["last_obs"] = schema.obs_dtype
    require(msg, shapes, dtypes)
    _check_mask(msg.tensors["mask"])
    schema.actions.check(msg.tensors["actions"])
    return t_len, n


def check_transitions(msg: Message, obs_shape: tuple[int, ...], obs_dtype: str,
                      actions_spec: ActionSpec) -> tuple[int, int]:
    """Raise ProtocolError unless ``msg`` is a transitions chunk; returns (T, N)."""
    actions = msg.tensors.get("actions")
    if actions is None or actions.ndim < 2 or 0 in actions.shape[:2]:
        raise ProtocolError("shape", "transitions need actions [T, N, ...]")
    t_len, n = actions.shape[:2]
    require(msg, {"obs": (t_len + 1, n, *obs_shape), "first": (t_len + 1, n),
                  "actions": (t_len, n, *actions_spec.shape),
                  **{k: (t_len, n) for k in TRANSITION_FIELDS}},
            {"obs": obs_dtype, "first": "bool", "actions": actions_spec.dtype,
             **{k: "float32" for k in TRANSITION_FIELDS}})
    _check_mask(msg.tensors["mask"])
    actions_spec.check(actions)
    return t_len, n


def _check_mask(mask: np.ndarray) -> None:
    if not np.isin(mask, (0.0, 1.0)).all():
        raise ProtocolError("body", "mask must hold only 0 and 1")

