"""The critics of PPO's two advantage streams, fitted beside the policy (optionally in a second process).

Each stream (extrinsic ``ex``, intrinsic ``in``) has its own value network and Adam
optimiser, fitted to its GAE returns with the minibatches of the policy's PPO epochs
(docs/design.md, "PPO with two advantage streams"). Actor and critics share no parameters and the
critics' fit reads nothing the policy's update writes, so the fit can run in a second
process while the policy's epochs run in the trainer's: the same networks, minibatches,
losses and Adam steps in the same order — identical numbers (tested) — with the
second core doing the larger part of the update (two critics against one policy for
IMAP; on this machine threads do not help: every small torch op takes the GIL).

:class:`Critics` hides where the networks live. Its networks are created in the caller's
process (so initialisation draws from the caller's torch RNG as before) and, with
``process=True``, copied into a worker process that owns them from then on; the caller's
copies are refreshed by :meth:`Critics.state_dict`. The worker is a fresh interpreter started
with the critics (about 2.5 s of CPU to import torch, overlapping the first collection), not
a multiprocessing child: spawn would re-import the caller's ``__main__``, and fork is unsafe
with torch, OpenMP and MuJoCo threads running. It ignores Ctrl-C and ends when the trainer
closes it or the trainer's process ends.
"""

from __future__ import annotations

import os
import pickle
import signal
import socket
import subprocess
import sys
import traceback
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .ppo import critic, make_adam

STREAMS = ("ex", "in")


