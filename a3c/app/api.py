"""The Python API: ``train`` runs what ``launch`` runs; ``load_policy`` acts with what it made.

``train`` resolves its arguments exactly as ``launch`` resolves flags (defaults < preset <
``config`` file < keyword arguments, every setting by its flat name, as ``a3c config``
lists them), then starts the same learner and worker processes and returns when the run ends.
A user error (an unknown setting, a bad value) raises ``UserError`` before any process
starts; one the learner finds (an env spec that cannot be imported or made) raises it when
the learner exits, with no run folder left; a run that fails later raises ``TrainError``.

The env reaches the worker processes by name where it has one: a gymnasium id, a
``module:Factory`` spec, or a callable that is importable where it is defined (a module-level
class or function; then its ``module:qualname`` is the spec). A callable defined in the
script being run (``__main__``) is imported by the workers from that script's file, as
multiprocessing's spawn does: the script's top level must then be guarded by ``if __name__ ==
"__main__":``. Any other callable (defined in a notebook, ``python -c`` or a REPL, a lambda, a
nested function, a script outside the current folder) travels by value: pickled with
cloudpickle (``envs.custom.pickled_spec``), refused in one line only where it cannot be.
"""

from __future__ import annotations

import contextlib
import io
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from a3c.app.launcher import Launcher
from a3c.config.resolve import file_settings, resolve
from a3c.config.schema import LaunchOptions, LearnerOptions, TrainConfig
from a3c.config.settings import did_you_mean, load_yaml, settings_of
from a3c.errors import UserError
from a3c.runs.folder import read_json
from envs import env_info, make_env
from envs.custom import pickled_spec
from envs.spaces import PackedBox


class TrainError(RuntimeError):
    """The run started but did not finish (a crash, workers that kept dying)."""


@dataclass
class TrainResult:
    """What a run left: whether the stop rule's target was reached, where its files are,
    and its summary.json."""

    solved: bool
    run_dir: Path
    summary: dict[str, Any]
    output: str = ""  # what launch printed (the status lines and the final summary)

    @property
    def checkpoint(self) -> Path:
        return Path(self.summary["checkpoint"])

    @property
    def eval_return(self) -> float | None:
        """The final evaluation's mean return (None when it was skipped)."""
        return self.summary.get("eval_return_mean") if self.summary.get("eval_episodes") \
            else None

    @property
    def eval_success_rate(self) -> float | None:
        """The share of the final evaluation's episodes that succeeded, for an env that puts
        ``is_success`` in its info (None for others, or when the evaluation was skipped)."""
        return self.summary.get("eval_success_rate")


def env_spec(env: str | Callable[..., Any]) -> str:
    """The spec string that names ``env`` to every process: the string itself, or a
    callable's ``module:qualname``."""
    if isinstance(env, str):
        return env
    if not callable(env):
        raise UserError(f"env must be a gymnasium id, a 'module:Factory' spec or a callable "
                        f"returning an env, not {type(env).__name__}")
    module, name = getattr(env, "__module__", None), getattr(env, "__qualname__", "")
    if not module or not name or "<" in name or "." in name:
        return pickled_spec(env)  # a lambda, a nested function or a method
    if module == "__main__":
        module = _main_module()
        if module is None:
            return pickled_spec(env)
    return f"{module}:{name}"


def _main_module() -> str | None:
    """The import name of the script being run, as the workers (started in the current
    folder) will import it; None where they cannot (a notebook, python -c, a REPL, a script
    in another folder)."""
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    spec = getattr(main, "__spec__", None)
    if spec is not None and getattr(spec, "name", None) and spec.name != "__main__":
        return str(spec.name)  # python -m pkg.script
    if not path or Path(path).resolve().parent != Path.cwd().resolve():
        return None
    return Path(path).stem


def train(env: str | Callable[..., Any] = "CartPole-v1", algo: str = "a3c", workers: int = 2,
          *, config: str | None = None, preset: bool = True, verbose: bool = False,
          **settings: Any) -> TrainResult:
    """Train as ``launch --workers N`` does and return when the run ends.

    ``settings`` are any of launch's settings by their flat names (``seed=7``, ``lr=1e-3``,
    ``lstm=True``, ``target_return=475``, ``run_dir="runs/x"``, ``resume="runs/x"``);
    ``config`` a YAML file of them; ``preset=False`` skips the (env, algo) preset. The status
    lines and the summary are printed with ``verbose``, and kept in the result's ``output``
    either way."""

    _check_names(settings)
    flags: dict[str, Any] = {"env": env_spec(env), "algo": algo, "workers": workers,
                             "plain": True, **settings}
    file = file_settings(load_yaml(config), config) if config else None
    resolved = resolve(flags, file=file, file_label=config or "", preset=preset)
    if resolved.launch.backend != "local":
        raise UserError(f"train() runs its processes on this machine; for backend="
                        f"{resolved.launch.backend!r} use `launch --backend "
                        f"{resolved.launch.backend}`")
    launcher = Launcher(resolved)
    launcher.notebook = _in_notebook()
    out = _Tee(sys.stdout if verbose else None)
    handlers = _signal_handlers()
    try:
        with contextlib.redirect_stdout(out):
            code = launcher.run_all(signals=threading.current_thread() is
                                    threading.main_thread())
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    if launcher.start_error:  # the learner refused the run (an env that cannot be made...)
        raise UserError(launcher.start_error)
    summary = read_json(launcher.run.summary) if code == 0 else None
    if not isinstance(summary, dict):
        raise TrainError(f"the run in {launcher.run.path} did not finish (exit {code}); its "
                         f"logs are in {launcher.run.logs}")
    return TrainResult(bool(summary.get("solved")), launcher.run.path, summary, out.getvalue())


