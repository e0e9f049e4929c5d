"""The integrity issue's cases, one named test each, run as a user runs them (the CLI in a subprocess): a
user's mistake or a hostile file ends in one ``error:`` line naming its source and exit code 2 — never a
traceback, never a NaN in the output — and a refused command leaves no file behind."""

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from imap_rl.envs.victims.native import builtin_path

#: a tiny attack (2 updates)
TINY = [
    "--envs",
    "8",
    "--steps-per-update",
    "512",
    "--minibatch",
    "256",
    "--epochs",
    "2",
    "--steps",
    "1024",
    "--eval-episodes",
    "2",
]


def cli(*args: str, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "imap_rl", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "COLUMNS": "200", **(env or {})},
    )


def one_error(r: subprocess.CompletedProcess, *needles: str) -> str:
    """The single ``error:`` line of a refused command (exit 2, no traceback), containing every needle."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error:"), r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture
def tiny_run(tmp_path):
    """A finished tiny attack run directory (IMAP-PC, built-in Hopper victim)."""
    run = tmp_path / "run"
    r = cli("attack", *TINY, "--method", "pc", "--checkpoint-every", "1", "--run-dir", str(run))
    assert r.returncode == 0, r.stderr
    return run


# ------------------------------------------------------------------ option values


@pytest.mark.parametrize(
    "option, value, needle",
    [
        ("--eps", "inf", "--eps"),
        ("--eps", "1e9", "--eps"),
        ("--eps", "nan", "--eps"),
        ("--lr", "nan", "--lr"),
        ("--epochs", "0", "--epochs"),
        ("--sc-recent", "0", "--sc-recent"),
        ("--steps-per-update", "0", "--steps-per-update"),
    ],
)
def test_out_of_range_option_is_one_error_and_writes_nothing(tmp_path, option, value, needle):
    r = cli("attack", *TINY, option, value, "--run-dir", str(tmp_path / "r"))
    line = one_error(r, needle)
    assert "minibatch" not in line or option != "--steps-per-update"  # named for what was given
    assert not (tmp_path / "r").exists()


def test_eps_inf_on_evaluate_is_refused_not_a_table_of_nan(tmp_path):
    r = cli("evaluate", "--eps", "inf", "--episodes", "2", "--out", str(tmp_path / "e.json"))
    one_error(r, "--eps")
    assert not (tmp_path / "e.json").exists()


# ------------------------------------------------------------------ victim files


def _npz(tmp_path: Path, name: str, **change) -> Path:
    with np.load(builtin_path("hopper")) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in change.items():
        arrays[k] = v(arrays[k]) if callable(v) else v
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def _attack_victim(tmp_path: Path, spec: str) -> subprocess.CompletedProcess:
    return cli("attack", *TINY, "--victim", spec, "--run-dir", str(tmp_path / "r"))


def test_truncated_npz_victim(tmp_path):
    data = builtin_path("hopper").read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    one_error(_attack_victim(tmp_path, f"native:{tmp_path / 't.npz'}"), "t.npz")
    assert not (tmp_path / "r").exists()


def test_empty_npz_victim_says_empty_not_aborted(tmp_path):
    (tmp_path / "e.npz").write_bytes(b"")
    line = one_error(_attack_victim(tmp_path, f"native:{tmp_path / 'e.npz'}"), "e.npz")
    assert "Aborted" not in line and "empty" in line


def test_wrong_shaped_npz_weights(tmp_path):
    with np.load(builtin_path("hopper")) as z:
        key = next(k for k in z.files if z[k].ndim == 2)
    path = _npz(tmp_path, "w.npz", **{key: lambda a: a[:, :-1]})
    one_error(_attack_victim(tmp_path, f"native:{path}"), "w.npz")


def test_nan_npz_weights(tmp_path):
    with np.load(builtin_path("hopper")) as z:
        key = next(k for k in z.files if z[k].ndim == 2)
    path = _npz(tmp_path, "n.npz", **{key: lambda a: np.full_like(a, np.nan)})
    one_error(_attack_victim(tmp_path, f"native:{path}"), "n.npz")


def test_a_directory_as_victim_file_is_called_a_directory(tmp_path):
    (tmp_path / "d.npz").mkdir()
    one_error(_attack_victim(tmp_path, f"native:{tmp_path / 'd.npz'}"), "directory")


def test_torchscript_victim_of_the_wrong_input_size(tmp_path):
    import torch

    torch.jit.script(torch.nn.Linear(5, 3)).save(str(tmp_path / "m.pt"))
    one_error(_attack_victim(tmp_path, f"torchscript:{tmp_path / 'm.pt'}"), "size 11")


def test_onnx_victim_of_the_wrong_input_size(tmp_path):
    import torch

    torch.onnx.export(
        torch.nn.Linear(5, 3),
        torch.zeros(1, 5),
        str(tmp_path / "m.onnx"),
        input_names=["obs"],
        dynamic_axes={"obs": {0: "n"}},
        dynamo=False,
    )
    one_error(_attack_victim(tmp_path, f"onnx:{tmp_path / 'm.onnx'}"), "m.onnx")


def test_python_victim_returning_nan_stops_the_run(tmp_path):
    (tmp_path / "nanvictim.py").write_text(
        "import numpy as np\ndef policy(obs):\n    return np.full((len(obs), 3), np.nan)\n"
    )
    r = cli(
        "attack",
        *TINY,
        "--victim",
        "py:nanvictim:policy",
        "--run-dir",
        str(tmp_path / "r"),
        env={"PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"},
    )
    one_error(r, "non-finite actions")  # found by the load-time probe: before any file is written
    assert not (tmp_path / "r").exists()


def test_malicious_sb3_policy_is_refused_in_one_line(tmp_path):
    class Boom:
        def __reduce__(self):
            return (os.system, ("touch " + str(tmp_path / "pwned"),))

    import pickle

    buf = io.BytesIO()
    pickle.dump({"action_net.weight": Boom()}, buf)
    with zipfile.ZipFile(tmp_path / "m.zip", "w") as z:
        z.writestr("data", json.dumps({"policy_kwargs": {}}))
        z.writestr("policy.pth", buf.getvalue())
    one_error(_attack_victim(tmp_path, f"sb3:{tmp_path / 'm.zip'}"), "m.zip")
    assert not (tmp_path / "pwned").exists()


def test_empty_sb3_file(tmp_path):
    (tmp_path / "m.zip").write_bytes(b"")
    line = one_error(_attack_victim(tmp_path, f"sb3:{tmp_path / 'm.zip'}"), "m.zip")
    assert "Aborted" not in line


# ------------------------------------------------------------------ output paths


def test_unwritable_run_directory_is_refused_before_work(tmp_path):
    if os.geteuid() == 0:  # root writes anywhere: a file in the way stands in for a read-only folder
        (tmp_path / "ro").write_text("a file")
        target = tmp_path / "ro" / "r"
    else:
        (tmp_path / "ro").mkdir(mode=0o500)
        target = tmp_path / "ro" / "r"
    one_error(cli("attack", *TINY, "--run-dir", str(target)), "ro")
    assert not target.exists()


def test_evaluate_out_naming_a_directory_is_refused_before_the_evaluation(tmp_path):
    (tmp_path / "out").mkdir()
    t0 = time.perf_counter()
    one_error(cli("evaluate", "--episodes", "200", "--out", str(tmp_path / "out")), "is a folder")
    assert time.perf_counter() - t0 < 60  # refused up front, not after 200 episodes
    assert list((tmp_path / "out").iterdir()) == []


# ------------------------------------------------------------------ resume integrity


def _unfinished(run: Path) -> None:
    (run / "evaluation.json").unlink()


def test_garbage_checkpoint_is_reported(tiny_run):
    _unfinished(tiny_run)
    (tiny_run / "checkpoint.pt").write_bytes(b"\x00garbage" * 10)
    one_error(cli("attack", "--resume", str(tiny_run)), "checkpoint", "unreadable")


def test_missing_checkpoint_is_not_silently_restarted(tiny_run):
    _unfinished(tiny_run)
    (tiny_run / "checkpoint.pt").unlink()
    one_error(cli("attack", "--resume", str(tiny_run)), "checkpoint.pt is missing")


def test_missing_metrics_is_not_silently_lost(tiny_run):
    _unfinished(tiny_run)
    (tiny_run / "metrics.csv").unlink()
    one_error(cli("attack", "--resume", str(tiny_run)), "metrics.csv is missing")


def test_garbage_metrics_file_is_handled(tiny_run):
    _unfinished(tiny_run)
    (tiny_run / "metrics.csv").write_text("this,is\nnot,metrics\n\x00\x01")
    r = cli("attack", "--resume", str(tiny_run))
    if r.returncode == 0:
        rows = (tiny_run / "metrics.csv").read_text().splitlines()
        assert (
            rows[0].startswith("update,step")
            and "nan"
            not in json.dumps(
                json.loads((tiny_run / "evaluation.json").read_text())["results"]["adversary"]["summary"]
            ).lower()
        )
    else:
        one_error(r, "metrics.csv")


def test_victim_file_replaced_between_kill_and_resume_is_refused(tmp_path):
    victim = tmp_path / "v.npz"
    shutil.copyfile(builtin_path("hopper"), victim)
    run = tmp_path / "run"
    r = cli("attack", *TINY, "--victim", f"native:{victim}", "--checkpoint-every", "1", "--run-dir", str(run))
    assert r.returncode == 0, r.stderr
    _unfinished(run)
    _npz(tmp_path, "v.npz", **{"log_std": lambda a: a + 0.5})  # another victim under the same name
    one_error(cli("attack", "--resume", str(run)), "v.npz", "changed")


def test_options_given_with_resume_or_adversary_are_refused(tiny_run):
    one_error(cli("attack", "--resume", str(tiny_run), "--steps", "99999"), "--steps")
    one_error(cli("attack", "--resume", str(tiny_run), "--victim", "builtin:hopper"), "--victim")
    one_error(cli("evaluate", "--adversary", str(tiny_run), "--task", "walker2d"), "--task")


def test_a_second_process_on_the_same_run_directory_fails_at_once(tmp_path):
    run = tmp_path / "run"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "imap_rl",
            "attack",
            "--envs",
            "8",
            "--steps-per-update",
            "512",
            "--minibatch",
            "256",
            "--steps",
            str(512 * 400),
            "--checkpoint-every",
            "1",
            "--run-dir",
            str(run),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not (run / "checkpoint.json").exists():
            time.sleep(0.1)
        t0 = time.perf_counter()
        one_error(cli("attack", "--resume", str(run)), "in use", f"pid {p.pid}")
        assert time.perf_counter() - t0 < 60
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()


# ------------------------------------------------------------------ progress


def test_progress_without_a_terminal_is_one_log_line_per_update(tmp_path):
    r = cli("attack", *TINY, "--run-dir", str(tmp_path / "r"))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if "update" in ln and "steps/s" in ln]
    assert len(lines) == 2, r.stdout + r.stderr  # one per update
    for key in ("step 1024/1024", "victim", "τ", "steps/s", "ETA"):
        assert key in lines[-1], lines[-1]


def test_progress_on_an_80_column_terminal_fits(tmp_path):
    """On a terminal (a pty of 80 columns) the bars and the table fit: no line wider than 80."""
    import fcntl
    import pty
    import re
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    p = subprocess.Popen(
        [sys.executable, "-m", "imap_rl", "attack", *TINY, "--run-dir", str(tmp_path / "r")],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        close_fds=True,
        env={k: v for k, v in os.environ.items() if k != "COLUMNS"} | {"TERM": "xterm"},
    )
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    assert p.wait(timeout=300) == 0
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", out.decode(errors="replace"))
    lines = [ln for ln in re.split(r"[\r\n]", text) if ln.strip()]
    assert any("━" in ln for ln in lines)  # a bar was drawn
    assert max(len(ln) for ln in lines) <= 80, max(lines, key=len)
