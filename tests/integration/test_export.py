"""a3c export: the ONNX model (run by onnxruntime) and the TorchScript module give what
load_policy's model gives, on 1,000 observations, for an MLP, the Pong CNN-LSTM, a Gaussian
head and a Dict observation with an action mask."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from a3c import load_policy
from a3c.nn.models import build_model
from a3c.runs.checkpoint import save_checkpoint
from envs import env_info
from tests.helpers import cli, config, need

ort = pytest.importorskip("onnxruntime", reason="the export extra is not installed")

CASES = {
    "mlp": dict(env="CartPole-v1", algo="a3c"),
    "gaussian": dict(env="Pendulum-v1", algo="ppo"),
    "dict-mask": dict(env="tests.dict_env:Pick", algo="a3c"),
    "dqn": dict(env="tests.dict_env:Pick", algo="dqn"),
    "cnn-lstm": dict(env="ALE/Pong-v5", algo="a3c", lstm=True),
}


def checkpoint(tmp_path, **flat):
    """A checkpoint of a freshly built model (its weights shaken, so that nothing is near
    zero by chance)."""
    cfg = config(**flat)
    info = env_info(cfg.env, cfg.env_kwargs)
    torch.manual_seed(3)
    model = build_model(cfg, info.observation_space, info.action_space)
    with torch.no_grad():
        for p in model.parameters():
            if p.requires_grad:
                p.add_(0.1 * torch.randn_like(p))
    folder = tmp_path / "checkpoints"
    save_checkpoint(folder, {"config": dataclasses.asdict(cfg), "model": model.state_dict()},
                    0, 3)
    return folder


@pytest.mark.parametrize("case", list(CASES))
def test_exported_models_agree_with_load_policy(tmp_path, case):
    if case == "cnn-lstm":
        need("ale_py")
    folder = checkpoint(tmp_path, **CASES[case])
    onnx_file, ts_file = tmp_path / "policy.onnx", tmp_path / "policy.pt"
    proc = cli("export", "--checkpoint", str(folder), "--onnx", str(onnx_file),
               "--torchscript", str(ts_file), timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    policy = load_policy(folder)
    space = policy.observation_space
    n = 1000 if case != "cnn-lstm" else 200
    structure = getattr(space, "structure", space)  # a Dict's own samples, packed
    structure.seed(1)
    rows = [structure.sample() for _ in range(n)]
    obs = np.stack([space.pack(r) for r in rows]) if structure is not space else np.stack(rows)
    session = ort.InferenceSession(str(onnx_file))
    names = [i.name for i in session.get_inputs()]
    if hasattr(space, "unpack"):  # one input per key, in the dtype its space has
        leaves = space.unpack(obs)
        feeds = {i.name: leaves[i.name].astype(ONNX_DTYPES[i.type]) for i in
                 session.get_inputs()}
    else:
        feeds = {"obs": obs}
    state = None
    if policy.recurrent:
        rng = np.random.default_rng(2)
        h, c = (rng.normal(size=(n, policy.config.model.lstm_size)).astype(np.float32)
                for _ in range(2))
        feeds.update(h=h, c=c)
        state = (torch.from_numpy(h), torch.from_numpy(c))
    outs = dict(zip([o.name for o in session.get_outputs()], session.run(None, feeds),
                    strict=True))
    with torch.no_grad():
        scores, value, next_state = policy.model.step(torch.from_numpy(obs), state)
    if case == "gaussian":
        mean, log_std = policy.model.policy._split(scores)
        want = {"mean": mean, "log_std": log_std.expand_as(mean)}
    elif case == "dqn":
        want = {"q_values": scores}
    else:
        want = {"logits": scores}
    want["value"] = value
    if policy.recurrent:
        want.update(h_out=next_state[0], c_out=next_state[1])
    assert set(outs) == set(want)
    for name, expected in want.items():
        np.testing.assert_allclose(np.broadcast_to(outs[name], expected.shape),
                                   expected.numpy(), atol=1e-5, rtol=1e-5, err_msg=name)
    if case in ("dict-mask", "dqn"):
        assert names == ["action_mask", "noise", "target"]
        forbidden = feeds["action_mask"] == 0
        key = "q_values" if case == "dqn" else "logits"
        assert (outs[key][forbidden] <= -1e8).all() and (outs[key][~forbidden] > -1e8).all()
    scripted = torch.jit.load(str(ts_file))
    with torch.no_grad():
        ts_out = scripted(*[torch.from_numpy(np.ascontiguousarray(feeds[k])) for k in names])
    np.testing.assert_allclose(ts_out[0].numpy(), outs[session.get_outputs()[0].name],
                               atol=1e-5, rtol=1e-5)


ONNX_DTYPES = {"tensor(float)": np.float32, "tensor(int64)": np.int64,
               "tensor(int8)": np.int8, "tensor(uint8)": np.uint8}


def test_export_says_what_it_needs(tmp_path):
    folder = checkpoint(tmp_path, env="CartPole-v1", algo="a3c")
    proc = cli("export", "--checkpoint", str(folder))
    assert proc.returncode == 2 and proc.stderr.strip() == (
        "error: say what to write: --onnx FILE and/or --torchscript FILE"), proc.stderr
    proc = cli("export", "--checkpoint", str(tmp_path / "none"), "--onnx", "x.onnx")
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    assert not (tmp_path / "x.onnx").exists()


def test_the_readme_onnx_example_runs_as_written(tmp_path):
    """README's run_onnx.py, beside a policy.onnx that `a3c export` wrote, plays an episode
    with onnxruntime alone."""
    from tests.helpers import readme_files

    folder = checkpoint(tmp_path, env="CartPole-v1", algo="a3c")
    proc = cli("export", "--checkpoint", str(folder), "--onnx", str(tmp_path / "policy.onnx"))
    assert proc.returncode == 0, proc.stderr
    (tmp_path / "run_onnx.py").write_text(readme_files()["run_onnx.py"])
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "run_onnx.py"], capture_output=True, text=True,
                         cwd=tmp_path, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("return ") and float(run.stdout.split()[-1]) >= 1
