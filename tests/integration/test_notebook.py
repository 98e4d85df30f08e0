"""train() from a real Jupyter kernel (nbclient): an env class defined in the notebook reaches
the worker processes by value (cloudpickle), and the live table is the cell's output."""

from __future__ import annotations

import json

import nbformat
import pytest
from nbclient import NotebookClient

pytestmark = pytest.mark.slow

ENV_CELL = '''
import gymnasium as gym
import numpy as np

class Side(gym.Env):
    """A sign to repeat: +1 or -1 shown, action 1 for +1 and 0 for -1; 10 steps."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def _obs(self):
        self.sign = int(self.np_random.integers(2))
        return np.array([2.0 * self.sign - 1.0], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        reward = 1.0 if int(action) == self.sign else 0.0
        self.t += 1
        return self._obs(), reward, False, self.t >= 10, {}
'''

TRAIN_CELL = '''
from a3c import train

result = train(Side, total_steps=300_000, target_return=9.5, seed=1, run_dir={run_dir!r})
print("solved", result.solved, "eval", result.eval_return)
'''


def test_train_runs_an_env_defined_in_a_notebook_and_shows_its_table(tmp_path, monkeypatch):
    monkeypatch.setenv("A3C_CACHE", str(tmp_path / "cache"))
    run_dir = tmp_path / "run"
    nb = nbformat.v4.new_notebook(cells=[
        nbformat.v4.new_code_cell(ENV_CELL),
        nbformat.v4.new_code_cell(TRAIN_CELL.format(run_dir=str(run_dir)))])
    NotebookClient(nb, timeout=240, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = nb.cells[1].outputs
    printed = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "solved True" in printed, outputs
    assert float(printed.split("eval ")[1].split()[0]) >= 8.0  # 20 sampled episodes
    tables = [o["data"]["text/html"] for o in outputs if o.output_type == "display_data"]
    assert len(tables) == 1  # one output, updated in place
    assert "state: done" in tables[0] and "a3c" in tables[0] and "pickle:" in tables[0]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env"].startswith("pickle:" + str(tmp_path / "cache" / "envs"))
    assert list((tmp_path / "cache" / "envs").glob("*.pkl"))
