"""IMPALA's learner and the vanilla policy gradient's worker against slow references: on its
own policy IMPALA takes A3C's step; REINFORCE's gradient is the one of its textbook loss, and
every episode enters exactly one gradient."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

from a3c.acting.stepper import Stepper
from a3c.nn.models import build_model
from a3c.nn.params import FlatParams
from a3c.wire.protocol import ROLLOUT, Message, ProtocolError
from envs import EnvInfo
from learner.a3c import A3CRule
from learner.impala import ImpalaRule
from tests.helpers import CountEnv, config
from workers.a3c import A3CGradients
from workers.agents import RolloutAgent
from workers.pg import EpisodeAgent
from workers.rollout import Rollout

ACT = gym.spaces.Discrete(2)


class RecordingVectorEnv(gym.vector.SyncVectorEnv):
    """Keeps every action batch it was stepped with."""

    def __init__(self, fns):
        super().__init__(fns, autoreset_mode=AutoresetMode.NEXT_STEP)
        self.taken: list[np.ndarray] = []

    def step(self, actions):
        self.taken.append(np.array(actions))
        return super().step(actions)


def venv(lengths=(3, 5), limit=None):
    fns = [(lambda n=n: gym.wrappers.TimeLimit(CountEnv(n), limit) if limit else CountEnv(n))
           for n in lengths]
    return RecordingVectorEnv(fns)


def space():
    return venv().single_observation_space


def as_rollout(tensors) -> Rollout:
    values = tensors["values"]
    state0 = (torch.from_numpy(tensors["h0"]), torch.from_numpy(tensors["c0"])) \
        if "h0" in tensors else None
    return Rollout(tensors["obs"], tensors["actions"], tensors["rewards"], values,
                   np.concatenate([values[1:], tensors["last_value"][None]]),
                   tensors["terminated"], tensors["dones"], tensors["mask"], state0,
                   int(tensors["mask"].sum()), tensors["logp"])


@pytest.mark.parametrize("lstm", [False, True])
def test_impala_on_its_own_policy_takes_the_a3c_step(lstm):
    """With no lag the importance weights are 1, V-trace gives n-step returns, and the
    learner's recomputed values equal the behaviour's: the step is A3C's on the same data."""
    cfg = config(algo="impala", hidden=[8], lstm=lstm, lstm_size=6, t_max=7, lr=0.05,
                 lr_anneal=False, max_grad_norm=0.0, entropy_coef=0.01)
    obs_space = space()
    info = EnvInfo(obs_space, ACT, None, None)
    torch.manual_seed(0)
    rule = ImpalaRule(build_model(cfg, obs_space, ACT), cfg, info)
    model = build_model(cfg, obs_space, ACT)
    flat = FlatParams(model)
    flat.load(rule.params())
    agent = RolloutAgent(cfg, Stepper(venv((3, 5, 4), limit=4), model, 0), flat, 0, 0)
    agent.produce(None)  # start mid-episode, with a non-zero LSTM state
    tensors, _, _ = agent.produce(None)
    tensors = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
    msg = Message(ROLLOUT, version=0, tensors=tensors)
    rule.check(msg)
    ref = A3CRule(build_model(config(algo="a3c", hidden=[8], lstm=lstm, lstm_size=6, t_max=7,
                                     lr=0.05, lr_anneal=False, max_grad_norm=0.0,
                                     entropy_coef=0.01), obs_space, ACT), cfg, info)
    ref.flat.load(rule.params())
    A3CGradients(ref.model, ref.flat, cfg).build(as_rollout(tensors))
    ref.step(0.0)
    out = rule.submit(b"w", msg, 0.0, {b"w"})
    assert out.updates == 1 and out.release == [b"w"] and rule.version == 1
    assert out.stats["rho_mean"] == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(rule.params(), ref.params(), rtol=1e-4, atol=1e-6)


