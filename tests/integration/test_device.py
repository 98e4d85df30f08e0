"""--device for the learner: the choice, its one-line errors, and the flat buffers' device-neutral
paths (gradients in through set_grad, parameters out through numpy) as the rules use them."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from a3c.errors import UserError
from a3c.nn.params import FlatParams
from learner.dqn import DQNRule, QLearnRule
from learner.main import learner_device
from tests.helpers import cli


def test_auto_is_the_cpu_without_a_gpu_and_for_the_table_rule():
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert learner_device("auto", "dqn", DQNRule.host_only).type == want
    assert learner_device("AUTO", "qlearn", QLearnRule.host_only).type == "cpu"
    assert learner_device("cpu", "a3c", False) == torch.device("cpu")


@pytest.mark.parametrize("name, message", [
    ("tpu", "expected cpu, cuda, cuda:N or auto"),
    ("cuda:x", "expected cpu, cuda, cuda:N or auto"),
    ("", "expected cpu, cuda, cuda:N or auto"),
])
def test_bad_device_names(name, message):
    with pytest.raises(UserError, match=message):
        learner_device(name, "a3c", False)


def test_the_table_rule_refuses_a_gpu():
    with pytest.raises(UserError, match="qlearn's table is updated in place on the CPU"):
        learner_device("cuda", "qlearn", True)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_without_a_gpu_is_one_line_and_leaves_no_folder(tmp_path):
    run_dir = tmp_path / "run"
    proc = cli("launch", "--workers", "1", "--plain", "--device", "cuda",
               "--run-dir", str(run_dir), "--bind", "tcp://127.0.0.1:*")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--device cuda: no CUDA GPU here" in proc.stderr and "Traceback" not in proc.stderr
    assert not run_dir.exists()


def test_flat_buffers_take_gradients_and_give_parameters_on_the_model_device():
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2))
    flat = FlatParams(model)
    assert flat.device == torch.device("cpu") and flat.views_intact()
    grad = np.arange(flat.numel, dtype=np.float32)
    flat.set_grad(grad)
    np.testing.assert_array_equal(model[0].weight.grad.reshape(-1).numpy(), grad[:12])
    new = np.linspace(-1, 1, flat.numel).astype(np.float32)
    flat.load(new)
    np.testing.assert_array_equal(flat.numpy(), new)
    np.testing.assert_array_equal(model[1].bias.detach().numpy(), new[-2:])
    assert flat.views_intact()  # still one buffer after both copies


def test_a_checkpoint_payload_is_saved_on_the_cpu():
    from a3c.runs.checkpoint import on_cpu

    t = torch.ones(3)
    out = on_cpu({"model": {"w": t}, "steps": 4, "pair": (t, [t])})
    assert out["steps"] == 4 and out["model"]["w"].device.type == "cpu"
    assert isinstance(out["pair"], tuple) and out["pair"][1][0].device.type == "cpu"
