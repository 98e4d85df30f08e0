"""The two registries: every algorithm record names halves that exist and fit together, and a
new env family is one record that everything else then finds."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from a3c.config import presets
from a3c.config.algorithms import ALGORITHMS, Algorithm, algorithm, load, register
from a3c.config.presets import check_entry, entries, paper_settings, preset_for, unknown_keys
from a3c.config.schema import GROUPS
from a3c.errors import UserError
from a3c.nn.models import MODELS
from a3c.wire.protocol import KINDS
from envs import FAMILIES, Family, family_of, frame_stack, make_env, make_vec_env
from envs.families import prefixed, register_family
from learner.base import Rule
from tests.helpers import CountEnv

AGENT_ARGS = ["cfg", "stepper", "flat", "slot", "seed"]


@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_every_record_names_halves_that_exist(name):
    record = ALGORITHMS[name]
    rule = load(record.rule)
    assert inspect.isclass(rule) and issubclass(rule, Rule)
    assert list(inspect.signature(rule).parameters) == ["model", "cfg", "env"]
    agent = load(record.agent)
    assert list(inspect.signature(agent).parameters) == AGENT_ARGS
    assert callable(agent.produce) and callable(agent.on_env_steps)
    assert list(inspect.signature(MODELS[record.model].build).parameters) == [
        "cfg", "obs_space", "action_space"]
    tags = [m.tag for m in record.metrics]
    assert len(tags) == len(set(tags)) and all(t.startswith("losses/") for t in tags)
    assert record.payload in KINDS
    assert set(record.groups) <= {g.attr for g in GROUPS}


def test_an_unknown_algorithm_is_one_clear_error_and_names_are_unique():
    with pytest.raises(UserError, match="--algo must be one of a3c, a2c, ppo"):
        algorithm("a4c")
    with pytest.raises(ValueError, match="registered twice"):
        register(dataclasses.replace(ALGORITHMS["a3c"]))
    with pytest.raises(ValueError, match="unknown config groups"):
        register(Algorithm("x", "", "gradients", "", "", "", groups=("nope",)))
    assert "x" not in ALGORITHMS


class Toy(CountEnv):
    metadata = {"render_modes": []}


@pytest.fixture
def toy_family(monkeypatch):
    """A family of this test's own, registered as a family module registers its record, with
    an entry in a3c's presets as a3c.yaml would hold it."""
    record = register_family(Family(
        "toy", "a test's own family", ("toy:short",), prefixed("toy"),
        lambda spec, training=True, **kw: Toy(length={"short": 3, "long": 9}[spec[4:]], **kw),
        priority=10))
    table = {**entries("a3c"), "toy": {"t_max": 3, "lr": 0.5}}
    monkeypatch.setattr(presets, "entries", lambda algo: table if algo == "a3c" else {})
    yield record
    del FAMILIES["toy"]


def test_a_new_family_is_one_record(toy_family):
    assert family_of("toy:long") == "toy" and family_of("CartPole-v1") == "gym"
    env = make_env("toy:long")
    env.reset(seed=0)
    assert sum(env.step(0)[2] for _ in range(9)) == 1  # ends after 9 steps
    venv = make_vec_env("toy:short", 3)
    try:
        obs, _ = venv.reset(seed=0)
        # its maker records no episode statistics: the stepper counts rewards
        assert obs.shape == (3, 1) and venv.metadata["episode_stats"] == "rewards"
    finally:
        venv.close()
    # a preset carries the paper's settings beneath its own (they were measured over them)
    assert preset_for("toy:short", "a3c") == ({**paper_settings(), "t_max": 3, "lr": 0.5},
                                              "preset toy/a3c")
    assert preset_for("toy:short", "ppo") == ({}, "")  # not pixel: no pixel preset under it
    assert frame_stack("toy:short", {"frame_stack": 4}) == 1
    with pytest.raises(UserError, match="bad --env-kwargs for toy:short"):
        make_env("toy:short", no_such_kwarg=1)
    with pytest.raises(ValueError, match="registered twice"):
        register_family(toy_family)


