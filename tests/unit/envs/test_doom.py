"""ViZDoom: rewards scaled per scenario."""

from __future__ import annotations

import pytest

from envs import make_env
from tests.helpers import need


@pytest.mark.parametrize("spec,scale", [
    ("VizdoomDefendCenter-v1", 1.0),  # +1 a kill, -1 at death
    ("VizdoomHealthGathering-v1", 0.01),  # +1 a tic, -100 at death
])
def test_doom_training_rewards_are_scaled_per_scenario(spec, scale):
    """Each training reward is the game's own (the episode statistics below the scaling)
    times the scenario's scale; an explicit reward_scale wins."""
    need("vizdoom")
    for kwargs, want in (({}, scale), ({"reward_scale": 0.5}, 0.5)):
        env = make_env(spec, **kwargs)
        env.action_space.seed(0)
        raw = scaled = 0.0
        for episode in range(3):  # a random episode of Defend the Center may sum to 0
            env.reset(seed=episode)
            done = False
            while not done:
                _, r, terminated, truncated, info = env.step(env.action_space.sample())
                scaled += float(r)
                done = terminated or truncated
            raw += float(info["episode"]["r"])
        env.close()
        assert raw != 0 and scaled == pytest.approx(raw * want), (kwargs, raw, scaled)
