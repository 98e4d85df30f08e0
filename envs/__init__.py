"""Environments from spec strings, each family with its standard preprocessing.

========================  ==========================================  ============
spec                      family                                      pip extra
========================  ==========================================  ============
``CartPole-v1``, ...      any registered gymnasium id, as it is       (none)
``HalfCheetah-v5``, ...   MuJoCo robots, continuous actions           ``mujoco``
``LunarLander-v3``, ...   Box2D: LunarLander(Continuous),             ``box2d``
                          BipedalWalker, CarRacing (84x84 pixels)
``ALE/Pong-v5``,          Atari (ale-py), DeepMind preprocessing      ``atari``
``PongNoFrameskip-v4``
``envpool:Pong-v5``       Atari stepped by EnvPool (C++) for          ``envpool``
                          training, the same preprocessing
``MinAtar/Breakout-v1``   MinAtar, [C, 10, 10] uint8                  ``minatar``
``VizdoomBasic-v1``       ViZDoom, 84x84 grayscale screen             ``doom``
``mario:SuperMarioBros-   Super Mario Bros. (numpy 2 / gymnasium      ``mario``
1-1-v0``                  compatibility in ``envs.mario``)
``retro:GAME``            stable-retro, discretized pads              ``retro``
``trading:spread``,       the market-making spread-trading env        (none)
``SpreadTrading-v0``
``pkg.module:Factory``    a user's class or function returning an env (yours)
========================  ==========================================  ============

Each family is one record (``envs.families.Family``) registered by its own module; everything
here loops over the records. A new family is its module, one ``register_family`` call, and an
import below.

Pixel observations are [C, 84, 84] uint8 (C = 1, or k with ``frame_stack``: k).
``training=False`` (evaluation, play) leaves out what only training wants: Atari's episodic
life and reward clipping, reward scaling. Family envs record episode statistics below those
wrappers; the stepper reports those real episodes.

``make_vec_env(spec, n)`` gives n copies as one vector env: the env's own vectorized
implementation where gymnasium has one (CartPole) or the family builds one (EnvPool), a
SyncVectorEnv otherwise, an
AsyncVectorEnv (one process per copy) for stable-retro, which allows one emulator per process
(also for a ``module:Factory`` env around a retro emulator, or one whose metadata has
``"one_per_process": True``).
Dict and Tuple observations (nested too) are packed into one flat array per step
(``envs.spaces.PackedBox``: ``env_info`` gives that space, ``make_vec_env`` packs), which
the model unpacks by key; an env with sb3-contrib's ``action_masks()`` gets its mask as the
observation's ``"action_mask"`` key.

Each env of a SyncVectorEnv or AsyncVectorEnv is guarded (``envs.wrappers.EnvGuard``): one
that raises or returns NaN is made again and its episode dropped, with ``info["env_error"]``
saying why; the family's own vector envs (EnvPool, gymnasium's native ones) are not.
Every vector env here autoresets in NEXT_STEP mode: the step that ends an episode returns the
real final observation, and the following step resets that env (the rollout masks that reset
step out of the loss).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import gymnasium as gym
from gymnasium.vector import AutoresetMode

from a3c.errors import UserError
from envs.families import FAMILIES, Family, family_for
from envs.spaces import (
    STRUCTURED,
    ActionMaskObservation,
    PackObservations,
    has_action_masks,
    has_mask,
    has_vectors,
    holds_images,
    packed,
)
from envs.wrappers import EnvFault, EnvGuard, fault_line

# isort: off
# Each module registers its family; this order is that of `a3c envs`.
from envs import registered, control, atari, pool, minatar, doom, mario, retro, trading, custom  # noqa: F401,E501
# isort: on

__all__ = ["FAMILIES", "EnvFault", "EnvInfo", "Family", "check_spec", "env_info", "family",
           "family_of", "frame_stack", "installed", "make_env", "make_vec_env", "one_per_process"]


@dataclass
class EnvInfo:
    """What the learner needs to know about an env without stepping it."""

    observation_space: gym.Space
    action_space: gym.Space
    reward_threshold: float | None
    max_episode_steps: int | None
    frame_stack: int = 1  # frames stacked along the first axis (1: none)
    reward_range: tuple[float, float] | None = None  # one step's reward, where it is bounded


def family(spec: str) -> Family:
    """The family record of a spec string, from its text alone (imports nothing)."""
    return family_for(spec)


def family_of(spec: str) -> str:
    """The name of the family of a spec string."""
    return family_for(spec).name


def installed(name: str) -> bool:
    """Whether a family's packages are installed (found, not imported)."""
    return FAMILIES[name].installed()