class _Fitter:
    """The critics and their optimisers; does the work wherever it lives."""

    def __init__(self, nets: dict[str, torch.nn.Sequential], lr: float, max_grad_norm: float):
        self.nets = nets
        self.opts = {k: make_adam(net, lr) for k, net in nets.items()}
        self.max_grad_norm = max_grad_norm
        self.last_values_obs: np.ndarray | None = None

    def values(self, arrays: list[np.ndarray], streams: tuple[str, ...]) -> dict[str, list[np.ndarray]]:
        """V(s) of each stream's critic for each (N, obs_dim) array."""
        self.last_values_obs = arrays[0]
        with torch.no_grad():
            return {k: [self.nets[k](torch.from_numpy(x)).squeeze(-1).numpy() for x in arrays] for k in streams}

    def fit(
        self, obs: np.ndarray | None, returns: dict[str, np.ndarray], perms: np.ndarray, minibatch: int
    ) -> dict[str, list[float]]:
        """One PPO update of each critic: for every epoch's permutation, its minibatches in order
        (``obs`` None: the first array of the last :meth:`values` call)."""
        x = torch.from_numpy(self.last_values_obs if obs is None else obs)
        rets = {k: torch.from_numpy(v) for k, v in returns.items()}
        losses: dict[str, list[float]] = {k: [] for k in returns}
        for perm in torch.from_numpy(perms):
            for idx in perm.split(minibatch):
                xb = x[idx]
                for k, ret in rets.items():  # streams in STREAMS order, as the policy's update once did
                    net, opt = self.nets[k], self.opts[k]
                    loss = 0.5 * ((net(xb).squeeze(-1) - ret[idx]) ** 2).mean()
                    opt.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(net.parameters(), self.max_grad_norm)
                    opt.step()
                    losses[k].append(loss.item())
        return losses

    def state_dict(self) -> dict[str, Any]:
        return {
            **{f"critic_{k}": net.state_dict() for k, net in self.nets.items()},
            **{f"opt_{k}": opt.state_dict() for k, opt in self.opts.items()},
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        for k in self.nets:
            self.nets[k].load_state_dict(d[f"critic_{k}"])
            self.opts[k].load_state_dict(d[f"opt_{k}"])


def _send(conn: Connection, obj: Any) -> None:
    conn.send_bytes(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def _recv(conn: Connection) -> Any:
    return pickle.loads(conn.recv_bytes())  # our own worker process or parent: trusted


def _serve(fd: int) -> None:
    """The worker process: a :class:`_Fitter` answering the parent's requests until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; we end when it closes the socket
    conn = Connection(fd)
    state, obs_dim, hidden, lr, max_grad_norm, threads = _recv(conn)
    torch.set_num_threads(threads)
    fitter = _Fitter({k: critic(obs_dim, hidden) for k in STREAMS}, lr, max_grad_norm)
    fitter.load_state_dict(state)
    while True:
        try:
            cmd, args = _recv(conn)
        except (EOFError, OSError):  # the parent is gone
            return
        if cmd == "close":
            return
        try:
            reply = ("ok", getattr(fitter, cmd)(*args))
        except Exception:  # noqa: BLE001 — reported to the parent, which raises
            reply = ("error", traceback.format_exc())
        _send(conn, reply)


class Critics:
    """Value networks of the extrinsic and intrinsic streams (``critic_ex``, ``critic_in``).

    :meth:`fit` starts one update of the critics and returns at once; the worker's reply
    (the minibatch losses, kept for :meth:`fit_result`) is received by the next request, so
    the fit overlaps whatever the caller does next: the policy's epochs and the next
    collection, whose values (:meth:`values`) the worker computes after the fit, with the
    fitted critics — the same numbers as a fit waited for."""

    def __init__(
        self,
        obs_dim: int,
        hidden: tuple[int, ...],
        lr: float,
        max_grad_norm: float,
        *,
        process: bool = False,
        threads: int = 1,
    ):
        self._local = _Fitter({k: critic(obs_dim, hidden) for k in STREAMS}, lr, max_grad_norm)
        self._args = (obs_dim, tuple(hidden), lr, max_grad_norm, threads)
        self.process = process
        self._conn: Any = None
        self._proc: Any = None
        self._pending: dict[str, list[float]] | None = None
        self._fitting = False
        self._values_obs: np.ndarray | None = None  # the caller's first array of the last values() call
        if process:
            self._start()  # now: its interpreter starts while the first batch is collected

    # ------------------------------------------------------------ transport
    def _start(self) -> None:
        # a fresh interpreter (not multiprocessing's spawn, which re-imports the caller's __main__,
        # nor fork, unsafe with torch/OpenMP/MuJoCo threads running), talking over a socket pair
        ours, theirs = socket.socketpair()
        root = str(Path(__file__).resolve().parents[2])  # this copy of the package, wherever it came from
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
        fd = theirs.fileno()
        self._proc = subprocess.Popen(
            [sys.executable, "-c", f"from imap_rl.algo.critics import _serve; _serve({fd})"],
            pass_fds=(fd,),
            env=env,
            stdin=subprocess.DEVNULL,
        )
        theirs.close()
        self._conn = Connection(ours.detach())
        self._send("init", (self._local.state_dict(), *self._args))

    def _call(self, cmd: str, *args: Any) -> Any:
        if not self.process:
            return getattr(self._local, cmd)(*args)
        self._collect()
        if self._proc is None:
            self._start()
        self._send(cmd, args)
        return self._recv()

    def _died(self) -> RuntimeError:
        code = self._proc.poll()
        return RuntimeError(
            f"the critics' worker process has died (exit code {code}); "
            "set critic_process=False (--no-critic-process) to fit them in this process"
        )

    def _send(self, cmd: str, args: tuple[Any, ...]) -> None:
        try:
            _send(self._conn, (cmd, args) if cmd != "init" else args)
        except (BrokenPipeError, OSError) as exc:
            raise self._died() from exc

    def _recv(self) -> Any:
        try:
            status, reply = _recv(self._conn)
        except (EOFError, OSError) as exc:
            raise self._died() from exc
        if status == "error":
            raise RuntimeError(f"the critics' worker process failed:\n{reply}")
        return reply

    def _collect(self) -> None:
        """Receive an outstanding fit's reply before any other request."""
        if self._fitting:
            self._fitting = False
            self._pending = self._recv()

    # ------------------------------------------------------------------ API
    def values(self, arrays: list[np.ndarray], streams: tuple[str, ...] = STREAMS) -> dict[str, list[np.ndarray]]:
        """``{stream: [V(x) for x in arrays]}``; each array (N, obs_dim) float32."""
        out = self._call("values", [np.ascontiguousarray(a, np.float32) for a in arrays], tuple(streams))
        self._values_obs = arrays[0]
        return out

    def fit(self, obs: np.ndarray, returns: dict[str, np.ndarray], perms: np.ndarray, minibatch: int) -> None:
        """Start one update of the critics of ``returns``' streams over the minibatches of ``perms`` (epochs, N)."""
        self._collect()  # a fit still running ends first (the worker does one request at a time)
        self._pending = None  # an uncollected result of an earlier fit is superseded
        # the batch the worker was last asked to value is not sent again (the games' batches are ~25 MB)
        same = obs is self._values_obs
        self._values_obs = None
        args = (
            None if same else np.ascontiguousarray(obs, np.float32),
            {k: np.ascontiguousarray(v, np.float32) for k, v in returns.items()},
            np.ascontiguousarray(perms, np.int64),
            int(minibatch),
        )
        if not self.process:
            self._pending = self._local.fit(*args)
            return
        if self._proc is None:
            self._start()
        self._send("fit", args)
        self._fitting = True

    def fit_result(self) -> dict[str, list[float]]:
        """Wait for the fit started last; its per-minibatch losses per stream (once)."""
        self._collect()
        if self._pending is None:
            raise RuntimeError("Critics.fit_result: no fit was started")
        out, self._pending = self._pending, None
        return out

    def state_dict(self) -> dict[str, Any]:
        """``critic_ex``, ``critic_in``, ``opt_ex``, ``opt_in`` (the checkpoint keys of the trainer)."""
        if self.process and self._proc is not None:
            self._local.load_state_dict(self._call("state_dict"))
        return self._local.state_dict()

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self._local.load_state_dict(d)
        if self.process and self._proc is not None:
            self._call("load_state_dict", self._local.state_dict())

    def close(self) -> None:
        """Stop the worker (if any), keeping its last state: :meth:`state_dict` still answers."""
        if self._proc is None:
            return
        try:
            self.state_dict()
        except RuntimeError:
            pass
        try:
            _send(self._conn, ("close", ()))
        except (BrokenPipeError, OSError):
            pass
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._conn.close()
        self._proc = self._conn = None

    def __del__(self) -> None:  # a trainer dropped without close(): do not leave the worker behind
        proc = getattr(self, "_proc", None)
        if proc is not None and proc.poll() is None:
            proc.kill()
