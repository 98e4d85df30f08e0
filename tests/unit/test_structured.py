"""Dict and Tuple observations packed into one array, encoded leaf by leaf, and action masks
that no sampled, greedy or exploring action crosses."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from a3c.acting.stepper import epsilon_greedy
from a3c.errors import UserError
from a3c.nn.models import MASKED, StructuredEncoder, build_model
from envs import EnvFault, env_info, make_env, make_vec_env
from envs.spaces import PackedBox
from tests.helpers import config

IMAGE = gym.spaces.Box(0, 255, (1, 12, 12), np.uint8)


def test_a_nested_dict_packs_leaf_by_leaf_and_unpacks_to_the_same_values():
    space = gym.spaces.Dict({
        "pos": gym.spaces.Box(-1, 1, (2,), np.float32),
        "task": gym.spaces.Tuple((gym.spaces.Discrete(5, start=2),
                                  gym.spaces.MultiDiscrete([3, 4]))),
        "flags": gym.spaces.MultiBinary(3), "screen": IMAGE,
        "action_mask": gym.spaces.MultiBinary(4)})
    packed = PackedBox(space)
    names = [(leaf.name, leaf.kind, leaf.size) for leaf in packed.leaves]
    # (gymnasium's Dict sorts its keys)
    assert names == [("action_mask", "mask", 4), ("flags", "multibinary", 3),
                     ("pos", "box", 2), ("screen", "image", 144), ("task.0", "discrete", 1),
                     ("task.1", "multidiscrete", 2)]
    assert packed.shape == (156,) and packed.dtype == np.float32 and packed.mask.offset == 0
    obs = space.sample()
    flat = packed.pack(obs)
    assert flat.shape == (156,) and packed.contains(flat)
    back = packed.unpack(flat)
    np.testing.assert_allclose(back["pos"], obs["pos"])
    assert back["task.0"] == obs["task"][0]
    np.testing.assert_array_equal(back["screen"], obs["screen"])
    # a batch (a vector env's: every leaf with a leading axis)
    batch = {k: np.stack([v, v]) if not isinstance(v, tuple)
             else tuple(np.stack([x, x]) for x in v) for k, v in obs.items()}
    np.testing.assert_array_equal(packed.pack(batch), np.stack([flat, flat]))
    assert repr(packed).startswith("Packed(Dict(") and PackedBox(space) == packed


def test_leaves_that_all_fit_a_byte_pack_as_uint8():
    space = gym.spaces.Dict({"screen": IMAGE, "id": gym.spaces.Discrete(10),
                             "action_mask": gym.spaces.MultiBinary(3)})
    assert PackedBox(space).dtype == np.uint8
    with pytest.raises(UserError, match="channels last"):
        PackedBox(gym.spaces.Dict({"img": gym.spaces.Box(0, 255, (84, 84, 3), np.uint8)}))
    with pytest.raises(UserError, match="no encoder for Text"):
        PackedBox(gym.spaces.Dict({"name": gym.spaces.Text(5)}))


def test_the_structured_encoder_reads_each_leaf():
    space = PackedBox(gym.spaces.Dict({"screen": IMAGE, "id": gym.spaces.Discrete(3),
                                       "v": gym.spaces.Box(-1, 1, (2,), np.float32)}))
    enc = StructuredEncoder(space, [16], torch.nn.Tanh, "auto", "scale")
    assert list(enc.cnns) == ["screen"]
    obs = torch.from_numpy(np.stack([space.sample() for _ in range(5)]))
    out = enc(obs)
    assert out.shape == (5, 16)
    # each leaf moves the features: the id (one-hot), the vector and the image
    for leaf in space.leaves:
        changed = obs.clone()
        changed[:, leaf.offset] = (changed[:, leaf.offset] + 1) % 3 if leaf.kind == "discrete" \
            else changed[:, leaf.offset] + 0.5 if leaf.kind == "box" else 255 - changed[:, 0]
        assert not torch.allclose(enc(changed), out), leaf.name


@pytest.mark.parametrize("algo", ["a3c", "ppo", "dqn"])
def test_a_masked_action_is_never_sampled_greedy_or_explored(algo):
    info = env_info("tests.dict_env:Pick")
    cfg = config(env="tests.dict_env:Pick", algo=algo, hidden=[16])
    torch.manual_seed(0)
    model = build_model(cfg, info.observation_space, info.action_space)
    space = info.observation_space
    rng = np.random.default_rng(0)
    obs = np.stack([space.sample() for _ in range(4000)])
    mask = obs[:, space.mask.offset:space.mask.offset + space.mask.size]
    mask[:] = 0
    mask[np.arange(4000), rng.integers(4, size=4000)] = 1  # one allowed action a row
    mask[np.arange(4000), rng.integers(4, size=4000)] = 1
    with torch.no_grad():
        scores, _, _ = model.step(torch.from_numpy(obs), None)
    assert (scores[torch.from_numpy(mask == 0)] == MASKED).all()
    picks = [model.act(scores, greedy) for greedy in (False, True)]
    if algo == "dqn":
        picks.append(epsilon_greedy(scores, 1.0, rng))  # pure exploration
    for actions in picks:
        assert mask[np.arange(4000), actions].all()
    if algo != "dqn":  # the entropy is over the allowed actions, and finite
        entropy = model.policy.entropy(scores)
        assert torch.isfinite(entropy).all() and (entropy <= np.log(2) + 1e-5).all()


def test_an_env_with_action_masks_gets_its_mask_as_a_key():
    env = make_env("tests.dict_env:Pick", structure="tuple")
    assert set(env.observation_space.spaces) == {"obs", "action_mask"}
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs["action_mask"], env.unwrapped.mask)
    info = env_info("tests.dict_env:Pick", {"structure": "tuple"})
    assert [leaf.name for leaf in info.observation_space.leaves] == [
        "action_mask", "obs.0", "obs.1"]


def test_a_vector_env_of_dict_observations_steps_packed_arrays():
    venv = make_vec_env("tests.dict_env:Pick", 3, {"structure": "nested"})
    obs, _ = venv.reset(seed=0)
    space = env_info("tests.dict_env:Pick", {"structure": "nested"}).observation_space
    assert obs.shape == (3, space.shape[0]) and obs.dtype == space.dtype
    assert venv.single_observation_space == space
    obs, *_ = venv.step(np.zeros(3, np.int64))
    assert obs.shape == (3, space.shape[0])
    venv.close()


class NoAction(gym.Env):
    observation_space = gym.spaces.Dict({"x": gym.spaces.Box(-1, 1, (1,)),
                                         "action_mask": gym.spaces.MultiBinary(2)})
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        return {"x": np.zeros(1, np.float32), "action_mask": np.zeros(2, np.int8)}, {}

    def step(self, action):
        raise AssertionError("never stepped")


def test_a_mask_that_allows_nothing_is_an_env_fault():
    from envs.wrappers import EnvGuard

    with pytest.raises(EnvFault, match="an action mask that allows no action"):
        EnvGuard(NoAction).reset(seed=0)


def test_norm_obs_normalizes_only_the_vector_leaves():
    info = env_info("tests.dict_env:Pick")
    cfg = config(env="tests.dict_env:Pick", norm_obs=True)
    model = build_model(cfg, info.observation_space, info.action_space)
    norm = model.norm
    with torch.no_grad():
        norm.obs_mean.fill_(3.0)
        norm.obs_var.fill_(4.0)
    space = info.observation_space
    obs = torch.from_numpy(np.stack([space.sample() for _ in range(3)]))
    out = norm(obs)
    for leaf in space.leaves:
        part = slice(leaf.offset, leaf.offset + leaf.size)
        expected = (obs[:, part].float() - 3.0) / 2.0 if leaf.kind == "box" \
            else obs[:, part].float()
        torch.testing.assert_close(out[:, part], expected, atol=1e-4, rtol=0)