def _in_notebook() -> bool:
    """Whether this is a Jupyter kernel (where train() shows its live table in the cell)."""
    shell = sys.modules.get("IPython")
    get = getattr(shell, "get_ipython", None)
    ip = get() if callable(get) else None
    return ip is not None and type(ip).__name__ == "ZMQInteractiveShell"


def _check_names(settings: dict[str, Any]) -> None:
    """Every keyword is one of launch's settings (a typo is an error, not ignored)."""


    known = {n for cls in (TrainConfig, LearnerOptions, LaunchOptions) for n in settings_of(cls)}
    for name in settings:
        if name not in known:
            raise UserError(f"train() got an unknown setting {name!r}"
                            f"{did_you_mean(name, known)}; the settings are those of "
                            "`a3c config`, by their flat names")


def _signal_handlers() -> dict[int, Any]:
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}


class _Tee(io.StringIO):
    """Keeps what is written, and also writes it to ``echo`` when given."""

    def __init__(self, echo: Any):
        super().__init__()
        self.echo = echo

    def write(self, text: str) -> int:
        if self.echo is not None:
            self.echo.write(text)
            self.echo.flush()
        return super().write(text)

    def isatty(self) -> bool:
        return False


State = Any  # an LSTM's (h, c) tensors of [batch, size], or None without a core


@dataclass
class Policy:
    """A trained policy, loaded from a checkpoint (weights, config, normalization)."""

    model: Any
    config: Any  # the run's TrainConfig
    checkpoint: Path
    observation_space: Any = field(repr=False)
    action_space: Any = field(repr=False)

    @property
    def env(self) -> str:
        return str(self.config.env)

    @property
    def recurrent(self) -> bool:
        return bool(getattr(self.model, "recurrent", False))

    def make_env(self, **kwargs: Any) -> Any:
        """One evaluation env of the run's spec, with its family's preprocessing (the
        observations this policy expects), without training-only wrappers."""

        return make_env(self.env, training=False, **{**self.config.env_kwargs, **kwargs})

    def initial_state(self, batch: int = 1) -> State:
        """The state of a new episode (None for a model without memory)."""
        return self.model.initial_state(batch)

    def act(self, obs: Any, state: State = None, *,
            deterministic: bool = False) -> tuple[np.ndarray, State]:
        """The action for one observation, or a batch of them (an array with one more leading
        axis than the observation space), and the next state. Pass the returned state back
        with the next observation of the same episode, and None (or ``initial_state``) at
        the start of a new one. ``deterministic`` takes the most likely action (dqn and
        qlearn always do). A Dict or Tuple observation is given as the env returns it (a
        batch: each leaf with a leading axis); an action mask in it is respected."""
        import torch  # start-up cost: torch, for a policy acting in this process only

        space = self.observation_space
        arr = space.pack(obs) if isinstance(space, PackedBox) else np.asarray(obs)
        expected = tuple(self.observation_space.shape or ())
        single = arr.shape == expected
        batch = arr[None] if single else arr
        if batch.shape[1:] != expected:
            raise UserError(f"observation of shape {arr.shape} does not fit this policy's "
                            f"{self.observation_space} (one observation, or a batch of them)")
        if state is None:
            state = self.initial_state(len(batch))
        with torch.inference_mode():
            scores, _, next_state = self.model.step(torch.as_tensor(batch), state)
            greedy = deterministic or self.model.greedy_only
            actions = self.model.to_env(self.model.act(scores, greedy))
        return (actions[0] if single else actions), next_state


@dataclass
class TuneResult:
    """What a study found: its best trial's mean final evaluation and settings, the config
    file holding them (``launch --config``), and the Optuna study itself."""

    value: float
    params: dict[str, Any]
    config: Path
    study: Any = field(repr=False)


def tune(env: str = "CartPole-v1", algo: str = "a3c", *, trials: int = 20, seeds: int = 1,
         total_steps: int = 100_000, verbose: bool = False, **options: Any) -> TuneResult:
    """Search ``algo``'s hyperparameters on ``env`` as ``a3c tune`` does (``options``: its
    flags by their names, ``storage=``, ``study_name=``, ``parallel=``, ``space=``,
    ``pruner=``, ...) and return the best trial. The lines of the study are printed with
    ``verbose``."""
    from a3c.app.tune import TuneOptions, study  # start-up cost: optuna

    known = set(TuneOptions.__dataclass_fields__) - {"env", "algo", "log"}
    for name in options:
        if name not in known:
            raise UserError(f"tune() got an unknown option {name!r}"
                            f"{did_you_mean(name, known)}; the options are a3c tune's flags")
    opts = TuneOptions(env=env_spec(env), algo=algo, trials=trials, seeds=seeds,
                       total_steps=total_steps, **options,
                       log=print if verbose else (lambda text: None))
    code, tuner = study(opts)
    try:
        best = tuner.study.best_trial
    except ValueError:
        raise TrainError(f"no trial of study {tuner.name!r} completed (exit {code})") from None
    return TuneResult(float(best.value), dict(best.params), tuner.output, tuner.study)


def load_policy(path: str | Path, env: str | None = None) -> Policy:
    """The policy of a run folder, a ``checkpoints/`` folder, its index.json or a ``.pt``
    file (the newest good checkpoint where there are several). ``env`` evaluates it on
    another spec with the same spaces."""
    from a3c.acting.episodes import load_model  # start-up cost: torch (train() never needs it here)

    model, cfg, file = load_model(str(path), env)
    if env is not None:
        cfg.env = env
    info = env_info(cfg.env, cfg.env_kwargs)
    return Policy(model, cfg, Path(file), info.observation_space, info.action_space)


__all__ = ["Policy", "TrainError", "TrainResult", "TuneResult", "UserError", "env_spec",
           "load_policy", "train", "tune"]

