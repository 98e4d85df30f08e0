"""metrics.csv's columns come from the algorithm records, and a resumed run keeps its file's."""

from __future__ import annotations

import csv
import math

import pytest

from a3c.config.algorithms import ALGORITHMS
from a3c.runs.metrics import CHARTS, HELP, SHARED, MetricsLogger, columns, mean_std


def rows(path):
    with path.open(newline="") as f:
        return list(csv.reader(f))


def test_each_algorithm_has_its_own_losses_between_the_shared_columns():
    for record in ALGORITHMS.values():
        cols = columns(record)
        own = [c for c in cols if c.startswith("losses/")]
        assert own == [m.tag for m in record.metrics], record.name
        assert cols[:len(CHARTS)] == CHARTS and cols[-len(SHARED):] == SHARED
    assert "losses/approx_kl" in columns(ALGORITHMS["ppo"])
    assert "losses/approx_kl" not in columns(ALGORITHMS["a3c"])
    assert "losses/td_loss" in columns(ALGORITHMS["dqn"])
    assert "losses/rho_mean" in columns(ALGORITHMS["impala"])


def test_a_row_writes_its_values_under_their_columns_and_refuses_unknown_tags(tmp_path):
    log = MetricsLogger(tmp_path, columns(ALGORITHMS["a3c"]), tensorboard=False)
    log.row(1.0, 100, 2, {"charts/SPS": 50.0, "losses/entropy": 0.5,
                          "losses/value_loss": float("nan")})
    with pytest.raises(KeyError, match="losses/approx_kl"):  # ppo's, not a3c's
        log.row(2.0, 200, 3, {"losses/approx_kl": 0.1})
    log.close()
    header, row = rows(tmp_path / "metrics.csv")
    cell = dict(zip(header, row, strict=True))
    assert header[:3] == ["wall_s", "env_steps", "updates"]
    assert cell["charts/SPS"] == "50" and cell["losses/entropy"] == "0.5"
    assert cell["losses/value_loss"] == "" and cell["env_steps"] == "100"


def test_a_resumed_run_appends_under_the_header_its_file_already_has(tmp_path):
    """A run folder written by an older version (other columns, in another order) keeps them:
    each value lands under its own name, and a tag the old file lacks is left out of it."""
    old = ["wall_s", "env_steps", "updates", "losses/entropy", "charts/SPS", "losses/old_term"]
    with (tmp_path / "metrics.csv").open("w", newline="") as f:
        csv.writer(f).writerows([old, ["0.5", "10", "1", "0.7", "9", "3"]])
    log = MetricsLogger(tmp_path, columns(ALGORITHMS["a3c"]), tensorboard=False)
    log.row(1.0, 100, 2, {"charts/SPS": 50.0, "losses/entropy": 0.25, "charts/episodes": 4.0})
    log.close()
    header, first, second = rows(tmp_path / "metrics.csv")
    assert header == old and first == ["0.5", "10", "1", "0.7", "9", "3"]
    assert second == ["1.000", "100", "2", "0.25", "50", ""]


def test_every_shared_column_says_what_it_means():
    assert set(HELP) == set(CHARTS) | set(SHARED)


def test_mean_std_of_returns_is_numbers_even_where_an_env_returned_nan():
    """statistics.pstdev raises AttributeError on NaN: an env with NaN rewards once crashed the
    learner's final evaluation, and no summary.json was written."""
    assert mean_std([1.0, 3.0]) == (2.0, 1.0)
    assert mean_std([5.0]) == (5.0, 0.0)
    mean, std = mean_std([])
    assert math.isnan(mean) and math.isnan(std)
    mean, std = mean_std([1.0, float("nan")])
    assert math.isnan(mean) and math.isnan(std)
    mean, std = mean_std([1.0, float("inf")])
    assert mean == float("inf") and math.isnan(std)
