"""Watching and plotting: a3c play (MP4, lake path, trading picture), a3c plot, a3c envs."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from a3c.checkpoint import save_checkpoint
from a3c.errors import UserError
from a3c.models import build_model
from a3c.play import play
from a3c.plot import plot_runs
from envs import env_info
from tests.conftest import cli, config


def make_checkpoint(tmp_path: Path, **cfg_values) -> Path:
    """A run folder with one checkpoint of an untrained model for ``cfg_values``."""
    cfg = config(**cfg_values)
    info = env_info(cfg.env, cfg.env_kwargs)
    torch.manual_seed(0)
    model = build_model(cfg, info.observation_space, info.action_space)
    run = tmp_path / "run"
    save_checkpoint(run / "checkpoints", {"config": dataclasses.asdict(cfg),
                                          "model": model.state_dict()}, 0, 1)
    return run


def read_video(path: str) -> tuple[int, int, int]:
    cap = cv2.VideoCapture(path)
    frames = 0
    w = h = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames += 1
        h, w = frame.shape[:2]
    cap.release()
    return frames, w, h


def test_play_records_cartpole_as_mp4(tmp_path):
    run = make_checkpoint(tmp_path, env="CartPole-v1")
    video = str(tmp_path / "out.mp4")
    episodes = play(str(run), episodes=2, video=video, seed=3)
    assert len(episodes) == 2 and all(ep.length > 0 for ep in episodes)
    assert all(ep.ret == ep.length for ep in episodes)  # CartPole pays 1 per step
    frames, w, h = read_video(video)
    # one frame after each reset, one after each step
    assert frames == sum(ep.length + 1 for ep in episodes)
    assert (w, h) == (600, 400)


def test_play_records_a_pixel_env(tmp_path):
    if importlib.util.find_spec("ale_py") is None:
        pytest.skip("ale_py is not installed (pip install -e '.[all]')")
    run = make_checkpoint(tmp_path, env="ALE/Breakout-v5", lstm=True, lstm_size=32)
    video = str(tmp_path / "breakout.mp4")
    (ep,) = play(str(run), video=video, seed=1, greedy=True)
    frames, w, h = read_video(video)
    assert frames == ep.length + 1 and (w, h) == (160, 210)  # the game's own screen


def test_cli_play_prints_returns_and_the_path_on_the_lake(tmp_path):
    run = make_checkpoint(tmp_path, env="FrozenLake-v1", algo="qlearn")
    proc = cli("play", "--checkpoint", str(run), "--episodes", "3", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert len(re.findall(r"^episode \d+: return", proc.stdout, re.M)) == 3
    lake = proc.stdout.split("stood):\n")[1].splitlines()[:4]
    assert len(lake) == 4 and all(len(row.split()) == 4 for row in lake)
    assert lake[0].split()[0] == "*"  # the start cell was stood on
    assert lake[3].split()[3] == "G"


def test_play_trading_draws_price_position_and_pnl(tmp_path):
    run = make_checkpoint(tmp_path, env="trading:spread", algo="dqn")
    png = tmp_path / "trades.png"
    (ep,) = play(str(run), picture=str(png))
    assert ep.length == 100 and len(ep.trace) == 100
    img = cv2.imread(str(png))
    assert img is not None and img.shape[:2] == (700, 1000)
    with pytest.raises(UserError, match="--picture"):
        play(str(run), video=str(tmp_path / "x.mp4"))


def test_render_human_without_a_display_is_a_user_error(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    run = make_checkpoint(tmp_path, env="CartPole-v1")
    proc = cli("play", "--checkpoint", str(run), "--render", "human",
               env={"DISPLAY": "", "WAYLAND_DISPLAY": ""}, timeout=60)
    assert proc.returncode != 0 and "needs a display" in proc.stderr
    assert "Traceback" not in proc.stderr


def write_metrics(folder: Path, returns: list[float]) -> Path:
    folder.mkdir(parents=True)
    with (folder / "metrics.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["wall_s", "env_steps", "updates", "charts/episodic_return"])
        w.writerow([0.5, 0, 0, ""])  # before any episode ended
        for i, r in enumerate(returns):
            w.writerow([i + 1.0, 1000 * (i + 1), i, r])
    return folder


def test_plot_two_runs_one_line_each(tmp_path):
    rng = np.random.default_rng(0)
    a = write_metrics(tmp_path / "run-a", list(np.linspace(10, 200, 40) + rng.normal(0, 5, 40)))
    b = write_metrics(tmp_path / "run-b", list(np.linspace(10, 400, 30)))
    out = tmp_path / "curves.png"
    labels = plot_runs([str(a), str(b)], str(out), x="wall_s")
    assert labels == ["run-a", "run-b"]
    img = cv2.imread(str(out))
    assert img is not None and img.shape[:2] == (600, 1000)
    proc = cli("plot", str(a), str(b), "-o", str(tmp_path / "c2.png"), timeout=60)
    assert proc.returncode == 0 and "2 runs (run-a, run-b)" in proc.stdout


def test_plot_of_a_folder_that_is_not_a_run_is_a_clear_error(tmp_path):
    proc = cli("plot", str(tmp_path), "-o", str(tmp_path / "c.png"), timeout=60)
    assert proc.returncode != 0 and "no metrics.csv" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_envs_lists_every_family_and_whether_it_is_installed():
    proc = cli("envs", timeout=60)
    assert proc.returncode == 0
    for name in ("gym", "atari", "minatar", "doom", "mario", "retro", "trading", "custom"):
        assert any(line.startswith(name) for line in proc.stdout.splitlines()), name
    assert "--env PongNoFrameskip-v4" in proc.stdout
