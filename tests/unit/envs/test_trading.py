"""The project's spread-trading env: the checker, accounting, data streams, baselines."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from a3c.errors import UserError
from envs.trading import (
    CSVStreamer,
    SpreadTrading,
    evaluate_policy,
    flip_policy,
    random_policy,
    read_quotes,
    sample_csv,
    spread_quote,
)


@pytest.mark.parametrize("kwargs", [
    {}, {"generator": "random_walk", "ba_spread": 0.1}, {"generator": "csv"},
    {"generator": "csv", "observe": "spread", "random_start": True},
    {"generator": "wavy", "n_products": 2, "spread_coefficients": [1, -1], "trading_fee": 0.01,
     "time_fee": 0.001, "history_length": 3},
])
def test_spread_trading_passes_gymnasiums_env_checker(kwargs):
    env = SpreadTrading(**kwargs)
    check_env(env, skip_render_check=True)
    assert gym.make("SpreadTrading-v0", **kwargs).observation_space == env.observation_space


def test_spread_trading_accounting():
    # one product, quotes (bid, ask) = (1, 2), (3, 4), (5, 6), ... : buy at 2, sell at 5 = +3
    class Steps(CSVStreamer):
        def __init__(self):
            self.data = np.array([[1.0 + 2 * i, 2.0 + 2 * i] for i in range(10)])
            self.n_products = 1
            self.path = "-"

    env = SpreadTrading(Steps(), history_length=1, trading_fee=0.1, time_fee=0.01)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [1, 2, 0, 1, 0, 0])
    obs, r, *_, info = env.step(1)  # buy at the ask, 2
    assert info["position"] == "long" and obs[2] == 2.0 and r == pytest.approx(-0.11)
    env.step(0)  # hold
    _, r, *_, info = env.step(2)  # sell at the bid of (5, 6)
    assert info["realized_pnl"] == pytest.approx(3.0) and info["position"] == "flat"
    assert r == pytest.approx(3.0 - 0.1 - 0.01)
    _, r, *_, info = env.step(2)  # open a short at 7
    _, r, *_, info = env.step(1)  # close at the ask of (9, 10): -3
    assert info["realized_pnl"] == pytest.approx(-3.0) and info["total_pnl"] == pytest.approx(0)


def test_spread_quote_of_a_pair():
    row = np.array([10.0, 10.5, 4.0, 4.2])
    assert spread_quote(row, np.array([1.0, -1.0])) == pytest.approx((10.0 - 4.2, 10.5 - 4.0))
    assert spread_quote(row, np.array([2.0, 1.0])) == pytest.approx((24.0, 25.2))


def test_episodes_truncate_at_their_length_or_when_data_runs_out():
    env = SpreadTrading(episode_length=5)
    env.reset(seed=0)
    ends = [env.step(0)[3] for _ in range(5)]
    assert ends == [False] * 4 + [True]
    short = SpreadTrading("csv", episode_length=10_000)
    short.reset(seed=0)
    rows = len(short.generator.data)  # type: ignore[attr-defined]
    steps = 0
    while True:
        *_, terminated, truncated, info = short.step(0)
        steps += 1
        assert not terminated and steps <= rows
        if truncated:
            break
    assert info["status"] == "no more data" and steps == rows - short.history_length + 1


def test_csv_streamer_with_and_without_header(tmp_path):
    body = "1.0,1.1\n2.0,2.2\n3.0,3.3\n"
    (tmp_path / "h.csv").write_text("bid,ask\n" + body)
    (tmp_path / "n.csv").write_text(body)
    for name in ("h.csv", "n.csv"):
        np.testing.assert_allclose(read_quotes(str(tmp_path / name)),
                                   [[1.0, 1.1], [2.0, 2.2], [3.0, 3.3]])
    # header=False on a file with a header: the header row is data, and not numbers
    with pytest.raises(UserError, match="line 1: not numbers"):
        read_quotes(str(tmp_path / "h.csv"), header=False)
    # header=True drops the first line even when it is numeric
    assert len(read_quotes(str(tmp_path / "n.csv"), header=True)) == 2
    assert CSVStreamer().n_products == 2 and sample_csv().is_file()


@pytest.mark.parametrize("text,message", [
    ("bid,ask\n1.0,1.1\n2.0,x\n", "line 3: not numbers"),
    ("1.0,1.1\n2.0,2.1,3.0\n", "line 2: expected 2 columns"),
    ("1.0,1.1,2.0\n", "line 1: expected an even number"),
    ("1.0,1.1\n2.0,1.0\n", "line 2: a bid above its ask"),
    ("1.0,1.1\nnan,1.0\n", "line 2: not finite"),
    ("bid,ask\n", "no quote rows"),
])
def test_csv_streamer_rejects_malformed_rows(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(UserError, match=message):
        read_quotes(str(path))


def test_reference_baselines_over_1000_trials():
    env = SpreadTrading("wavy", ba_spread=0.05, trading_fee=0.01)
    rand = evaluate_policy(env, random_policy, trials=1000, steps=100, seed=0)
    flip = evaluate_policy(env, flip_policy, trials=1000, steps=100, seed=0)
    assert rand.shape == flip.shape == (1000,)
    # both trade blindly: on average they pay the spread and the fees
    assert rand.mean() < 0 and flip.mean() < 0
    assert not np.allclose(rand, flip)
