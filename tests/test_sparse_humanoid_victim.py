"""The shipped sparse-humanoid victim: SB3 SAC trained by its card's command, packed (docs/victims.md)."""

from __future__ import annotations

from cli_helpers import clean_evaluation

from imap_rl.envs.tasks import get_task
from imap_rl.envs.victims.trained import verified


def test_the_shipped_humanoid_is_the_default_victim_and_reaches_its_goal(tmp_path, monkeypatch):
    """58.0 % of 200 episodes reach x = 5 as measured on its card; 20 episodes here reach it in at least 30 %."""
    monkeypatch.setenv("IMAP_RL_VICTIMS", str(tmp_path / "empty"))  # the package's copy, not a registry's
    task = get_task("sparse-humanoid")
    assert task.default_victim == "trained:sparse-humanoid-sac"
    folder, card = verified("sparse-humanoid-sac", task)
    assert "packed" in card and folder.parts[-3:-1] == ("data", "trained")
    assert card["measured"]["success"] == 0.58 and card["steps"] == 600_000
    result = clean_evaluation("sparse-humanoid", 20, tmp_path / "clean.json")
    assert result["victim"].startswith("trained:sparse-humanoid-sac")
    summary = result["results"]["none"]["summary"]
    assert summary["success"] >= 0.3, summary
    assert summary["mean"] > 1000  # the dense return beside the success (card: 2753 over 200 episodes)
