"""The market-making spread-trading env of the reference material, as a gymnasium env.

One or more products each quote a (bid, ask) pair per step, from a data generator: a wavy
signal (two sine periods mixed by epsilon, plus a bid-ask spread), a random walk, or a CSV
streamer of bid/ask rows. The traded instrument is the spread ``sum_i c_i * product_i`` with
``spread_coefficients`` c: its bid sums c_i * bid_i where c_i > 0 and c_i * ask_i where
c_i < 0 (and the other way round for its ask).

Actions: 0 hold, 1 buy, 2 sell. Buying when flat opens a long position at the spread's ask;
selling when long closes it at the bid (and the other way round for shorts); buying when long
or selling when short does nothing but pay the fee. Reward per step: realized profit of the
step - ``trading_fee`` for a buy or sell - ``time_fee``. Observation: the last
``history_length`` quotes of every product (or, with ``observe="spread"``, of the spread
itself), the entry price and the position one-hot (flat, long, short). Episodes last
``episode_length`` steps, or until the data runs out (both are truncations: nothing terminal
happens to a market); ``random_start`` starts CSV episodes at a random row. ``info`` has the
last action, the step's realized profit, the total profit and the position.

Spec: ``trading:spread`` (or the gymnasium id ``SpreadTrading-v0``), kwargs e.g.
``{"generator": "csv", "path": "prices.csv", "header": true}``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from a3c.errors import UserError
from envs.families import Family, register_family

ACTIONS = ("hold", "buy", "sell")
POSITIONS = ("flat", "long", "short")
HOLD, BUY, SELL = 0, 1, 2
FLAT, LONG, SHORT = 0, 1, 2


class DataGenerator:
    """A restartable stream of quote rows [bid_1, ask_1, bid_2, ask_2, ...]."""

    n_products: int

    def rows(self, rng: np.random.Generator) -> Iterator[np.ndarray]:
        raise NotImplementedError


class WavySignal(DataGenerator):
    """bid = (1 - eps) sin(2 pi i / period_1) + eps sin(2 pi i / period_2); ask = bid + spread."""

    def __init__(self, period_1: float = 25, period_2: float = 50, epsilon: float = -0.5,
                 ba_spread: float = 0.0, n_products: int = 1):
        # defaults: the reference material's example signal
        if period_1 <= 0 or period_2 <= 0 or not math.isfinite(epsilon) or ba_spread < 0:
            raise UserError("wavy signal: periods must be > 0, epsilon finite, ba_spread >= 0")
        self.p1, self.p2, self.eps, self.spread = period_1, period_2, epsilon, ba_spread
        self.n_products = n_products

    def rows(self, rng: np.random.Generator) -> Iterator[np.ndarray]:
        i = 0
        while True:
            i += 1
            bid = ((1 - self.eps) * math.sin(2 * i * math.pi / self.p1)
                   + self.eps * math.sin(2 * i * math.pi / self.p2))
            yield np.tile([bid, bid + self.spread], self.n_products)


class RandomWalk(DataGenerator):
    """Each product's bid moves by a standard normal step; ask = bid + spread."""

    def __init__(self, ba_spread: float = 0.0, n_products: int = 1, scale: float = 1.0):
        if ba_spread < 0 or scale <= 0:
            raise UserError("random walk: ba_spread must be >= 0 and scale > 0")
        self.spread, self.scale, self.n_products = ba_spread, scale, n_products

    def rows(self, rng: np.random.Generator) -> Iterator[np.ndarray]:
        bid = np.zeros(self.n_products)
        while True:
            row = np.empty(2 * self.n_products)
            row[0::2], row[1::2] = bid, bid + self.spread
            yield row
            bid = bid + self.scale * rng.standard_normal(self.n_products)


class CSVStreamer(DataGenerator):
    """Rows of ``bid,ask[,bid,ask ...]`` from a file, with or without a header line."""

    def __init__(self, path: str | None = None, header: bool | None = None):
        self.path = str(path) if path else str(sample_csv())
        self.data = read_quotes(self.path, header)
        self.n_products = self.data.shape[1] // 2

    def rows(self, rng: np.random.Generator) -> Iterator[np.ndarray]:
        yield from self.data


def sample_csv() -> Path:
    """The bid/ask sample shipped with the package (two products, with a header)."""
    return Path(str(resources.files("envs") / "data" / "spread_sample.csv"))


