"""The status view: plain lines parse back; the rich table renders every worker."""

from __future__ import annotations

from rich.console import Console

from a3c.app.launcher import _error_lines, _last_error, summary_text
from a3c.runs.status import parse_plain_line, plain_line, progress, rich_table

STATUS = {
    "state": "training", "algo": "a3c", "env": "CartPole-v1", "wall_s": 3.25, "env_steps": 12345,
    "sps": 6789.4, "updates": 77, "updates_per_s": 23.5, "return_window": 101.25,
    "target": 475.0, "episodes": 40, "staleness": 1.5, "rejected": {"shape": 2, "body": 1},
    "total_steps": 100000, "time_limit": 0,
    "workers": [{"name": "h-1-0", "slot": 0, "state": "training", "steps": 6000, "sps": 3000.0,
                 "episodes": 20, "last_return": 99.0, "version_lag": 1, "seen_s_ago": 0.1}],
}


def test_plain_line_parses_back():
    fields = parse_plain_line(plain_line(STATUS))
    assert fields["env_steps"] == "12345" and fields["return"] == "101.2"
    assert fields["rejected"] == "3" and fields["workers"] == "1"
    assert fields["state"] == "training" and float(fields["sps"]) == 6789


def test_returns_show_the_digits_that_tell_them_from_the_target():
    fields = parse_plain_line(plain_line({**STATUS, "return_window": 0.8999, "target": 0.9}))
    assert fields["return"] == "0.8999" and fields["target"] == "0.9"
    fields = parse_plain_line(plain_line({**STATUS, "return_window": -20.35, "target": 18.0}))
    assert fields["return"] == "-20.35" and fields["target"] == "18"


def test_an_evaluation_shows_its_progress_and_no_training_rates():
    ev = {"id": 1, "kind": "final", "version": 7, "done": 12, "total": 20, "elapsed_s": 8.25}
    status = {**STATUS, "state": "evaluating", "sps": None, "updates_per_s": None,
              "evaluation": ev}
    fields = parse_plain_line(plain_line(status))
    assert fields["eval"] == "12/20" and fields["eval_s"] == "8.2"
    assert fields["sps"] == "-" and fields["updates_per_s"] == "-"
    console = Console(record=True, width=160)
    console.print(rich_table(status, {}))
    assert "final evaluation: 12/20 episodes" in console.export_text()


def test_progress_follows_the_nearest_stop_rule():
    assert progress(STATUS) == (101.25 / 475.0, "return")
    assert progress({**STATUS, "return_window": None}) == (0.12345, "steps")
    assert progress({**STATUS, "time_limit": 4.0})[1] == "time"


def test_rich_table_shows_workers_and_processes():
    console = Console(width=160, record=True)
    console.print(rich_table(STATUS, {"h-1-0": "running", "h-2-1": "restarting"}))
    text = console.export_text()
    assert "h-1-0" in text and "training" in text and "12,345" in text
    assert "h-2-1" in text and "not joined" in text


def test_summary_text_names_the_run_files():
    s = {"solved": True, "stop_reason": "target", "return_window": 480.0, "target_return": 475.0,
         "env_steps": 1000, "updates": 10, "episodes": 5, "wall_s": 1.0, "eval_episodes": 20,
         "eval_return_mean": 500.0, "eval_return_std": 0.0, "run_dir": "runs/x",
         "checkpoint": "runs/x/checkpoints/ckpt-000000010.pt", "tensorboard_logdir": "runs/x"}
    text = summary_text(s)
    assert text.startswith("solved") and "tensorboard --logdir runs/x" in text
    assert "not solved (stopped by time_limit)" in summary_text(
        {**s, "solved": False, "stop_reason": "time_limit", "eval_episodes": 0})


def test_a_process_logs_last_error_is_found_for_the_terminal(tmp_path):
    log = tmp_path / "worker-0.log"
    log.write_text("worker w: joined run r\nTraceback (most recent call last):\n"
                   '  File "x.py", line 3, in step\nRuntimeError: the port is closed\n')
    assert _last_error(log) == "RuntimeError: the port is closed"
    log.write_text("worker h-1-0: error: the env failed: boom\nworker h-1-0: bye\n")
    assert _last_error(log) == "error: the env failed: boom"
    log.write_text("worker w: joined run r\n")
    assert _last_error(log) == ""
    log.write_text("learner [   0.44s]: error: the env failed (worker w): x\n")
    assert _error_lines(log) == ["error: the env failed (worker w): x"]


def test_the_status_shows_env_errors_and_slow_workers():
    status = {"state": "training", "env_errors": 3,
              "workers": [{"name": "w0", "slot": 0, "state": "slow", "slow_s": 12.0,
                           "steps": 0, "sps": 0.0, "episodes": 0, "last_return": None,
                           "version_lag": 0}]}
    fields = parse_plain_line(plain_line(status))
    assert fields["env_errors"] == "3" and fields["slow"] == "1" and fields["slow_s"] == "12.0"
    console = Console(width=200, record=True)
    console.print(rich_table(status, {}))
    text = console.export_text()
    assert "env errors" in text and "slow (12s step)" in text
    assert "slow" not in parse_plain_line(plain_line({**status, "workers": []}))
