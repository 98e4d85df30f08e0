"""The command line: help, config precedence, and every user error as one clear message."""

from __future__ import annotations

import json
import re
import socket
from pathlib import Path

import pytest

from a3c.app.cli import build_parser, launch_main, resolved
from a3c.config.algorithms import ALGORITHMS
from a3c.config.presets import entries
from a3c.config.resolve import Resolved
from a3c.config.schema import GROUPS, LearnerOptions, WorkerOptions
from a3c.config.settings import SETTINGS, settings_of, to_argv
from a3c.errors import UserError
from tests.helpers import cli, config, free_port


def no_traceback(proc) -> None:
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout


def launch_help(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as e:
        launch_main([*argv, "--help"])
    assert e.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_launch_help_lists_the_settings_the_algorithm_reads_and_no_others(capsys, algo):
    text = launch_help(capsys, "--algo", algo)
    record = ALGORITHMS[algo]
    for name, s in SETTINGS.items():
        listed = f"  {s.flag} " in text or f"  {s.flag}," in text or f"  {s.flag}\n" in text
        assert listed == record.reads(s.group), (algo, name)
    for name in ("--workers", "--env", "--algo", "--seed", "--total-steps", "--run-dir",
                 "--bind", "--config", "--max-restarts"):
        assert name in text
    titles = {g.attr: g.title for g in GROUPS}
    assert all((f"\n{titles[g]}:\n" in text) == record.reads(g) for g in titles)


def test_launch_help_shows_the_preset_beside_the_default(capsys):
    lr = entries("a3c")["defaults"]["lr"]  # the measured default, not the dataclass's 7e-4
    assert lr != 7e-4
    text = " ".join(launch_help(capsys).split())  # argparse wraps lines
    preset = entries("a3c")["CartPole-v1"]["lr"]
    assert preset != lr
    assert f"(default: {lr}; preset CartPole-v1/a3c: {preset})" in text
    text = " ".join(launch_help(capsys, "--env", "PongNoFrameskip-v4").split())
    assert "(default: 16; preset atari/a3c: 20)" in text  # --t-max
    text = " ".join(launch_help(capsys, "--no-preset").split())
    assert f"(default: {lr})" in text and "preset CartPole-v1/a3c" not in text
    text = " ".join(launch_help(capsys, "--no-preset", "--defaults", "a3c-paper").split())
    assert "(default: 0.0007)" in text
    ppo = " ".join(launch_help(capsys, "--algo", "ppo", "--no-preset").split())
    assert f"(default: {entries('ppo')['defaults']['lr']})" in ppo


def parse(*argv: str):
    return build_parser(argv).parse_args(["learner", *argv])


def test_precedence_defaults_preset_file_flags_with_their_sources(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("lr: 0.002\nt-max: 9\nenv_kwargs: {}\n")
    r = resolved(parse("--config", str(cfg_file), "--t-max", "11"))
    cfg = r.cfg
    assert cfg.optim.lr == 0.002 and cfg.t_max == 11  # file over preset, flag over file
    assert cfg.envs_per_worker == 32  # from the CartPole-v1 preset
    assert r.sources["lr"] == f"--config {cfg_file}" and r.sources["t_max"] == "flag"
    assert r.sources["envs_per_worker"] == "preset CartPole-v1/a3c"
    assert r.sources["gamma"] == "default" and r.sources["bind"] == "default"
    assert r.sources["optimizer"] == "preset CartPole-v1/a3c"  # the paper's, under it
    r = resolved(parse("--no-preset"))
    assert r.cfg.envs_per_worker == 8 and r.cfg.optim.lr == entries("a3c")["defaults"]["lr"]
    assert r.sources["envs_per_worker"] == "default" and r.sources["lr"] == "defaults a3c"
    r = resolved(parse("--no-preset", "--defaults", "a3c-paper", "--norm-reward"))
    assert r.cfg.optim.lr == 7e-4 and r.cfg.optim.rms_eps == 0.1 and r.cfg.model.norm_reward
    assert r.sources["lr"] == "defaults a3c-paper" and r.sources["norm_reward"] == "flag"
    with pytest.raises(SystemExit):  # argparse: --defaults must be one of its choices
        parse("--defaults", "tuned")


def test_the_defaults_of_a_kind_of_model_sit_between_the_defaults_and_the_preset(tmp_path,
                                                                                 capsys):
    """PPO's defaults for an MLP on vectors (SB3's gradient steps per sample) apply to a model
    with no LSTM (wherever --lstm comes from: flag, file, preset) and no CNN (an env of images,
    looked at once), and never over a preset's own."""
    ff = entries("ppo")["defaults/vector"]
    r = resolved(parse("--algo", "ppo", "--env", "LunarLander-v3"))
    assert r.cfg.ppo.epochs == ff["epochs"] and r.cfg.t_max == ff["t_max"] != 32
    assert r.sources["epochs"] == "defaults ppo/vector"
    assert r.sources["lr"] == "defaults ppo" and not r.cfg.model.shared_encoder
    for how in (("--lstm",), ("--config", str(tmp_path / "lstm.yaml"))):
        (tmp_path / "lstm.yaml").write_text("lstm: true\n")
        r = resolved(parse("--algo", "ppo", "--env", "LunarLander-v3", *how))
        assert r.cfg.model.lstm and r.cfg.model.shared_encoder and r.cfg.t_max == 32, how
        assert r.cfg.ppo.epochs == 4 and r.sources["epochs"] == "default", how
    # an env of images (a CNN, no preset) keeps the defaults
    r = resolved(parse("--algo", "ppo", "--env", "tests.dot_env:Dot"))
    assert r.cfg.ppo.epochs == 4 and r.cfg.t_max == 32 and r.sources["epochs"] == "default"
    # an env that cannot be built here gets no kind: the learner reports its error
    r = resolved(parse("--algo", "ppo", "--env", "tests.no_such_module:Env"))
    assert r.cfg.ppo.epochs == 4
    # a pixel env's preset has an LSTM: the recurrent kind beneath it; its own values win
    r = resolved(parse("--algo", "ppo", "--env", "mario:SuperMarioBros-1-1-v0"))
    assert r.cfg.model.lstm and r.cfg.ppo.minibatches == 4 and r.cfg.t_max == 128
    # a preset of a vector env sets its own, over the paper's, never the kind's
    r = resolved(parse("--algo", "ppo", "--env", "CartPole-v1"))
    assert r.cfg.ppo.minibatches == 1 and r.sources["minibatches"] == "preset CartPole-v1/ppo"
    r = resolved(parse("--algo", "ppo", "--env", "Acrobot-v1", "--defaults", "a3c-paper"))
    assert r.cfg.ppo.epochs == 4 and r.sources["epochs"] == "defaults a3c-paper"
    # --help shows the kind's values as the defaults
    text = " ".join(launch_help(capsys, "--algo", "ppo", "--no-preset").split())
    assert f"before each payload (default: {ff['t_max']})" in text
    text = " ".join(launch_help(capsys, "--algo", "ppo", "--no-preset", "--lstm").split())
    assert "before each payload (default: 32)" in text


def test_the_defaults_of_a_kind_of_actions_sit_over_the_kind_of_model(capsys):
    """PPO's defaults for Box actions apply to an env whose actions are a Box, over the
    vector kind's (both labelled), never to a discrete env, never over a preset's own, and not
    under --defaults a3c-paper; --help shows them for the env it names."""
    name = "entropy_coef"
    value = entries("ppo")["defaults/continuous"][name]
    r = resolved(parse("--algo", "ppo", "--env", "Pendulum-v1", "--no-preset"))
    assert r.sources[name] == "defaults ppo/continuous"
    assert r.sources["epochs"] == "defaults ppo/vector"  # the model's kind beneath it
    assert getattr(r.cfg.ac, name) == value != SETTINGS[name].default
    r = resolved(parse("--algo", "ppo", "--env", "LunarLander-v3"))
    assert r.sources[name] != "defaults ppo/continuous"
    assert getattr(r.cfg.ac, name) == SETTINGS[name].default
    r = resolved(parse("--algo", "ppo", "--env", "Pendulum-v1", "--no-preset",
                       "--defaults", "a3c-paper"))
    assert r.sources[name] == "defaults a3c-paper"
    r = resolved(parse("--algo", "ppo", "--env", "Pendulum-v1", "--no-preset",
                       "--entropy-coef", "0.02"))
    assert getattr(r.cfg.ac, name) == 0.02 and r.sources[name] == "flag"
    text = " ".join(launch_help(capsys, "--algo", "ppo", "--no-preset", "--env",
                                "Pendulum-v1").split())
    assert f"entropy bonus coefficient (default: {value})" in text
    text = " ".join(launch_help(capsys, "--algo", "ppo", "--no-preset", "--env",
                                "LunarLander-v3").split())
    assert f"entropy bonus coefficient (default: {SETTINGS[name].default})" in text


def test_the_defaults_of_an_env_family_sit_over_the_kinds(capsys, monkeypatch):
    """PPO's defaults for the MuJoCo family (observations normalized) apply to its envs, read
    from the spec's text, over the kinds of model and actions (both still labelled), never to
    another family's Box env, never over a preset's own or a flag, not under --defaults
    a3c-paper; --help shows them for the env it names. Any algorithm's file may hold one."""
    from a3c.config import presets

    assert entries("ppo")["defaults/mujoco"] == {"norm_obs": True}
    r = resolved(parse("--algo", "ppo", "--env", "Hopper-v5", "--no-preset"))
    assert r.cfg.model.norm_obs and r.sources["norm_obs"] == "defaults ppo/mujoco"
    assert r.sources["entropy_coef"] == "defaults ppo/continuous"
    assert r.sources["epochs"] == "defaults ppo/vector"
    for how in (("--env", "LunarLanderContinuous-v3", "--no-preset"),
                ("--env", "Hopper-v5", "--no-preset", "--no-norm-obs"),
                ("--env", "Hopper-v5", "--no-preset", "--defaults", "a3c-paper")):
        r = resolved(parse("--algo", "ppo", *how))
        assert not r.cfg.model.norm_obs, how
    r = resolved(parse("--algo", "ppo", "--env", "HalfCheetah-v5"))
    assert r.cfg.model.norm_obs and r.sources["norm_obs"] == "preset HalfCheetah-v5/ppo"
    text = " ".join(launch_help(capsys, "--algo", "ppo", "--no-preset", "--env",
                                "Walker2d-v5").split())
    assert "--norm-obs, --no-norm-obs normalize vector observations" in text
    assert "(default: True)" in text.split("--norm-obs, --no-norm-obs")[1].split("--")[0]
    # the family's entry is over the kind of actions' where both set a setting
    table = {**entries("a2c"), "defaults/mujoco": {"entropy_coef": 0.5},
             "defaults/continuous": {"entropy_coef": 0.25}}
    monkeypatch.setattr(presets, "entries", lambda algo: table if algo == "a2c"
                        else entries(algo))
    r = resolved(parse("--algo", "a2c", "--env", "Hopper-v5", "--no-preset"))
    assert r.cfg.ac.entropy_coef == 0.5 and r.sources["entropy_coef"] == "defaults a2c/mujoco"
    r = resolved(parse("--algo", "a2c", "--env", "Pendulum-v1", "--no-preset"))
    assert r.cfg.ac.entropy_coef == 0.25


def test_a3c_normalizes_vector_observations_by_default_where_there_are_any():
    """a3c's MLP on vectors normalizes its observations (``defaults a3c/vector``), a Dict's
    vector leaves too; an env of Discrete states (FrozenLake) has none, so the default is left
    out and the run builds, while the same ask as a flag is still an error; a preset keeps its
    own (the paper's False); an LSTM or a CNN keeps the defaults."""
    from a3c.nn.models import running_norm
    from envs import env_info

    r = resolved(parse("--algo", "a3c", "--env", "LunarLander-v3"))
    assert r.cfg.model.norm_obs and r.sources["norm_obs"] == "defaults a3c/vector"
    r = resolved(parse("--algo", "a3c", "--env", "tests.dict_env:Pick"))
    assert r.cfg.model.norm_obs
    for args in (("--env", "LunarLander-v3", "--lstm"), ("--env", "tests.dot_env:Dot")):
        r = resolved(parse("--algo", "a3c", *args))
        assert not r.cfg.model.norm_obs and r.sources["norm_obs"] == "default", args
    r = resolved(parse("--algo", "a3c", "--env", "CartPole-v1"))
    assert not r.cfg.model.norm_obs and r.sources["norm_obs"] == "preset CartPole-v1/a3c"
    lake = ("--algo", "a3c", "--env", "FrozenLake-v1", "--no-preset")
    r = resolved(parse(*lake))
    assert not r.cfg.model.norm_obs and r.sources["norm_obs"] == "default"
    space = env_info("FrozenLake-v1").observation_space
    assert running_norm(r.cfg, space) is not None  # --norm-reward's statistics only
    r = resolved(parse(*lake, "--norm-obs"))
    with pytest.raises(UserError, match="--norm-obs normalizes vector observations; Discrete"):
        running_norm(r.cfg, space)


def test_env_kwargs_merge_key_by_key_across_the_layers(tmp_path):
    """A flag's env kwargs add to a preset's rather than replace them (DQN's stacked frames
    survive a crop), a later layer's key wins, and the source names every layer it took."""
    pong = ("--env", "PongNoFrameskip-v4", "--algo", "dqn")
    r = resolved(parse(*pong))
    assert r.cfg.env_kwargs == {"frame_stack": 4}
    assert r.sources["env_kwargs"] == "preset atari/dqn"
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("env_kwargs: {noop_max: 5}\n")
    r = resolved(parse(*pong, "--config", str(cfg_file),
                       "--env-kwargs", '{"crop": null, "frame_stack": 2}'))
    assert r.cfg.env_kwargs == {"frame_stack": 2, "noop_max": 5, "crop": None}
    assert r.sources["env_kwargs"] == f"preset atari/dqn < --config {cfg_file} < flag"
    assert r.sources["lr"] == "preset atari/dqn"  # the layer's other settings keep its name
    r = resolved(parse(*pong, "--no-preset", "--env-kwargs", '{"crop": null}'))
    assert r.cfg.env_kwargs == {"crop": None} and r.sources["env_kwargs"] == "flag"


def test_a_resumed_run_refuses_other_defaults_and_says_where_its_settings_come_from(tmp_path):
    """Resuming, the run's config.yaml is the bottom layer: --defaults a3c-paper would change
    nothing but the name recorded, so it is refused (the same name is accepted), and the
    config's header names the run's file, not defaults and a preset."""
    run = tmp_path / "run"
    run.mkdir()
    r = resolved(parse("--lr", "0.05"))
    (run / "config.yaml").write_text(r.yaml())
    with pytest.raises(UserError, match=r"--defaults a3c-paper: the run in .* was started "
                                        r"with --defaults measured"):
        resolved(parse("--resume", str(run), "--defaults", "a3c-paper"))
    back = resolved(parse("--resume", str(run), "--defaults", "measured"))
    assert back.cfg.optim.lr == 0.05 and back.sources["lr"] == f"run {run}"
    proc = cli("config", "--resume", str(run), "--defaults", "a3c-paper")
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "was started with --defaults measured" in proc.stderr
    proc = cli("config", "--resume", str(run), check=True)
    assert proc.stdout.splitlines()[0].endswith(f"the run's config.yaml ({run}) < --config "
                                                "< flags")


def test_resolved_yaml_round_trips_through_config_and_stdin(tmp_path):
    cfg = config(lr=0.123, hidden=[3, 4], lstm=True, env_kwargs={"a": [1, 2]},
                 target_return=-12.5, lr_anneal=False, time_limit=2.0, algo="ppo", epochs=7)
    lopts = LearnerOptions(bind="tcp://127.0.0.1:7777", run_dir="x")
    text = Resolved(cfg, lopts).yaml()
    path = tmp_path / "resolved.yaml"
    path.write_text(text)
    r = resolved(build_parser(["--algo", "ppo"]).parse_args(
        ["learner", "--config", str(path), "--no-preset"]))
    assert r.cfg == cfg and r.learner == lopts
    # the groups ppo does not read are not written
    assert "dqn:" not in text and "ppo:" in text and "epochs: 7" in text
    w = WorkerOptions(connect="tcp://10.0.0.1:6000", request_timeout=1.5, name="h-1-0")
    ns = build_parser().parse_args(["worker", *to_argv(w)])
    from a3c.config.settings import options

    assert options(WorkerOptions, {k: v for k, v in vars(ns).items()
                                   if k in settings_of(WorkerOptions)}) == w


def test_a_setting_the_algorithm_does_not_read_is_refused(tmp_path):
    with pytest.raises(UserError, match=r"--epochs \(flag\) is a ppo setting, read by ppo; "
                                        r"--algo a3c does not use it"):
        resolved(parse("--epochs", "3"))
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("algo: dqn\nentropy_coef: 0.1\n")
    with pytest.raises(UserError, match=r"--entropy-coef \(--config .*\) is an? actor-critic"):
        resolved(parse("--config", str(cfg_file)))
    proc = cli("launch", "--algo", "a2c", "--buffer-size", "10", "--run-dir",
               str(tmp_path / "r"))
    assert proc.returncode == 2 and "--buffer-size (flag) is a dqn replay setting" in proc.stderr
    no_traceback(proc)


def test_a_learner_split_the_algorithm_cannot_take_is_one_line(tmp_path):
    cases = [
        (["--algo", "a2c", "--learner-shards", "2"], "--learner-shards: a2c is not sharded"),
        (["--algo", "ppo", "--learner-shards", "2"], "--learner-shards: ppo is not sharded"),
        (["--algo", "a3c", "--learners", "2"], "--learners: a3c has no data-parallel learners"),
        (["--algo", "ppo", "--learners", "2", "--learner-shards", "2"], "one or the other"),
        (["--algo", "ppo", "--learners", "2", "--learners-bind", "tcp://0.0.0.0:4000"],
         "not encrypted or authenticated; pass --insecure"),
    ]
    for args, said in cases:
        with pytest.raises(UserError, match=re.escape(said)):
            resolved(parse(*args))
    proc = cli("launch", "--algo", "dqn", "--learner-shards", "2", "--run-dir",
               str(tmp_path / "r"))
    assert proc.returncode == 2 and "--learner-shards: dqn is not sharded" in proc.stderr
    no_traceback(proc)
    assert not (tmp_path / "r").exists()


def test_a3c_config_prints_the_resolved_values_and_their_sources(tmp_path):
    proc = cli("config", "--env", "PongNoFrameskip-v4", "--algo", "a3c", "--lr", "3e-4",
               check=True, timeout=60)
    rows = {line.split()[0]: line.split()[1:] for line in proc.stdout.splitlines()
            if line.startswith("  ")}
    assert rows["t_max"] == ["20", "preset", "atari/a3c"]
    assert rows["lstm_size"] == ["256", "preset", "atari/a3c"]
    assert rows["lr"] == ["0.0003", "flag"] and rows["gamma"] == ["0.99", "default"]
    assert "epochs" not in rows and "buffer_size" not in rows  # not read by a3c
    proc = cli("config", "--env", "PongNoFrameskip-v4", "--algo", "a3c", "--yaml", check=True,
               timeout=60)
    path = tmp_path / "pong.yaml"
    path.write_text(proc.stdout)
    r = resolved(parse("--config", str(path), "--no-preset"))
    assert r.cfg.t_max == 20 and r.cfg.model.lstm_size == 256


@pytest.mark.parametrize("argv,message", [
    (["--lr", "-1"], "--lr must be > 0"),
    (["--t-max", "zero"], "--t-max expects int"),
    (["--gamma", "1.5"], "--gamma must be <= 1.0"),
    (["--hidden", "64,x"], "--hidden expects comma-separated integers"),
    (["--env-kwargs", "[1]"], "--env-kwargs expects JSON object"),
    (["--target-return", "lots"], "--target-return must be a number"),
    (["--bind", "localhost:5555"], "--bind must look like tcp://HOST:PORT"),
    (["--bind", "tcp://0.0.0.0:5555"], "pass --keys DIR"),
])
def test_bad_values_are_one_message(argv, message, capsys):
    with pytest.raises(UserError) as e:
        resolved(parse(*argv))
    assert message in str(e.value)


def test_bad_flag_value_exits_2_without_traceback(tmp_path):
    proc = cli("launch", "--lr", "-1", "--run-dir", str(tmp_path / "r"))
    assert proc.returncode == 2 and "error: --lr must be > 0" in proc.stderr
    no_traceback(proc)
    assert not (tmp_path / "r").exists()


def test_an_env_whose_constructor_raises_is_one_line_from_launch_and_a_learner(tmp_path):
    # the launcher and a hand-started learner both look at the env before any worker does
    faulty = ["--env", "tests.faulty_env:Faulty", "--env-kwargs", '{"fault": "construct_fails"}']
    line = ("error: making tests.faulty_env:Faulty failed: RuntimeError: the simulator licence "
            "server is unreachable (in its constructor)")
    for proc in (cli("launch", *faulty, "--run-dir", str(tmp_path / "a")),
                 cli("learner", *faulty, "--run-dir", str(tmp_path / "b"),
                     "--bind", "tcp://127.0.0.1:*")):
        assert proc.returncode == 2 and proc.stderr.strip() == line, proc.stderr
        no_traceback(proc)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_config_file_errors(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("lr: [oops\n")
    proc = cli("launch", "--config", str(bad))
    assert proc.returncode == 2 and "not valid YAML" in proc.stderr
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("learning_rate: 0.1\n")
    proc = cli("launch", "--config", str(unknown))
    assert proc.returncode == 2 and "unknown settings: learning_rate (did you mean lr, " \
        "stable-baselines3's learning_rate?)" in proc.stderr
    proc = cli("launch", "--config", str(tmp_path / "missing.yaml"))
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    no_traceback(proc)
    typed = tmp_path / "typed.yaml"
    typed.write_text("lr: fast\n")
    proc = cli("launch", "--config", str(typed))
    assert proc.returncode == 2 and proc.stderr.strip() == \
        f"error: config file {typed}: --lr expects float, got 'fast'"


@pytest.mark.parametrize("argv,message", [
    (["launch", "--wrokers", "2"], "error: unrecognized arguments: --wrokers 2 (did you mean "
                                   "--workers?); see launch --help"),
    # no abbreviations: --worker is not --workers, but it is suggested
    (["launch", "--worker", "2"], "error: unrecognized arguments: --worker 2 (did you mean "
                                  "--workers?); see launch --help"),
    (["a3c", "lerner"], "error: argument command: invalid choice: 'lerner'"),
])
def test_a_typo_is_one_line_that_points_to_help(argv, message):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "a3c.app.cli", *argv[1:]] if argv[0] == "a3c" else \
        [sys.executable, "-c", "import sys; from a3c.app.cli import launch_main; "
                               "sys.exit(launch_main())", *argv[1:]]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith(message), proc.stderr


def test_version_and_help_say_each_default_once(capsys):
    from a3c.app.cli import version

    with pytest.raises(SystemExit):
        launch_main(["--version"])
    assert capsys.readouterr().out.strip() == f"launch {version()}"
    raw = launch_help(capsys, "--algo", "dqn")
    options = re.split(r"\n  (?=-)", raw)[1:]  # one chunk per option and its help
    assert len(options) > 40
    for option in options:
        assert option.count("(default:") <= 1, option
    text = " ".join(raw.split())
    (preset,) = [o for o in options if o.startswith("--preset")]
    assert "(default: on; see a3c/config/presets.py)" in " ".join(preset.split())
    assert "0.4^(1 + i) for slot i mod 8" in text
    assert "a3c config --env ENV --algo ALGO" in text


def test_unknown_env_is_reported(tmp_path):
    proc = cli("launch", "--env", "NoSuchEnv-v9", "--run-dir", str(tmp_path / "r"))
    assert proc.returncode == 2 and "unknown env 'NoSuchEnv-v9'" in proc.stderr
    no_traceback(proc)


def test_port_in_use_is_reported_and_nothing_is_written(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        proc = cli("learner", "--bind", f"tcp://127.0.0.1:{port}", "--run-dir",
                   str(tmp_path / "r"))
    assert proc.returncode == 2 and "already in use" in proc.stderr
    no_traceback(proc)
    assert not (tmp_path / "r").exists()


def test_unreachable_learner_retries_visibly_then_gives_up():
    port = free_port()
    proc = cli("worker", "--connect", f"tcp://127.0.0.1:{port}", "--request-timeout", "0.3",
               "--max-backoff", "0.4", "--give-up-after", "1.5", timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.count("retrying in") >= 2
    assert "giving up" in proc.stderr
    no_traceback(proc)


def test_missing_checkpoint_is_reported(tmp_path):
    proc = cli("eval", "--checkpoint", str(tmp_path / "nope.pt"))
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    no_traceback(proc)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A short bounded launch run (no stop on return) with several checkpoints."""
    run_dir = tmp_path_factory.mktemp("runs") / "short"
    proc = cli("launch", "--workers", "2", "--plain", "--run-dir", str(run_dir),
               "--bind", f"tcp://127.0.0.1:{free_port()}", "--total-steps", "60000",
               "--target-return", "none", "--checkpoint-every", "0.3", "--eval-episodes", "4",
               timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return run_dir, proc


def test_short_launch_writes_a_readable_run(short_run):
    run_dir, proc = short_run
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ("solved", "env_steps", "updates", "wall_s", "eval_return_mean", "eval_return_std",
                "eval_episodes", "algo", "env"):
        assert key in summary
    assert summary["solved"] is False and summary["stop_reason"] == "total_steps"
    assert summary["env_steps"] >= 60000 and summary["updates"] > 0
    assert summary["eval_episodes"] == 4 and summary["algo"] == "a3c"
    assert Path(summary["checkpoint"]).is_file()
    assert (run_dir / "config.yaml").is_file()
    assert list(run_dir.glob("events.out.tfevents.*"))
    header = (run_dir / "metrics.csv").read_text().splitlines()[0]
    assert "charts/episodic_return" in header and "transport/staleness" in header
    # plain status lines and the final summary are on stdout
    assert "state=training" in proc.stdout and f"run folder:  {run_dir}" in proc.stdout
    assert "tensorboard --logdir" in proc.stdout


def test_eval_loads_the_checkpoint(short_run):
    run_dir, _ = short_run
    proc = cli("eval", "--checkpoint", str(run_dir), "--episodes", "3", "--json", check=True)
    result = json.loads(proc.stdout)
    assert result["episodes"] == 3 and result["env"] == "CartPole-v1"
    assert 1 <= result["mean"] <= 500


def test_a_run_folder_is_never_overwritten(short_run):
    run_dir, _ = short_run
    before = (run_dir / "summary.json").read_bytes()
    proc = cli("launch", "--run-dir", str(run_dir))
    assert proc.returncode == 2 and "already holds a run" in proc.stderr
    assert (run_dir / "summary.json").read_bytes() == before


def test_corrupt_latest_checkpoint_falls_back_to_the_previous(short_run, tmp_path):
    import shutil

    run_dir, _ = short_run
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    index = json.loads((copy / "checkpoints" / "index.json").read_text())["checkpoints"]
    assert len(index) >= 2, index
    latest = copy / "checkpoints" / index[-1]["file"]
    latest.write_bytes(latest.read_bytes()[:100])  # truncated
    proc = cli("eval", "--checkpoint", str(copy), "--episodes", "2", "--json", check=True)
    assert "is unusable" in proc.stderr and index[-2]["file"] in json.loads(proc.stdout)[
        "checkpoint"]
    proc = cli("eval", "--checkpoint", str(latest))
    previous = copy / "checkpoints" / index[-2]["file"]
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
        f"error: checkpoint {latest} cannot be loaded: damaged: 100 bytes that do not match the "
        "checksum its index holds (truncated or changed after it was written); the newest good "
        f"checkpoint beside it is {previous}"]
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    proc = cli("eval", "--checkpoint", str(garbage))
    assert proc.returncode == 2 and "not a checkpoint (not a file torch.save wrote)" in \
        proc.stderr
    no_traceback(proc)
    import torch

    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    proc = cli("eval", "--checkpoint", str(tmp_path / "other.pt"))
    assert proc.returncode == 2 and "not a checkpoint of this project" in proc.stderr
    torch.save({"x": Path("p")}, tmp_path / "objects.pt")
    proc = cli("eval", "--checkpoint", str(tmp_path / "objects.pt"))
    assert proc.returncode == 2 and "holds Python objects beside tensors" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    # the index names its folder
    proc = cli("eval", "--checkpoint", str(copy / "checkpoints" / "index.json"), "--episodes",
               "1", "--json", check=True)
    assert json.loads(proc.stdout)["checkpoint"] == str(previous)


def test_eval_on_an_env_with_other_spaces_says_so_in_one_line(short_run):
    run_dir, _ = short_run
    proc = cli("eval", "--checkpoint", str(run_dir), "--env", "MountainCar-v0")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "was trained on CartPole-v1, whose spaces differ from MountainCar-v0's: " \
           "observations Box(4,) float32 vs Box(2,) float32, actions Discrete(2) vs " \
           "Discrete(3)" in proc.stderr
    no_traceback(proc)


def test_time_limit_on_resume_counts_the_whole_run(short_run, tmp_path):
    """--time-limit, like --total-steps, is the whole run's: a resume given less time than the
    run has already trained stops at once (documented in --help)."""
    import shutil

    run_dir, _ = short_run
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    before = json.loads((copy / "summary.json").read_text())
    proc = cli("learner", "--resume", str(copy), "--bind", f"tcp://127.0.0.1:{free_port()}",
               "--time-limit", str(before["wall_s"] / 2), "--total-steps", "100000000",
               "--eval-episodes", "0", check=True)
    after = json.loads((copy / "summary.json").read_text())
    assert after["stop_reason"] == "time_limit" and after["env_steps"] == before["env_steps"]
    assert after["wall_s"] >= before["wall_s"]
    assert "resumed from" in proc.stdout
