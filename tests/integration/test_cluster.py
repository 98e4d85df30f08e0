"""Beyond one machine: elastic workers, the ssh and Slurm launch scripts, and a simulated
cluster of network namespaces with CURVE, delay, a bandwidth limit and a cut connection."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from tests.helpers import ROOT, free_port, wait_for

pytestmark = pytest.mark.slow

PY = [sys.executable, "-m", "a3c.app.cli"]
SOLVE = ["--env", "CartPole-v1", "--target-return", "195", "--total-steps", "1500000",
         "--eval-episodes", "0"]


def start(cmd: list[str], log: Path, **kw) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, cwd=ROOT,
                            **kw)


def read_status(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, ValueError):
        return {}



def stop_all(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# ---- elastic workers --------------------------------------------------------------------------

@pytest.mark.parametrize("algo", ["a3c", "a2c"])
def test_workers_join_and_leave_mid_run_and_the_live_count_follows(tmp_path, algo):
    run_dir = tmp_path / "run"
    addr = f"tcp://127.0.0.1:{free_port()}"
    learner = start([*PY, "learner", "--bind", addr, "--run-dir", str(run_dir), "--algo", algo,
                     "--target-return", "none", "--time-limit", "60", "--eval-episodes", "0",
                     "--heartbeat-interval", "0.5", "--heartbeat-timeout", "2",
                     "--sync-timeout", "1"], tmp_path / "learner.log")
    first = start([*PY, "worker", "--connect", addr, "--index", "0"], tmp_path / "w0.log")
    second = None
    try:
        s = wait_for(lambda: (st := read_status(run_dir)).get("env_steps", 0) > 0
                     and len(st.get("workers", [])) == 1 and st, 60, "one worker training")
        steps_one = s["env_steps"]
        second = start([*PY, "worker", "--connect", addr, "--index", "1"], tmp_path / "w1.log")
        wait_for(lambda: len(read_status(run_dir).get("workers", [])) == 2, 60, "two live")
        first.kill()  # leaves without a word: the learner notices the missed heartbeats
        first.wait()
        s = wait_for(lambda: (st := read_status(run_dir)).get("workers") is not None
                     and len(st["workers"]) == 1 and st, 30, "one live again")
        steps_left = s["env_steps"]
        wait_for(lambda: read_status(run_dir).get("env_steps", 0) > steps_left + 2000, 30,
                 "training to go on with the second worker")
        assert steps_left > steps_one
    finally:
        stop_all(learner, first, *([second] if second else []))
    log = (tmp_path / "learner.log").read_text()
    assert "1 live" in log and "2 live" in log, log


# ---- the launch scripts, with hosts as local shells -----------------------------------------

FAKE_SSH = """#!/usr/bin/env bash
# ssh HOST CMD: run CMD in this host's home folder (a folder per host under $FAKE_HOSTS)
while [ "${1#-}" != "$1" ]; do [ "$1" = -o ] && shift; shift; done
host=$1; shift
mkdir -p "$FAKE_HOSTS/$host" && cd "$FAKE_HOSTS/$host" && exec bash -c "$*"
"""

FAKE_SCP = """#!/usr/bin/env bash
# scp [opts] SRC... DEST with HOST:PATH meaning $FAKE_HOSTS/HOST/PATH (globs expand there)
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    -o) shift 2; continue ;;
    -*) shift; continue ;;
    *:*) h=${1%%:*}; p=${1#*:}; for f in $FAKE_HOSTS/$h/$p; do args+=("$f"); done ;;
    *) args+=("$1") ;;
  esac
  shift
