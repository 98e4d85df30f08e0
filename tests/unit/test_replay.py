"""The replay: frames stored once yet stacked observations rebuilt exactly at episode
boundaries; n-step returns and prioritized sampling against slow references."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

from a3c.acting.stepper import Stepper
from learner.replay import Replay, SumTree
from tests.helpers import config
from workers.agents import TransitionAgent

STACK = 4


class FrameEnv(gym.Env):
    """2x3 uint8 frames naming (env, episode, step); reward = the step's number."""

    def __init__(self, env_id: int, length: int, terminal: bool):
        self.env_id, self.length, self.terminal = env_id, length, terminal
        self.observation_space = gym.spaces.Box(0, 255, (2, 3), np.uint8)
        self.action_space = gym.spaces.Discrete(2)
        self.episode = 0
        self.t = 0

    def frame(self):
        return np.array([[self.env_id, self.episode % 256, self.t], [7, 7, 7]], np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return self.frame(), {}

    def step(self, action):
        self.t += 1
        end = self.t >= self.length
        return self.frame(), float(self.t), end and self.terminal, end and not self.terminal, {}


class Flat(torch.nn.Module):
    """A stand-in Q network over any observation shape."""

    greedy_only = True
    norm = None

    def __init__(self, n_in: int):
        super().__init__()
        self.lin = torch.nn.Linear(n_in, 2)

    def initial_state(self, n):
        return None

    def to_env(self, actions):
        return actions

    def step(self, obs, state):
        q = self.lin(obs.reshape(obs.shape[0], -1).float())
        return q, q.max(-1).values, None


def stacked_venv():
    def make(i, length, terminal):
        return lambda: gym.wrappers.FrameStackObservation(FrameEnv(i, length, terminal), STACK)

    return gym.vector.SyncVectorEnv([make(0, 3, True), make(1, 6, False), make(2, 2, True)],
                                    autoreset_mode=AutoresetMode.NEXT_STEP)


def collect(chunks: int, t_max: int = 5, stack: int = STACK):
    """Chunks from the real worker agent, and the true transitions they contain."""
    venv = stacked_venv()
    cfg = config(algo="dqn", t_max=t_max, eps_start=1.0, eps_end=1.0)
    agent = TransitionAgent(cfg, Stepper(venv, Flat(STACK * 6), 0), None, slot=0, seed=0)
    out, truth = [], []
    for _ in range(chunks):
        tensors, _, _ = agent.produce(None)
        tensors = {k: v.copy() for k, v in tensors.items()}
        out.append(tensors)
        for t, n in zip(*np.nonzero(tensors["mask"]), strict=True):
            truth.append((tensors["obs"][t, n], tensors["actions"][t, n], tensors["rewards"][t, n],
                          tensors["terminated"][t, n], tensors["dones"][t, n],
                          tensors["obs"][t + 1, n]))
    return out, truth


def add_all(replay: Replay, chunks) -> None:
    for c in chunks:
        replay.add(b"w", c["obs"], c["first"], c["actions"], c["rewards"], c["terminated"],
                   c["dones"], c["mask"])


def test_stacked_frames_round_trip_exactly_at_episode_boundaries():
    chunks, truth = collect(6)
    replay = Replay(1000, (STACK, 2, 3), np.uint8, gamma=0.9, stack=STACK)
    add_all(replay, chunks)
    assert replay.frames.shape == (1000, 2, 3)  # one frame per entry, not four
    assert len(replay) == len(truth)
    by_obs = {o.tobytes(): (a, nxt) for o, a, _, _, _, nxt in truth}
    # every stored transition rebuilds its stacked obs and next obs exactly
    slots = np.flatnonzero(replay.has_tr)
    obs, ok = replay.stacked(replay.gen[slots])
    nxt, ok2 = replay.stacked(replay.next[slots])
    assert ok.all() and ok2.all()
    got = {o.tobytes(): (replay.action[s], n) for o, s, n in zip(obs, slots, nxt, strict=True)}
    assert got.keys() == by_obs.keys()
    for key, (a, n) in got.items():
        assert a == by_obs[key][0]
        np.testing.assert_array_equal(n, by_obs[key][1])
    # an episode's first observation repeats its first frame, as FrameStackObservation does
    starts = [o for o, *_ in truth if o[-1, 0, 2] == 0]
    assert starts and all((s == s[-1]).all() for s in starts)


def reference_n_step(truth, index: int, n: int, gamma: float):
    """Walk forward along the true stream of one env from transition ``index``."""
    obs, _, _, _, _, _ = truth[index]
    env = obs[-1, 0, 0]
    stream = [tr for tr in truth if tr[0][-1, 0, 0] == env]
    k = next(i for i, tr in enumerate(stream) if np.array_equal(tr[0], obs))
    ret, disc = 0.0, 1.0
    for j in range(n):
        if k + j >= len(stream):
            return None  # the stream ends before n steps: no complete reference
        o, a, r, term, done, nxt = stream[k + j]
        if j > 0 and not np.array_equal(o, stream[k + j - 1][5]):
            return None
        ret += disc * r
        disc *= gamma
        if term:
            return ret, 0.0, nxt
        if done:
            return ret, disc, nxt
    return ret, disc, nxt


@pytest.mark.parametrize("n_step", [1, 3])
def test_n_step_returns_match_the_stream(n_step):
    chunks, truth = collect(8)
    replay = Replay(1000, (STACK, 2, 3), np.uint8, gamma=0.9, stack=STACK, n_step=n_step)
    add_all(replay, chunks[:-1])  # the last chunk's transitions: their futures are unknown
    slots = np.flatnonzero(replay.has_tr)
    returns, disc, boot, ok = replay._n_step(replay.gen[slots])
    obs, _ = replay.stacked(replay.gen[slots])
    boot_obs, _ = replay.stacked(boot)
    checked = 0
    for i in range(len(slots)):
        k = next(j for j, tr in enumerate(truth) if np.array_equal(tr[0], obs[i]))
        ref = reference_n_step(truth[: sum(len(np.nonzero(c["mask"])[0])
                                           for c in chunks[:-1])], k, n_step, 0.9)
        if ref is None or not ok[i]:
            continue
        assert returns[i] == pytest.approx(ref[0]) and disc[i] == pytest.approx(ref[1])
        np.testing.assert_array_equal(boot_obs[i], ref[2])
        checked += 1
    assert checked > len(slots) // 2


def test_wrap_around_never_serves_a_broken_history():
    chunks, truth = collect(30)
    replay = Replay(40, (STACK, 2, 3), np.uint8, gamma=0.9, stack=STACK, seed=1)
    add_all(replay, chunks)
    true_next = {o.tobytes(): nxt for o, *_, nxt in truth}
    for _ in range(50):
        b = replay.sample(16)
        for o, n in zip(b.obs, b.next_obs, strict=True):
            np.testing.assert_array_equal(n, true_next[o.tobytes()])


def test_sum_tree_finds_prefix_sums():
    rng = np.random.default_rng(0)
    p = rng.random(13)
    tree = SumTree(13)
    tree.set(np.arange(13), p)
    assert tree.total() == pytest.approx(p.sum())
    mass = rng.random(500) * p.sum()
    want = np.searchsorted(np.cumsum(p), mass, side="right")
    np.testing.assert_array_equal(tree.find(mass), want)


def test_prioritized_sampling_probabilities_and_importance_weights():
    chunks, _ = collect(4)
    replay = Replay(1000, (STACK, 2, 3), np.uint8, gamma=0.9, stack=STACK, prioritized=True,
                    alpha=0.7, seed=3)
    add_all(replay, chunks)
    slots = np.flatnonzero(replay.has_tr)
    errors = np.linspace(0.1, 3.0, len(slots))
    replay.update_priorities(slots, errors)
    p = (errors + 1e-6) ** 0.7
    want = p / p.sum()
    counts = np.zeros(replay.capacity)
    draws = 0
    for _ in range(400):
        b = replay.sample(32, beta=0.5)
        np.add.at(counts, b.slots, 1)
        draws += len(b.slots)
        # (N P(i))^-beta normalized by the batch maximum
        probs = want[np.searchsorted(slots, b.slots)]
        w = (len(slots) * probs) ** -0.5
        np.testing.assert_allclose(b.weights, w / w.max(), rtol=1e-5)
    freq = counts[slots] / draws
    assert np.abs(freq - want).max() < 0.01
    assert np.corrcoef(freq, want)[0, 1] > 0.98


def test_state_dict_round_trip():
    chunks, _ = collect(3)
    a = Replay(200, (STACK, 2, 3), np.uint8, gamma=0.9, stack=STACK, prioritized=True)
    add_all(a, chunks)
    b = Replay(200, (STACK, 2, 3), np.uint8, gamma=0.9, stack=STACK, prioritized=True)
    b.load_state_dict(a.state_dict())
    assert len(b) == len(a) and b.count == a.count
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.tree.tree, b.tree.tree)
    more, _ = collect(1)
    add_all(a, more)
    add_all(b, more)  # streams continue identically after the restore
    np.testing.assert_array_equal(a.next, b.next)
