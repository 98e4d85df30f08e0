"""A3C's worker half: the flat gradient of the n-step actor-critic loss over one rollout.

A recurrent model's rollout keeps the acting pass's autograd graph
(``RolloutCollector(keep_graph=True)``): the parameters do not change within a rollout, so its
scores and values are the ones an unroll would compute, and the loss backpropagates through
them without a second forward pass (tests/test_models.py checks the two gradients agree). A
feed-forward model acts without a graph and is unrolled in one batched pass: its backward then
has one node per layer instead of one per layer and step (CartPole: 90.5k against 86.6k env
steps/s with the graph kept)."""

from __future__ import annotations

import numpy as np
import torch

from a3c.config.schema import TrainConfig
from a3c.losses import actor_critic_loss, gae
from a3c.nn.models import ActorCritic
from a3c.nn.params import FlatParams
from workers.rollout import Rollout


class A3CGradients:
    """Builds the gradients payload (also A2C's: the same loss, a different learner rule)."""

    def __init__(self, model: ActorCritic, flat: FlatParams, cfg: TrainConfig):
        self.model = model
        self.flat = flat
        self.cfg = cfg

    def build(self, ro: Rollout) -> tuple[dict[str, np.ndarray], dict[str, float]]:
        """Tensors to send ({"grad": flat gradient}) and the loss terms for the stats."""
        cfg = self.cfg
        adv = gae(ro.rewards, ro.values, ro.next_values, ro.terminated, ro.dones,
                  cfg.gamma, cfg.ac.gae_lambda)
        returns = adv + ro.values
        mask = torch.from_numpy(ro.mask)
        if ro.graph is not None:
            scores, values = ro.graph
        else:
            scores, values = self.model.unroll(torch.from_numpy(ro.obs), ro.state0, mask)
        head = self.model.policy
        scores = scores.reshape(-1, scores.shape[-1])
        actions = torch.from_numpy(ro.actions).reshape(-1, *head.spec.shape)
        loss, stats = actor_critic_loss(
            head.log_prob(scores, actions), head.entropy(scores), values.reshape(-1),
            torch.from_numpy(adv).reshape(-1), torch.from_numpy(returns).reshape(-1),
            mask.reshape(-1), cfg.ac.value_coef, cfg.ac.entropy_coef)
        self.flat.zero_grad()
        loss.backward()
        stats.update(head.describe(scores))
        return {"grad": self.flat.grad_numpy()}, stats
