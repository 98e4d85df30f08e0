"""The wrappers gymnasium does not have; everything else comes from ``gymnasium.wrappers``.

- ``EpisodicLife``: DeepMind's "end of life = end of episode" for training, where the game goes
  on after the life is lost (gymnasium's ``AtariPreprocessing(terminal_on_life_loss=True)``
  resets the whole game instead).
- ``FireReset``: press FIRE after a reset in games that wait for it.
- ``Discretizer``: a Discrete action space over button combinations of a MultiBinary pad
  (retro games, as in the reference material's Sonic discretizer).
- ``AllowBacktracking``: reward = increase of the best cumulative progress so far, never
  negative, so an agent may move back to get round an obstacle without being punished.
- ``PixelObservation``: an image (HxWx3 or HxW) to an 84x84 grayscale uint8 [1, H, W] frame
  with opencv, optionally picking one key of a Dict observation (ViZDoom's ``screen``).

``pixel_pipeline`` is the chain the screen-based families (ViZDoom, Mario, stable-retro) end
with: a time limit, frame skipping, 84x84 gray frames, episode statistics, training's reward
scale and the channel or frame stack.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from a3c.errors import UserError

_CV2: Any = None


def opencv() -> Any:
    """OpenCV, imported on first use (a quarter of a second that vector envs never need), with
    one thread per process, as one torch thread: the processes are the parallelism, and
    OpenCV's own pool only contends with the other workers for the cores."""
    global _CV2
    if _CV2 is None:
        import cv2  # start-up cost: only the frame wrappers resize

        cv2.setNumThreads(1)
        _CV2 = cv2
    return _CV2


class EpisodicLife(gym.Wrapper):
    """Terminate on a lost life; reset the game only when it is really over."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.lives = 0
        self.game_over = True

    def _lives(self) -> int:
        return int(self.env.unwrapped.ale.lives())  # type: ignore[attr-defined]

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.game_over = bool(terminated or truncated)
        lives = self._lives()
        if 0 < lives < self.lives:
            terminated = True
        self.lives = lives
        return obs, reward, terminated, truncated, info

    def reset(self, **kwargs: Any) -> Any:
        if self.game_over:
            obs, info = self.env.reset(**kwargs)
        else:  # a life was lost: carry on from where the game is with one no-op
            obs, _, terminated, truncated, info = self.env.step(0)
            if terminated or truncated:
                obs, info = self.env.reset(**kwargs)
        self.lives = self._lives()
        self.game_over = False
        return obs, info


class FireReset(gym.Wrapper):
    """Take FIRE (then the second action) after each reset, for games that wait for it."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        meanings = env.unwrapped.get_action_meanings()  # type: ignore[attr-defined]
        if len(meanings) < 3 or meanings[1] != "FIRE":
            raise ValueError("FireReset needs FIRE as action 1")

    def reset(self, **kwargs: Any) -> Any:
        self.env.reset(**kwargs)
        for action in (1, 2):
            obs, _, terminated, truncated, info = self.env.step(action)
            if terminated or truncated:
                obs, info = self.env.reset(**kwargs)
        return obs, info


class Discretizer(gym.ActionWrapper):
    """Discrete(n) over ``combos``, each a list of button names pressed together."""

    def __init__(self, env: gym.Env, buttons: Sequence[str], combos: Sequence[Sequence[str]]):
        super().__init__(env)
        if not isinstance(env.action_space, gym.spaces.MultiBinary):
            raise ValueError(f"Discretizer needs a MultiBinary action space, not "
                             f"{env.action_space}")
        index = {b: i for i, b in enumerate(buttons)}
        self.table = np.zeros((len(combos), len(buttons)), dtype=np.int8)
        for row, combo in enumerate(combos):
            for b in combo:
                if b not in index:
                    raise ValueError(f"unknown button {b!r}; the pad has {list(buttons)}")
                self.table[row, index[b]] = 1
        self.combos = [list(c) for c in combos]
        self.action_space = gym.spaces.Discrete(len(combos))

    def action(self, act: Any) -> np.ndarray:
        return self.table[int(act)].copy()