done
exec cp -r "${args[@]}"
"""


def fake(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / "bin" / name
    path.parent.mkdir(exist_ok=True)
    path.write_text(text)
    path.chmod(0o755)
    return path


def fake_ssh(tmp_path: Path) -> tuple[Path, dict[str, str], str]:
    """Hosts as local folders: their root, the environment that makes ssh and scp fakes, the
    script."""
    hosts = tmp_path / "hosts"
    env = {**os.environ, "FAKE_HOSTS": str(hosts),
           "A3C_SSH": str(fake(tmp_path, "ssh", FAKE_SSH)),
           "A3C_SCP": str(fake(tmp_path, "scp", FAKE_SCP))}
    return hosts, env, str(ROOT / "scripts" / "launch_ssh.sh")


def test_launch_ssh_starts_learns_gathers_logs_and_stops(tmp_path):
    hosts, env, script = fake_ssh(tmp_path)
    common = ["--hosts", "alpha,beta,gamma", "--python", sys.executable]
    port = free_port()
    out = subprocess.run([script, "start", *common, "--workers", "1", "--port", str(port),
                          "--connect-host", "127.0.0.1", "--", *SOLVE, "--seed", "2"],
                         env=env, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    summary = hosts / "alpha" / "a3c-run" / "run" / "summary.json"
    try:
        wait_for(summary.is_file, 170, "the run to finish")
    finally:
        stop = subprocess.run([script, "stop", *common], env=env, capture_output=True,
                              text=True, timeout=60, cwd=tmp_path)
    assert stop.returncode == 0, stop.stderr
    s = json.loads(summary.read_text())
    assert s["solved"], s
    # the learner admitted only the keys made for the run (CURVE), one per worker
    assert len(list((hosts / "alpha" / "a3c-run" / "keys" / "allowed").iterdir())) == 2
    assert not (hosts / "beta" / "a3c-run" / "keys" / "learner.key_secret").exists()
    logs = subprocess.run([script, "logs", *common, "--into", str(tmp_path / "gathered")],
                          env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert logs.returncode == 0, logs.stderr
    assert (tmp_path / "gathered" / "alpha" / "alpha-learner.log").is_file()
    assert (tmp_path / "gathered" / "beta" / "beta-worker-0.log").is_file()
    assert (tmp_path / "gathered" / "gamma" / "gamma-worker-1.log").is_file()
    assert "joined run" in (tmp_path / "gathered" / "gamma" / "gamma-worker-1.log").read_text()


def ssh_run(tmp_path: Path, flags: list[str], learner_flags: list[str]) -> tuple[str, Path, dict]:
    """``launch_ssh.sh start`` on two fake hosts (2 workers) with ``flags``, then ``stop``
    once the run is over: start's output, the run's folder on the learner's host, its summary."""
    hosts, env, script = fake_ssh(tmp_path)
    common = ["--hosts", "alpha,beta", "--python", sys.executable]
    out = subprocess.run([script, "start", *common, "--workers", "2", *flags,
                          "--connect-host", "127.0.0.1", "--", *SOLVE, *learner_flags],
                         env=env, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    run = hosts / "alpha" / "a3c-run"
    try:
        wait_for((run / "run" / "summary.json").is_file, 170, "the run to finish")
    finally:
        stop = subprocess.run([script, "stop", *common], env=env, capture_output=True,
                              text=True, timeout=60, cwd=tmp_path)
    assert stop.returncode == 0, stop.stderr
    return out.stdout, run, json.loads((run / "run" / "summary.json").read_text())


def test_launch_ssh_with_two_learner_shards_solves(tmp_path):
    port = free_port()
    out, run, s = ssh_run(tmp_path, ["--port", str(port), "--shards", "2"], ["--seed", "3"])
    assert f"learner shard 1 on alpha:{port + 1}" in out
    assert s["solved"] and s["rejected"] == {}, s
    shard = s["learner_shards"][1]
    assert shard["endpoint"] == f"tcp://127.0.0.1:{port + 1}" and shard["applied"] > 0, shard
    # the workers' pairs and the shard's own, all allowlisted
    assert len(list((run / "keys" / "allowed").iterdir())) == 3
    assert "the head says stop" in (run / "logs" / "alpha-shard-1.log").read_text()


def test_launch_ssh_with_two_data_parallel_learners_solves(tmp_path):
    out, run, s = ssh_run(tmp_path, ["--port", str(free_port()), "--learners", "2"],
                          ["--algo", "ppo", "--seed", "3"])
    assert "learner rank 1 on alpha" in out
    assert s["solved"] and s["learners"] == 2, s
    rank = (run / "logs" / "alpha-rank-1.log").read_text()
    assert f"the head says stop after {s['updates']} updates" in rank, rank


FAKE_SCONTROL = """#!/usr/bin/env bash
# scontrol show hostnames LIST: this machine twice (learner node, one worker node)
printf 'localhost\\n127.0.0.1\\n'
"""

FAKE_SRUN = """#!/usr/bin/env bash
# srun [--opt=value ...] CMD...: run CMD here once per task (SLURM_PROCID set)
ntasks=1
while [ "${1#--}" != "$1" ]; do
  case "$1" in --ntasks=*) ntasks=${1#--ntasks=} ;; esac
  shift
done
for i in $(seq 0 $(( ntasks - 1 ))); do SLURM_PROCID=$i "$@" & done
wait
"""


def test_slurm_script_runs_a_learner_task_and_worker_tasks(tmp_path):
    fake(tmp_path, "scontrol", FAKE_SCONTROL)
    fake(tmp_path, "srun", FAKE_SRUN)
    run_dir = tmp_path / "slurm"
    env = {**os.environ, "PATH": f"{tmp_path / 'bin'}:{os.environ['PATH']}",
           "SLURM_JOB_NODELIST": "node[0-1]", "SLURM_JOB_ID": "42", "SLURM_CPUS_ON_NODE": "3",
           "PORT": str(free_port()), "PYTHON": sys.executable, "RUN_DIR": str(run_dir)}
    out = subprocess.run(["bash", str(ROOT / "scripts" / "slurm.sbatch"), *SOLVE, "--seed", "3"],
                         env=env, capture_output=True, text=True, timeout=200, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr + (run_dir / "learner.log").read_text()
    assert "1 worker nodes x 2 workers" in out.stdout
    s = json.loads((run_dir / "run" / "summary.json").read_text())
    assert s["solved"], s
    assert {p.name for p in run_dir.glob("worker-*.log")} == {"worker-0.log", "worker-1.log"}


# ---- the simulated cluster --------------------------------------------------------------------

def netns_usable() -> str:
    if os.geteuid() != 0:
        return "needs root (network namespaces)"
    if shutil.which("ip") is None or shutil.which("tc") is None:
        return "needs iproute2 (ip, tc)"
    probe = f"a3cprobe{uuid.uuid4().hex[:6]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot make network namespaces here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


@pytest.fixture
def cluster(request):
    why = netns_usable()
    if why:
        pytest.skip(why)
    prefix = f"a3c{uuid.uuid4().hex[:5]}"
    script = str(ROOT / "scripts" / "netns_cluster.sh")
    rate = getattr(request, "param", "")
    args = [script, "up", "--hosts", "3", "--prefix", prefix, *(["--rate", rate] if rate else [])]
    subprocess.run(args, check=True, capture_output=True, text=True)

    def exec_in(host: int, cmd: list[str], log: Path) -> subprocess.Popen:
        return start(["ip", "netns", "exec", f"{prefix}-h{host}", *cmd], log)

    try:
        yield exec_in
    finally:
        subprocess.run([script, "down", "--prefix", prefix], capture_output=True)
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert prefix not in left


def run_on_cluster(tmp_path: Path, exec_in, *, via_proxy: bool, seed: str) -> tuple[dict, str]:
    keys = tmp_path / "keys"
    subprocess.run([*PY, "keys", "generate", str(keys), "--workers", "2"], check=True,
                   capture_output=True, cwd=ROOT)
    run_dir = tmp_path / "run"
    learner = exec_in(0, [*PY, "learner", "--bind", "tcp://0.0.0.0:5555", "--keys", str(keys),
                          "--run-dir", str(run_dir), *SOLVE, "--seed", seed],
                      tmp_path / "learner.log")
    procs = [learner]
    port = 5555
    proxy_log = tmp_path / "proxy.log"
    if via_proxy:
        port = 6000
        procs.append(exec_in(0, [sys.executable, str(ROOT / "scripts" / "tcp_proxy.py"),
                                 "--listen", "10.77.0.1:6000", "--target", "127.0.0.1:5555",
                                 "--delay-ms", "20", "--jitter-ms", "2", "--cut-after", "4",
                                 "--stats", str(tmp_path / "proxy.json")], proxy_log))
    for i in (0, 1):
        procs.append(exec_in(i + 1, [*PY, "worker", "--connect", f"tcp://10.77.0.1:{port}",
                                     "--keys", str(keys), "--key-name", f"worker-{i}",
                                     "--index", str(i), "--request-timeout", "5"],
                             tmp_path / f"worker-{i}.log"))
    try:
        learner.wait(200)
    finally:
        stop_all(*procs[1:], learner)
    out = (tmp_path / "learner.log").read_text()
    assert learner.returncode == 0, out
    return json.loads((run_dir / "summary.json").read_text()), out


def test_cluster_with_curve_solves_cartpole(tmp_path, cluster):
    s, log = run_on_cluster(tmp_path, cluster, via_proxy=False, seed="4")
    assert s["solved"] and s["rejected"] == {}, s
    assert log.count("joined") >= 2


@pytest.mark.parametrize("cluster", ["100mbit"], indirect=True)
def test_cluster_with_delay_bandwidth_limit_and_a_cut_link_still_solves(tmp_path, cluster):
    s, log = run_on_cluster(tmp_path, cluster, via_proxy=True, seed="5")
    assert s["solved"], s
    stats = json.loads((tmp_path / "proxy.json").read_text())
    assert stats["cuts"] == 1
    assert stats["connections"] >= 4, stats  # both workers came back after the cut


def test_cluster_with_two_learner_shards_on_two_hosts_solves_cartpole(tmp_path, cluster):
    """The head on host 0, shard 1 on host 1 (bound to every interface, reached at the
    address the head saw it connect from), workers on hosts 1 and 2; CURVE throughout."""
    keys = tmp_path / "keys"
    subprocess.run([*PY, "keys", "generate", str(keys), "--workers", "3"], check=True,
                   capture_output=True, cwd=ROOT)
    run_dir = tmp_path / "run"
    learner = cluster(0, [*PY, "learner", "--bind", "tcp://0.0.0.0:5555", "--keys", str(keys),
                          "--run-dir", str(run_dir), "--learner-shards", "2", *SOLVE,
                          "--seed", "6"], tmp_path / "learner.log")
    shard = cluster(1, [*PY, "shard", "--connect", "tcp://10.77.0.1:5555", "--index", "1",
                        "--bind", "tcp://0.0.0.0:5600", "--keys", str(keys),
                        "--key-name", "worker-2"], tmp_path / "shard.log")
    workers = [cluster(i + 1, [*PY, "worker", "--connect", "tcp://10.77.0.1:5555", "--keys",
                               str(keys), "--key-name", f"worker-{i}", "--index", str(i)],
                       tmp_path / f"worker-{i}.log") for i in (0, 1)]
    try:
        learner.wait(200)
        shard.wait(30)
    finally:
        stop_all(*workers, shard, learner)
    out = (tmp_path / "learner.log").read_text()
    assert learner.returncode == 0, out
    assert shard.returncode == 0, (tmp_path / "shard.log").read_text()
    assert "serving parameters" in out and "at tcp://10.77.0.2:5600" in out, out
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["solved"] and s["rejected"] == {}, s
    head, other = s["learner_shards"]
    assert other["endpoint"] == "tcp://10.77.0.2:5600" and other["applied"] > 0
    assert other["rejected"] == {}