def test_impala_drops_stale_rollouts_and_needs_the_bootstrap_observation():
    cfg = config(algo="impala", hidden=[8], t_max=3, max_staleness=2)
    obs_space = space()
    rule = ImpalaRule(build_model(cfg, obs_space, ACT), cfg, EnvInfo(obs_space, ACT, None, None))
    model = build_model(cfg, obs_space, ACT)
    agent = RolloutAgent(cfg, Stepper(venv(), model, 0), FlatParams(model), 0, 0)
    tensors, _, _ = agent.produce(None)
    tensors = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
    assert tensors["last_obs"].shape == (2, 1)
    for version, used in ((5, True), (3, True), (2, False), (6, False)):
        rule.version = 5
        out = rule.submit(b"w", Message(ROLLOUT, version=version, tensors=tensors), 0.0, {b"w"})
        assert (out.updates, out.dropped) == ((1, 0) if used else (0, 1)), version
    without = {k: v for k, v in tensors.items() if k != "last_obs"}
    with pytest.raises(ProtocolError, match="last_obs"):
        rule.check(Message(ROLLOUT, tensors=without))


def reinforce_reference(model, episodes, gamma, baseline, value_coef):
    """The gradient of the textbook loss, episode by episode: -mean log pi(a|s) * A over every
    step, A the normalized return (minus V with a baseline), plus the value regression."""
    logps, advs, values, returns = [], [], [], []
    for obs, actions, rewards in episodes:
        g, ret = [], 0.0
        for r in reversed(rewards):
            ret = r + gamma * ret
            g.append(ret)
        g = torch.tensor(g[::-1])
        logits, v, _ = model.step(torch.tensor(obs), None)
        logps.append(torch.log_softmax(logits, -1)[torch.arange(len(actions)),
                                                    torch.tensor(actions)])
        values.append(v)
        returns.append(g)
        advs.append(g - v.detach() if baseline else g)
    adv = torch.cat(advs)
    adv = (adv - adv.mean()) / (adv.std(unbiased=False) + 1e-8)
    loss = -(torch.cat(logps) * adv).mean()
    if baseline:
        loss = loss + value_coef * 0.5 * ((torch.cat(returns) - torch.cat(values)) ** 2).mean()
    model.zero_grad()
    loss.backward()
    return torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1)
                      for p in model.parameters()]).numpy()


@pytest.mark.parametrize("baseline", [False, True])
def test_pg_gradient_is_that_of_the_reinforce_loss_over_whole_episodes(baseline):
    cfg = config(algo="pg", hidden=[8], gamma=0.9, entropy_coef=0.0, baseline=baseline,
                 batch_episodes=2)
    torch.manual_seed(1)
    model = build_model(cfg, space(), ACT)
    flat = FlatParams(model)
    env = venv((3, 5))
    agent = EpisodeAgent(cfg, Stepper(env, model, 0), flat, 0, 0)
    tensors, stats, steps = agent.produce(None)
    # env 0 ended at step 2 (then a reset step), env 1 at step 4: two whole episodes
    assert len(env.taken) == 5 and steps == 9 and stats["batch_steps"] == 8
    taken = np.stack(env.taken)
    episodes = [([[t + 0.5] for t in range(3)], list(taken[:3, 0]), [1.0] * 3),
                ([[t + 0.5] for t in range(5)], list(taken[:5, 1]), [1.0] * 5)]
    got = tensors["grad"].copy()  # a view of the worker's gradient buffer
    want = reinforce_reference(model, episodes, 0.9, baseline, cfg.ac.value_coef)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("lstm", [False, True])
def test_pg_uses_every_episode_once_and_whole(lstm):
    """Episodes that span several gradients enter only the one after they end."""
    cfg = config(algo="pg", hidden=[8], lstm=lstm, lstm_size=4, batch_episodes=3)
    model = build_model(cfg, space(), ACT)
    stepper = Stepper(venv((3, 7, 4, 11)), model, 0)
    agent = EpisodeAgent(cfg, stepper, FlatParams(model), 0, 0)
    used = 0
    for _ in range(12):
        tensors, stats, _ = agent.produce(None)
        assert np.isfinite(tensors["grad"]).all()
        used += stats["batch_steps"]
    finished = stepper.take_finished()
    assert used == sum(ep.length for ep in finished) and len(finished) >= 36
    assert len(agent.obs) <= 2 * 11 + 2  # the buffer holds no more than the open episodes
