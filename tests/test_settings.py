"""What each setting is to a run is declared with it; the report reads it from there."""

from imap_rl.algo.config import AttackConfig
from imap_rl.algo.settings import settings_of
from imap_rl.studies.report.collect import _irrelevant, _not_a_variant


def test_the_report_tells_variants_apart_by_the_declared_roles():
    assert _not_a_variant() == {
        "task", "victim", "method", "schedule", "steps", "seed",  # the cell
        "eps", "norm", "threat",  # the table
        "workers", "sim_threads", "sim_backend", "critic_process", "torch_threads", "checkpoint_every",
        "snapshot_every", "eval_envs", "bonus.pc_background", "bonus.pc_lists",  # timing only
    }  # fmt: skip


def test_a_setting_no_run_of_a_method_reads_is_not_part_of_its_identity():
    names = set(settings_of(AttackConfig))
    bonus = {n for n in names if n.startswith("bonus.")}
    assert _irrelevant({"method": "sa-rl", "schedule": "const"}) == bonus | {"advantage_units", "eta", "br_objective"}
    assert _irrelevant({"method": "pc", "schedule": "br"}) == {"bonus.sc_recent"}
    pc_only = {"bonus.pc_capacity", "bonus.pc_background", "bonus.pc_lists"}
    assert _irrelevant({"method": "sc", "schedule": "const"}) == pc_only | {"eta", "br_objective"}
    for method in ("r", "d"):
        assert _irrelevant({"method": method, "schedule": "const"}) == bonus | {"eta", "br_objective"}
    assert "ppo.lr" in names and all(
        settings_of(AttackConfig)[n].read_by("sa-rl", "const") for n in names if n.startswith("ppo.")
    )
