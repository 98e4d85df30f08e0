"""The benchmark scripts' own logic: what would make a printed figure wrong whatever the
machine's speed (the speeds themselves are the scripts' to print, not a test's to judge)."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys

import pytest

from tests.helpers import ROOT


def script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_bench_worker_reads_the_frames_per_agent_step_and_times_the_emulator_below():
    probe = script("bench_worker").probe
    assert probe("CartPole-v1", {}, steps=10) == (1, None)
    if importlib.util.find_spec("ale_py") is None:
        pytest.skip("ale_py is not installed (pip install -e '.[all]')")
    skip, emulator = probe("PongNoFrameskip-v4", {}, steps=50)
    assert skip == 4 and emulator is not None and emulator > 0
    assert probe("PongNoFrameskip-v4", {"frame_skip": 2}, steps=10)[0] == 2


def test_bench_worker_splits_a_workers_payload_into_env_and_model():
    out = subprocess.run([sys.executable, "scripts/bench_worker.py", "--env", "CartPole-v1",
                          "--rollouts", "3"], capture_output=True, text=True, cwd=ROOT,
                         timeout=120, check=True).stdout
    env = float(re.search(r"env \(vector env steps\): +([\d.]+) ms", out)[1])
    model = float(re.search(r"model \(acting and gradient\): +([\d.]+) ms", out)[1])
    whole = float(re.search(r"whole payload: +([\d.]+) ms", out)[1])
    assert env > 0 and model > 0
    # medians of per-payload figures: the parts add up to the whole within their spread
    assert 0.5 * whole <= env + model <= 2.0 * whole
    assert "frames/s" not in out  # CartPole skips no frames: agent steps are the only rate


def test_bench_worker_refuses_an_unknown_env_in_one_line():
    proc = subprocess.run([sys.executable, "scripts/bench_worker.py", "--env", "Nope-v0"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: unknown env 'Nope-v0'")
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_bench_cartpole_draws_every_candidate_and_seed_as_the_stop_rule_sees_it(tmp_path,
                                                                                 monkeypatch):
    """The learning-curve picture: one line per seed of each candidate, each the running mean
    the stop rule judges (so a curve crosses the target where the run stopped)."""
    bench = script("bench_cartpole")
    drawn: list[tuple[str, list[int], list[float]]] = []
    import matplotlib.axes

    real_plot = matplotlib.axes.Axes.plot

    def spy(self, x, y, *args, **kwargs):
        drawn.append((kwargs.get("label") or "", list(x), list(y)))
        return real_plot(self, x, y, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
    ours = [{"curve": [(10 * i, float(i)) for i in range(1, 41)]},
            {"curve": [(20, 500.0), (40, 500.0)]}]
    theirs = [{"curve": [(5, 1.0), (9, 3.0)]}]
    out = tmp_path / "curves.png"
    bench.plot({"a3c": ours, "sb3_a2c": theirs}, str(out))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [label for label, _, _ in drawn] == ["ours: a3c", "", "SB3 A2C"]
    _, x, y = drawn[0]
    assert x == list(range(10, 410, 10))
    assert y[0] == 1.0 and y[-1] == sum(range(21, 41)) / 20  # the mean of the last 20
    assert drawn[2][2] == [1.0, 2.0]


def test_bench_suite_judges_the_best_of_each_side_in_each_mode_and_counts_failed_seeds_out():
    """The README's table: per env and evaluation mode (greedy, sampled) the best of ours
    against the best of SB3's in that mode, met only at SB3's evaluation or above in at most
    half its training time; the env is met when both modes are; a failed seed is no zero."""
    bench = script("bench_suite")
    cartpole = next(e for e in bench.SUITE if e.env == "CartPole-v1")

    def r(greedy: float, sampled: float, train_s: float) -> dict:
        return {"greedy": greedy, "sampled": sampled, "train_s": train_s, "sps": 1000.0}

    cells = [bench.Cell("CartPole-v1", "ours", "ppo", [r(500, 500, 30), r(480, 480, 40),
                                                        {"error": "x"}]),
             bench.Cell("CartPole-v1", "ours", "a3c", [r(495, 300, 5)]),
             bench.Cell("CartPole-v1", "sb3", "ppo", [r(490, 470, 100)]),
             bench.Cell("CartPole-v1", "sb3", "a2c", [{"error": "diverged"}])]
    (row,) = bench.verdicts(cells, [cartpole], quick=True)
    g, s = row["greedy"], row["sampled"]
    # greedy: a3c's 495 is the best of ours; sampled: ppo's mean of its two good seeds
    assert g["ours"] == "a3c" and g["ours_eval"] == 495.0 and g["wall_ratio"] == 0.05
    assert s["ours"] == "ppo" and s["ours_eval"] == 490.0 and s["ours_seeds"] == 2
    assert g["sb3_eval"] == 490.0 and s["sb3_eval"] == 470.0 and s["wall_ratio"] == 0.35
    assert g["met"] and s["met"] and row["met"]
    assert row["steps"] == cartpole.steps // 2  # --quick halves the budget
    # a one-seed cell (a3c's here; SB3's under --sb3-seeds 1) says so, not +/- 0
    assert ("| a3c 495.0 (1 seed); ppo 490.0 +/- 10.0 | ppo 490.0 (1 seed); ppo 470.0 (1 seed) "
            "| 0.05x, 0.35x | yes; yes |") in bench.markdown([row])
    cells[2].results[0]["sampled"] = 495.0  # SB3 better when sampled: that mode not met
    row = bench.verdicts(cells, [cartpole], quick=False)[0]
    assert row["greedy"]["met"] and not row["sampled"]["met"] and not row["met"]
    cells[2].results[0].update(sampled=470.0, train_s=60.0)  # ppo in over half SB3's time
    row = bench.verdicts(cells, [cartpole], quick=False)[0]
    assert row["greedy"]["met"] and not row["sampled"]["met"]
    assert "1 failed: x" in cells[0].line()
    # every env of the suite is one our algorithms and SB3's accept
    assert all(e.ours and e.sb3 for e in bench.SUITE)
    assert {e.env for e in bench.SUITE if e.memory} == {f"tests.memory_env:{t}"
                                                        for t in ("Recall", "TMaze", "Count")}


def test_bench_scaling_ceiling_prints_one_json_line_a_cell_with_the_learners_cpu():
    """The figures device_check.sh collects: gradients applied/s by a real learner of the
    Pong CNN-LSTM and its CPU time per gradient, as JSON lines only."""
    if importlib.util.find_spec("ale_py") is None:
        pytest.skip("ale_py is not installed (pip install -e '.[all]')")
    out = subprocess.run([sys.executable, "scripts/bench_scaling.py", "ceiling", "--json",
                          "--dtypes", "float32", "--apply-batch", "1,auto", "--senders", "2",
                          "--seconds", "1", "--warm", "0.5", "--worker-seconds", "0",
                          "--shards", "1,2"],
                         capture_output=True, text=True, cwd=ROOT, timeout=300, check=True)
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    assert [(r["shards"], r["apply_batch"]) for r in rows] == [(1, "1"), (1, "auto"),
                                                               (2, "1"), (2, "auto")]
    for r in rows:
        assert r["learner_device"] == "cpu" and r["grads_per_s"] > 0 and r["dropped"] == 0
        assert 0 < r["learner_cpu_ms_per_gradient"] < 1000
        assert r["steps_per_s"] <= r["grads_per_s"] + 1e-9  # a step applies one or more
        # the busiest learner process's figure, one a shard
        assert len(r["cpu_ms_per_gradient_by_shard"]) == r["shards"]
        assert r["learner_cpu_ms_per_gradient"] == pytest.approx(
            max(r["cpu_ms_per_gradient_by_shard"]), abs=1e-3)
    assert "Pong CNN-LSTM" in out.stderr


def test_bench_suite_removes_our_run_folders_unless_kept(tmp_path):
    """Without --keep nothing of a run stays in the temporary folder; with it each run folder
    stays, named, and the JSON points at it; a folder that holds anything is refused."""
    def suite(*flags: str) -> subprocess.CompletedProcess:
        env = {**os.environ, "TMPDIR": str(tmp_path / "tmp")}
        return subprocess.run(
            [sys.executable, "scripts/bench_suite.py", "--quick", "--only", "CartPole-v1",
             "--ours", "ppo", "--sb3", "none", *flags, "--", "--total-steps", "2000"],
            capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)

    (tmp_path / "tmp").mkdir()
    out = suite("--json", str(tmp_path / "a.json"))
    assert out.returncode == 0, out.stdout + out.stderr
    (cell,) = json.loads((tmp_path / "a.json").read_text())
    assert "error" not in cell["results"][0] and "run_dir" not in cell["results"][0], cell
    assert list((tmp_path / "tmp").iterdir()) == []
    keep = tmp_path / "kept"
    out = suite("--json", str(tmp_path / "b.json"), "--keep", str(keep))
    assert out.returncode == 0, out.stdout + out.stderr
    (cell,) = json.loads((tmp_path / "b.json").read_text())
    assert cell["results"][0]["run_dir"] == str(keep / "CartPole-v1-ppo-seed1")
    assert (keep / "CartPole-v1-ppo-seed1" / "summary.json").is_file()
    again = suite("--keep", str(keep))
    assert again.returncode == 2 and "not an empty folder" in again.stderr.strip().splitlines()[-1]
    assert "Traceback" not in again.stderr
