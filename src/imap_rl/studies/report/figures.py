"""The report's figures: learning curves and bars per group, and one episode of a run as a GIF."""

from __future__ import annotations

import io
import math
from collections import defaultdict
from typing import Any

import numpy as np

from ...rundir import RunDir
from .collect import Run, _metric, _percent
from .stats import Row
from .table import _steps_text, _table, attack_columns, group_title

# ---------------------------------------------------------------- figures


def _curves(runs: list[Run]) -> dict[tuple[Any, ...], dict[str, dict[str, list[tuple[np.ndarray, np.ndarray]]]]]:
    """group → victim → attack → [(steps, y) per seed] from the runs' metrics.csv."""
    out: dict[Any, Any] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in runs:
        m = RunDir(r.path).read_metrics()
        if not m:
            continue
        x = np.array([row["step"] for row in m])
        if r.metric != "return":  # a rate: the adversary's successes, or (sparse tasks) the victim's
            y = np.array([row.get("asr", math.nan) for row in m])
            y = 1.0 - y if r.metric == "success" else y
            y = (
                np.array(
                    [
                        np.nanmean(y[max(0, i - 9) : i + 1])
                        if np.isfinite(y[max(0, i - 9) : i + 1]).any()
                        else math.nan
                        for i in range(len(y))
                    ]
                )
                * 100
            )
        else:
            y = np.array([row.get("victim_return_recent", math.nan) for row in m])
        out[r.group][r.victim][r.attack].append((x, y))
    return out


def _band(series: list[tuple[np.ndarray, np.ndarray]], seed: int = 0) -> tuple[np.ndarray, ...]:
    series = [(x[np.isfinite(y)], y[np.isfinite(y)]) for x, y in series]
    series = [(x, y) for x, y in series if len(x)] or [(np.zeros(1), np.zeros(1))]
    end = min(s[0][-1] for s in series)
    grid = np.linspace(max(s[0][0] for s in series), end, 60)
    ys = np.stack([np.interp(grid, x, y) for x, y in series])
    mean = np.nanmean(ys, 0)
    if len(series) < 2:
        return grid, mean, mean, mean
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(series), size=(2000, len(series)))
    boots = np.nanmean(ys[idx], axis=1)
    return grid, mean, np.nanpercentile(boots, 2.5, 0), np.nanpercentile(boots, 97.5, 0)


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def plot_group(group: tuple[Any, ...], grows: list[Row], curves: dict[str, Any]) -> tuple[bytes, bytes]:
    """(learning curves PNG, bar chart PNG) of one group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pct = _percent(group)
    ylabel = {"asr": "ASR (%)", "success": "victim success (%)"}.get(_metric(group), "victim return")
    victims = sorted({r.victim for r in grows})
    colours = plt.get_cmap("tab10")
    attacks = attack_columns(grows)
    colour = {a: colours(i % 10) for i, a in enumerate(attacks)}

    fig, axes = plt.subplots(1, len(victims), figsize=(4.6 * len(victims), 3.4), squeeze=False)
    for ax, v in zip(axes[0], victims):
        drawn = curves.get(v, {})
        for attack, series in sorted(drawn.items(), key=lambda kv: attacks.index(kv[0]) if kv[0] in attacks else 0):
            grid, mean, lo, hi = _band(series)
            ax.plot(grid / 1e6, mean, color=colour.get(attack), label=f"{attack} ({len(series)} seeds)")
            ax.fill_between(grid / 1e6, lo, hi, color=colour.get(attack), alpha=0.2, linewidth=0)
        clean = next((r.mean for r in grows if r.victim == v and r.attack == "none"), None)
        if clean is not None:
            ax.axhline(clean * (100 if pct else 1), color="grey", linestyle="--", linewidth=1, label="no attack")
        ax.set_title(v, fontsize=9)
        ax.set_xlabel("adversary steps (M)")
        ax.set_ylabel(ylabel + (" (training, recent)" if not pct else " (training)"))
        ax.legend(fontsize=7)
    fig.suptitle(group_title(group), fontsize=10)
    curves_png = _png(fig)
    plt.close(fig)

    _, lines = _table(grows)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.0 + 0.9 * len(lines) * len(attacks) / 3), 3.6))
    width = 0.8 / max(1, len(attacks))
    for i, attack in enumerate(attacks):
        xs, ms, errs = [], [], []
        for j, (_, _, cells) in enumerate(lines):
            if attack in cells:
                r, s = cells[attack], 100 if pct else 1
                xs.append(j + i * width)
                ms.append(r.mean * s)
                errs.append([[(r.mean - r.ci_low) * s], [(r.ci_high - r.mean) * s]])
        if xs:
            err = np.concatenate([np.array(e) for e in errs], axis=1)
            ax.bar(xs, ms, width, yerr=err, color=colour[attack], label=attack, capsize=2)
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(lines))])
    ax.set_xticklabels([f"{v}\n{_steps_text(b)}" for v, b, _ in lines], fontsize=7)
    ax.set_ylabel(ylabel)
    ax.set_title(group_title(group), fontsize=10)
    ax.legend(fontsize=7, ncol=min(4, len(attacks)))
    bars_png = _png(fig)
    plt.close(fig)
    return curves_png, bars_png


def render_video(run: Run, max_steps: int = 240) -> bytes:
    """A GIF of episode 0 of ``run``'s victim under its trained adversary (offscreen MuJoCo)."""
    import imageio.v2 as imageio

    from ...algo.adversary import load_adversary
    from ...algo.config import AttackConfig
    from ...envs.threats import make_threat
    from ..video import record_episode

    cfg = AttackConfig.from_dict(run.config)
    adv = load_adversary(run.path / "adversary.pt")
    threat = make_threat(
        cfg.task,
        cfg.victim,
        1,
        threat=cfg.threat,
        eps=cfg.eps,
        norm=cfg.norm,  # type: ignore[arg-type]  # one of NORMS: checked by AttackConfig.validate
        render_mode="rgb_array",
    )
    try:
        frames, _ = record_episode(threat, lambda obs, rngs: adv.act(obs), 0, max_steps)
    finally:
        threat.close()
    small: list[Any] = [f[::2, ::2] for f in frames[::3]]  # half size, every third frame: a light page
    buf = io.BytesIO()
    imageio.mimsave(buf, small, format="GIF", duration=1000 / 10, loop=0)
    return buf.getvalue()