def read_quotes(path: str, header: bool | None = None) -> np.ndarray:
    """A [rows, 2 * products] float array; ``header=None`` detects a non-numeric first line."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"csv streamer: {path} does not exist")
    rows: list[list[float]] = []
    with p.open(newline="") as f:
        for line_no, row in enumerate(csv.reader(f), start=1):
            if not row or all(not c.strip() for c in row):
                continue
            if line_no == 1 and header is not False:
                if header or not _numeric(row):
                    continue
            if not _numeric(row):
                raise UserError(f"csv streamer: {path} line {line_no}: not numbers: {row}")
            values = [float(c) for c in row]
            if len(values) % 2 or (rows and len(values) != len(rows[0])):
                raise UserError(f"csv streamer: {path} line {line_no}: expected "
                                f"{len(rows[0]) if rows else 'an even number of'} columns "
                                f"(bid, ask per product), got {len(values)}")
            if not all(math.isfinite(v) for v in values):
                raise UserError(f"csv streamer: {path} line {line_no}: not finite: {row}")
            if any(values[i] > values[i + 1] for i in range(0, len(values), 2)):
                raise UserError(f"csv streamer: {path} line {line_no}: a bid above its ask")
            rows.append(values)
    if not rows:
        raise UserError(f"csv streamer: {path} has no quote rows")
    return np.asarray(rows, dtype=np.float64)


def _numeric(row: Sequence[str]) -> bool:
    try:
        [float(c) for c in row]
    except ValueError:
        return False
    return True


GENERATORS = {"wavy": WavySignal, "random_walk": RandomWalk, "csv": CSVStreamer}


def make_generator(name: str, **kwargs: Any) -> DataGenerator:
    if name not in GENERATORS:
        raise UserError(f"trading: generator must be one of {', '.join(GENERATORS)}, "
                        f"got {name!r}")
    try:
        return GENERATORS[name](**kwargs)
    except TypeError as e:
        raise UserError(f"trading: bad generator settings for {name}: {e}") from None


def spread_quote(row: np.ndarray, coefficients: np.ndarray) -> tuple[float, float]:
    """The (bid, ask) of the spread sum_i c_i * product_i."""
    bids, asks = row[0::2], row[1::2]
    pos, neg = np.maximum(coefficients, 0), np.minimum(coefficients, 0)
    return float(pos @ bids + neg @ asks), float(pos @ asks + neg @ bids)


class SpreadTrading(gym.Env):
    """Trade one spread of products; see the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, generator: str | DataGenerator = "wavy",
                 generator_kwargs: dict[str, Any] | None = None,
                 spread_coefficients: Sequence[float] | None = None, episode_length: int = 100,
                 trading_fee: float = 0.0, time_fee: float = 0.0, history_length: int = 2,
                 random_start: bool = False, observe: str = "products", **flat_kwargs: Any):
        if isinstance(generator, DataGenerator):
            self.generator = generator
        else:
            self.generator = make_generator(generator, **{**(generator_kwargs or {}),
                                                          **flat_kwargs})
        n = self.generator.n_products
        # default: the product itself, or the pair spread product_1 - product_2 - ...
        coefficients = (list(spread_coefficients) if spread_coefficients is not None
                        else [1.0] + [-1.0] * (n - 1))
        if len(coefficients) != n:
            raise UserError(f"trading: {len(coefficients)} spread_coefficients for {n} products")
        if episode_length < 1 or history_length < 1 or trading_fee < 0 or time_fee < 0:
            raise UserError("trading: episode_length and history_length must be >= 1, fees "
                            ">= 0")
        self.coefficients = np.asarray(coefficients, dtype=np.float64)
        self.episode_length = episode_length
        self.trading_fee, self.time_fee = trading_fee, time_fee
        self.history_length = history_length
        self.random_start = random_start
        if observe not in ("products", "spread"):
            raise UserError(f"trading: observe must be products or spread, got {observe!r}")
        self.observe = observe
        size = 2 * (n if observe == "products" else 1) * history_length + 1 + 3
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(3)
        self._rows: Iterator[np.ndarray] = iter(())
        self.history: list[np.ndarray] = []
        self.position = FLAT
        self.entry_price = 0.0
        self.iteration = 0
        self.total_pnl = 0.0

    def _next_row(self) -> np.ndarray | None:
        return next(self._rows, None)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> Any:
        super().reset(seed=seed)
        self._rows = self.generator.rows(self.np_random)
        if self.random_start and isinstance(self.generator, CSVStreamer):
            rows = len(self.generator.data)
            spare = rows - self.history_length - self.episode_length
            skip = int(self.np_random.integers(0, spare + 1)) if spare > 0 else 0
            for _ in range(skip):
                self._next_row()
        self.history = []
        for _ in range(self.history_length):
            row = self._next_row()
            if row is None:
                raise UserError(f"trading: the data has fewer than history_length="
                                f"{self.history_length} rows")
            self.history.append(row)
        self.position, self.entry_price = FLAT, 0.0
        self.iteration, self.total_pnl = 0, 0.0
        return self._observation(), {"position": POSITIONS[self.position]}

    def step(self, action: Any) -> Any:
        action = int(action)
        if not 0 <= action < 3:
            raise ValueError(f"action must be 0 (hold), 1 (buy) or 2 (sell), got {action}")
        self.iteration += 1
        bid, ask = spread_quote(self.history[-1], self.coefficients)
        pnl = 0.0
        reward = -self.time_fee
        if action != HOLD:
            reward -= self.trading_fee
        if action == BUY:
            if self.position == FLAT:
                self.position, self.entry_price = LONG, ask
            elif self.position == SHORT:
                pnl = self.entry_price - ask
                self.position, self.entry_price = FLAT, 0.0
        elif action == SELL:
            if self.position == FLAT:
                self.position, self.entry_price = SHORT, bid
            elif self.position == LONG:
                pnl = bid - self.entry_price
                self.position, self.entry_price = FLAT, 0.0
        reward += pnl
        self.total_pnl += pnl
        info: dict[str, Any] = {"action": ACTIONS[action], "realized_pnl": pnl,
                                "total_pnl": self.total_pnl,
                                "position": POSITIONS[self.position]}
        truncated = False
        row = self._next_row()
        if row is None:
            truncated, info["status"] = True, "no more data"
        else:
            self.history.append(row)
            self.history = self.history[-self.history_length:]
        if self.iteration >= self.episode_length:
            truncated, info["status"] = True, "time out"
        return self._observation(), float(reward), False, truncated, info

    def _observation(self) -> np.ndarray:
        onehot = np.zeros(3)
        onehot[self.position] = 1.0
        rows = self.history[-self.history_length:]
        if self.observe == "spread":
            rows = [np.array(spread_quote(r, self.coefficients)) for r in rows]
        return np.concatenate([*rows, [self.entry_price], onehot]).astype(np.float32)


