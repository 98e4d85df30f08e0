"""A user's own env: ``--env pkg.module:Factory`` names a class or function returning a
gymnasium env, called with ``--env-kwargs``. The module is found in the current folder too
(``python -m`` looks there, console scripts such as ``launch`` do not).

A factory that no module holds (defined in a notebook, ``python -c`` or a REPL, a lambda, a
nested function) travels by value instead: ``train()`` pickles it with cloudpickle into a file
named by its contents (``pickled_spec``), and ``--env pickle:PATH`` names that file to every
process on this host."""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import re
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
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


PICKLED = "pickle:"
_UNPICKLED: dict[str, Callable[..., gym.Env]] = {}


def cache_dir() -> Path:
    """Where pickled factories are kept: $A3C_CACHE, else ~/.cache/a3c (XDG_CACHE_HOME)."""
    if os.environ.get("A3C_CACHE"):
        return Path(os.environ["A3C_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "a3c"


def pickled_spec(make_env: Callable[..., Any]) -> str:
    """``pickle:PATH`` for a factory pickled by value (the same factory, the same file)."""
    import cloudpickle  # start-up cost: only a factory that no module holds needs it

    try:
        data = cloudpickle.dumps(make_env)
    except Exception as e:
        raise UserError(f"env {make_env!r} cannot reach the worker processes: cloudpickle "
                        f"could not pickle it ({type(e).__name__}: {e}); define it in a "
                        f"module (a .py file) and pass it from there") from None
    folder = cache_dir() / "envs"
    path = folder / f"{hashlib.sha256(data).hexdigest()[:20]}.pkl"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(data)
        tmp.replace(path)
    return f"{PICKLED}{path}"


def unpickled(spec: str) -> Callable[..., gym.Env]:
    """The factory a ``pickle:PATH`` spec names (read once per process)."""
    if spec not in _UNPICKLED:
        import cloudpickle  # start-up cost: only pickled factories need it

        path = Path(spec[len(PICKLED):])
        try:
            data = path.read_bytes()
        except OSError as e:
            raise UserError(f"--env {spec}: cannot read the pickled env ({e.strerror}); "
                            f"train() writes it on the host it runs on") from None
        try:
            _UNPICKLED[spec] = cloudpickle.loads(data)
        except Exception as e:
            raise UserError(f"--env {spec}: cannot unpickle the env ({type(e).__name__}: "
                            f"{e}); was it pickled by another Python or package "
                            f"version?") from None
    return _UNPICKLED[spec]


def make(spec: str, *, training: bool = True, **kwargs: Any) -> gym.Env:
    env = (unpickled(spec) if spec.startswith(PICKLED) else factory(spec))(**kwargs)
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
PICKLED_FAMILY = register_family(Family(
    "pickled", "your own env defined in a notebook or python -c: train() pickles it "
    "(cloudpickle) to a file this host's processes read",
    (f"{PICKLED}/home/me/.cache/a3c/envs/0123abcd.pkl",),
    lambda spec: spec.startswith(PICKLED), make, one_per_process=one_per_process, priority=89))
