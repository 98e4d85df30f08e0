"""``a3c tune``: hyperparameter search with Optuna, each trial real runs, the study in a real
database.

A study searches one (env, algorithm)'s space (``a3c.config.search``) with Optuna's TPE
sampler. A trial is ``--seeds`` runs of ``launch`` with the trial's settings (one isolated
run folder each under the study folder, ``trial-NNNN/seed-S``), side by side. Every run
evaluates every ``--eval-every`` env steps; after each round of evaluations the trial reports
the mean over its seeds (a finished run's last evaluation stands for the rounds it did not
reach) to the pruner (median, or ``--pruner hyperband``), and a pruned trial stops its runs
cleanly (SIGTERM: a final checkpoint). A trial's value is the mean of its runs' final
evaluations (``--eval-episodes`` each), maximized.

The study lives in ``--storage`` (``sqlite:///STUDY_DIR/study.db`` by default; any Optuna RDB
URL), so several ``a3c tune`` processes, on this host or others, work on one study; each
stops when the study holds ``--trials`` finished (complete or pruned) trials. Trials
heartbeat into the storage: a trial whose process was killed is marked failed once its
heartbeat is ``GRACE_S`` old, and run again with the same settings by the next process that
takes a trial, so the same command resumes a killed study.

At the end the best trial's settings are written as a config file that ``launch --config``
takes as it is (env and algorithm included), with the settings' importances (fANOVA where
scikit-learn is installed, else Optuna's default PED-ANOVA).
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from a3c.config.search import Dimension, space_for
from a3c.errors import UserError

HEARTBEAT_S = 5.0  # a running trial's heartbeat into the storage
GRACE_S = 15.0  # a trial silent this long is failed and retried (its process is gone)
POLL_S = 0.5
STOP_GRACE_S = 30.0  # a pruned run's time to checkpoint and stop before it is killed
FAILURES_IN_A_ROW = 3  # trials whose runs all failed before the study stops
OPEN_TRIES = 10  # attempts to open a study whose database another process is making


def _print(text: str) -> None:
    print(text, flush=True)


@dataclass
class TuneOptions:
    env: str
    algo: str
    trials: int = 20
    seeds: int = 1
    total_steps: int = 100_000
    eval_every: int = 0  # env steps between evaluations (0: a tenth of the budget)
    eval_episodes: int = 10
    workers: int = 2
    parallel: int = 1
    storage: str = ""
    study_name: str = ""
    study_dir: str = ""
    output: str = ""
    space: str = ""
    pruner: str = "median"
    prune_warmup: int = -1  # evaluations before a trial may be pruned (-1: a third of them)
    sampler_seed: int | None = None
    config: str = ""  # a --config file every run takes beneath the trial's settings
    backend: str = "local"  # local | ray | slurm
    ray_address: str = ""  # --backend ray: the cluster's head (launch --ray-address)
    sbatch_script: str = ""  # --backend slurm: the batch script (default scripts/slurm.sbatch)
    sbatch_args: str = ""  # --backend slurm: more sbatch options, e.g. "--partition=cpu"
    plain: bool = False  # lines, not the live table, on a terminal
    log: Callable[[str], None] = field(default=_print)


def _optuna() -> Any:
    try:
        import optuna  # an optional extra: only a3c tune needs it
    except ImportError:
        raise UserError("a3c tune needs Optuna: pip install 'a3c-zmq[tune]'") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # heartbeats, the retry callback and fail_stale_trials are marked experimental
    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
    return optuna


def suggest(trial: Any, dims: Sequence[Dimension]) -> dict[str, Any]:
    """The trial's settings, one draw per dimension."""
    params = {}
    for d in dims:
        if d.choices:
            params[d.name] = trial.suggest_categorical(d.name, list(d.choices))
            continue
        assert d.low is not None and d.high is not None
        if d.integer:
            params[d.name] = trial.suggest_int(d.name, int(d.low), int(d.high), log=d.log)
        else:
            params[d.name] = trial.suggest_float(d.name, float(d.low), float(d.high), log=d.log)
    return params


