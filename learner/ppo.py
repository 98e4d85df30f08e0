"""PPO's learner half: GAE over the workers' rollouts, then epochs of minibatch updates.

Synchronous by default: the learner waits for one rollout from every live worker at version v
and learns from their union. With --async each rollout is used as it arrives if it is at most
--max-policy-lag versions old (older ones are dropped and counted); the clipped ratio against
the behaviour log-probabilities corrects for the lag.

A recurrent policy is unrolled over each env's chunk from the LSTM state stored at its start,
so minibatches are whole env columns; otherwise they are sets of single steps.
"""

from __future__ import annotations

import time
from collections import defaultdict
from typing import Any

import numpy as np
import torch

from a3c.config.schema import TrainConfig
from a3c.losses import gae, normalize_advantages, ppo_loss
from a3c.nn.models import Model
from a3c.wire.protocol import Message
from envs import EnvInfo
from learner.base import Barrier, Batch, Outcome, RolloutRule


class PPORule(RolloutRule):
    def __init__(self, model: Model, cfg: TrainConfig, env: EnvInfo):
        super().__init__(model, cfg, env)
        self.barrier: Barrier[Batch] = Barrier(cfg.ac.sync_timeout)
        self.kl_coef = cfg.ppo.kl_coef
        self.rng = np.random.default_rng(cfg.seed)  # a data-parallel rank reseeds (its own)

    def submit(self, worker: bytes, msg: Message, progress: float,
               live: set[bytes]) -> Outcome:
        asynchronous = self.cfg.ppo.asynchronous
        lag, why = self.staleness(msg.version, self.cfg.ppo.max_policy_lag if asynchronous else 0)
        if why:
            return Outcome.drop(worker, lag)
        if asynchronous:
            stats = self.learn([msg.tensors], progress)
            return Outcome(release=[worker], updates=1, staleness=[lag], stats=stats,
                           per_worker={worker: 1})
        self.barrier.add(worker, msg.tensors, time.monotonic())
        return self._maybe_learn(live, progress, time.monotonic())

    def tick(self, now: float, live: set[bytes], progress: float) -> Outcome:
        return self._maybe_learn(live, progress, now)

    def _maybe_learn(self, live: set[bytes], progress: float, now: float) -> Outcome:
        if not self.barrier.due(live, now):
            return Outcome()
        members = self.take(self.barrier)
        stats = self.learn(list(members.values()), progress)
        return Outcome(release=list(members), updates=1, staleness=[0] * len(members),
                       missed=len(live - members.keys()), stats=stats,
                       per_worker={w: 1 for w in members})

    def learn(self, rollouts: list[Batch], progress: float) -> dict[str, float]:
        """Epochs of minibatch updates on the union of ``rollouts`` (same T, envs side by
        side); bumps the version. With data-parallel learners (--learners) each rank learns
        on its share of the env columns and the gradients are averaged at every step."""
        cat = {k: np.concatenate([r[k] for r in rollouts], axis=1 if k not in (
            "last_value", "h0", "c0") else 0) for k in rollouts[0]}
        header: dict[str, Any] = {"op": "learn", "progress": progress, "kl_coef": self.kl_coef}
        if self.group is not None:
            t_len, n = cat["values"].shape
            world = self.group.world
            per_rank = [n * (r + 1) // world - n * r // world for r in range(world)]
            units = [k if self.ac.recurrent else k * t_len for k in per_rank]
            # every rank steps the same number of times: as many minibatches as the smallest
            # share (with data) can fill
            header["minibatches"] = max(1, min(self.cfg.ppo.minibatches,
                                               *(u for u in units if u)))
            cat = self.group.share(cat, header)
            self.group.sync(self)
        return self.learn_share(cat, header)

    def learn_share(self, cat: Batch, header: dict[str, Any]) -> dict[str, float]:
        """The epochs on ``cat`` (this rank's share of an update, or all of it)."""
        cfg, ppo = self.cfg, self.cfg.ppo
        progress = float(header["progress"])
        values = cat["values"]
        next_values = np.concatenate([values[1:], cat["last_value"][None]], 0)
        adv = gae(cat["rewards"], values, next_values, cat["terminated"], cat["dones"],
                  cfg.gamma, cfg.ac.gae_lambda)
        t = {k: self.tensor(v) for k, v in cat.items()}
        t["adv"] = self.tensor(adv)
        t["returns"] = self.tensor(adv + values)
        t_len, n = values.shape
        sums: dict[str, list[float]] = defaultdict(list)
        kl_coef = float(header["kl_coef"]) if ppo.kl_penalty else None
        stop = False
        for _ in range(ppo.epochs):
            for idx in self._minibatches(t_len, n, header.get("minibatches")):
                s = self._update(t, idx, kl_coef, progress)
                for k, v in s.items():
                    sums[k].append(v)
                if ppo.target_kl and s["approx_kl"] > ppo.target_kl:
                    stop = True
                    break
            if stop:
                break
        stats = {k: float(np.mean(v)) for k, v in sums.items()}
        if ppo.kl_penalty:  # adapt the penalty toward the target KL (Schulman et al. 2017)
            self.kl_coef = float(header["kl_coef"])
            if stats["approx_kl"] > 1.5 * ppo.kl_target:
                self.kl_coef *= 2.0
            elif stats["approx_kl"] < ppo.kl_target / 1.5:
                self.kl_coef /= 2.0
            stats["kl_coef"] = self.kl_coef
        self.version += 1
        return stats

    def _minibatches(self, t_len: int, n: int, count: int | None = None) -> list[np.ndarray]:
        """Env columns for a recurrent policy, single steps otherwise; ``count`` of them (a
        data-parallel update: the same on every rank, some possibly empty)."""
        units = n if self.ac.recurrent else t_len * n
        perm = self.rng.permutation(units)
        if count is not None:
            return list(np.array_split(perm, count))
        return [c for c in np.array_split(perm, min(self.cfg.ppo.minibatches, units)) if c.size]

    def _update(self, t: dict[str, torch.Tensor], idx: np.ndarray, kl_coef: float | None,
                progress: float) -> dict[str, float]:
        """One minibatch: the PPO loss, its gradient, one optimizer step."""
        cfg, ppo = self.cfg, self.cfg.ppo
        if idx.size == 0:  # this rank's share is smaller than the others': it adds nothing
            self.flat.zero_grad()
            kl, = self.reduce(0.0, [0.0])
            norm, _ = self.step(progress)
            return {"approx_kl": kl, "grad_norm": norm}
        ix = self.tensor(idx)
        if self.ac.recurrent:
            def pick(x: torch.Tensor) -> torch.Tensor:
                return x[:, ix].reshape(-1, *x.shape[2:])

            logits, new_values = self.ac.unroll(t["obs"][:, ix], (t["h0"][ix], t["c0"][ix]),
                                                t["mask"][:, ix])
            logits, new_values = logits.reshape(-1, logits.shape[-1]), new_values.reshape(-1)
        else:
            def pick(x: torch.Tensor) -> torch.Tensor:
                return x.reshape(-1, *x.shape[2:])[ix]

            logits, new_values, _ = self.ac.step(pick(t["obs"]), None)
        mask = pick(t["mask"])
        head = self.ac.policy
        new_logp = head.log_prob(logits, pick(t["actions"]))
        entropy = head.entropy(logits)
        adv = pick(t["adv"])
        if ppo.norm_adv:
            adv = normalize_advantages(adv, mask)
        loss, stats = ppo_loss(new_logp, pick(t["logp"]), adv, new_values, pick(t["values"]),
                               pick(t["returns"]), entropy, mask, clip_coef=ppo.clip_coef,
                               clip_vloss=ppo.clip_vloss, value_coef=cfg.ac.value_coef,
                               entropy_coef=cfg.ac.entropy_coef, kl_coef=kl_coef)
        self.flat.zero_grad()
        loss.backward()
        if self.group is not None:  # the mean over every rank's minibatch, and its KL
            weight = float(mask.sum())
            stats["approx_kl"], = self.reduce(weight, [stats["approx_kl"] * weight])
        norm, _ = self.step(progress)
        stats["grad_norm"] = norm
        stats.update(head.describe(logits))
        return stats
