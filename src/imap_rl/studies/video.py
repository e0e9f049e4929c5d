"""Render one evaluation episode offscreen to a video file (MP4 via ffmpeg, or GIF).

The episode is the same as episode ``seed`` of ``imap-rl evaluate``: same reset seed,
same deterministic victim, same attack.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..blas import one_blas_thread
from ..envs.threats import SlotThreat
from ..errors import ImapError
from ..io import atomic_write_bytes


@one_blas_thread
def record_episode(
    threat: SlotThreat, attack: Any, seed: int, max_steps: int = 1000
) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Frames of one episode in slot 0 and what happened (victim return, length, winner)."""
    threat.reset_slot(0, seed)
    mask = np.zeros(threat.num_envs, bool)
    mask[0] = True
    threat.begin_episodes(mask)
    if hasattr(attack, "reset"):
        attack.reset(mask)
    rng = [np.random.default_rng([seed, 0])]
    frames, ret, steps = [threat.render(0)], 0.0, 0
    out = None
    while steps < max_steps:
        a = attack(threat.obs, rng) if attack is not None else np.zeros((threat.num_envs, threat.act_dim), np.float32)
        out = threat.step_slots(a, mask)
        ret += float(out.victim_reward[0])
        steps += 1
        frames.append(threat.render(0))
        if out.terminated[0] or out.truncated[0]:
            break
    info: dict[str, Any] = {"victim_return": ret, "length": steps}
    if out is not None and threat.task_kind != "dense":
        info["winner"] = "victim" if out.victim_won[0] else "adversary" if out.adversary_won[0] else None
    return frames, info


def write_video(path: Path, frames: list[np.ndarray], fps: int) -> None:
    import imageio.v2 as imageio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ImapError(f"video file must end in .mp4 or .gif, got {path.name}")
    if suffix == ".gif":
        buf = io.BytesIO()
        images: list[Any] = list(frames)
        imageio.mimsave(buf, images, format="GIF", duration=1000 / fps, loop=0)
        atomic_write_bytes(path, buf.getvalue())
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".mp4")  # ffmpeg needs a real file
    os.close(fd)
    try:
        # imageio's FFMPEG writer (typed as Any: imageio's annotations of it differ between releases)
        writer: Any = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=8)
        with writer as w:
            for f in frames:
                w.append_data(f)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
