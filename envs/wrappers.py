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
- ``EnvGuard``: an env that raises in ``reset()`` or ``step()``, or returns a non-finite reward
  or observation, is closed and made again; the step that failed ends its episode and says why
  in ``info["env_error"]`` (see ``a3c.acting.stepper``). ``EnvFault`` when that cannot help.

``pixel_pipeline`` is the chain the screen-based families (ViZDoom, Mario, stable-retro) end
with: a time limit, frame skipping, 84x84 gray frames, episode statistics, training's reward
scale and the channel or frame stack.
"""

from __future__ import annotations

import math
import signal
import threading
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from a3c.errors import UserError
from envs.spaces import MASK_KEY, empty_segment, has_mask, mask_segments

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


class EnvFault(Exception):
    """An env that fails again and again, or cannot be made again: the run cannot go on."""


FAULT_RETRIES = 3  # resets of a freshly made env before a failing reset() is an EnvFault
FAULTS_IN_A_ROW = 20  # failed steps with no good one between them before an EnvFault


def fault_line(e: BaseException, where: str) -> str:
    """An exception as one line: its type and the last line of its message."""
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}{': ' + text[-1][:300] if text else ''} (in {where})"


def nonfinite(x: Any) -> bool:
    """Whether a reward or observation (an array, a number, a dict or tuple of them) holds NaN
    or Inf; integer and boolean arrays never do. (Every env step asks: a float array's sum is
    NaN or Inf exactly when an element is, or the sum overflows, which the full check then
    clears.)"""
    if type(x) is np.ndarray:
        if x.dtype.kind != "f":
            return x.dtype.kind == "c" and not bool(np.isfinite(x).all())
        return not math.isfinite(x.sum()) and not bool(np.isfinite(x).all())
    if isinstance(x, float | int | np.integer | np.floating):
        return not math.isfinite(x)
    if isinstance(x, dict):
        return any(nonfinite(v) for v in x.values())
    if isinstance(x, tuple | list):
        return any(nonfinite(v) for v in x)
    return nonfinite(np.asarray(x))


def has_floats(space: gym.Space) -> bool:
    """Whether observations of ``space`` can hold NaN (a float Box, also inside a Dict or
    Tuple)."""
    if isinstance(space, gym.spaces.Dict):
        return any(has_floats(s) for s in space.spaces.values())
    if isinstance(space, gym.spaces.Tuple):
        return any(has_floats(s) for s in space.spaces)
    return isinstance(space, gym.spaces.Box) and space.dtype.kind in "fc"


class StepTimeout(Exception):
    """Raised by SIGALRM inside an env call that took longer than its timeout."""


def _alarm(signum: int, frame: Any) -> None:
    raise StepTimeout


class EnvGuard(gym.Wrapper):
    """One env of a vector env, made by ``make`` and made again when it fails.

    A failed ``step()`` (an exception, a non-finite reward or observation) closes the env and
    makes a new one, and returns the last good observation, reward 0, ``truncated=True`` and
    ``info["env_error"]``: the episode ends there, and the vector env resets the new env at its
    next step. A failed ``reset()`` is retried on a newly made env. An env that keeps failing
    (``FAULT_RETRIES`` resets, ``FAULTS_IN_A_ROW`` steps) or cannot be made again raises
    ``EnvFault``: restarting it would not help.

    With ``timeout`` (seconds, in a process's main thread) a call to ``reset()`` or
    ``step()`` that takes longer fails the same way (SIGALRM interrupts it: Python code and
    sleeps, not a C call that never returns)."""

    def __init__(self, make: Any, timeout: float = 0.0):
        self.make = make
        self.timeout = timeout if threading.current_thread() is threading.main_thread() else 0.0
        if self.timeout:
            signal.signal(signal.SIGALRM, _alarm)
        super().__init__(make())
        self.float_obs = has_floats(self.env.observation_space)  # else no NaN to look for
        self.segments = (mask_segments(self.env.action_space)
                         if has_mask(self.env.observation_space) else None)
        self.last_obs: Any = None
        self.in_a_row = 0
        self.remade = 0
        self.seed: int | None = None

    def remake(self, why: str) -> None:
        try:
            self.env.close()
        except Exception:  # a broken env may not close cleanly; it is dropped either way
            pass
        try:
            self.env = self.make()
        except Exception as e:
            raise EnvFault(f"{why}; making it again failed: {fault_line(e, 'its constructor')}"
                           ) from e
        self.remade += 1

    def timed(self, call: Any, *args: Any, **kwargs: Any) -> Any:
        """``call(*args, **kwargs)``, interrupted by StepTimeout after ``timeout`` seconds."""
        if not self.timeout:
            return call(*args, **kwargs)
        signal.setitimer(signal.ITIMER_REAL, self.timeout)
        try:
            return call(*args, **kwargs)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self.seed = seed
        elif self.remade and self.seed is not None:
            seed = self.seed + 7919 * self.remade  # a made-again env: seeded, not the same
        for attempt in range(FAULT_RETRIES + 1):
            try:
                obs, info = self.timed(self.env.reset, seed=seed, options=options)
                why = "an observation holding NaN or Inf (in reset)" if nonfinite(obs) else ""
            except StepTimeout:
                why = f"no answer within --env-step-timeout {self.timeout:g}s (in reset)"
            except Exception as e:
                why = fault_line(e, "reset")
            if not why and self.segments is not None \
                    and empty_segment(obs[MASK_KEY], self.segments):
                why = "an action mask that allows no action (in reset)"
            if not why:
                self.last_obs = obs
                return obs, info
            if attempt == FAULT_RETRIES:
                raise EnvFault(f"{why}, {FAULT_RETRIES + 1} times in a row on newly made envs")
            self.remake(why)
            seed = None if seed is None else seed + 1
        raise AssertionError("unreachable")

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        why = ""
        try:
            if self.timeout:
                obs, reward, terminated, truncated, info = self.timed(self.env.step, action)
            else:
                obs, reward, terminated, truncated, info = self.env.step(action)
            try:  # every step of every env asks: the fast test first
                bad = not math.isfinite(reward)
            except TypeError:
                bad = nonfinite(reward)
            if bad:
                why = "a reward of NaN or Inf (in step)"
            elif self.float_obs and nonfinite(obs):
                why = "an observation holding NaN or Inf (in step)"
            elif self.segments is not None and empty_segment(obs[MASK_KEY], self.segments):
                why = "an action mask that allows no action (in step)"
        except StepTimeout:
            why = f"no answer within --env-step-timeout {self.timeout:g}s (in step)"
        except Exception as e:
            why = fault_line(e, "step")
        if not why:
            self.in_a_row = 0
            self.last_obs = obs
            return obs, reward, terminated, truncated, info
        self.in_a_row += 1
        if self.in_a_row >= FAULTS_IN_A_ROW:
            raise EnvFault(f"{why}, {self.in_a_row} steps in a row")
        self.remake(why)
        return self.last_obs, 0.0, False, True, {"env_error": why}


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