def test_pixel_families_get_the_pixel_presets_under_their_own():
    for name, f in FAMILIES.items():
        spec = f.examples[0]
        if f.pixel:
            # every actor-critic standardizes each frame: the paper's 1/255 scaling beneath
            # the presets never found the dot (tests/dot_env.py), and PPO's preset once lacked it
            for algo in ("a3c", "a2c", "impala", "ppo"):
                values, label = preset_for(spec, algo)
                assert values["lstm"] is True and values["pixel_norm"] == "frame", (name, algo)
                assert label == f"preset {name}/{algo}"
            assert frame_stack(spec, {"frame_stack": 4}) == 4
        else:
            assert frame_stack(spec, {"frame_stack": 4}) == 1
    assert preset_for("PongNoFrameskip-v4", "a3c")[0]["t_max"] == 20  # atari's own, on top
    assert preset_for("VizdoomBasic-v1", "a3c")[0]["t_max"] == 5
    # Mario's PPO: the pixel preset with fewer envs per worker (the emulator bounds a worker)
    mario = preset_for("mario:SuperMarioBros-1-1-v0", "ppo")
    assert mario[0]["envs_per_worker"] == 4 and mario[0]["t_max"] == 128, mario
    assert mario[1] == "preset mario/ppo"
    # its actor-critics move right only and discount by 0.9; DQN keeps its stacked frames
    for algo in ("a3c", "a2c", "impala", "ppo"):
        values = preset_for("mario:SuperMarioBros-1-1-v0", algo)[0]
        assert values["gamma"] == 0.9 and values["env_kwargs"] == {"actions": "RIGHT_ONLY"}
    assert preset_for("mario:SuperMarioBros-1-1-v0", "a2c")[0]["envs_per_worker"] == 16
    dqn = preset_for("mario:SuperMarioBros-1-1-v0", "dqn")[0]
    assert dqn["env_kwargs"] == {"frame_stack": 4} and "gamma" not in dqn


def test_every_preset_entry_is_read_by_its_algorithm_and_names_a_family_or_an_env():
    from a3c.config.settings import SETTINGS

    paper = paper_settings()
    for name in ALGORITHMS:
        table = entries(name)  # checked as it is read: a bad entry raises here
        assert "defaults" in table, name
        assert unknown_keys(name) == [], name
        for setting in table["defaults"]:
            assert paper[setting] == SETTINGS[setting].default  # the dataclass default, kept
    with pytest.raises(ValueError, match="sets 'epochs', which a3c does not read"):
        check_entry("a3c", "CartPole-v1", {"epochs": 3}, "a3c.yaml")
    with pytest.raises(ValueError, match="sets 'lr_rate', which is no setting"):
        check_entry("ppo", "defaults", {"lr_rate": 3e-4}, "ppo.yaml")
    with pytest.raises(UserError, match="--lr must be > 0"):
        check_entry("ppo", "defaults", {"lr": -1}, "ppo.yaml")


def test_a_preset_key_that_names_no_family_and_no_env_is_found(monkeypatch):
    table = {**entries("a3c"), "CartPol-v1": {"lr": 0.1}, "minatr": {"lr": 0.1},
             "defaults/mujoco": {"lr": 0.1}, "defaults/mujco": {"lr": 0.1}}
    monkeypatch.setattr(presets, "entries", lambda algo: table)
    assert unknown_keys("a3c") == ["CartPol-v1", "minatr", "defaults/mujco"]
    # a family's settings are among the kinds': resolve decides them unless flags set all
    assert "lr" in presets.kind_settings("a3c")


def test_the_kinds_of_model_and_actions_are_decided_on_one_build_of_the_env_per_process(
        monkeypatch):
    """launch resolves its settings twice (its help's defaults, then the run's) and asks both
    kinds; an env that is slow to make (Mario: seconds) is built once per env and kwargs."""
    from a3c.config import resolve as R

    calls: list[str] = []

    def counted(spec, kwargs):
        calls.append(spec)
        return ("image", "discrete") if spec == "pixels" else ("vector", "continuous")

    monkeypatch.setattr(R, "env_kinds", counted)
    monkeypatch.setattr(R, "_KINDS", {})
    assert R.model_kind({"env": "vec"}) == R.model_kind({"env": "vec"}) == "vector"
    assert R.action_kind({"env": "vec"}) == "continuous"
    assert R.model_kind({"env": "pixels", "env_kwargs": {"a": 1}}) == "image"
    assert R.action_kind({"env": "pixels", "env_kwargs": {"a": 1}}) == "discrete"
    assert R.model_kind({"env": "pixels", "env_kwargs": {"a": 2}}) == "image"
    assert R.model_kind({"env": "vec", "lstm": True}) == "recurrent"
    assert calls == ["vec", "pixels", "pixels"]  # once per env and kwargs
