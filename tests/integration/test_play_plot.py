"""Watching and plotting: a3c play (MP4, lake path, trading picture), a3c plot, a3c envs."""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from a3c.app.play import play
from a3c.app.plot import plot_runs
from a3c.errors import UserError
from a3c.nn.models import build_model
from a3c.runs.checkpoint import save_checkpoint
from envs import env_info
from tests.helpers import cli, config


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
    import av

    with av.open(video) as container:  # H.264, which browsers and notebooks play
        assert container.streams.video[0].codec_context.name == "h264"


def test_play_records_a_gif(tmp_path):
    from PIL import Image

    run = make_checkpoint(tmp_path, env="CartPole-v1")
    gif = tmp_path / "out.gif"
    (ep,) = play(str(run), video=str(gif), seed=3, fps=25)
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.size == (600, 400)
        total = 0
        for i in range(im.n_frames):  # identical neighbours are merged, their time kept
            im.seek(i)
            total += im.info["duration"]
    assert total == (ep.length + 1) * 40


def test_recording_prints_no_display_complaint(tmp_path):
    run = make_checkpoint(tmp_path, env="CartPole-v1")
    proc = cli("play", "--checkpoint", str(run), "--video", str(tmp_path / "v.mp4"),
               env={"XDG_RUNTIME_DIR": ""}, timeout=60)
    assert proc.returncode == 0 and "XDG_RUNTIME_DIR" not in proc.stderr + proc.stdout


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
    curves = plot_runs([str(a), str(b)], str(out), x="wall_s", window=10)
    assert [c.label for c in curves] == ["run-a", "run-b"]
    assert not curves[0].per_episode  # a run from before episodes.csv: its metrics rows
    img = cv2.imread(str(out))
    assert img is not None and img.shape[:2] == (600, 1000)
    proc = cli("plot", str(a), str(b), "-o", str(tmp_path / "c2.png"), timeout=60)
    assert proc.returncode == 0 and "2 runs (run-a, run-b)" in proc.stdout


def test_plot_of_a_solved_run_reaches_its_target_and_marks_it(tmp_path):
    """The quick start's run solved at 480 while its plot, a 10-row mean of 6 metrics rows,
    ended near 190: the curve is now the stop rule's own mean over episodes."""
    run = tmp_path / "run"
    run.mkdir()
    rng = np.random.default_rng(1)
    returns = np.concatenate([np.linspace(10, 300, 200) + rng.normal(0, 30, 200),
                              np.full(20, 480.0)])
    with (run / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["wall_s", "env_steps", "return", "length", "worker"])
        for i, r in enumerate(returns):
            w.writerow([i * 0.01, 100 * i, r, int(r), "h-1-0"])
    (run / "metrics.csv").write_text("wall_s,env_steps,updates,charts/episodic_return\n"
                                     "1.0,100,1,50\n2.2,22000,9,190\n")
    (run / "summary.json").write_text(json.dumps({"solved": True, "target_return": 475.0,
                                                  "target_window": 20}))
    (curve,) = plot_runs([str(run)], str(tmp_path / "c.png"))
    assert curve.per_episode and curve.window == 20
    assert curve.mean[-1] >= curve.target == 475.0 and curve.solved_at == 100 * 219
    img = cv2.imread(str(tmp_path / "c.png"))
    assert img is not None


def test_plot_of_a_folder_that_is_not_a_run_is_a_clear_error(tmp_path):
    proc = cli("plot", str(tmp_path), "-o", str(tmp_path / "c.png"), timeout=60)
    assert proc.returncode != 0 and "no episodes.csv or metrics.csv" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_envs_lists_every_family_and_whether_it_is_installed():
    proc = cli("envs", timeout=60)
    assert proc.returncode == 0
    for name in ("gym", "atari", "minatar", "doom", "mario", "retro", "trading", "custom"):
        assert any(line.startswith(name) for line in proc.stdout.splitlines()), name
    assert "--env PongNoFrameskip-v4" in proc.stdout


def test_a_picture_of_an_env_that_draws_none_is_a_clear_error(tmp_path):
    """`a3c play --picture` on CartPole printed `picture: p.png`, exited 0 and wrote nothing."""
    run = make_checkpoint(tmp_path, env="CartPole-v1")
    png = tmp_path / "p.png"
    proc = cli("play", "--checkpoint", str(run), "--picture", str(png), timeout=60)
    assert proc.returncode == 2 and "draws no picture of its episodes" in proc.stderr
    assert "picture:" not in proc.stdout and not png.exists()
    assert "Traceback" not in proc.stderr


def test_eval_reports_how_it_acted_and_names_frozenlakes_actions(tmp_path):
    from a3c.acting.episodes import table_report

    run = make_checkpoint(tmp_path, env="CartPole-v1", algo="dqn")
    proc = cli("eval", "--checkpoint", str(run), "--episodes", "1", "--json", timeout=60)
    assert proc.returncode == 0 and json.loads(proc.stdout)["greedy"] is True  # dqn: argmax Q
    text = table_report(np.zeros((16, 4)), "FrozenLake-v1")
    assert text.splitlines()[1].split() == ["state", "\u2190", "\u2193", "\u2192", "\u2191"]
    assert table_report(np.zeros((3, 2)), "CartPole-v1").splitlines()[1].split() == [
        "state", "0", "1"]


NO_RENDER_MODE = '''
import gymnasium as gym
import numpy as np


class Env(gym.Env):
    """A user's env whose constructor takes no render_mode (not every env follows gymnasium)."""

    def __init__(self, frames=True):
        self.frames = frames
        self.observation_space = gym.spaces.Box(0, 1, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(2, np.float32), 1.0, self.t >= 5, False, {}

    def render(self):
        return np.full((32, 48, 3), 7 * self.t, np.uint8) if self.frames else None
'''


def test_play_records_an_env_whose_constructor_takes_no_render_mode(tmp_path, monkeypatch):
    """`a3c play --video` once said 'bad --env-kwargs ... render_mode' where no --env-kwargs
    were given; an env that draws frames without being asked is recorded, one that draws none
    is one line saying what gymnasium expects."""
    (tmp_path / "norender.py").write_text(NO_RENDER_MODE)
    monkeypatch.syspath_prepend(str(tmp_path))
    run = make_checkpoint(tmp_path, env="norender:Env")
    video = str(tmp_path / "out.mp4")
    episodes = play(str(run), episodes=1, video=video, seed=0)
    assert episodes[0].length == 5
    frames, w, h = read_video(video)
    assert frames == 6 and w * 32 == h * 48  # one after the reset and each step; small frames grow
    blind = make_checkpoint(tmp_path / "blind", env="norender:Env", env_kwargs={"frames": False})
    with pytest.raises(UserError, match="renders no frames .*render_mode in its constructor"):
        play(str(blind), episodes=1, video=str(tmp_path / "none.mp4"))
