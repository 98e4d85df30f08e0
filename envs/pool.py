"""Atari through EnvPool's C++ engine (``envpool:Pong-v5``): the atari family's games and
preprocessing, stepped in C++ for training.

A worker's envs are one EnvPool (synchronous, one thread: the worker's process is its core)
behind a gymnasium ``VectorEnv`` that autoresets in NEXT_STEP mode as the others do: the step
after an episode's end returns the next episode's first frame with reward 0. EnvPool does
the DeepMind preprocessing itself (30 no-op starts, frame skip 4 with a max over the last two
frames, grayscale, INTER_AREA resize, FIRE after resets, and for training end of life = end
of episode and rewards clipped to [-1, 1]); the playing-field crop (``crop``, as
``envs.atari``) keeps the same rows of a taller resize. Episode statistics are the real
scores over whole games (EnvPool's unclipped ``info["reward"]``, its ``info["terminated"]``).

Settings are EnvPool's ``-v5``: no sticky actions, the minimal action set, at most 27,000
agent steps (108,000 frames) a game. Single envs (evaluation, ``a3c play``, the spaces) are
ale-py's ``ALE/GAME-v5`` with the same settings through the atari family, so a policy trained
here is judged on the real emulator.
"""

from __future__ import annotations

import inspect
import re
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from a3c.errors import UserError
from envs import atari
from envs.families import Family, prefixed, register_family

SPEC = re.compile(r"^envpool:(?P<game>[A-Z][A-Za-z]*)-v5$")
# the atari family's settings that EnvPool has too (others would train on a different game),
# with the atari family's defaults
KWARGS = ("frame_stack", "noop_max", "episodic_life", "clip_rewards", "crop", "screen_size")
DEFAULTS = {k: p.default for k, p in inspect.signature(atari.make).parameters.items()
            if k in KWARGS}
MAX_STEPS = 27_000


def game(spec: str) -> str:
    """``Pong`` for ``envpool:Pong-v5``; a UserError for any other form."""
    m = SPEC.match(spec)
    if m is None:
        raise UserError(f"unknown envpool env {spec!r}: expected envpool:GAME-v5, e.g. "
                        "envpool:Pong-v5 (EnvPool's Atari games)")
    return m["game"]


def ale_id(spec: str) -> str:
    """``ALE/Pong-v5`` for ``envpool:Pong-v5``."""
    return f"ALE/{game(spec)}-v5"


def check_kwargs(spec: str, kwargs: dict[str, Any]) -> None:
    unknown = sorted(set(kwargs) - set(KWARGS))
    if unknown:
        raise UserError(f"bad --env-kwargs for {spec}: {', '.join(unknown)} (EnvPool's Atari "
                        f"takes {', '.join(KWARGS)})")


def make(spec: str, *, training: bool = True, **kwargs: Any) -> gym.Env:
    """One env: ale-py's ``ALE/GAME-v5`` with EnvPool's settings (evaluation, spaces)."""
    check_kwargs(spec, kwargs)
    env_id = ale_id(spec)
    atari.register()
    try:
        gym.spec(env_id)
    except gym.error.Error:
        raise UserError(f"unknown envpool env {spec!r}: ale-py has no {env_id}") from None
    return atari.make(env_id, training=training, repeat_action_probability=0.0,
                      max_num_frames_per_episode=4 * MAX_STEPS, **kwargs)


class PoolVector(gym.vector.VectorEnv):
    """``num_envs`` copies of a game in one EnvPool, as a NEXT_STEP-autoresetting vector env
    whose observations and spaces are those of ``make``'s env."""

    def __init__(self, spec: str, num_envs: int, training: bool = True, **kwargs: Any):
        probe = make(spec, training=training, **kwargs)  # checks the spec and the kwargs
        self.single_observation_space = probe.observation_space
        self.single_action_space = probe.action_space
        probe.close()
        self.num_envs = num_envs
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
        self.render_mode = None
        o = {**DEFAULTS, **kwargs}
        size = int(o["screen_size"])
        rows = atari.resolve_crop(ale_id(spec), o["crop"])
        # as envs.atari: resize so that the band is `size` rows, and keep it
        height, self.first = (size, 0) if rows is None else atari.crop_resize(rows, size)
        self.rows = size
        self.options: dict[str, Any] = {
            "task_id": f"{game(spec)}-v5", "num_envs": num_envs, "batch_size": num_envs,
            "num_threads": 1, "stack_num": max(1, int(o["frame_stack"] or 0)),
            "img_height": height, "img_width": size, "noop_max": int(o["noop_max"]),
            "episodic_life": training and bool(o["episodic_life"]),
            "reward_clip": training and bool(o["clip_rewards"]),
            "repeat_action_probability": 0.0, "max_episode_steps": MAX_STEPS}
        self.pool: Any = None
        self.returns = np.zeros(num_envs, dtype=np.float64)
        self.lengths = np.zeros(num_envs, dtype=np.int64)
        self.prev_done = np.zeros(num_envs, dtype=bool)

    def _frames(self, obs: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(obs[:, :, self.first:self.first + self.rows])

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        import envpool  # an optional extra (envpool): imported when the family is used

        if self.pool is None or seed is not None:  # EnvPool takes its seed when built
            first = seed[0] if isinstance(seed, list) else seed
            if self.pool is not None:
                self.pool.close()
            self.pool = envpool.make_gymnasium(**self.options, seed=int(first or 0))
        obs, _ = self.pool.reset()
        self.returns[:] = 0.0
        self.lengths[:] = 0
        self.prev_done[:] = False
        return self._frames(obs), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.pool.step(
            np.asarray(actions, dtype=np.int32))
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        self.returns += info["reward"]  # unclipped, 0 on reset steps
        self.lengths += ~self.prev_done
        self.prev_done = terminated | truncated
        # a whole game ends at its last life or at the step limit, not at a lost life
        over = (np.asarray(info["terminated"], dtype=bool) & terminated) | truncated
        out: dict[str, Any] = {}
        if over.any():
            out["episode"] = {"r": np.where(over, self.returns, 0.0),
                              "l": np.where(over, self.lengths, 0)}
            out["_episode"] = over
            self.returns[over] = 0.0
            self.lengths[over] = 0
        return (self._frames(obs), np.asarray(reward, dtype=np.float32), terminated,
                truncated, out)

    def close_extras(self, **kwargs: Any) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool = None


def make_vec(spec: str, num_envs: int, kwargs: dict[str, Any], training: bool
             ) -> gym.vector.VectorEnv:
    return PoolVector(spec, num_envs, training, **kwargs)


FAMILY = register_family(Family(
    "envpool", "Atari on EnvPool's C++ engine (training; evaluation on ale-py)",
    ("envpool:Pong-v5", "envpool:Breakout-v5"), prefixed("envpool"), make, extra="envpool",
    modules=("envpool", "ale_py"), pixel=True, records_episodes=True, make_vec=make_vec))
