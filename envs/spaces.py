"""Structured observations (Dict, Tuple, nested) packed into one flat array.

Every process moves one observation array per env: rollouts, replay, the wire and the
normalization statistics all keep their one code path. A ``Dict`` or ``Tuple`` observation
space is described by its leaves (``layout``), each a slice of one flat ``PackedBox`` vector;
the model unpacks the slices and encodes each leaf by its kind (a3c.nn.models): an image
([C, H, W]) through a CNN, a vector as it is, a Discrete one-hot, a MultiDiscrete one-hot
per component, a MultiBinary as it is. The packed dtype is uint8 where every leaf fits in
it (images, small discrete values, binary flags), else float32.

An ``"action_mask"`` key at the top of a Dict (the convention of PettingZoo and RLlib) is not
encoded: it is the mask of valid actions (1 valid, 0 not), which the model applies to its
policy's logits or its action values. It travels with the observation, so every rollout,
transition and batch carries the mask its step had.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from a3c.errors import UserError

MASK_KEY = "action_mask"
STRUCTURED = (gym.spaces.Dict, gym.spaces.Tuple)


@dataclass(frozen=True)
class Leaf:
    """One leaf of a structured space: where it lies in the packed vector and how to encode
    it (``kind``: image, box, discrete, multibinary, multidiscrete or mask)."""

    name: str  # "pos", "sensors.lidar", "1.0"
    path: tuple[str | int, ...]
    kind: str
    shape: tuple[int, ...]  # the leaf's own shape (an image's [C, H, W])
    offset: int
    size: int  # packed slots
    sizes: tuple[int, ...] = ()  # discrete: (n,); multidiscrete: nvec
    starts: tuple[int, ...] = ()  # discrete and multidiscrete: their first values
    high: float = 1.0  # an image's largest value (the CNN's scale)


def _leaves(space: gym.Space, path: tuple[str | int, ...], out: list[tuple]) -> None:
    if isinstance(space, gym.spaces.Dict):
        for key, sub in space.spaces.items():
            _leaves(sub, (*path, key), out)
    elif isinstance(space, gym.spaces.Tuple):
        for i, sub in enumerate(space.spaces):
            _leaves(sub, (*path, i), out)
    else:
        out.append((path, space))


def _kind(path: tuple[str | int, ...], space: gym.Space) -> tuple[str, tuple[int, ...],
                                                                  tuple[int, ...]]:
    name = ".".join(map(str, path))
    if path == (MASK_KEY,):
        if not isinstance(space, gym.spaces.MultiBinary | gym.spaces.Box) \
                or len(space.shape or ()) != 1:
            raise UserError(f"the observation's {MASK_KEY!r} must be a MultiBinary(n) or a "
                            f"1-D Box of 0 and 1, not {space}")
        return "mask", tuple(space.shape), ()
    if isinstance(space, gym.spaces.Discrete):
        return "discrete", (), (int(space.n),)
    if isinstance(space, gym.spaces.MultiDiscrete):
        return "multidiscrete", tuple(space.shape), tuple(int(n) for n in space.nvec.ravel())
    if isinstance(space, gym.spaces.MultiBinary):
        return "multibinary", tuple(space.shape), ()
    if isinstance(space, gym.spaces.Box):
        shape = tuple(space.shape)
        if is_image(space):
            if shape[0] > 4 and shape[-1] <= 4:
                raise UserError(f"observation key {name!r}: images are [C, H, W]; this one "
                                f"is {shape} (channels last): transpose it in your env")
            return "image", shape, ()
        return "box", shape, ()
    raise UserError(f"observation key {name!r}: no encoder for {space} (Box, Discrete, "
                    f"MultiDiscrete, MultiBinary, nested in Dict and Tuple, are supported)")


def _fits_uint8(space: gym.Space, kind: str, sizes: tuple[int, ...]) -> bool:
    if kind in ("mask", "multibinary"):
        return True
    if kind in ("discrete", "multidiscrete"):
        start = np.asarray(getattr(space, "start", 0))
        return bool((start >= 0).all()) and max(sizes) + int(start.max()) <= 256
    return isinstance(space, gym.spaces.Box) and space.dtype == np.uint8


class PackedBox(gym.spaces.Box):
    """The flat Box a structured observation space is packed into: ``structure`` is the
    space the env declares, ``leaves`` its layout, ``mask`` the action-mask leaf (or None)."""

    def __init__(self, structure: gym.Space):
        found: list[tuple] = []
        _leaves(structure, (), found)
        leaves, lows, highs, uint8 = [], [], [], True
        offset = 0
        for path, space in found:
            kind, shape, sizes = _kind(path, space)
            size = 1 if kind == "discrete" else int(np.prod(shape, dtype=np.int64))
            lo, hi = _bounds(space, kind, size)
            high = float(np.max(getattr(space, "high", 1.0))) if kind == "image" else 1.0
            starts = (tuple(int(s) for s in np.asarray(getattr(space, "start", 0)).ravel())
                      if kind in ("discrete", "multidiscrete") else ())
            leaves.append(Leaf(".".join(map(str, path)), path, kind, shape, offset, size,
                               sizes, starts, high))
            lows.append(lo)
            highs.append(hi)
            uint8 = uint8 and _fits_uint8(space, kind, sizes)
            offset += size
        if not leaves:
            raise UserError(f"observation space {structure} has no leaves")
        dtype = np.uint8 if uint8 else np.float32
        lo_all, hi_all = np.concatenate(lows), np.concatenate(highs)
        if uint8:
            lo_all, hi_all = np.clip(lo_all, 0, 255), np.clip(hi_all, 0, 255)
        super().__init__(lo_all.astype(dtype), hi_all.astype(dtype), (offset,), dtype)
        self.structure = structure
        self.leaves = tuple(leaves)
        masks = [leaf for leaf in leaves if leaf.kind == "mask"]
        self.mask = masks[0] if masks else None

    def __repr__(self) -> str:
        return f"Packed({self.structure})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, PackedBox) and other.structure == self.structure

    def __hash__(self) -> int:
        return hash(repr(self))

    def pack(self, obs: Any, batched: bool | None = None) -> np.ndarray:
        """A structured observation as one flat array: [D], or [N, D] for a batch (a vector
        env's, whose leaves have a leading N; ``batched`` None: judged by the first leaf)."""
        first = self.leaves[0]
        if batched is None:
            value = np.asarray(_at(obs, first.path))
            batched = value.ndim > len(first.shape)
        n = len(np.asarray(_at(obs, first.path))) if batched else None
        out = np.empty((self.shape[0],) if n is None else (n, self.shape[0]), self.dtype)
        for leaf in self.leaves:
            value = np.asarray(_at(obs, leaf.path))
            flat = value.reshape(leaf.size) if n is None else value.reshape(n, leaf.size)
            out[..., leaf.offset:leaf.offset + leaf.size] = flat
        return out

    def unpack(self, packed: np.ndarray) -> dict[str, np.ndarray]:
        """The leaves of packed observations [..., D] by name, each [..., *shape]."""
        lead = packed.shape[:-1]
        return {leaf.name: packed[..., leaf.offset:leaf.offset + leaf.size].reshape(
            (*lead, *leaf.shape)) for leaf in self.leaves}


def _at(obs: Any, path: tuple[str | int, ...]) -> Any:
    for key in path:
        try:
            obs = obs[key]
        except (KeyError, IndexError, TypeError):
            raise UserError(f"observation has no {'.'.join(map(str, path))!r} (key {key!r})"
                            ) from None
    return obs


def _bounds(space: gym.Space, kind: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    if kind == "discrete":
        start = int(getattr(space, "start", 0))
        return np.array([start], np.float64), np.array([start + int(space.n) - 1],  # type: ignore
                                                       np.float64)
    if kind == "multidiscrete":
        first = np.asarray(getattr(space, "start", 0), np.float64).ravel()
        nvec = np.asarray(getattr(space, "nvec"), np.float64).ravel()  # noqa: B009
        return first, first + nvec - 1
    if kind in ("mask", "multibinary"):
        return np.zeros(size), np.ones(size)
    return (np.asarray(space.low, np.float64).ravel(),  # type: ignore[attr-defined]
            np.asarray(space.high, np.float64).ravel())  # type: ignore[attr-defined]


def is_image(space: gym.Space) -> bool:
    """[C, H, W] images: a 3-D Box (what envs.make_env gives for pixels; a CNN encodes it)."""
    return isinstance(space, gym.spaces.Box) and len(space.shape) == 3


def holds_images(space: gym.Space) -> bool:
    """Whether ``space`` (as ``packed`` gives it) is, or holds, [C, H, W] images."""
    if isinstance(space, PackedBox):
        return any(leaf.kind == "image" for leaf in space.leaves)
    return is_image(space)


def has_vectors(space: gym.Space) -> bool:
    """Whether ``space`` (as ``packed`` gives it) holds vector entries, what --norm-obs
    normalizes: a Box that is not [C, H, W] images, or a PackedBox with a Box leaf."""
    if isinstance(space, PackedBox):
        return any(leaf.kind == "box" for leaf in space.leaves)
    return isinstance(space, gym.spaces.Box) and not is_image(space)


def packed(space: gym.Space) -> gym.Space:
    """``space`` as processes move it: a PackedBox for a Dict or Tuple, else itself."""
    return PackedBox(space) if isinstance(space, STRUCTURED) else space


class PackObservations(gym.vector.VectorObservationWrapper):
    """A vector env whose structured observations come out packed (one array per step)."""

    def __init__(self, env: gym.vector.VectorEnv):
        super().__init__(env)
        self.packed = PackedBox(env.single_observation_space)
        self.single_observation_space = self.packed
        self.observation_space = gym.vector.utils.batch_space(self.packed, env.num_envs)

    def observations(self, observations: Any) -> np.ndarray:
        return self.packed.pack(observations, batched=True)


def has_mask(space: gym.Space) -> bool:
    """Whether an (unpacked) observation space carries an action mask."""
    return isinstance(space, gym.spaces.Dict) and MASK_KEY in space.spaces


def mask_segments(action_space: gym.Space) -> tuple[int, ...]:
    """The mask's segments for an action space: (n,) for Discrete, nvec for MultiDiscrete."""
    if isinstance(action_space, gym.spaces.Discrete):
        return (int(action_space.n),)
    if isinstance(action_space, gym.spaces.MultiDiscrete) and action_space.nvec.ndim == 1:
        return tuple(int(n) for n in action_space.nvec)
    raise UserError(f"an action mask needs Discrete or MultiDiscrete actions, not "
                    f"{action_space}")


def empty_segment(mask: np.ndarray, segments: tuple[int, ...]) -> bool:
    """Whether some segment of a mask [sum(segments)] allows no action at all."""
    start = 0
    for n in segments:
        if not np.asarray(mask[start:start + n]).any():
            return True
        start += n
    return False


class ActionMaskObservation(gym.ObservationWrapper):
    """An env with sb3-contrib's ``action_masks()`` method: its mask joins the observation as
    the ``"action_mask"`` key (a Dict observation gets the key; another becomes
    {"obs": ..., "action_mask": ...})."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        n = sum(mask_segments(env.action_space))
        mask_space = gym.spaces.MultiBinary(n)
        if isinstance(env.observation_space, gym.spaces.Dict):
            self.observation_space = gym.spaces.Dict(
                {**env.observation_space.spaces, MASK_KEY: mask_space})
        else:
            self.observation_space = gym.spaces.Dict({"obs": env.observation_space,
                                                      MASK_KEY: mask_space})

    def observation(self, observation: Any) -> dict[str, Any]:
        mask = np.asarray(self.env.get_wrapper_attr("action_masks")(), dtype=np.int8)
        if isinstance(observation, dict):
            return {**observation, MASK_KEY: mask}
        return {"obs": observation, MASK_KEY: mask}


def has_action_masks(env: gym.Env) -> bool:
    """Whether an env (or a wrapper in its chain) has sb3-contrib's ``action_masks()``."""
    try:
        return callable(env.get_wrapper_attr("action_masks"))
    except AttributeError:
        return False
