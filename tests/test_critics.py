"""The critics of the two advantage streams: fitting them in a second process changes nothing but where."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from imap_rl.algo.critics import Critics

OBS_DIM, N, EPOCHS, MB = 5, 512, 3, 128


def batch(seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.standard_normal((N, OBS_DIM)).astype(np.float32)
    rets = {"ex": rng.standard_normal(N).astype(np.float32), "in": (2 * rng.standard_normal(N)).astype(np.float32)}
    perms = np.stack([rng.permutation(N) for _ in range(EPOCHS)])
    return obs, rets, perms


def make(process):
    torch.manual_seed(3)
    return Critics(OBS_DIM, (16, 16), 1e-3, 0.5, process=process)


def run(c, wait=True):
    out = []
    for seed in range(3):
        obs, rets, perms = batch(seed)
        out.append(c.values([obs, obs[:7]]))
        c.fit(obs, rets if seed != 1 else {"ex": rets["ex"]}, perms, MB)  # SA-RL-like update: one stream only
        if wait:
            out.append(c.fit_result())
    return out, c.state_dict()


def test_process_and_local_fits_are_identical():
    local, remote = make(False), make(True)
    try:
        (a, sa), (b, sb) = run(local), run(remote)
    finally:
        remote.close()
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            for u, v in zip(x[k], y[k]):
                np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    assert len(a[1]["ex"]) == EPOCHS * N // MB and set(a[3]) == {"ex"}
    for k in sa:
        if k.startswith("critic_"):
            for name in sa[k]:
                assert torch.equal(sa[k][name], sb[k][name]), (k, name)
    assert sa["opt_in"]["state"][0]["step"] == sb["opt_in"]["state"][0]["step"] == 2 * EPOCHS * N // MB


def test_a_fit_not_waited_for_ends_before_the_next_request():
    """The trainer does not wait for the fit: the next values() (next batch) come from the fitted critics."""
    local, remote = make(False), make(True)
    try:
        (a, sa), (b, sb) = run(local), run(remote, wait=False)
    finally:
        remote.close()
    for x, y in zip(a[::2], b):
        for k in x:
            for u, v in zip(x[k], y[k]):
                np.testing.assert_array_equal(u, v)
    for k in sa:
        if k.startswith("critic_"):
            for name in sa[k]:
                assert torch.equal(sa[k][name], sb[k][name]), (k, name)


def test_loaded_state_reaches_the_worker():
    donor = make(False)
    run(donor)
    state = donor.state_dict()
    fresh = make(True)
    try:
        fresh.values([batch()[0]])  # the worker is running before the load
        fresh.load_state_dict(state)
        obs = batch(7)[0]
        got, want = fresh.values([obs]), donor.values([obs])
        for k in want:
            np.testing.assert_array_equal(got[k][0], want[k][0])
    finally:
        fresh.close()


def test_misuse_and_a_dead_worker_give_clear_errors():
    c = make(True)
    obs, rets, perms = batch()
    with pytest.raises(RuntimeError, match="no fit was started"):
        c.fit_result()
    c.fit(obs, rets, perms, MB)
    c.fit(obs, rets, perms, MB)  # the first fit's result is superseded, not mixed in
    assert len(c.fit_result()["ex"]) == len(perms) * (len(obs) // MB)
    with pytest.raises(RuntimeError, match="no fit was started"):
        c.fit_result()
    c._proc.kill()
    c._proc.wait()
    with pytest.raises(RuntimeError, match="critics' worker process has died.*--no-critic-process"):
        c.values([obs])
    c.close()  # closing after a death does not raise
    # an error inside the worker comes back with its traceback
    with pytest.raises(RuntimeError, match="(?s)failed:.*shapes cannot be multiplied"):
        c2 = make(True)
        try:
            c2.values([np.zeros((3, OBS_DIM + 1), np.float32)])
        finally:
            c2.close()


def test_works_from_a_script_without_a_main_guard(tmp_path):
    """multiprocessing's spawn would re-import such a script in the child; our worker is a fresh interpreter."""
    script = tmp_path / "user_script.py"
    script.write_text(
        "import numpy as np\n"
        "from imap_rl.algo.critics import Critics\n"
        "c = Critics(3, (8,), 1e-3, 0.5, process=True)\n"
        "x = np.ones((4, 3), np.float32)\n"
        "c.fit(x, {'ex': np.ones(4, np.float32)}, np.stack([np.arange(4)]), 2)\n"
        "print(len(c.fit_result()['ex']))\n"
        "c.close()\n"
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "2"
