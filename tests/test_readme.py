"""Every `launch` and `a3c` command in the README's examples parses with today's CLI, and
its settings validate, so the README cannot drift from the CLI."""

from __future__ import annotations

import argparse
import re
import shlex

import pytest

from a3c import cli
from a3c.config import LaunchOptions, LearnerOptions, TrainConfig, WorkerOptions
from tests.conftest import ROOT


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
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


def parse(words: list[str]) -> argparse.Namespace:
    if words[0] == "launch":
        parser = argparse.ArgumentParser(prog="launch")
        cli._launch_fields(parser)
        return parser.parse_args(words[1:])
    return cli.build_parser().parse_args(words[1:])


@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_parses_and_validates(command):
    words = shlex.split(command)
    ns = parse(words)  # argparse exits (fails the test) on an unknown flag or bad choice
    sub = words[0] if words[0] == "launch" else ns.command
    if sub in ("launch", "learner") and not getattr(ns, "resume", None) \
            and not getattr(ns, "config", None):
        base = cli.base_values(ns, {})
        cfg = cli.gather(ns, TrainConfig, {}, base)
        cli.gather(ns, LearnerOptions, {}, base)
        if sub == "launch":
            cli.gather(ns, LaunchOptions, {}, base)
        assert cfg.algo in ("a3c", "a2c", "ppo", "dqn", "qlearn")
    elif sub == "worker":
        cli.gather(ns, WorkerOptions, {})
