"""Watching a trained agent: play episodes from a checkpoint, record them as MP4, and show
what the agent did in envs without pictures (FrozenLake: the path on the lake; spread
trading: price, position and P&L over time as a PNG)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from a3c.errors import UserError


@dataclass
class Episode:
    ret: float = 0.0
    length: int = 0
    states: list[int] = field(default_factory=list)  # discrete observations (FrozenLake)
    trace: list[dict[str, Any]] = field(default_factory=list)  # per step, for --picture
    lake: str = ""  # FrozenLake: the map with the path taken (see lake_path)


class VideoWriter:
    """RGB frames into an MP4 (opencv's VideoWriter, mp4v codec)."""

    def __init__(self, path: str, fps: float):
        self.path, self.fps = path, fps
        self.writer: Any = None
        self.size: tuple[int, int] | None = None

    def add(self, frame: np.ndarray) -> None:
        import cv2

        frame = np.asarray(frame)
        if frame.dtype != np.uint8:  # float images in [0, 1] (MinAtar) or [0, 255]
            scale = 255.0 if frame.size and float(frame.max()) <= 1.0 else 1.0
            frame = np.clip(frame * scale, 0, 255).astype(np.uint8)
        if min(frame.shape[:2]) < 84:  # tiny boards: nearest-neighbour upscaling
            k = -(-84 // min(frame.shape[:2]))
            frame = frame.repeat(k, axis=0).repeat(k, axis=1)
        if frame.ndim == 2:
            frame = np.repeat(frame[..., None], 3, axis=-1)
        h, w = frame.shape[:2]
        if self.writer is None:
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            fourcc = cv2.VideoWriter_fourcc(*"mp4v")  # type: ignore[attr-defined]
            self.writer = cv2.VideoWriter(self.path, fourcc, self.fps, (w, h))
            if not self.writer.isOpened():
                raise UserError(f"--video {self.path}: opencv cannot write MP4 files here")
            self.size = (w, h)
        if (w, h) != self.size:
            frame = cv2.resize(frame, self.size)
        self.writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()


def play(checkpoint: str, *, env: str | None = None, episodes: int = 1,
         video: str | None = None, greedy: bool = False, render: str | None = None,
         seed: int = 0, fps: float = 30.0, max_steps: int = 100_000,
         picture: str | None = None) -> list[Episode]:
    """Play ``episodes`` episodes of a checkpoint's policy; returns what happened."""
    import torch

    from a3c.evaluate import load_model
    from a3c.stepper import sample_actions
    from envs import family, make_env

    if episodes < 1:
        raise UserError("--episodes must be >= 1")
    if render == "human" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UserError("--render human needs a display (none here); record with --video")
    model, cfg, _ = load_model(checkpoint, env)
    spec = env or cfg.env
    fam = family(spec)
    kwargs = dict(cfg.env_kwargs)
    if video and not fam.frames:
        hint = ": use --picture out.png" if fam.picture is not None else ""
        raise UserError(f"{spec} has no frames to record{hint}")
    if picture and fam.picture is None:
        raise UserError(f"--picture: {spec} draws no picture of its episodes (the {fam.name} "
                        "family has none; record frames with --video)")
    if render == "human":
        kwargs["render_mode"] = "human"
    elif video:
        kwargs["render_mode"] = "rgb_array"
    try:
        e = make_env(spec, training=False, **kwargs)
    except UserError:
        raise
    except Exception as ex:  # an env that cannot render this way
        raise UserError(f"cannot make {spec} with render_mode={kwargs.get('render_mode')}: "
                        f"{ex}") from None
    writer = VideoWriter(video, fps) if video else None
    greedy = greedy or model.greedy_only
    out: list[Episode] = []
    try:
        for i in range(episodes):
            obs, _ = e.reset(seed=seed + i)
            state = model.initial_state(1)
            ep = Episode()
            if isinstance(obs, (int, np.integer)):
                ep.states.append(int(obs))
            if writer is not None:
                writer.add(_frame(e))
            for _ in range(max_steps):
                with torch.inference_mode():
                    scores, _, state = model.step(torch.as_tensor(np.asarray(obs)[None]), state)
                action = int(sample_actions(scores, greedy)[0])
                obs, reward, terminated, truncated, info = e.step(action)
                ep.ret += float(reward)
                ep.length += 1
                if isinstance(obs, (int, np.integer)):
                    ep.states.append(int(obs))
                if picture and fam.trace is not None:
                    ep.trace.append(fam.trace(e, info, float(reward)))
                if writer is not None:
                    writer.add(_frame(e))
                if terminated or truncated:
                    break
            out.append(ep)
    finally:
        e.close()
        if writer is not None:
            writer.close()
    if picture and fam.picture is not None:
        fam.picture(out[-1].trace, picture)
    if out[-1].states:
        out[-1].lake = lake_path(spec, cfg.env_kwargs, out[-1].states)
    return out


def _frame(env: Any) -> np.ndarray:
    frame = env.render()
    if frame is None:
        raise UserError("this env renders no frames (render_mode=rgb_array gave nothing)")
    return np.asarray(frame)


def lake_path(env_spec: str, env_kwargs: dict[str, Any], states: list[int]) -> str:
    """The FrozenLake map with the cells the agent stood on marked '*'."""
    from envs import make_env

    e = make_env(env_spec, **env_kwargs)
    desc = getattr(e.unwrapped, "desc", None)
    e.close()
    if desc is None:
        return ""
    cols = desc.shape[1]
    seen = set(states)
    lines = []
    for r, row in enumerate(desc):
        cells = []
        for c, ch in enumerate(row):
            ch = ch.decode() if isinstance(ch, bytes) else str(ch)
            cells.append("*" if r * cols + c in seen and ch in "SF" else ch)
        lines.append(" ".join(cells))
    return "\n".join(lines)
