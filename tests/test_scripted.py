import numpy as np
import pytest
import torch

from imap_rl.envs.tasks import get_task
from imap_rl.envs.victims import CallableVictim, load_victim
from imap_rl.errors import ImapError


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(11, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3)).eval()


def test_torchscript_victim(tmp_path, net):
    path = tmp_path / "policy.pt"
    torch.jit.script(net).save(str(path))
    victim = load_victim(f"torchscript:{path}", get_task("hopper"))
    x = np.random.default_rng(0).normal(size=(4, 11)).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(victim.act(victim.normalize(x)), net(torch.from_numpy(x)).numpy(), rtol=1e-5)


def test_onnx_victim(tmp_path, net):
    path = tmp_path / "policy.onnx"
    torch.onnx.export(
        net,
        (torch.zeros(2, 11),),
        str(path),
        input_names=["obs"],
        output_names=["act"],
        dynamic_axes={"obs": {0: "n"}},
        dynamo=False,
    )
    victim = load_victim(f"onnx:{path}", get_task("hopper"))
    x = np.random.default_rng(1).normal(size=(5, 11)).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(victim.act(x), net(torch.from_numpy(x)).numpy(), rtol=1e-4, atol=1e-5)


def policy_for_tests(obs: np.ndarray) -> np.ndarray:
    return np.tanh(obs[:, :3])


def test_python_callable_victim():
    victim = load_victim("py:test_scripted:policy_for_tests", get_task("hopper"))
    x = np.ones((2, 11), np.float32)
    np.testing.assert_allclose(victim.act(x), np.tanh(np.ones((2, 3))), rtol=1e-6)


def test_callable_with_wrong_output_shape_is_refused():
    with pytest.raises(ImapError, match="expected \\(2, 3\\)"):
        CallableVictim(lambda x: x[:, :2], obs_dim=11, act_dim=3)


def test_broken_files_give_clear_errors(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(ImapError, match="cannot load TorchScript"):
        load_victim(f"torchscript:{bad}", get_task("hopper"))
    with pytest.raises(ImapError, match="ONNX file not found"):
        load_victim(f"onnx:{tmp_path / 'x.onnx'}", get_task("hopper"))
    with pytest.raises(ImapError, match="unknown victim scheme"):
        load_victim("pickle:evil.pkl", get_task("hopper"))