class AllowBacktracking(gym.Wrapper):
    """Reward only new progress: max(0, cumulative - best cumulative so far)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.progress = 0.0
        self.best = 0.0

    def reset(self, **kwargs: Any) -> Any:
        self.progress = 0.0
        self.best = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.progress += float(reward)
        gained = max(0.0, self.progress - self.best)
        self.best = max(self.best, self.progress)
        return obs, gained, terminated, truncated, info


class PixelObservation(gym.ObservationWrapper):
    """RGB (or gray) frames to [1, size, size] uint8 grayscale; ``key`` picks a Dict entry."""

    def __init__(self, env: gym.Env, size: int = 84, key: str | None = None):
        super().__init__(env)
        self.size = size
        self.key = key
        self.observation_space = gym.spaces.Box(0, 255, (1, size, size), dtype=np.uint8)

    def observation(self, obs: Any) -> np.ndarray:
        return to_gray84(obs[self.key] if self.key is not None else obs, self.size)[None]


def to_gray84(frame: np.ndarray, size: int = 84) -> np.ndarray:
    """One image to a size x size uint8 grayscale array (INTER_AREA, as DeepMind's)."""
    cv2 = opencv()
    frame = np.asarray(frame)
    if frame.ndim == 3 and frame.shape[-1] == 3:
        frame = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2GRAY)
    elif frame.ndim == 3 and frame.shape[-1] == 1:
        frame = frame[..., 0]
    return cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA).astype(np.uint8)


def stack_or_channel(env: gym.Env, frame_stack: int) -> gym.Env:
    """[H, W] or [1, H, W] frames to [k, H, W]: the last ``frame_stack`` frames (newest last,
    gymnasium's FrameStackObservation), or one channel when ``frame_stack`` <= 1."""
    shape = tuple(env.observation_space.shape or ())
    if len(shape) == 3 and shape[0] == 1:
        env = gym.wrappers.ReshapeObservation(env, shape[1:])
        shape = shape[1:]
    if len(shape) != 2:
        raise ValueError(f"expected [H, W] frames, got {shape}")
    if frame_stack > 1:
        return gym.wrappers.FrameStackObservation(env, frame_stack)
    return gym.wrappers.ReshapeObservation(env, (1, *shape))


def crop_band(crop: Any, auto: tuple[int, int] | None, screen_rows: int
              ) -> tuple[int, int] | None:
    """The screen rows [top, bottom) a ``crop`` option keeps: ``"auto"`` gives ``auto``,
    ``None``/``False`` the whole screen (None), else a [top, bottom] pair within the screen."""
    if crop == "auto":
        return auto
    if crop is None or crop is False:
        return None
    try:
        top, bottom = (int(v) for v in crop)
    except (TypeError, ValueError):
        raise UserError(f"crop must be 'auto', null or [top, bottom], not {crop!r}") from None
    if not 0 <= top < bottom <= screen_rows:
        raise UserError(f"crop rows must satisfy 0 <= top < bottom <= {screen_rows}: "
                        f"{[top, bottom]}")
    return top, bottom


def crop_rows(env: gym.Env, top: int, bottom: int) -> gym.Env:
    """Rows [top, bottom) of an [H, W, ...] observation (gymnasium's TransformObservation)."""
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box)
    low = space.low[top:bottom]
    high = space.high[top:bottom]
    return gym.wrappers.TransformObservation(
        env, lambda obs: obs[top:bottom], gym.spaces.Box(low, high, dtype=space.dtype))


def pixel_pipeline(env: gym.Env, *, training: bool, frame_skip: int = 1, screen_size: int = 84,
                   reward_scale: float = 1.0, frame_stack: int = 0,
                   max_episode_steps: int | None = None, key: str | None = None) -> gym.Env:
    """The preprocessing of a screen-based env, from its raw frames to [C, size, size] uint8.

    ``max_episode_steps`` counts agent steps (``frame_skip`` frames each); ``frame_skip`` > 1
    repeats each action with a max over the last two frames (envs that skip frames themselves,
    as ViZDoom, pass 1). Episode statistics are recorded before the reward is scaled, so
    returns are the game's own; the scale applies for training only."""
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps * max(1, frame_skip))
    if frame_skip > 1:
        env = gym.wrappers.MaxAndSkipObservation(env, skip=frame_skip)
    env = PixelObservation(env, screen_size, key=key)
    env = gym.wrappers.RecordEpisodeStatistics(env)
    if training and reward_scale != 1:
        env = gym.wrappers.TransformReward(env, lambda r: float(r) * reward_scale)
    return stack_or_channel(env, frame_stack)