def make(spec: str, *, training: bool = True, **kwargs: Any) -> gym.Env:
    """``trading:spread`` (or its gymnasium id ``SpreadTrading-v0``)."""
    name = "spread" if spec == "SpreadTrading-v0" else spec.partition(":")[2]
    if name != "spread":
        raise UserError(f"unknown trading env {name!r}: the one there is trading:spread")
    try:
        env = SpreadTrading(**kwargs)
    except TypeError as e:
        raise UserError(f"trading:spread: bad --env-kwargs: {e}") from None
    return gym.wrappers.RecordEpisodeStatistics(env)


def register() -> None:
    if "SpreadTrading-v0" not in gym.registry:
        gym.register("SpreadTrading-v0", entry_point="envs.trading:SpreadTrading")


def trace_step(env: gym.Env, info: dict[str, Any], reward: float) -> dict[str, Any]:
    """What `a3c play --picture` draws of one step: the step's info, the quote, the reward."""
    t: Any = env.unwrapped
    bid, ask = spread_quote(t.history[-1], t.coefficients)
    return {**info, "bid": bid, "ask": ask, "reward": float(reward)}


def draw_episode(trace: list[dict[str, Any]], path: str) -> None:
    """Spread price (bid/ask), position and cumulative P&L of one episode, as a PNG."""
    import matplotlib  # start-up cost: only a3c play --picture draws

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after matplotlib.use

    steps = np.arange(len(trace))
    bid = np.array([t["bid"] for t in trace])
    ask = np.array([t["ask"] for t in trace])
    pos = np.array([{"flat": 0, "long": 1, "short": -1}[t["position"]] for t in trace])
    pnl = np.cumsum([t["reward"] for t in trace])
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    axes[0].plot(steps, bid, label="bid")
    axes[0].plot(steps, ask, label="ask")
    for name, marker, color in (("buy", "^", "green"), ("sell", "v", "red")):
        at = [i for i, t in enumerate(trace) if t["action"] == name]
        axes[0].scatter(at, bid[at], marker=marker, color=color, label=name, zorder=3)
    axes[0].set_ylabel("spread price")
    axes[0].legend(loc="upper right")
    axes[1].step(steps, pos, where="post")
    axes[1].set_yticks([-1, 0, 1], ["short", "flat", "long"])
    axes[1].set_ylabel("position")
    axes[2].plot(steps, pnl)
    axes[2].set_ylabel("cumulative reward")
    axes[2].set_xlabel("step")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


register()
FAMILY = register_family(Family(
    "trading", "market-making spread trading (this project's)",
    ("trading:spread", "SpreadTrading-v0"),
    lambda spec: spec.startswith("trading:") or spec == "SpreadTrading-v0", make,
    records_episodes=True, frames=False, trace=trace_step, picture=draw_episode))


# The reference material's two baselines -----------------------------------------------------

def random_policy(obs: np.ndarray, rng: np.random.Generator) -> int:
    """Uniformly random actions."""
    return int(rng.integers(0, 3))


def flip_policy(obs: np.ndarray, rng: np.random.Generator) -> int:
    """If long, sell; if short, buy; if flat, a random action."""
    position = int(np.argmax(obs[-3:]))
    if position == LONG:
        return SELL
    if position == SHORT:
        return BUY
    return int(rng.integers(0, 3))


def evaluate_policy(env: gym.Env, policy: Any, trials: int = 1000, steps: int = 100,
                    seed: int = 0) -> np.ndarray:
    """Total reward of each of ``trials`` episodes of at most ``steps`` steps under
    ``policy(obs, rng) -> action``."""
    rng = np.random.default_rng(seed)
    totals = np.zeros(trials)
    for trial in range(trials):
        obs, _ = env.reset(seed=seed + trial)
        for _ in range(steps):
            obs, reward, terminated, truncated, _ = env.step(policy(obs, rng))
            totals[trial] += reward
            if terminated or truncated:
                break
    return totals
