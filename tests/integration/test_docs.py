"""The README and the manual (docs/) cannot drift from the code: every `launch` and `a3c`
command in their examples parses with today's CLI and its settings validate; the files they
ask a reader to save (a ```python block starting with ``# NAME.py``) run as written; the blocks
marked ``<!-- test: runs -->`` run; the generated reference names every flag; the README stays
a front page."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import shlex
import subprocess
import sys

import numpy as np
import pytest

from a3c.app import cli
from a3c.config.algorithms import ALGORITHMS
from a3c.config.schema import WorkerOptions
from a3c.config.settings import SETTINGS, options, settings_of
from envs import make_vec_env, one_per_process
from tests.helpers import DOC_FILES, ROOT, doc_blocks, free_port, readme_files


def readme_commands() -> list[str]:
    """Every `launch` and `a3c` command in a ```bash block of the README or a docs page."""
    commands = []
    for _, lang, block, _ in doc_blocks():
        if lang != "bash":
            continue
        block = block.replace("\\\n", " ")
        for line in block.splitlines():
            for part in line.split("&&"):
                part = re.sub(r"<[^>]*>", "placeholder", part)  # runs/<the qlearn run>
                words = shlex.split(part, comments=True)
                if words and words[0] in ("launch", "a3c"):
                    commands.append(" ".join(shlex.quote(w) for w in words))
    return commands


COMMANDS = readme_commands()


def test_the_readme_has_examples_to_check():
    assert len(COMMANDS) >= 15
    assert "launch --workers 2" in COMMANDS  # the quick start
    assert len(DOC_FILES) >= 30 and ROOT / "README.md" in DOC_FILES


def test_the_readme_is_a_front_page_with_the_two_quick_start_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    for command in (
            'python3 -m venv .venv && . .venv/bin/activate && pip install -e . && launch '
            '--workers 2',
            'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test,all]" && '
            'pytest'):
        assert f"```bash\n{command}\n```" in text


def reference():
    """docs/hooks/reference.py, the mkdocs hook that generates the reference pages."""
    spec = importlib.util.spec_from_file_location("reference", ROOT / "docs/hooks/reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_generated_reference_names_every_flag_and_every_page_marker_renders():
    ref = reference()
    os.environ.pop("COLUMNS", None)
    launch_help = cli.launch_parser([]).format_help()
    flags = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", launch_help))
    assert "--workers" in flags and "--lr" in flags and "--t-max" in flags
    built = ref.cli() + ref.settings() + ref.options()
    missing = sorted(f for f in flags if f not in built)
    assert not missing, missing
    settings_page = ref.settings()
    for s in SETTINGS.values():  # every setting, of every algorithm, with its default
        assert f"`{s.flag}`" in settings_page, s.name
    metrics_page = ref.metrics()
    for record in ALGORITHMS.values():
        assert all(f"`{m.tag}`" in metrics_page for m in record.metrics), record.name
    for page in (ROOT / "docs").rglob("*.md"):  # every marker names a generator
        rendered = ref.render(page.read_text())
        assert "<!-- reference:" not in rendered, page
    with pytest.raises(KeyError):
        ref.render("<!-- reference: nothing -->")


RUNS = [pytest.param(path, lang, block, id=f"{path.relative_to(ROOT)}:{i}",
                     # a block that trains is a training run: the slow selection
                     marks=[pytest.mark.slow] if "train(" in block or "launch " in block else [])
        for i, (path, lang, block, runs) in enumerate(doc_blocks()) if runs]


def test_some_blocks_are_marked_to_run():
    assert {p.values[1] for p in RUNS} == {"bash", "python"}


@pytest.mark.parametrize("path,lang,block", RUNS)
def test_a_block_marked_to_run_runs_as_written(path, lang, block, tmp_path):
    """In a fresh folder, with the project importable as a reader who installed it has it."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PATH": f"{os.path.dirname(sys.executable)}"
           f"{os.pathsep}{os.environ.get('PATH', '')}"}
    if lang == "python":
        (tmp_path / "block.py").write_text(block)
        argv = [sys.executable, "block.py"]
    else:
        argv = ["bash", "-euo", "pipefail", "-c", block]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env=env)
    assert proc.returncode == 0, f"{path}:\n{block}\n{proc.stdout}\n{proc.stderr}"


def parse(words: list[str]) -> argparse.Namespace:
    if words[0] == "launch":
        return cli.launch_parser(words[1:]).parse_args(words[1:])
    return cli.build_parser(words[1:]).parse_args(words[1:])


@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_parses_and_validates(command):
    words = shlex.split(command)
    ns = parse(words)  # argparse exits (fails the test) on an unknown flag or bad choice
    sub = words[0] if words[0] == "launch" else ns.command
    if sub in ("launch", "learner", "config") and not getattr(ns, "resume", None) \
            and not getattr(ns, "config", None):
        r = cli.resolved(ns)  # settings validate (and belong to the algorithm's groups)
        assert r.cfg.algo in ALGORITHMS
    elif sub == "worker":
        options(WorkerOptions, {k: v for k, v in vars(ns).items()
                                if k in settings_of(WorkerOptions)})


def readme_command_with(needle: str) -> list[str]:
    matches = [c for c in COMMANDS if needle in c]
    assert matches, f"no README command mentions {needle}"
    return shlex.split(matches[0])


@pytest.mark.slow
def test_readme_custom_env_example_learns_as_the_readme_says(tmp_path):
    """The README's corridor.py, saved as a reader would, trains with the README's command
    (from the folder holding the file) until its stop rule says solved."""
    summary = run_saved_example(tmp_path, "corridor.py", "corridor:Corridor",
                                "--total-steps", "500000")
    assert summary["solved"], summary


def run_saved_example(tmp_path, file: str, spec: str, *extra: str) -> dict:
    """Save a page's ``file`` as a reader would and run the page's launch command for
    ``spec`` from its folder; the run's summary."""
    (tmp_path / file).write_text(readme_files()[file])
    words = readme_command_with(spec)
    assert words[0] == "launch"
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "a3c.app.cli", *words, "--plain", "--run-dir", str(run_dir),
         "--bind", f"tcp://127.0.0.1:{free_port()}", *extra],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads((run_dir / "summary.json").read_text())


@pytest.mark.slow
def test_the_dict_env_with_a_mask_example_learns_as_the_manual_says(tmp_path):
    """docs/get-started/own-env.md's pick_env.py (a Dict observation with an action mask)
    trains with the page's command, no wrapper, until solved."""
    summary = run_saved_example(tmp_path, "pick_env.py", "pick_env:Pick", "--seed", "1")
    assert summary["solved"] and summary["eval_return_mean"] >= 8.0, summary


def test_readme_retro_wrappers_example_builds_airstriker(tmp_path, monkeypatch):
    """The README's my_retro.py composes the project's retro wrappers around a stable-retro
    game; with the Airstriker ROM (shipped) and the README's kwargs it builds as a vector env
    of one process per copy, and steps with Discrete actions and 84x84 frames."""
    pytest.importorskip("stable_retro", reason="the retro extra is not installed")
    (tmp_path / "my_retro.py").write_text(readme_files()["my_retro.py"])
    monkeypatch.syspath_prepend(str(tmp_path))
    words = readme_command_with("my_retro:make")
    kwargs = json.loads(words[words.index("--env-kwargs") + 1])
    assert one_per_process("my_retro:make", kwargs)
    venv = make_vec_env("my_retro:make", 2, kwargs)
    try:
        assert venv.single_observation_space.shape == (1, 84, 84)
        assert venv.single_action_space.n == len(kwargs["combos"])
        obs, _ = venv.reset(seed=0)
        assert obs.shape == (2, 1, 84, 84) and obs.dtype == np.uint8
        for _ in range(5):
            obs, reward, *_ = venv.step(np.array([1, 2]))
        assert np.isfinite(reward).all() and obs.std() > 0
    finally:
        venv.close()