def _die_with_parent() -> None:
    """In a run's process: SIGTERM when the tuner dies (a killed study leaves no runs)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def run_args(opts: TuneOptions, seed: int, params_file: Path) -> list[str]:
    """The settings every run of a trial takes, whichever backend starts it."""
    return ["--env", opts.env, "--algo", opts.algo, "--seed", str(seed),
            "--total-steps", str(opts.total_steps), "--eval-every", str(eval_every(opts)),
            "--eval-episodes", str(opts.eval_episodes), "--config", str(params_file)]


class Run:
    """One seed's run of a trial: a ``launch`` process on this host (``--backend local``;
    ``ray``: a launch whose learner and workers are Ray actors on the cluster) and its
    folder."""

    def __init__(self, opts: TuneOptions, folder: Path, seed: int, params_file: Path):
        self.folder = folder  # the run folder: metrics.csv, summary.json
        self.seed = seed
        folder.parent.mkdir(parents=True, exist_ok=True)
        self.log_path = folder.parent / f"seed-{seed}.log"
        args = ["launch", "--workers", str(opts.workers), "--plain", "--run-dir", str(folder),
                *run_args(opts, seed, params_file)]
        if opts.backend == "ray":
            args += ["--backend", "ray", "--ray-address", opts.ray_address]
        self.log_file = open(self.log_path, "w")  # noqa: SIM115
        self.proc = subprocess.Popen([sys.executable, "-m", "a3c.app.cli", *args],
                                     stdout=self.log_file, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)

    def evaluations(self) -> list[float]:
        """The periodic evaluations so far (metrics.csv's eval/mean_return), in order."""
        path = self.folder / "metrics.csv"
        try:
            with path.open(newline="") as f:
                values = [row.get("eval/mean_return") for row in csv.DictReader(f)]
        except OSError:
            return []
        out = []
        for v in values:
            try:
                x = float(v) if v else math.nan
            except ValueError:
                continue
            if math.isfinite(x):
                out.append(x)
        return out

    def done(self) -> bool:
        return self.proc.poll() is not None

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def summary(self) -> dict[str, Any] | None:
        try:
            data = json.loads((self.folder / "summary.json").read_text())
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) else None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)

    def wait(self) -> None:
        try:
            self.proc.wait(STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log_file.close()


SLURM_DONE = ("COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "PREEMPTED",
              "OUT_OF_MEMORY", "BOOT_FAIL", "DEADLINE")
SLURM_POLL_S = 2.0  # scontrol at most this often per job


def default_sbatch_script() -> str:
    """``scripts/slurm.sbatch`` of this checkout ("" where a3c was installed without it)."""
    path = Path(__file__).resolve().parents[2] / "scripts" / "slurm.sbatch"
    return str(path) if path.is_file() else ""


class SlurmRun(Run):
    """One seed's run of a trial as a Slurm job (``--backend slurm``): ``sbatch
    scripts/slurm.sbatch``, the learner on the job's first node and ``--workers`` workers on
    each of the others, its folder on the file system the nodes share. A pruned run is
    ``scancel``-ed: the learner writes its final checkpoint."""

    def __init__(self, opts: TuneOptions, folder: Path, seed: int, params_file: Path):
        folder = folder.resolve()
        self.folder = folder / "run"  # slurm.sbatch's RUN_DIR/run
        self.seed = seed
        folder.parent.mkdir(parents=True, exist_ok=True)
        self.log_path = folder.parent / f"seed-{seed}.log"
        script = opts.sbatch_script or default_sbatch_script()
        argv = ["sbatch", "--parsable", "--nodes=2", f"--job-name=a3c-tune-{folder.parent.name}"
                f"-s{seed}", f"--output={self.log_path}", f"--chdir={Path.cwd()}",
                f"--export=ALL,RUN_DIR={folder},PYTHON={sys.executable},"
                f"WORKERS_PER_NODE={opts.workers}", *shlex.split(opts.sbatch_args), script,
                *run_args(opts, seed, params_file.resolve())]
        try:
            r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise UserError(f"--backend slurm: sbatch did not run: {e}") from None
        job = r.stdout.strip().split(";")[0]
        if r.returncode != 0 or not job.isdigit():
            raise UserError(f"--backend slurm: sbatch refused the job: "
                            f"{(r.stderr or r.stdout).strip() or f'exit {r.returncode}'}")
        self.job = job
        self.state = "PENDING"
        self.code: int | None = None
        self.polled = 0.0

    def _poll(self) -> None:
        now = time.monotonic()
        if self.state in SLURM_DONE or now - self.polled < SLURM_POLL_S:
            return
        self.polled = now
        r = subprocess.run(["scontrol", "-o", "show", "job", self.job], capture_output=True,
                           text=True, timeout=60)
        if r.returncode != 0:  # gone from the controller (MinJobAge passed): ended
            if "Invalid job id" in r.stderr:
                self.state = "COMPLETED" if self.summary() else "FAILED"
            return
        fields = dict(f.split("=", 1) for f in r.stdout.split() if "=" in f)
        self.state = fields.get("JobState", self.state)
        code = fields.get("ExitCode", "")
        if self.state in SLURM_DONE and code:
            self.code = int(code.split(":")[0])

    def done(self) -> bool:
        self._poll()
        return self.state in SLURM_DONE

    @property
    def returncode(self) -> int | None:
        return self.code

    def stop(self) -> None:
        self._poll()
        if self.state not in SLURM_DONE:
            subprocess.run(["scancel", self.job], capture_output=True, timeout=60)

    def wait(self) -> None:
        deadline = time.monotonic() + STOP_GRACE_S
        while not self.done() and time.monotonic() < deadline:
            time.sleep(POLL_S)
        if not self.done():
            subprocess.run(["scancel", "--signal=KILL", "--full", self.job],
                           capture_output=True, timeout=60)


BACKENDS: dict[str, type[Run]] = {"local": Run, "ray": Run, "slurm": SlurmRun}


def eval_every(opts: TuneOptions) -> int:
    return opts.eval_every or max(1, opts.total_steps // 10)


class Tuner:
    """One ``a3c tune`` process's part of a study."""

    rounds: int  # evaluations a run makes in its budget (the pruner's steps)

    def __init__(self, opts: TuneOptions):
        self.opts = opts
        self.optuna = _optuna()
        self.dims = space_for(opts.algo, opts.space or None)
        name = opts.study_name or f"{opts.algo}-{opts.env.replace('/', '_').replace(':', '_')}"
        self.name = name
        self.folder = Path(opts.study_dir or Path("tune") / name)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.url = opts.storage or f"sqlite:///{(self.folder / 'study.db').resolve()}"
        self.study = self._open(opts, name)
        self._check_study()
        self.lock = threading.Lock()
        self.output = Path(opts.output or self.folder / "best.yaml")  # the best trial's config
        self.failures = 0  # trials in a row whose runs ended without a final evaluation
        self.fatal = ""

    def _open(self, opts: TuneOptions, name: str) -> Any:
        """The study, made or loaded. Processes that start together on a new database race
        to make its tables (one gets "table ... already exists"): the loser tries again."""
        import sqlalchemy.exc  # optuna's own dependency

        for attempt in range(OPEN_TRIES):
            try:
                return self._create(opts, name)
            except (sqlalchemy.exc.ArgumentError, sqlalchemy.exc.NoSuchModuleError,
                    ModuleNotFoundError) as e:  # a URL no driver here takes: the user's
                raise UserError(f"--storage {self.url}: {e}") from None
            except (sqlalchemy.exc.OperationalError, sqlalchemy.exc.IntegrityError):
                if attempt == OPEN_TRIES - 1:
                    raise
                time.sleep(0.2 + 0.3 * random.random())
        raise AssertionError("unreachable")

    def _create(self, opts: TuneOptions, name: str) -> Any:
        optuna = self.optuna
        retry = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None)
        callback = ({"heartbeat_stale_trial_callback": retry(max_retry=3)} if retry else
                    {"failed_trial_callback":  # Optuna before 4.9
                     optuna.storages.RetryFailedTrialCallback(max_retry=3)})
        storage = optuna.storages.RDBStorage(
            self.url, heartbeat_interval=int(HEARTBEAT_S), grace_period=int(GRACE_S),
            engine_kwargs={"connect_args": {"timeout": 30}} if self.url.startswith("sqlite")
            else {}, **callback)
        # rl-baselines3-zoo's median pruner, scaled to small studies: no pruning before a
        # quarter of the trials (at most 5) are finished, nor before a third of the rounds
        rounds = self.rounds = max(1, opts.total_steps // eval_every(opts))
        pruner = (optuna.pruners.HyperbandPruner(min_resource=1, max_resource=rounds)
                  if opts.pruner == "hyperband" else
                  optuna.pruners.MedianPruner(n_startup_trials=max(1, min(5, opts.trials // 4)),
                                              n_warmup_steps=rounds // 3
                                              if opts.prune_warmup < 0 else opts.prune_warmup))
        sampler = optuna.samplers.TPESampler(seed=opts.sampler_seed)
        return optuna.create_study(study_name=name, storage=storage, sampler=sampler,
                                   pruner=pruner, direction="maximize", load_if_exists=True)

    def _check_study(self) -> None:
        """A study is one (env, algorithm) search: another's name is refused."""
        attrs = self.study.user_attrs
        mine = {"env": self.opts.env, "algo": self.opts.algo}
        if not attrs.get("env"):
            for k, v in mine.items():
                self.study.set_user_attr(k, v)
        elif {k: attrs.get(k) for k in mine} != mine:
            raise UserError(f"study {self.name!r} in {self.url} searches {attrs.get('algo')} on "
                            f"{attrs.get('env')}, not {self.opts.algo} on {self.opts.env}")

    def finished(self) -> int:
        states = (self.optuna.trial.TrialState.COMPLETE, self.optuna.trial.TrialState.PRUNED)
        return len(self.study.get_trials(deepcopy=False, states=states))

    def objective(self, trial: Any) -> float:
        # a retried trial (RetryFailedTrialCallback) is an enqueued one: the same draws
        params = suggest(trial, self.dims)
        folder = self.folder / f"trial-{trial.number:04d}"
        folder.mkdir(parents=True, exist_ok=True)
        params_file = folder / "params.yaml"
        base = _load_config(self.opts.config) if self.opts.config else {}
        params_file.write_text(yaml.safe_dump({**base, **params}, sort_keys=False))
        trial.set_user_attr("host", socket.gethostname())
        trial.set_user_attr("pid", os.getpid())
        trial.set_user_attr("folder", str(folder))
        self.say(trial.number, "running", params)
        kind = BACKENDS[self.opts.backend]
        runs: list[Run] = []
        try:
            for s in range(1, self.opts.seeds + 1):
                runs.append(kind(self.opts, folder / f"seed-{s}", s, params_file))
            jobs = [r.job for r in runs if isinstance(r, SlurmRun)]
            if jobs:
                trial.set_user_attr("slurm_jobs", jobs)
                self.opts.log(f"tune: trial {trial.number}: "
                              + ", ".join(f"slurm job {j}" for j in jobs))
            return self._watch(trial, runs, params)
        finally:
            for r in runs:
                r.stop()
            for r in runs:
                r.wait()

    def _watch(self, trial: Any, runs: list[Run], params: dict[str, Any]) -> float:
        reported = 0
        while True:
            done = all(r.done() for r in runs)
            evals = [r.evaluations() for r in runs]
            rounds = min((len(e) for e, r in zip(evals, runs, strict=True) if not r.done()),
                         default=max((len(e) for e in evals), default=0))
            while reported < rounds:
                value = _mean([e[min(reported, len(e) - 1)] for e in evals if e])
                if value is not None:
                    trial.report(value, reported)
                    if trial.should_prune():
                        self.say(trial.number, f"pruned at evaluation {reported + 1} "
                                 f"({value:.2f})", params)
                        raise self.optuna.TrialPruned()
                reported += 1
            if done:
                break
            time.sleep(POLL_S)
        summaries = [r.summary() for r in runs]
        finals = [float(s["eval_return_mean"]) for s in summaries
                  if s and s.get("eval_return_mean") is not None]
        if len(finals) < len(runs):
            codes = [r.returncode for r in runs]
            why = next((line for r in runs for line in _error_lines(r)), "")
            with self.lock:
                self.failures += 1
                if self.failures >= FAILURES_IN_A_ROW:
                    self.fatal = why or f"{self.failures} trials in a row failed"
                    self.study.stop()
            self.say(trial.number, f"failed: {why or 'no final evaluation'}", params)
            raise RuntimeError(f"trial {trial.number}: a run ended without a final evaluation "
                               f"(exit codes {codes}; logs in {runs[0].log_path.parent})")
        self.failures = 0
        value = float(sum(finals) / len(finals))
        # a trial whose runs stopped early (solved) stands at its final value for the rounds
        # it did not reach, so that later trials are compared with it there too
        for k in range(reported, self.rounds):
            trial.report(value, k)
        trial.set_user_attr("finals", finals)
        trial.set_user_attr("env_steps", [s.get("env_steps") for s in summaries if s])
        self.say(trial.number, f"complete {value:.2f}", params)
        return value

    def say(self, number: int, what: str, params: dict[str, Any]) -> None:
        with self.lock:
            try:
                best = self.study.best_trial
                head = f"best {best.value:.2f} (trial {best.number})"
            except ValueError:
                head = "no complete trial yet"
            shown = " ".join(f"{k}={_short(v)}" for k, v in params.items())
            self.opts.log(f"tune: trial {number} {what}  [{head}; "
                          f"{self.finished()}/{self.opts.trials} finished]  {shown}")

    def run(self) -> int:
        optuna = self.optuna
        # trials of a killed process, silent past the grace: failed now, and retried
        optuna.storages.fail_stale_trials(self.study)
        live = None
        if not self.opts.plain and sys.stdout.isatty() and self.opts.log is _print:
            from rich.live import Live

            live = Live(get_renderable=lambda: trial_table(self), refresh_per_second=1)
            self.opts.log = live.console.print  # each event above the table
            live.start()
        try:
            if self.finished() < self.opts.trials:
                stop = optuna.study.MaxTrialsCallback(
                    self.opts.trials, states=(optuna.trial.TrialState.COMPLETE,
                                              optuna.trial.TrialState.PRUNED))
                self.study.optimize(self.objective, n_jobs=self.opts.parallel,
                                    callbacks=[stop], catch=(RuntimeError,),
                                    gc_after_trial=False)
        finally:
            if live is not None:
                live.refresh()
                live.stop()
        if self.fatal:
            self.opts.log(f"error: {FAILURES_IN_A_ROW} trials in a row failed; the last run "
                          f"said: {self.fatal}")
            return 1
        return self.report()

    def report(self) -> int:
        """The trials, the best one's settings written as a config, importances."""
        trials = self.study.get_trials(deepcopy=False)
        states: dict[str, int] = {}
        for t in trials:
            states[t.state.name.lower()] = states.get(t.state.name.lower(), 0) + 1
        self.opts.log("tune: " + ", ".join(f"{n} {s}" for s, n in sorted(states.items()))
                      + f" trials in study {self.name!r} ({self.url})")
        try:
            best = self.study.best_trial
        except ValueError:
            self.opts.log("error: no trial completed; nothing to write")
            return 1
        config = {"env": self.opts.env, "algo": self.opts.algo,
                  **(_load_config(self.opts.config) if self.opts.config else {}),
                  **best.params}
        output = self.output
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(f"# a3c tune: study {self.name!r}, trial {best.number}, mean final "
                          f"evaluation {best.value:.2f} over {self.opts.seeds} seed(s) at "
                          f"{self.opts.total_steps:,} env steps\n"
                          + yaml.safe_dump(config, sort_keys=False))
        self.opts.log(f"tune: best trial {best.number}: {best.value:.2f}; its settings in "
                      f"{output} (launch --config {output})")
        shares = importances(self.study)
        for name, share in shares.items():
            self.opts.log(f"tune: importance {name:<16} {share:.3f}")
        if not shares:
            self.opts.log("tune: no importances: they need two complete trials that differ")
        return 0


TABLE_ROWS = 20  # the newest trials the live table shows (and the best, always)


def trial_table(tuner: Tuner) -> Any:
    """The study's trials as a rich table (every process's, from the storage): number,
    state, evaluations reported, the latest and best of them, the final value, where it
    ran, and the settings drawn."""
    from rich import box
    from rich.table import Table

    trials = tuner.study.get_trials(deepcopy=False)
    done = [t for t in trials if t.state.name == "COMPLETE" and t.value is not None]
    best = max(done, key=lambda t: t.value) if done else None
    shown = trials[-TABLE_ROWS:]
    if best is not None and best not in shown:
        shown = [best, *shown[1:]]
    finished = sum(t.state.name in ("COMPLETE", "PRUNED") for t in trials)
    head = (f"best {best.value:.2f} (trial {best.number})" if best is not None
            else "no complete trial yet")
    table = Table(title=f"a3c tune: study {tuner.name!r}, {finished}/{tuner.opts.trials} "
                        f"finished, {head}", title_justify="left", box=box.SIMPLE_HEAD,
                  padding=(0, 1), collapse_padding=True, pad_edge=False, show_edge=False)
    for col in ("trial", "state", "evals", "last", "best eval", "value", "host"):
        table.add_column(col, justify="left" if col in ("state", "host") else "right",
                         no_wrap=True)
    table.add_column("settings", overflow="fold")
    names = [d.name for d in tuner.dims]
    for t in shown:
        values = [t.intermediate_values[k] for k in sorted(t.intermediate_values)]
        state = t.state.name.lower()
        if retried_from(t) is not None:
            state += f" (retry of {retried_from(t)})"
        style = "bold green" if best is not None and t.number == best.number else None
        table.add_row(str(t.number), state, str(len(values)),
                      f"{values[-1]:.2f}" if values else "",
                      f"{max(values):.2f}" if values else "",
                      f"{t.value:.2f}" if t.value is not None else "",
                      str(t.user_attrs.get("host", "")),
                      " ".join(f"{n}={_short(t.params[n])}" for n in names if n in t.params),
                      style=style)
    return table


def importances(study: Any) -> dict[str, float]:
    """Each setting's share of the objective's variance: fANOVA where scikit-learn is
    installed, else PED-ANOVA (Optuna's default); empty with fewer than two complete
    trials."""
    import optuna

    complete = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    if len(complete) < 2:
        return {}
    try:
        import sklearn  # noqa: F401  (fANOVA's forest)

        evaluator: Any = optuna.importance.FanovaImportanceEvaluator(seed=0)
    except ImportError:
        evaluator = None
    try:
        return dict(optuna.importance.get_param_importances(study, evaluator=evaluator))
    except (RuntimeError, ValueError):  # e.g. every trial drew the same value
        return {}


def _error_lines(run: Run) -> list[str]:
    """The ``error:`` lines of a run's launch output (why it failed)."""
    try:
        text = run.log_path.read_text(errors="replace")
    except OSError:
        return []
    return [line.strip() for line in text.splitlines() if line.startswith("error: ")]


def _check_slurm(opts: TuneOptions) -> None:
    """--backend slurm's needs, each one line before any trial: sbatch here, the script."""
    import shutil

    missing = [c for c in ("sbatch", "scontrol", "scancel") if shutil.which(c) is None]
    if missing:
        raise UserError(f"--backend slurm needs Slurm's {', '.join(missing)} on this host "
                        "(run a3c tune on a login node)")
    script = opts.sbatch_script or default_sbatch_script()
    if not script or not Path(script).is_file():
        raise UserError(f"--backend slurm: no batch script at {script or 'scripts/slurm.sbatch'}"
                        "; pass --sbatch-script PATH (a copy of the project's "
                        "scripts/slurm.sbatch)")


def _load_config(path: str) -> dict[str, Any]:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise UserError(f"cannot read --config {path}: {e}") from None
    if not isinstance(data, dict):
        raise UserError(f"--config {path} must map settings to values")
    return data


def _mean(xs: list[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def _short(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def retried_from(trial: Any) -> int | None:
    """The number of the trial that ``trial`` runs again (a killed process's), if any."""
    import optuna

    retry = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None)
    if retry is not None:
        return retry.retried_trial_number(trial)
    return optuna.storages.RetryFailedTrialCallback.retried_trial_number(trial)


def show_space(algo: str, path: str | None = None) -> str:
    """The search space as ``a3c tune --show-space`` prints it."""
    dims = space_for(algo, path)
    width = max(len(d.name) for d in dims)
    return "\n".join(f"{d.name:<{width}}  {d.describe()}" for d in dims)


def tune(opts: TuneOptions) -> int:
    """Run this process's part of the study; the exit code."""
    return study(opts)[0]


def study(opts: TuneOptions) -> tuple[int, Tuner]:
    """Run this process's part of the study: the exit code and the tuner (its study)."""
    from a3c.config.resolve import file_settings, resolve  # checked before any trial runs
    from envs import check_spec

    if opts.trials < 1 or opts.seeds < 1 or opts.parallel < 1 or opts.total_steps < 1:
        raise UserError("--trials, --seeds, --parallel and --total-steps must be >= 1")
    if opts.backend not in BACKENDS:
        raise UserError(f"--backend must be one of {', '.join(BACKENDS)}, not {opts.backend!r}")
    if opts.backend == "slurm":
        _check_slurm(opts)
    check_spec(opts.env)  # an unknown env or algorithm: one line, before any trial
    base = file_settings(_load_config(opts.config), opts.config) if opts.config else {}
    resolve({"env": opts.env, "algo": opts.algo}, file=base, file_label=opts.config)
    tuner = Tuner(opts)
    return tuner.run(), tuner
