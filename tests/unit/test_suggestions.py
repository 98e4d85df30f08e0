"""A mistyped flag or setting name is one line that names the closest real one."""

from __future__ import annotations

import pytest

from a3c.app import cli
from a3c.app.api import train
from a3c.config.resolve import file_settings
from a3c.config.settings import SETTINGS, did_you_mean, train_config
from a3c.errors import UserError, closest, edit_distance


def test_edit_distance_counts_a_swap_of_neighbours_as_one_edit():
    assert edit_distance("", "abc") == 3 and edit_distance("abc", "abc") == 0
    assert edit_distance("kitten", "sitting") == 3
    assert edit_distance("epcohs", "epochs") == 1  # a swap
    assert edit_distance("time_limt", "time_limit") == 1


@pytest.mark.parametrize("typo,meant", [
    ("--epoch", "--epochs"), ("--worker", "--workers"), ("--time-limt", "--time-limit"),
    ("lr_rate", "lr"), ("gama", "gamma"), ("batchsize", "batch_size"),
    ("envs_per_workers", "envs_per_worker"), ("max_stalness", "max_staleness"),
    ("entropy", "entropy_coef"),
])
def test_the_closest_name_is_the_one_meant(typo, meant):
    names = [("--" + n.replace("_", "-")) if typo.startswith("--") else n for n in SETTINGS]
    names += ["--workers"] if typo.startswith("--") else []
    assert closest(typo, names) == meant


def test_nothing_is_suggested_for_a_name_near_nothing():
    assert closest("xyzzy", SETTINGS) is None
    assert closest("--q", ["--epochs", "--workers"]) is None


def test_stable_baselines3_names_point_to_ours():
    assert did_you_mean("learning_rate", SETTINGS) == \
        " (did you mean lr, stable-baselines3's learning_rate?)"
    assert did_you_mean("n_steps", SETTINGS).startswith(" (did you mean t_max")


@pytest.mark.parametrize("argv,hint", [
    (["launch", "--epoch", "8"], "(did you mean --epochs?)"),
    (["launch", "--worker", "2"], "(did you mean --workers?)"),
    (["launch", "--time-limt=60"], "(did you mean --time-limit?)"),
    (["launch", "--learning-rate", "3e-4"], "(did you mean --lr, stable-baselines3's"),
    (["eval", "--checkpoint", "x", "--episode", "3"], "(did you mean --episodes?)"),
    (["worker", "--workrs", "2"], "(did you mean --workers?)"),
])
def test_a_mistyped_flag_is_one_line_naming_the_flag_meant(argv, hint, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and hint in err and len(err.strip().splitlines()) == 1, err


def test_a_flag_of_another_command_is_not_suggested(capsys):
    """`a3c eval` has --episodes; `a3c learner` has none, so it is not offered there."""
    with pytest.raises(SystemExit):
        cli.main(["learner", "--episode", "3"])
    assert "--episodes" not in capsys.readouterr().err


def test_settings_in_code_files_and_train_name_the_setting_meant(tmp_path):
    with pytest.raises(UserError, match=r"unknown setting 'lr_rate' \(did you mean lr\?\)"):
        train_config({"lr_rate": 1e-3})
    with pytest.raises(UserError, match=r"epoch \(did you mean epochs\?\)"):
        file_settings({"epoch": 3}, "my.yaml")
    with pytest.raises(UserError, match=r"'lr_rate' \(did you mean lr\?\)"):
        train("CartPole-v1", lr_rate=1e-3, run_dir=str(tmp_path / "run"))
    assert not (tmp_path / "run").exists()
