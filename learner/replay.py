"""Experience replay owned by the learner: uniform or prioritized, n-step, frame-deduplicated.

Workers send chunks of T steps per env: the T+1 observations o_0..o_T of each env's stream,
whether each observation starts an episode, and the T transitions between them (action,
reward, terminated, done, and whether the step was a real transition or the reset step a
NEXT_STEP vector env inserts after an episode end). The replay keeps one *entry* per stream
observation in a ring: a transition starting at entry i leads to the next entry of the same
stream. Consecutive chunks share their boundary observation, which is stored once.

With frame-stacked observations (shape [k, H, W], the newest frame last), an entry stores only
its newest frame; a stack is rebuilt by walking back k-1 entries of the stream, repeating the
episode's first frame before it starts (what gymnasium's FrameStackObservation shows after a
reset). So 1M Atari transitions cost 1M 84x84 frames (7.1 GB), not 8M.

Entries are named by their global write count g (slot g % capacity); an entry is alive while
its slot still holds g. Samples whose stack history, n-step chain or next observation were
overwritten are rejected and drawn again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch


class SumTree:
    """Priority sums over a complete binary tree; leaves are replay slots."""

    def __init__(self, capacity: int):
        size = 1
        while size < capacity:
            size *= 2
        self.size = size
        self.tree = np.zeros(2 * size, dtype=np.float64)

    def total(self) -> float:
        return float(self.tree[1])

    def get(self, slots: np.ndarray) -> np.ndarray:
        return self.tree[slots + self.size]

    def set(self, slots: np.ndarray, values: np.ndarray) -> None:
        pos = np.asarray(slots, dtype=np.int64) + self.size
        if pos.size == 0:
            return
        self.tree[pos] = values
        while pos[0] > 1:  # every leaf is at the same depth: climb level by level
            pos = np.unique(pos // 2)
            self.tree[pos] = self.tree[2 * pos] + self.tree[2 * pos + 1]

    def find(self, mass: np.ndarray) -> np.ndarray:
        """The leaf each prefix-sum ``mass`` falls in (vectorized descent)."""
        mass = np.minimum(np.asarray(mass, dtype=np.float64), self.total() * (1 - 1e-12))
        pos = np.ones(mass.shape, dtype=np.int64)
        while pos[0] < self.size:
            left = self.tree[2 * pos]
            right = mass >= left
            mass = np.where(right, mass - left, mass)
            pos = 2 * pos + right
        return pos - self.size


@dataclass
class Batch:
    """A sampled batch; ``returns`` are n-step reward sums, ``discounts`` gamma^n or 0."""

    obs: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    discounts: np.ndarray
    next_obs: np.ndarray
    weights: np.ndarray
    slots: np.ndarray


class Replay:
    """See the module docstring."""

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], obs_dtype: np.typing.DTypeLike, *,
                 gamma: float, n_step: int = 1, stack: int = 1, prioritized: bool = False,
                 alpha: float = 0.6, seed: int = 0):
        self.capacity = capacity
        self.obs_shape = tuple(obs_shape)
        self.stack = stack
        frame_shape = self.obs_shape[1:] if stack > 1 else self.obs_shape
        if stack > 1 and self.obs_shape[0] != stack:
            raise ValueError(f"stacked observations {obs_shape} do not have {stack} frames")
        self.frames = np.zeros((capacity, *frame_shape), dtype=obs_dtype)
        self.first = np.zeros(capacity, dtype=bool)
        self.gen = np.full(capacity, -1, dtype=np.int64)
        self.prev = np.full(capacity, -1, dtype=np.int64)
        self.next = np.full(capacity, -1, dtype=np.int64)
        self.has_tr = np.zeros(capacity, dtype=bool)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=bool)
        self.done = np.zeros(capacity, dtype=bool)
        self.count = 0
        self.transitions = 0
        self.streams: dict[bytes, np.ndarray] = {}
        self.gamma = gamma
        self.n_step = n_step
        self.alpha = alpha
        self.tree = SumTree(capacity) if prioritized else None
        self.max_priority = 1.0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.transitions

    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.frames, self.first, self.gen, self.prev, self.next,
                                      self.has_tr, self.action, self.reward, self.terminated,
                                      self.done))

    # ---- writing ---------------------------------------------------------------------------

    def _alive(self, g: np.ndarray) -> np.ndarray:
        g = np.asarray(g)
        return (g >= 0) & (self.gen[np.maximum(g, 0) % self.capacity] == g)

    def _newest_frame(self, obs: np.ndarray) -> np.ndarray:
        return obs[:, -1] if self.stack > 1 else obs

    def _append(self, obs: np.ndarray, first: np.ndarray, prev: np.ndarray) -> np.ndarray:
        m = len(obs)
        g = self.count + np.arange(m, dtype=np.int64)
        slots = g % self.capacity
        self.transitions -= int(self.has_tr[slots].sum())
        if self.tree is not None:
            self.tree.set(slots, np.zeros(m))
        self.frames[slots] = self._newest_frame(obs)
        self.first[slots] = first
        self.gen[slots] = g
        self.prev[slots] = prev
        self.next[slots] = -1
        self.has_tr[slots] = False
        self.count += m
        return g

    def add(self, key: bytes, obs: np.ndarray, first: np.ndarray, actions: np.ndarray,
            rewards: np.ndarray, terminated: np.ndarray, dones: np.ndarray,
            mask: np.ndarray) -> int:
        """Append one chunk of stream ``key`` (obs [T+1, N, ...], the rest [T, N] except
        first [T+1, N]); returns the number of real transitions added."""
        t_len, n = actions.shape
        if self.capacity < n * 2:
            raise ValueError("replay capacity below two steps of the envs sending to it")
        last = self.streams.get(key)
        if last is None or last.shape != (n,):
            last = np.full(n, -1, dtype=np.int64)
        cur = last.copy()
        fresh = ~self._alive(cur)
        if fresh.any():  # a new stream (or one whose tail was overwritten) starts here
            cur[fresh] = self._append(obs[0][fresh], first[0][fresh],
                                      np.full(int(fresh.sum()), -1, dtype=np.int64))
        added = 0
        for t in range(t_len):
            nxt = self._append(obs[t + 1], first[t + 1], cur)
            slots = cur % self.capacity
            ok = self._alive(cur)  # the entry may be gone if one chunk outsizes the ring
            s, real = slots[ok], mask[t][ok] > 0
            self.next[s] = nxt[ok]
            self.action[s] = actions[t][ok]
            self.reward[s] = rewards[t][ok]
            self.terminated[s] = terminated[t][ok] > 0
            self.done[s] = dones[t][ok] > 0
            self.has_tr[s] = real
            self.transitions += int(real.sum())
            added += int(real.sum())
            if self.tree is not None and real.any():
                self.tree.set(s[real], np.full(int(real.sum()), self.max_priority ** self.alpha))
            cur = nxt
        self.streams[key] = cur
        return added

    # ---- reading ---------------------------------------------------------------------------

    def stacked(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The observations of entries ``g`` and whether their history was intact."""
        out = np.empty((len(g), *self.obs_shape), dtype=self.frames.dtype)
        ok = self._alive(g)
        if self.stack == 1:
            out[:] = self.frames[g % self.capacity]
            return out, ok
        cur = g.copy()
        out[:, -1] = self.frames[cur % self.capacity]
        for i in range(self.stack - 2, -1, -1):
            at_first = self.first[cur % self.capacity]
            p = self.prev[cur % self.capacity]
            broken = ~at_first & ~self._alive(p)
            ok &= ~broken
            cur = np.where(at_first | broken, cur, p)
            out[:, i] = self.frames[cur % self.capacity]
        return out, ok

    def _n_step(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """n-step reward sums, discounts, bootstrap entries and validity from entries ``g``."""
        returns = np.zeros(len(g), dtype=np.float64)
        discount = np.ones(len(g), dtype=np.float64)
        cur = g.copy()
        active = np.ones(len(g), dtype=bool)
        ok = self._alive(g) & self.has_tr[g % self.capacity]
        boot = g.copy()
        for k in range(self.n_step):
            s = cur % self.capacity
            step = active & ok
            returns = np.where(step, returns + discount * self.reward[s], returns)
            discount = np.where(step, discount * self.gamma, discount)
            nxt = self.next[s]
            boot = np.where(step, nxt, boot)
            ended = step & self.done[s]
            discount = np.where(step & self.terminated[s], 0.0, discount)
            active = step & ~ended
            if k < self.n_step - 1:
                ns = np.maximum(nxt, 0) % self.capacity
                # the chain goes on only through real transitions that are still stored
                cont = active & self._alive(nxt) & self.has_tr[ns]
                active = cont
                cur = np.where(cont, nxt, cur)
        ok &= self._alive(boot)
        return returns, discount, boot, ok

    def sample(self, batch: int, beta: float = 0.4) -> Batch:
        """``batch`` transitions (uniform, or proportional to priority^alpha, stratified)."""
        if self.transitions == 0:
            raise ValueError("the replay holds no transitions")
        parts: list[dict[str, np.ndarray]] = []
        need = batch
        for _ in range(100):
            if self.tree is not None:
                total = self.tree.total()
                slots = self.tree.find((np.arange(need) + self.rng.random(need)) * (total / need))
            else:
                slots = self.rng.integers(0, min(self.count, self.capacity), size=need)
            g = self.gen[slots]
            returns, discount, boot, ok = self._n_step(g)
            obs, ok_obs = self.stacked(g)
            next_obs, ok_next = self.stacked(boot)
            ok &= ok_obs & ok_next
            if self.tree is not None and not ok.all():
                self.tree.set(slots[~ok], np.zeros(int((~ok).sum())))  # never drawn again
            if ok.any():
                parts.append({"obs": obs[ok], "actions": self.action[slots[ok]],
                              "returns": returns[ok], "discounts": discount[ok],
                              "next_obs": next_obs[ok], "slots": slots[ok]})
                need -= int(ok.sum())
            if need <= 0:
                break
        if not parts:
            raise ValueError("no valid transition could be sampled")
        cat = {k: np.concatenate([p[k] for p in parts])[:batch] for k in parts[0]}
        weights = np.ones(len(cat["slots"]), dtype=np.float32)
        if self.tree is not None:
            # importance weights (N P(i))^-beta, normalized by the batch maximum
            probs = self.tree.get(cat["slots"]) / max(self.tree.total(), 1e-12)
            w = (self.transitions * np.maximum(probs, 1e-12)) ** (-beta)
            weights = (w / w.max()).astype(np.float32)
        return Batch(cat["obs"], cat["actions"], cat["returns"].astype(np.float32),
                     cat["discounts"].astype(np.float32), cat["next_obs"], weights,
                     cat["slots"])

    def update_priorities(self, slots: np.ndarray, td_errors: np.ndarray) -> None:
        """New priorities |TD error| + epsilon for sampled slots (prioritized replay only)."""
        if self.tree is None:
            return
        p = np.abs(td_errors).astype(np.float64) + 1e-6
        live = self.has_tr[slots]
        self.tree.set(slots[live], p[live] ** self.alpha)
        self.max_priority = max(self.max_priority, float(p.max()))

    # ---- checkpoints -----------------------------------------------------------------------

    ARRAYS = ("frames", "first", "gen", "prev", "next", "has_tr", "action", "reward",
              "terminated", "done")

    def state_dict(self) -> dict[str, Any]:

        state: dict[str, Any] = {k: torch.from_numpy(getattr(self, k).copy())
                                 for k in self.ARRAYS}
        state.update(count=self.count, transitions=self.transitions,
                     max_priority=self.max_priority,
                     streams={k.hex(): torch.from_numpy(v.copy()) for k, v in self.streams.items()})
        if self.tree is not None:
            state["tree"] = torch.from_numpy(self.tree.tree.copy())
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k in self.ARRAYS:
            src = state[k].numpy()
            if src.shape != getattr(self, k).shape:
                raise ValueError(f"replay {k} has shape {src.shape}, expected "
                                 f"{getattr(self, k).shape} (a different --buffer-size?)")
            getattr(self, k)[:] = src
        self.count = int(state["count"])
        self.transitions = int(state["transitions"])
        self.max_priority = float(state["max_priority"])
        self.streams = {bytes.fromhex(k): v.numpy().copy() for k, v in state["streams"].items()}
        if self.tree is not None and "tree" in state:
            self.tree.tree[:] = state["tree"].numpy()
