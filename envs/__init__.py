"""Environments from spec strings, each family with its standard preprocessing.

========================  ==========================================  ============
spec                      family                                      pip extra
========================  ==========================================  ============
``CartPole-v1``, ...      any registered gymnasium id, as it is       (none)
``ALE/Pong-v5``,          Atari (ale-py), DeepMind preprocessing      ``atari``
``PongNoFrameskip-v4``
``MinAtar/Breakout-v1``   MinAtar, [C, 10, 10] uint8                  ``minatar``
``VizdoomBasic-v1``       ViZDoom, 84x84 grayscale screen             ``doom``
``mario:SuperMarioBros-   Super Mario Bros. (numpy 2 / gymnasium      ``mario``
1-1-v0``                  compatibility in ``envs.mario``)
``retro:GAME``            stable-retro, discretized pads              ``retro``
``trading:spread``,       the market-making spread-trading env        (none)
``SpreadTrading-v0``
``pkg.module:Factory``    a user's class or function returning an env (yours)
========================  ==========================================  ============

Pixel observations are [C, 84, 84] uint8 (C = 1, or k with ``frame_stack``: k).
``training=False`` (evaluation, play) leaves out what only training wants: Atari's episodic
life and reward clipping, reward scaling. Family envs record episode statistics below those
wrappers; the stepper reports those real episodes.

``make_vec_env(spec, n)`` gives n copies as one vector env: the env's own vectorized
implementation where gymnasium has one (CartPole), a SyncVectorEnv otherwise, an
AsyncVectorEnv (one process per copy) for stable-retro, which allows one emulator per process
(also for a ``module:Factory`` env around a retro emulator, or one whose metadata has
``"one_per_process": True``).
Every vector env here autoresets in NEXT_STEP mode: the step that ends an episode returns the
real final observation, and the following step resets that env (the rollout masks that reset
step out of the loss).
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode

from a3c.errors import UserError


@dataclass(frozen=True)
class Family:
    name: str
    what: str
    extra: str | None  # the pip extra that installs it
    modules: tuple[str, ...]  # what must import
    examples: tuple[str, ...]
    one_per_process: bool = False


FAMILIES = {f.name: f for f in (
    Family("gym", "registered gymnasium ids, as they are", None, ("gymnasium",),
           ("CartPole-v1", "FrozenLake-v1", "LunarLander-v3")),
    Family("atari", "Atari 2600 via ale-py, DeepMind preprocessing", "atari", ("ale_py",),
           ("PongNoFrameskip-v4", "ALE/Pong-v5", "ALE/Breakout-v5")),
    Family("minatar", "MinAtar miniature Atari games", "minatar", ("minatar",),
           ("MinAtar/Breakout-v1", "MinAtar/SpaceInvaders-v1")),
    Family("doom", "ViZDoom scenarios", "doom", ("vizdoom",),
           ("VizdoomBasic-v1", "VizdoomDefendCenter-v1")),
    Family("mario", "Super Mario Bros. (gym-super-mario-bros on nes-py)", "mario",
           ("gym_super_mario_bros", "nes_py"),
           ("mario:SuperMarioBros-1-1-v0", "mario:SuperMarioBros-v0")),
    Family("retro", "stable-retro console games", "retro", ("stable_retro",),
           ("retro:Airstriker-Genesis-v0", "retro:SonicTheHedgehog-Genesis-v0"),
           one_per_process=True),
    Family("trading", "market-making spread trading (this project's)", None, (),
           ("trading:spread", "SpreadTrading-v0")),
    Family("custom", "your own env: a class or function returning a gymnasium env", None, (),
           ("mypackage.envs:MyEnv",)),
)}

PREFIXES = ("mario", "retro", "trading")
_FACTORY = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


@dataclass
class EnvInfo:
    """What the learner needs to know about an env without stepping it."""

    observation_space: gym.Space
    action_space: gym.Space
    reward_threshold: float | None
    max_episode_steps: int | None
    frame_stack: int = 1  # frames stacked along the first axis (1: none)


def family_of(spec: str) -> str:
    """The family of a spec string, from its text alone (imports nothing)."""
    prefix, sep, _ = spec.partition(":")
    if sep and prefix in PREFIXES:
        return prefix
    if spec == "SpreadTrading-v0":
        return "trading"
    if sep and _FACTORY.match(spec):
        return "custom"
    if spec.startswith("ALE/") or "NoFrameskip" in spec:
        return "atari"
    if spec.startswith("MinAtar/"):
        return "minatar"
    if spec.startswith("Vizdoom"):
        return "doom"
    return "gym"


def installed(family: str) -> bool:
    """Whether a family's packages are installed (found, not imported)."""
    return all(importlib.util.find_spec(m) is not None for m in FAMILIES[family].modules)


