"""scripts/slurm.sbatch on a real Slurm cluster: scripts/slurm_cluster.sh starts Debian's
slurmctld, munged and three slurmd, each node in its own network and UTS namespace, and the
tests submit real jobs with sbatch: one solves CartPole across the nodes, scancel leaves a final
checkpoint, a requeued job resumes its run, and a worker node lost mid-job does not end it."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from tests.helpers import ROOT, wait_for

pytestmark = pytest.mark.slow

SCRIPT = str(ROOT / "scripts" / "slurm_cluster.sh")
SBATCH = str(ROOT / "scripts" / "slurm.sbatch")
TOOLS = ("ip", "nsenter", "unshare", "munged", "slurmctld", "slurmd", "sbatch")


def slurm_usable() -> str:
    if os.geteuid() != 0:
        return "needs root (network and UTS namespaces for the nodes)"
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        return (f"needs {', '.join(missing)} (apt-get install slurm-wlm munge iproute2; "
                ".ci/run installs them)")
    r = subprocess.run(["unshare", "--net", "--uts", "--mount", "true"], capture_output=True,
                       text=True)
    if r.returncode != 0:
        return f"cannot make namespaces here: {r.stderr.strip()}"
    return ""


class Cluster:
    def __init__(self, folder: Path, prefix: str):
        self.env = {**os.environ, "A3C_SLURM_DIR": str(folder), "A3C_SLURM_PREFIX": prefix}
        self.folder, self.prefix = folder, prefix

    def run(self, *args: str, timeout: float = 90) -> str:
        r = subprocess.run([SCRIPT, *args], env=self.env, capture_output=True, text=True,
                           timeout=timeout, cwd=ROOT)
        assert r.returncode == 0, f"{args}: {r.stdout}{r.stderr}"
        return r.stdout

    def sbatch(self, run_dir: Path, *args: str, nodes: int = 3, export: str = "") -> str:
        job = self.run("exec", "sbatch", "--parsable", f"--nodes={nodes}",
                       f"--output={run_dir}.out", f"--chdir={ROOT}",
                       f"--export=ALL,RUN_DIR={run_dir},PYTHON={sys.executable}{export}",
                       SBATCH, *args).strip()
        assert job.isdigit(), job
        return job

    def job(self, job: str) -> dict[str, str]:
        """`scontrol show job` as a mapping (JobState, Restarts, NodeList, ...)."""
        out = self.run("exec", "scontrol", "-o", "show", "job", job)
        return dict(f.split("=", 1) for f in out.split() if "=" in f)

    def wait_done(self, job: str, timeout: float) -> dict[str, str]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            info = self.job(job)
            if info["JobState"] in ("COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL"):
                return info
            time.sleep(0.5)
        raise AssertionError(f"job {job} still {self.job(job)['JobState']} after {timeout}s")


@pytest.fixture(scope="module")
def slurm(tmp_path_factory):
    why = slurm_usable()
    if why:
        pytest.skip(why)
    folder = tmp_path_factory.mktemp("slurm") / "state"
    c = Cluster(folder, f"a3cs{uuid.uuid4().hex[:4]}")
    try:
        c.run("up", "--nodes", "3", "--cpus", "2")
        yield c
    finally:
        c.run("down")
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert c.prefix not in left
        # nothing the cluster started is still running: daemons, job steps, workers
        ps = subprocess.run(["ps", "-eo", "stat=,args="], capture_output=True, text=True).stdout
        running = [line for line in ps.splitlines() if not line.lstrip().startswith("Z")
                   and any(d in line for d in ("slurmctld", "slurmd", "slurmstepd", "munged"))]
        assert not [p for p in running if str(folder) in p or "slurmstepd" in p], running


def status(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "run" / "status.json").read_text())
    except (OSError, ValueError):
        return {}



def summary(run_dir: Path) -> dict:
    return json.loads((run_dir / "run" / "summary.json").read_text())


def logs(run_dir: Path) -> str:
    return "".join(p.read_text() for p in sorted(run_dir.glob("*.log"))) + \
        (Path(f"{run_dir}.out").read_text() if Path(f"{run_dir}.out").exists() else "")


def test_a_job_across_three_nodes_solves_cartpole(slurm, tmp_path):
    run_dir = tmp_path / "solve"
    job = slurm.sbatch(run_dir, "--env", "CartPole-v1", "--target-return", "475", "--seed", "1",
                       "--total-steps", "3000000")
    info = slurm.wait_done(job, 240)
    assert info["JobState"] == "COMPLETED", logs(run_dir)
    s = summary(run_dir)
    assert s["solved"] and s["rejected"] == {}, s
    learner = (run_dir / "learner.log").read_text()
    # the learner on node1, one worker on each of the other two nodes, over the namespaces' network
    assert info["NodeList"] == "node[1-3]"
    assert "worker node2-" in learner and "worker node3-" in learner, learner


def test_a_job_with_two_learner_shards_solves_cartpole(slurm, tmp_path):
    """SHARDS=2: the head and its shard on the learner's node (a second step beside the
    learner's), the workers on the other two reaching the shard at that node's name."""
    run_dir = tmp_path / "shards"
    job = slurm.sbatch(run_dir, "--env", "CartPole-v1", "--target-return", "475", "--seed", "2",
                       "--total-steps", "3000000", export=",SHARDS=2")
    info = slurm.wait_done(job, 240)
    assert info["JobState"] == "COMPLETED", logs(run_dir)
    s = summary(run_dir)
    assert s["solved"] and s["rejected"] == {}, s
    shard = s["learner_shards"][1]
    assert shard["endpoint"] == "tcp://node1:5556" and shard["applied"] > 0, shard
    assert "the head says stop" in (run_dir / "shard-1.log").read_text()


def test_a_job_with_two_data_parallel_learners_solves_cartpole(slurm, tmp_path):
    """LEARNERS=2: ppo's two learner ranks on the learner's node, a second step beside it."""
    run_dir = tmp_path / "learners"
    job = slurm.sbatch(run_dir, "--env", "CartPole-v1", "--algo", "ppo", "--seed", "2",
                       "--total-steps", "3000000", export=",LEARNERS=2")
    info = slurm.wait_done(job, 240)
    assert info["JobState"] == "COMPLETED", logs(run_dir)
    s = summary(run_dir)
    assert s["solved"] and s["learners"] == 2, s
    rank = (run_dir / "rank-1.log").read_text()
    assert f"the head says stop after {s['updates']} updates" in rank, rank


def test_scancel_leaves_a_final_checkpoint(slurm, tmp_path):
    run_dir = tmp_path / "cancel"
    job = slurm.sbatch(run_dir, "--env", "CartPole-v1", "--target-return", "none",
                       "--total-steps", "100000000", "--checkpoint-every", "600", nodes=2)
    wait_for(lambda: status(run_dir).get("env_steps", 0) > 20_000, 120, "training")
    slurm.run("exec", "scancel", job)
    info = slurm.wait_done(job, 60)
    assert info["JobState"] == "CANCELLED"
    s = summary(run_dir)
    assert s["final_checkpoint_written"] and s["stop_reason"] != "total_steps", s
    assert Path(s["checkpoint"]).is_file() and s["env_steps"] > 20_000


def test_a_requeued_job_resumes_its_run(slurm, tmp_path):
    run_dir = tmp_path / "requeue"
    job = slurm.sbatch(run_dir, "--env", "CartPole-v1", "--target-return", "none", "--seed", "2",
                       "--total-steps", "600000", "--checkpoint-every", "0.5", nodes=2)
    wait_for(lambda: status(run_dir).get("env_steps", 0) > 60_000
             and any((run_dir / "run" / "checkpoints").glob("ckpt-*.pt")), 120,
             "training and a checkpoint")
    slurm.run("exec", "scontrol", "requeue", job)
    # Slurm holds a requeued job for 120 s (its BeginTime) before it may start again; an
    # operator's `scontrol update StartTime=now` releases it, so the test need not wait
    wait_for(lambda: slurm.job(job)["JobState"] == "PENDING", 60, "the job requeued")
    slurm.run("exec", "scontrol", "update", f"JobId={job}", "StartTime=now")
    info = slurm.wait_done(job, 240)
    assert info["JobState"] == "COMPLETED" and info["Restarts"] == "1", logs(run_dir)
    s = summary(run_dir)
    assert s["resumed_from"] and s["env_steps"] >= 600_000, s
    learner = (run_dir / "learner.log").read_text()
    assert learner.count("resumed from") == 1 and "restart 1" in logs(run_dir)


def test_a_lost_worker_node_does_not_end_the_run(slurm, tmp_path):
    run_dir = tmp_path / "lost"
    job = slurm.sbatch(run_dir, "--env", "CartPole-v1", "--target-return", "none", "--seed", "3",
                       "--total-steps", "1000000")
    wait_for(lambda: len(status(run_dir).get("workers", [])) >= 2
             and status(run_dir).get("env_steps", 0) > 30_000, 120, "two workers training")
    slurm.run("kill-node", "3")
    try:
        info = slurm.wait_done(job, 300)
        assert info["JobState"] == "COMPLETED", logs(run_dir)
        s = summary(run_dir)
        assert s["stop_reason"] == "total_steps" and s["env_steps"] >= 1_000_000, s
        learner = (run_dir / "learner.log").read_text()
        assert re.search(r"worker node3-\S+ disconnected|forgot worker node3-", learner), learner
        down = slurm.run("exec", "sinfo", "-h", "-N", "-n", "node3", "-o", "%T")
        assert "down" in down or "idle" not in down, down  # Slurm saw the node go
    finally:
        slurm.run("revive", "3")


def test_a_study_runs_each_trial_as_a_slurm_job_and_cancels_a_pruned_one(slurm, tmp_path):
    """a3c tune --backend slurm on the login host: each run an sbatch job of slurm.sbatch, the
    evaluations read from the shared folder, a pruned trial's job scancel-ed (a final
    checkpoint), the best settings written. TPE's seed 6 draws the learning rate that learns
    first and the hopeless one second."""
    optuna = pytest.importorskip("optuna", reason="the tune extra is not installed")
    space = tmp_path / "space.yaml"
    space.write_text("lr: {choices: [0.02, 1.0e-7]}\nentropy_coef: {low: 0.001, high: 0.02}\n")
    study = tmp_path / "study"
    out = slurm.run("exec", sys.executable, "-m", "a3c.app.cli", "tune", "--backend", "slurm",
                    "--env", "CartPole-v1", "--algo", "a3c", "--trials", "2", "--workers", "1",
                    # a budget the hopeless trial cannot finish before it is judged (40k
                    # steps once ran out first on a loaded machine)
                    "--total-steps", "300000", "--eval-every", "10000", "--eval-episodes", "5",
                    "--space", str(space), "--sampler-seed", "6", "--prune-warmup", "1",
                    "--study-name", "s", "--study-dir", str(study), "--plain", timeout=400)
    trials = optuna.load_study(study_name="s", storage=f"sqlite:///{study / 'study.db'}"
                               ).get_trials(deepcopy=False)
    assert [t.params["lr"] for t in trials] == [0.02, 1.0e-7], out
    assert [t.state.name for t in trials] == ["COMPLETE", "PRUNED"], out
    jobs = re.findall(r"slurm job (\d+)", out)
    assert len(jobs) == 2, out
    learned, pruned = (slurm.job(j) for j in jobs)
    assert learned["JobState"] == "COMPLETED" and pruned["JobState"] == "CANCELLED"
    for t, info in zip(trials, (learned, pruned), strict=True):
        run = study / f"trial-{t.number:04d}" / "seed-1" / "run"
        s = json.loads((run / "summary.json").read_text())
        assert s["final_checkpoint_written"], s
        # the learner on the job's first node, its worker on the other
        log = (run.parent / "learner.log").read_text()
        assert info["BatchHost"] not in re.findall(r"worker (node\d+)-\S+ joined", log), log
        assert re.search(r"worker node\d+-\S+ joined", log), log
    assert trials[0].value == json.loads((study / "trial-0000" / "seed-1" / "run" /
                                          "summary.json").read_text())["eval_return_mean"]
    assert "lr: 0.02" in (study / "best.yaml").read_text()
