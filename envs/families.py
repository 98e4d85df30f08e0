"""The env family registry: one record per family, registered by the family's own module.

A family says which spec strings are its own, how to make one env with its standard
preprocessing, which pip extra installs it, whether its frames are the 84x84 pixels the pixel
presets are for (the presets are data: a3c/config/presets/), and whether each env copy needs
a process of its own. ``make_env``, ``family_of``, spec checking, frame stacking, ``a3c envs``
and the presets loop over these records; nothing else names a family.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from a3c.errors import UserError

Maker = Callable[..., gym.Env]  # maker(spec, *, training, **env_kwargs) -> env


@dataclass(frozen=True)
class Family:
    """One env family."""

    name: str
    what: str  # one line for `a3c envs`
    examples: tuple[str, ...]
    matches: Callable[[str], bool]  # from the spec's text alone (imports nothing)
    make: Maker
    extra: str | None = None  # the pip extra that installs it
    modules: tuple[str, ...] = ()  # what must be importable
    # registers the family's gymnasium ids; its specs are then checked with gym.spec
    register_ids: Callable[[], None] | None = None
    # [C, 84, 84] uint8 frames: the pixel presets apply, and a frame_stack kwarg stacks frames
    pixel: bool = False
    # each copy needs its own process (one emulator per process); a callable decides per spec
    one_per_process: bool | Callable[[str, Mapping[str, Any]], bool] = False
    # the maker wraps RecordEpisodeStatistics below its training-only wrappers, so episodes are
    # the real scores over whole games; otherwise the stepper counts the rewards it sees
    records_episodes: bool = False
    native_vector: bool = False  # a spec's own vector_entry_point is used where it has one
    # builds the vector env itself: make_vec(spec, num_envs, env_kwargs, training), NEXT_STEP
    # autoreset, its spaces those of ``make``'s env (EnvPool: one C++ pool for all copies)
    make_vec: Callable[[str, int, dict[str, Any], bool], gym.vector.VectorEnv] | None = None
    frames: bool = True  # renders frames (`a3c play --video`)
    # `a3c play --picture`: what to keep of each step (env, info, reward) -> dict, and how to
    # draw one episode's steps into a PNG
    trace: Callable[[gym.Env, dict[str, Any], float], dict[str, Any]] | None = None
    picture: Callable[[list[dict[str, Any]], str], None] | None = None
    priority: int = 50  # lower matches first; the catch-all gymnasium family is last
    # the reward of one step, (low, high), of specs whose reward is known to be bounded (made
    # without env kwargs, which may change it); the learner bounds reported returns by it
    reward_ranges: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    hint: str = ""  # added to an unknown-spec error

    def installed(self) -> bool:
        """Whether the family's packages are installed (found, not imported)."""
        return all(importlib.util.find_spec(m) is not None for m in self.modules)

    def need(self) -> None:
        """A UserError naming the extra to install when a package is missing."""
        for module in self.modules:
            if importlib.util.find_spec(module) is None:
                raise UserError(f"{self.what} need the {module} package: pip install "
                                f"'a3c-zmq[{self.extra}]'")


FAMILIES: dict[str, Family] = {}


def register_family(family: Family) -> Family:
    """Add a family (its name must be new)."""
    if family.name in FAMILIES:
        raise ValueError(f"env family {family.name!r} is registered twice")
    FAMILIES[family.name] = family
    return family


def family_for(spec: str) -> Family:
    """The family whose matcher accepts ``spec`` first (by priority)."""
    for f in sorted(FAMILIES.values(), key=lambda f: f.priority):
        if f.matches(spec):
            return f
    raise UserError(f"no env family accepts {spec!r}")


def prefixed(prefix: str) -> Callable[[str], bool]:
    """A matcher for specs written ``prefix:NAME``."""
    return lambda spec: spec.startswith(prefix + ":")
