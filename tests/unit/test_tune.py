"""a3c tune's parts that need no run: the live table of a study's trials, the Slurm backend's
checks, and a Slurm job's state read from scontrol."""

from __future__ import annotations

import io
import os
import stat
import sys
from pathlib import Path

import pytest
from rich.console import Console

from a3c.app.tune import SlurmRun, TuneOptions, Tuner, study, trial_table
from a3c.errors import UserError

optuna = pytest.importorskip("optuna", reason="the tune extra is not installed")


def tuner(tmp_path: Path, trials: int = 6) -> Tuner:
    return Tuner(TuneOptions(env="CartPole-v1", algo="a3c", trials=trials, total_steps=1000,
                             eval_every=250, study_dir=str(tmp_path / "study"),
                             log=lambda text: None))


def text(renderable) -> str:
    console = Console(width=200, record=True, file=io.StringIO())
    console.print(renderable)
    return console.export_text()


def test_the_table_shows_every_trial_its_evaluations_and_the_best(tmp_path):
    t = tuner(tmp_path)
    dist = {d.name: d for d in t.dims}
    lr = optuna.distributions.FloatDistribution(1e-5, 1e-1, log=True)
    assert "lr" in dist
    t.study.add_trial(optuna.trial.create_trial(
        params={"lr": 0.003}, distributions={"lr": lr}, value=321.5,
        intermediate_values={0: 50.0, 1: 410.25, 2: 300.0}, user_attrs={"host": "node7"}))
    t.study.add_trial(optuna.trial.create_trial(
        params={"lr": 0.0002}, distributions={"lr": lr}, state=optuna.trial.TrialState.PRUNED,
        intermediate_values={0: 9.0, 1: 11.5}))
    running = t.study.ask({"lr": lr})
    running.report(77.0, 0)
    out = text(trial_table(t))
    rows = {line.split()[0]: line.split() for line in out.splitlines()
            if line.split() and line.split()[0].isdigit()}
    assert set(rows) == {"0", "1", "2"}
    assert "2/6 finished, best 321.50 (trial 0)" in " ".join(out.split())  # (a wrapped title)
    # trial, state, evals, last, best eval, value, host, settings (empty cells: none shown)
    assert rows["0"] == ["0", "complete", "3", "300.00", "410.25", "321.50", "node7",
                         "lr=0.003"]
    assert rows["1"] == ["1", "pruned", "2", "11.50", "11.50", "lr=0.0002"]
    assert rows["2"][:5] == ["2", "running", "1", "77.00", "77.00"]


def test_the_best_trial_stays_in_a_long_table(tmp_path):
    t = tuner(tmp_path, trials=40)
    lr = optuna.distributions.FloatDistribution(1e-5, 1e-1, log=True)
    for i in range(30):
        t.study.add_trial(optuna.trial.create_trial(
            params={"lr": 1e-3}, distributions={"lr": lr}, value=500.0 if i == 2 else float(i)))
    out = text(trial_table(t))
    numbers = [line.split()[0] for line in out.splitlines()
               if line.split() and line.split()[0].isdigit()]
    assert len(numbers) == 20 and numbers[0] == "2" and numbers[-1] == "29"


def fake_slurm(folder: Path, script: str) -> dict[str, str]:
    """sbatch, scontrol and scancel as scripts on PATH, logging their calls."""
    folder.mkdir()
    for name, body in {"sbatch": script, "scontrol": "echo 'JobId=41 JobState=RUNNING'",
                       "scancel": "true"}.items():
        path = folder / name
        path.write_text(f"#!/bin/sh\necho \"{name} $*\" >> {folder}/calls\n{body}\n")
        path.chmod(path.stat().st_mode | stat.S_IEXEC)
    return {"PATH": f"{folder}{os.pathsep}{os.environ['PATH']}"}


def test_slurm_backend_needs_slurm_and_its_script(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "none"))
    opts = TuneOptions(env="CartPole-v1", algo="a3c", backend="slurm", log=lambda text: None,
                       study_dir=str(tmp_path / "s"))
    with pytest.raises(UserError, match="needs Slurm's sbatch, scontrol, scancel"):
        study(opts)
    for k, v in fake_slurm(tmp_path / "bin", "echo 41").items():
        monkeypatch.setenv(k, v)
    opts.sbatch_script = str(tmp_path / "missing.sbatch")
    with pytest.raises(UserError, match="no batch script at .*missing.sbatch"):
        study(opts)


def test_a_refused_sbatch_is_one_line_and_a_job_is_followed_by_scontrol(tmp_path, monkeypatch):
    env = fake_slurm(tmp_path / "bin", "echo 'sbatch: error: invalid partition specified: gpu'"
                                       " >&2; exit 1")
    monkeypatch.setenv("PATH", env["PATH"])
    opts = TuneOptions(env="CartPole-v1", algo="a3c", backend="slurm", workers=3,
                       sbatch_args="--partition=gpu", log=lambda text: None)
    params = tmp_path / "params.yaml"
    params.write_text("lr: 0.01\n")
    with pytest.raises(UserError, match="sbatch refused the job: .*invalid partition"):
        SlurmRun(opts, tmp_path / "trial-0000" / "seed-1", 1, params)
    (tmp_path / "bin" / "sbatch").write_text(f"#!/bin/sh\necho \"sbatch $*\" >> "
                                            f"{tmp_path}/bin/calls\necho '41;cluster'\n")
    run = SlurmRun(opts, tmp_path / "trial-0000" / "seed-1", 1, params)
    calls = (tmp_path / "bin" / "calls").read_text()
    assert run.job == "41" and "--partition=gpu" in calls and "WORKERS_PER_NODE=3" in calls
    assert f"RUN_DIR={tmp_path / 'trial-0000' / 'seed-1'}" in calls
    assert f"PYTHON={sys.executable}" in calls and f"--config {params}" in calls
    assert run.folder == tmp_path / "trial-0000" / "seed-1" / "run"
    assert not run.done() and run.returncode is None
    run.stop()
    assert "scancel 41" in (tmp_path / "bin" / "calls").read_text()
    (tmp_path / "bin" / "scontrol").write_text("#!/bin/sh\necho 'JobId=41 JobState=COMPLETED "
                                               "ExitCode=0:0'\n")
    run.polled = 0.0
    assert run.done() and run.returncode == 0