def _need(family: str) -> None:
    f = FAMILIES[family]
    for module in f.modules:
        if importlib.util.find_spec(module) is None:
            raise UserError(f"{f.what} need the {module} package: pip install "
                            f"'a3c-zmq[{f.extra}]'")


def check_spec(spec: str) -> str:
    """The family of ``spec``; a UserError when it names nothing that can be made."""
    family = family_of(spec)
    if family in ("atari", "minatar", "doom", "mario", "retro"):
        _need(family)
    if family in ("atari", "minatar", "doom", "gym"):
        _register(family)
        try:
            gym.spec(spec)
        except gym.error.Error as e:
            hint = ""
            if family == "gym":
                hint = (" (families: ALE/..., MinAtar/..., Vizdoom..., mario:..., retro:..., "
                        "trading:spread, or pkg.module:Factory)")
            raise UserError(f"unknown env {spec!r}: {e}{hint}") from None
    return family


def _register(family: str) -> None:
    if family == "atari":
        from envs import atari

        atari.register()
    elif family == "minatar":
        from envs import minatar

        minatar.register()
    elif family == "doom":
        from envs import doom

        doom.register()


def _import_here(module_name: str) -> Any:
    """Import a module, also from the current folder (``python -m`` looks there, console
    scripts such as ``launch`` do not): ``--env mygame:make`` next to ``mygame.py``."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        here = os.getcwd()
        top = module_name.split(".")[0]
        if e.name != top or here in sys.path or "" in sys.path:
            raise
        sys.path.append(here)
        return importlib.import_module(module_name)


def _factory(spec: str) -> Callable[..., gym.Env]:
    module_name, _, attr = spec.partition(":")
    try:
        module = _import_here(module_name)
    except ImportError as e:
        raise UserError(f"--env {spec}: cannot import {module_name}: {e}") from None
    factory = getattr(module, attr, None)
    if factory is None:
        # gymnasium's own "module:EnvId" form: importing the module registered the id
        try:
            gym.spec(attr)
        except gym.error.Error:
            raise UserError(f"--env {spec}: {module_name} has no {attr}") from None
        return lambda **kw: gym.make(attr, **kw)
    if not callable(factory):
        raise UserError(f"--env {spec}: {attr} is not a class or function")
    return factory


def make_env(spec: str, training: bool = True, **kwargs: Any) -> gym.Env:
    """One env for ``spec`` with its family's standard preprocessing."""
    family = check_spec(spec)
    name = spec.partition(":")[2]
    try:
        if family == "gym":
            return gym.make(spec, **kwargs)
        if family == "atari":
            from envs import atari

            return atari.make(spec, training=training, **kwargs)
        if family == "minatar":
            from envs import minatar

            return minatar.make(spec, training=training, **kwargs)
        if family == "doom":
            from envs import doom

            return doom.make(spec, training=training, **kwargs)
        if family == "mario":
            from envs import mario

            return mario.make(name, training=training, **kwargs)
        if family == "retro":
            from envs import retro

            return retro.make(name, training=training, **kwargs)
        if family == "trading":
            from envs import trading

            return trading.make("spread" if spec == "SpreadTrading-v0" else name,
                                training=training, **kwargs)
        env = _factory(spec)(**kwargs)
    except TypeError as e:
        raise UserError(f"bad --env-kwargs for {spec}: {e}") from None
    if not isinstance(env, gym.Env):
        raise UserError(f"--env {spec} returned {type(env).__name__}, not a gymnasium.Env")
    return env


