"""Environments from spec strings.

``make_env(spec)`` gives one ready gymnasium env; ``make_vec_env(spec, n)`` gives n of them as
one vector env, using the env's own vectorized implementation where gymnasium has one
(CartPole) and a SyncVectorEnv otherwise. Every vector env here autoresets in NEXT_STEP mode:
the step that ends an episode returns the real final observation, and the following step
resets that env (the rollout masks that reset step out of the loss).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode

from a3c.errors import UserError


@dataclass
class EnvInfo:
    """What the learner needs to know about an env without stepping it."""

    observation_space: gym.Space
    action_space: gym.Space
    reward_threshold: float | None
    max_episode_steps: int | None


def check_spec(spec: str) -> gym.envs.registration.EnvSpec:
    try:
        return gym.spec(spec)
    except gym.error.Error as e:
        raise UserError(f"unknown env {spec!r}: {e}") from None


def make_env(spec: str, **kwargs: Any) -> gym.Env:
    """One env for ``spec`` (a registered gymnasium id) with its standard preprocessing."""
    check_spec(spec)
    try:
        return gym.make(spec, **kwargs)
    except TypeError as e:
        raise UserError(f"bad --env-kwargs for {spec}: {e}") from None


def make_vec_env(spec: str, num_envs: int,
                 env_kwargs: dict[str, Any] | None = None) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``spec`` as one NEXT_STEP-autoresetting vector env (not reset)."""
    kwargs = dict(env_kwargs or {})
    s = check_spec(spec)
    try:
        if s.vector_entry_point is not None:
            venv = gym.make_vec(spec, num_envs=num_envs, vectorization_mode="vector_entry_point",
                                **kwargs)
        else:
            venv = gym.vector.SyncVectorEnv(
                [lambda: make_env(spec, **kwargs) for _ in range(num_envs)],
                autoreset_mode=AutoresetMode.NEXT_STEP)
    except TypeError as e:
        raise UserError(f"bad --env-kwargs for {spec}: {e}") from None
    mode = venv.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if mode != AutoresetMode.NEXT_STEP:
        raise RuntimeError(f"{spec}: vector env autoresets in {mode}, expected NEXT_STEP")
    return venv


def env_info(spec: str, env_kwargs: dict[str, Any] | None = None) -> EnvInfo:
    """Spaces and thresholds of ``spec`` (builds one env, never steps it)."""
    s = check_spec(spec)
    env = make_env(spec, **(env_kwargs or {}))
    try:
        return EnvInfo(env.observation_space, env.action_space, s.reward_threshold,
                       s.max_episode_steps)
    finally:
        env.close()
