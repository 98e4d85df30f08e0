"""A user's own env: ``--env pkg.module:Factory`` names a class or function returning a
gymnasium env, called with ``--env-kwargs``. The module is found in the current folder too
(``python -m`` looks there, console scripts such as ``launch`` do not)."""

from __future__ import annotations

import importlib
import json
import os
import re
import sys
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym

from a3c.errors import UserError
from envs.families import Family, register_family

_FACTORY = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


def _import_here(module_name: str) -> Any:
    """Import a module, also from the current folder: ``--env mygame:make`` next to
    ``mygame.py``."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        here = os.getcwd()
        top = module_name.split(".")[0]
        if e.name != top or here in sys.path or "" in sys.path:
            raise
        sys.path.append(here)
        return importlib.import_module(module_name)


def factory(spec: str) -> Callable[..., gym.Env]:
    """The class or function ``spec`` names (or gymnasium's own ``module:EnvId`` form)."""
    module_name, _, attr = spec.partition(":")
    try:
        module = _import_here(module_name)
    except ImportError as e:
        raise UserError(f"--env {spec}: cannot import {module_name}: {e}") from None
    found = getattr(module, attr, None)
    if found is None:
        # gymnasium's own "module:EnvId" form: importing the module registered the id
        try:
            gym.spec(attr)
        except gym.error.Error:
            raise UserError(f"--env {spec}: {module_name} has no {attr}") from None
        return lambda **kw: gym.make(attr, **kw)
    if not callable(found):
        raise UserError(f"--env {spec}: {attr} is not a class or function")
    return found


def make(spec: str, *, training: bool = True, **kwargs: Any) -> gym.Env:
    env = factory(spec)(**kwargs)
    if not isinstance(env, gym.Env):
        raise UserError(f"--env {spec} returned {type(env).__name__}, not a gymnasium.Env")
    return env


_ONE_PER_PROCESS: dict[tuple[str, str], bool] = {}


def one_per_process(spec: str, env_kwargs: Mapping[str, Any]) -> bool:
    """Whether a factory's env says so in ``metadata["one_per_process"]`` or wraps a
    stable-retro emulator (one per process). Probed once per spec and kwargs."""
    key = (spec, json.dumps(dict(env_kwargs), sort_keys=True, default=str))
    if key not in _ONE_PER_PROCESS:
        env = make(spec, **env_kwargs)
        try:
            base = env.unwrapped
            _ONE_PER_PROCESS[key] = bool(env.metadata.get("one_per_process")) or \
                type(base).__module__.split(".")[0] in ("stable_retro", "retro")
        finally:
            env.close()
    return _ONE_PER_PROCESS[key]


FAMILY = register_family(Family(
    "custom", "your own env: a class or function returning a gymnasium env",
    ("mypackage.envs:MyEnv",), lambda spec: bool(_FACTORY.match(spec)), make,
    one_per_process=one_per_process, priority=90))