def make_vec_env(spec: str, num_envs: int, env_kwargs: dict[str, Any] | None = None,
                 training: bool = True) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``spec`` as one NEXT_STEP-autoresetting vector env (not reset).

    Its ``metadata["episode_stats"]`` is "info" when the envs report whole episodes in
    ``info["episode"]`` (family envs), else "rewards" (count the rewards)."""
    kwargs = dict(env_kwargs or {})
    family = check_spec(spec)
    fns = [lambda: make_env(spec, training, **kwargs) for _ in range(num_envs)]
    try:
        if family == "gym" and gym.spec(spec).vector_entry_point is not None:
            venv = gym.make_vec(spec, num_envs=num_envs, vectorization_mode="vector_entry_point",
                                **kwargs)
        elif one_per_process(spec, kwargs):
            venv = gym.vector.AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.NEXT_STEP)
        else:
            venv = gym.vector.SyncVectorEnv(fns, autoreset_mode=AutoresetMode.NEXT_STEP)
    except TypeError as e:
        raise UserError(f"bad --env-kwargs for {spec}: {e}") from None
    mode = venv.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if mode != AutoresetMode.NEXT_STEP:
        raise RuntimeError(f"{spec}: vector env autoresets in {mode}, expected NEXT_STEP")
    # the family makers record episode statistics (envs.atari etc.); others: count rewards
    stats = "rewards" if family in ("gym", "custom") else "info"
    venv.metadata = {**venv.metadata, "episode_stats": stats}
    return venv


def one_per_process(spec: str, env_kwargs: dict[str, Any] | None = None) -> bool:
    """Whether each copy of ``spec`` needs its own process: the retro family, and a
    ``module:Factory`` env that says so in ``metadata["one_per_process"]`` or wraps a
    stable-retro emulator (one per process). A factory is probed once per spec and kwargs."""
    family = check_spec(spec)
    if family != "custom":
        return FAMILIES[family].one_per_process
    key = (spec, json.dumps(env_kwargs or {}, sort_keys=True, default=str))
    if key not in _ONE_PER_PROCESS:
        env = make_env(spec, **(env_kwargs or {}))
        try:
            base = env.unwrapped
            _ONE_PER_PROCESS[key] = bool(env.metadata.get("one_per_process")) or \
                type(base).__module__.split(".")[0] in ("stable_retro", "retro")
        finally:
            env.close()
    return _ONE_PER_PROCESS[key]


_ONE_PER_PROCESS: dict[tuple[str, str], bool] = {}


def env_info(spec: str, env_kwargs: dict[str, Any] | None = None) -> EnvInfo:
    """Spaces and thresholds of ``spec`` (builds one env, never steps it)."""
    env = make_env(spec, **(env_kwargs or {}))
    try:
        s = env.unwrapped.spec
        return EnvInfo(env.observation_space, env.action_space,
                       s.reward_threshold if s is not None else None,
                       s.max_episode_steps if s is not None else None,
                       frame_stack(spec, env_kwargs))
    finally:
        env.close()


def frame_stack(spec: str, env_kwargs: dict[str, Any] | None = None) -> int:
    """Frames stacked along the first observation axis (1: none), from the spec alone."""
    if family_of(spec) in ("atari", "doom", "mario", "retro"):
        return max(1, int((env_kwargs or {}).get("frame_stack", 0) or 0))
    return 1


def register_project_envs() -> None:
    """Register this project's gymnasium ids (SpreadTrading-v0)."""
    from envs import trading

    trading.register()


register_project_envs()