def check_spec(spec: str) -> Family:
    """The family of ``spec``; a UserError when it names nothing that can be made."""
    fam = family_for(spec)
    fam.need()
    if fam.register_ids is not None:
        fam.register_ids()
        try:
            gym.spec(spec)
        except gym.error.Error as e:
            hint = ""
            if fam.priority == max(f.priority for f in FAMILIES.values()):  # the catch-all
                others = [f.examples[0] for f in FAMILIES.values() if f is not fam]
                hint = f" (other families: {', '.join(others)})"
            raise UserError(f"unknown env {spec!r}: {e}{hint}") from None
    return fam


def bad_kwargs(spec: str, kwargs: dict[str, Any], e: Exception) -> Exception:
    """What an env's constructor raised, as the user sees it: an unknown keyword (TypeError)
    always, a bad value (ValueError, gymnasium's Error) when --env-kwargs gave some, is one
    line naming the spec; anything else is raised as it was."""
    if isinstance(e, TypeError) or (kwargs and isinstance(e, ValueError | gym.error.Error)):
        return UserError(f"bad --env-kwargs for {spec}: {e}")
    return e


def make_env(spec: str, training: bool = True, **kwargs: Any) -> gym.Env:
    """One env for ``spec`` with its family's standard preprocessing."""
    fam = check_spec(spec)
    try:
        env = fam.make(spec, training=training, **kwargs)
    except (TypeError, ValueError, gym.error.Error) as e:
        raise bad_kwargs(spec, kwargs, e) from None
    if has_action_masks(env) and not has_mask(env.observation_space):
        env = ActionMaskObservation(env)  # sb3-contrib's action_masks(): the mask as a key
    return env


def make_vec_env(spec: str, num_envs: int, env_kwargs: dict[str, Any] | None = None,
                 training: bool = True, step_timeout: float = 0.0) -> gym.vector.VectorEnv:
    """``num_envs`` copies of ``spec`` as one NEXT_STEP-autoresetting vector env (not reset).

    Its ``metadata["episode_stats"]`` is "info" when the envs report whole episodes in
    ``info["episode"]`` (family envs), else "rewards" (count the rewards). ``step_timeout``:
    a guarded env's reset or step that takes longer is an env error (EnvGuard)."""
    kwargs = dict(env_kwargs or {})
    fam = check_spec(spec)
    # each env guarded: one that fails is made again, its episode dropped (EnvGuard)
    fns = [lambda: EnvGuard(lambda: make_env(spec, training, **kwargs), step_timeout)
           for _ in range(num_envs)]
    try:
        if fam.make_vec is not None:
            venv = fam.make_vec(spec, num_envs, kwargs, training)
        elif fam.native_vector and gym.spec(spec).vector_entry_point is not None:
            venv = gym.make_vec(spec, num_envs=num_envs, vectorization_mode="vector_entry_point",
                                **kwargs)
        elif one_per_process(spec, kwargs):
            venv = gym.vector.AsyncVectorEnv(fns, autoreset_mode=AutoresetMode.NEXT_STEP)
        else:
            venv = gym.vector.SyncVectorEnv(fns, autoreset_mode=AutoresetMode.NEXT_STEP)
    except (TypeError, ValueError, gym.error.Error) as e:
        raise bad_kwargs(spec, kwargs, e) from None
    mode = venv.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if mode != AutoresetMode.NEXT_STEP:
        raise RuntimeError(f"{spec}: vector env autoresets in {mode}, expected NEXT_STEP")
    if isinstance(venv.single_observation_space, STRUCTURED):
        venv = PackObservations(venv)  # one array per step (envs.spaces)
    venv.metadata = {**venv.metadata,
                     "episode_stats": "info" if fam.records_episodes else "rewards"}
    return venv


