"""Learner shards without processes: the slices, a rule on a slice, the optimizer state split
and joined, the worker's split of a gradient."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from a3c.config.algorithms import shardable
from a3c.errors import UserError
from a3c.wire.protocol import GRADIENTS, PARAMS, WELCOME, Message
from learner.optim import join_states, slice_state
from learner.shards import split_parts
from tests.helpers import config
from tests.unit.test_learner_rule import make_rule
from workers.shards import ShardLinks


def test_slices_cover_the_vector_contiguously_and_evenly():
    for numel, count in ((10, 3), (4675, 2), (1_201_207, 4), (7, 7)):
        parts = split_parts(numel, count)
        assert parts[0][0] == 0 and parts[-1][1] == numel and len(parts) == count
        assert all(a[1] == b[0] for a, b in zip(parts, parts[1:], strict=False))
        sizes = [hi - lo for lo, hi in parts]
        assert max(sizes) - min(sizes) <= 1
    with pytest.raises(UserError, match="only 3 parameters"):
        split_parts(3, 4)


@pytest.mark.parametrize("optimizer", ["rmsprop", "adam"])
def test_rules_on_slices_step_as_one_rule_on_the_whole_vector(optimizer):
    """Shards applying their slices of each (globally clipped) gradient end where one learner
    applying the whole gradients ends, and their joined optimizer state is its."""
    whole = make_rule(optimizer=optimizer, lr=0.01, max_grad_norm=0)
    cut = whole.numel // 3
    slices = [make_rule(optimizer=optimizer, lr=0.01, max_grad_norm=0) for _ in range(2)]
    slices[0].own(0, cut)
    slices[1].own(cut, whole.numel)
    assert slices[0].numel == cut and slices[1].numel == whole.numel - cut
    rng = np.random.default_rng(1)
    for _ in range(4):
        grad = rng.normal(size=whole.numel).astype(np.float32)
        assert whole.apply(grad, whole.version, progress=0.1).applied
        for rule in slices:
            lo, hi = rule.part
            assert rule.apply(grad[lo:hi], rule.version, progress=0.1).applied
    got = np.concatenate([slices[0].owned(), slices[1].owned()])
    np.testing.assert_allclose(got, whole.params(), rtol=1e-6, atol=1e-7)
    joined = join_states([r.optimizer.state_dict() for r in slices])
    for key, value in whole.optimizer.state_dict().items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(joined[key], value)
    # and the whole state sliced again gives each shard its own
    for rule in slices:
        lo, hi = rule.part
        part = slice_state(whole.optimizer.state_dict(), lo, hi)
        for key, value in rule.optimizer.state_dict().items():
            if isinstance(value, torch.Tensor):
                torch.testing.assert_close(part[key], value)


def test_a_whole_checkpoint_loads_into_a_rule_on_a_slice():
    whole = make_rule(lr=0.01)
    whole.apply(np.ones(whole.numel, np.float32), 0, progress=0.0)
    state = whole.state_dict()
    shard = make_rule(lr=0.01)
    shard.own(5, 20)
    shard.load_state_dict(state)
    assert shard.version == whole.version and shard.loaded["optimizer"] is state["optimizer"]
    torch.testing.assert_close(shard.optimizer.square_avg, whole.optimizer.square_avg[5:20])


def test_only_gradients_applied_on_arrival_are_sharded():
    shardable("a3c", config(algo="a3c"), "cpu")
    shardable("pg", config(algo="pg"), "cpu")
    for algo in ("a2c", "ppo", "dqn"):
        with pytest.raises(UserError, match=f"{algo} is not sharded"):
            shardable(algo, config(algo=algo), "cpu")
    with pytest.raises(UserError, match="--device cpu"):
        shardable("a3c", config(algo="a3c"), "cuda")


class Recorder:
    """A client that records what it is given and answers from a script."""

    def __init__(self, replies):
        self.sent: list[Message] = []
        self.replies = replies
        self.identity, self.request_timeout, self.max_backoff = "w", 1.0, 1.0
        self.max_bytes, self.curve, self.wire_dtype = 1 << 20, None, "float32"
        self.run_id = ""
        self.address = "tcp://test:1"
        self.log = lambda text: None

    def send(self, msg, copy=False):
        self.sent.append(msg)
        return len(self.sent)

    def wait(self, seq, timeout=None):
        return self.replies.pop(0)

    def close(self):
        pass


def test_a_worker_clips_by_the_global_norm_then_sends_each_shard_its_slice():
    flat = np.zeros(10, np.float32)
    head = Recorder([Message(PARAMS, version=7, body={"env_steps": 3},
                             tensors={"params": np.full(4, 1.0, np.float32)})])
    welcome = Message(WELCOME, body={"part": [0, 4],
                                     "shards": [["tcp://127.0.0.1:1", 4, 10]]})
    links = ShardLinks(head, welcome, flat, max_grad_norm=1.0)
    assert links.clients[0].address == "tcp://127.0.0.1:1"
    links.close()  # its real client (never used), replaced by one answering from a script
    shard = Recorder([Message(PARAMS, version=2, tensors={"params": np.full(6, 2.0,
                                                                            np.float32)})])
    links.clients = [shard]
    grad = np.full(10, 3.0, np.float32)  # norm 9.49: clipped to 1 over the whole vector
    seq = links.send(Message(GRADIENTS, version=5, body={"steps": 1}, tensors={"grad": grad}))
    sent_head, sent_shard = head.sent[0].tensors["grad"], shard.sent[0].tensors["grad"]
    assert sent_head.shape == (4,) and sent_shard.shape == (6,)
    total = np.sqrt(np.sum(sent_head ** 2) + np.sum(sent_shard ** 2))
    assert total == pytest.approx(1.0, rel=1e-4)  # not each slice clipped to 1 on its own
    assert head.sent[0].version == 5 and shard.sent[0].version == 0  # each its own version
    reply = links.wait(seq)
    assert reply.kind == PARAMS and reply.version == 7 and not reply.tensors
    assert reply.body == {"env_steps": 3}
    np.testing.assert_array_equal(flat, [1.0] * 4 + [2.0] * 6)
    assert links.versions == [2]


def test_a_welcome_whose_slices_do_not_cover_the_model_is_refused():
    from a3c.wire.protocol import ProtocolError

    with pytest.raises(ProtocolError, match="do not cover"):
        ShardLinks(Recorder([]), Message(WELCOME, body={"part": [0, 4],
                                                        "shards": [["tcp://127.0.0.1:1", 5, 10]]}),
                   np.zeros(10, np.float32), 1.0)
