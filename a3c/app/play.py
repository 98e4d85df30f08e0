"""Watching a trained agent: play episodes from a checkpoint, record them as MP4, and show
what the agent did in envs without pictures (FrozenLake: the path on the lake; spread
trading: price, position and P&L over time as a PNG)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from a3c.acting.episodes import load_model
from a3c.errors import UserError
from envs import family, make_env
from envs.spaces import PackedBox, packed


@dataclass
class Episode:
    ret: float = 0.0
    length: int = 0
    states: list[int] = field(default_factory=list)  # discrete observations (FrozenLake)
    trace: list[dict[str, Any]] = field(default_factory=list)  # per step, for --picture
    lake: str = ""  # FrozenLake: the map with the path taken (see lake_path)


class VideoWriter:
    """RGB frames into an H.264 MP4 (PyAV's libx264, yuv420p: what browsers, VS Code and
    Jupyter play) or, for a path ending in .gif, an animated GIF (Pillow)."""

    def __init__(self, path: str, fps: float):
        self.path, self.fps = path, fps
        self.gif = path.lower().endswith(".gif")
        self.container: Any = None
        self.stream: Any = None
        self.frames: list[Any] = []  # GIF frames, written at close
        self.size: tuple[int, int] | None = None

    def add(self, frame: np.ndarray) -> None:
        frame = np.asarray(frame)
        if frame.dtype != np.uint8:  # float images in [0, 1] (MinAtar) or [0, 255]
            scale = 255.0 if frame.size and float(frame.max()) <= 1.0 else 1.0
            frame = np.clip(frame * scale, 0, 255).astype(np.uint8)
        if min(frame.shape[:2]) < 84:  # tiny boards: nearest-neighbour upscaling
            k = -(-84 // min(frame.shape[:2]))
            frame = frame.repeat(k, axis=0).repeat(k, axis=1)
        if frame.ndim == 2:
            frame = np.repeat(frame[..., None], 3, axis=-1)
        frame = np.ascontiguousarray(frame[..., :3])
        if self.size is None:
            h, w = frame.shape[:2]
            self.size = (w - w % 2, h - h % 2)  # yuv420p wants even sides
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            if not self.gif:
                self._open()
        w, h = self.size
        if frame.shape[:2] != (h, w):
            import cv2  # only the writer this file's format needs

            frame = cv2.resize(frame, (w, h)) if abs(frame.shape[1] - w) > 1 or \
                abs(frame.shape[0] - h) > 1 else frame[:h, :w]
        if self.gif:
            from PIL import Image  # only the writer this file's format needs

            self.frames.append(Image.fromarray(frame))
            return
        import av  # only the writer this file's format needs

        video = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
        for packet in self.stream.encode(video):
            self.container.mux(packet)

    def _open(self) -> None:
        import av  # only the writer this file's format needs

        assert self.size is not None
        try:
            self.container = av.open(self.path, mode="w")
        except (OSError, ValueError) as e:
            raise UserError(f"--video {self.path}: cannot write it: {e}") from None
        self.stream = self.container.add_stream("libx264", rate=round(self.fps))
        self.stream.width, self.stream.height = self.size
        self.stream.pix_fmt = "yuv420p"

    def close(self) -> None:
        if self.container is not None:
            for packet in self.stream.encode():  # flush the encoder
                self.container.mux(packet)
            self.container.close()
            self.container = None
        if self.gif and self.frames:
            first, *rest = self.frames
            first.save(self.path, save_all=True, append_images=rest, loop=0,
                       duration=max(20, round(1000 / self.fps)))
            self.frames = []


def play(checkpoint: str, *, env: str | None = None, episodes: int = 1,
         video: str | None = None, greedy: bool = False, render: str | None = None,
         seed: int = 0, fps: float = 30.0, max_steps: int = 100_000,
         picture: str | None = None) -> list[Episode]:
    """Play ``episodes`` episodes of a checkpoint's policy; returns what happened."""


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
    if render != "human":  # frames drawn off-screen: no display, no SDL complaint about one
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    e = _make_rendering(spec, kwargs, "render_mode" in cfg.env_kwargs)
    space = packed(e.observation_space)  # a Dict or Tuple observation: packed as in training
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
                    x = space.pack(obs) if isinstance(space, PackedBox) else np.asarray(obs)
                    scores, _, state = model.step(torch.as_tensor(x[None]), state)
                chosen = model.to_env(model.act(scores, greedy))[0]
                action = chosen.item() if chosen.ndim == 0 else chosen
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


def _make_rendering(spec: str, kwargs: dict[str, Any], given: bool) -> Any:
    """The env to play, made with the render_mode play asked for. A user's constructor that
    takes no ``render_mode`` (gymnasium's convention, not every env's) is made without it: its
    ``render()`` is then asked for frames as it is, and says in one line where it gives none."""
    try:
        return make_env(spec, training=False, **kwargs)
    except UserError as ex:
        mode = kwargs.get("render_mode")
        if given or mode is None or "render_mode" not in str(ex):
            raise
        plain = {k: v for k, v in kwargs.items() if k != "render_mode"}
        e = make_env(spec, training=False, **plain)
        if getattr(e.unwrapped, "render_mode", None) is None:
            e.unwrapped.render_mode = mode  # read by render() where it looks (gymnasium's)
        return e
    except Exception as ex:  # an env that cannot render this way
        raise UserError(f"cannot make {spec} with render_mode={kwargs.get('render_mode')}: "
                        f"{ex}") from None


def _frame(env: Any) -> np.ndarray:
    frame = env.render()
    if frame is None:
        raise UserError("this env renders no frames (its render() gave nothing with "
                        "render_mode=rgb_array; a gymnasium env takes render_mode in its "
                        "constructor and returns an RGB array from render())")
    return np.asarray(frame)


def lake_path(env_spec: str, env_kwargs: dict[str, Any], states: list[int]) -> str:
    """The FrozenLake map with the cells the agent stood on marked '*'."""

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