def one_per_process(spec: str, env_kwargs: dict[str, Any] | None = None) -> bool:
    """Whether each copy of ``spec`` needs its own process (one emulator per process)."""
    decide = check_spec(spec).one_per_process
    return decide(spec, env_kwargs or {}) if callable(decide) else decide


def env_info(spec: str, env_kwargs: dict[str, Any] | None = None) -> EnvInfo:
    """Spaces and thresholds of ``spec`` (builds one env, never steps it). A constructor that
    raises is a UserError naming the spec and what it raised, in one line: every process that
    looks at the env first (learner, eval, export, the API) stops with it, not a traceback."""
    try:
        env = make_env(spec, **(env_kwargs or {}))
    except UserError:
        raise
    except Exception as e:  # noqa: BLE001 - any failure of a user's env
        raise UserError(f"making {spec} failed: {fault_line(e, 'its constructor')}") from e
    try:
        s = env.spec or env.unwrapped.spec  # the outer spec has the TimeLimit make applied
        return EnvInfo(packed(env.observation_space), env.action_space,
                       s.reward_threshold if s is not None else None,
                       s.max_episode_steps if s is not None else None,
                       frame_stack(spec, env_kwargs), reward_range(spec, env, env_kwargs))
    finally:
        env.close()


class EnvKinds(NamedTuple):
    """What an env's model and policy are (``env_kinds``)."""

    model: str  # image where the observations are, or hold, [C, H, W] images, else vector
    actions: str  # continuous for a Box, else discrete
    vectors: bool  # the observations hold vector entries (what --norm-obs normalizes)


def env_kinds(spec: str, env_kwargs: dict[str, Any] | None = None) -> EnvKinds:
    """What ``spec``'s model and policy are: ``image`` where its observations are, or hold,
    [C, H, W] images (a CNN encodes them), else ``vector``; ``continuous`` where its actions
    are a Box (a Gaussian policy), else ``discrete``; and whether its observations hold vector
    entries (FrozenLake's Discrete states do not). A pixel family's are images and discrete
    actions; any other env is built once to see (never stepped)."""
    if family_for(spec).pixel:
        return EnvKinds("image", "discrete", False)
    info = env_info(spec, env_kwargs)
    space = info.observation_space
    return EnvKinds("image" if holds_images(space) else "vector",
                    "continuous" if isinstance(info.action_space, gym.spaces.Box) else "discrete",
                    has_vectors(space))


def reward_range(spec: str, env: gym.Env, env_kwargs: dict[str, Any] | None = None
                 ) -> tuple[float, float] | None:
    """One step's reward bounds: the env's own ``reward_range`` where it declares a finite
    one, else its family's record for ``spec`` made without kwargs; None where unknown."""
    own = getattr(env.unwrapped, "reward_range", None)
    try:
        lo, hi = (float(x) for x in own)  # type: ignore[union-attr]
        if math.isfinite(lo) and math.isfinite(hi) and lo <= hi:
            return lo, hi
    except (TypeError, ValueError):
        pass
    if env_kwargs:
        return None
    return family_for(spec).reward_ranges.get(spec)


def frame_stack(spec: str, env_kwargs: dict[str, Any] | None = None) -> int:
    """Frames stacked along the first observation axis (1: none), from the spec alone."""
    if family_for(spec).pixel:
        return max(1, int((env_kwargs or {}).get("frame_stack", 0) or 0))
    return 1
