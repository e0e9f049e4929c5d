"""No symbolic link is followed or written through in run directories and records."""

import shutil
from pathlib import Path

import pytest

from imap_rl.errors import ImapError
from imap_rl.io import exclusive_lock
from imap_rl.studies.records import copy_records

RECORD = Path(__file__).parent.parent / "experiments" / "dense-zoo" / "runs" / "hopper-zoo-PPO-hopper-pc-2M-s0"


def test_a_lock_file_that_is_a_symlink_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep me\n")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / ".lock").symlink_to(target)
    with pytest.raises(ImapError, match="lock file .* is a symbolic link"):
        with exclusive_lock(tmp_path / "run" / ".lock", "run directory"):
            pass
    assert target.read_text() == "keep me\n"


@pytest.mark.parametrize("linked", ["adversary.pt", "evaluation.json", "run"])
def test_records_never_copy_the_target_of_a_link(tmp_path, linked):
    secret = tmp_path / "secret"
    secret.write_bytes(b"not a record")
    run = tmp_path / "study" / "runs" / RECORD.name
    if linked == "run":  # the whole run directory is a link to a real one elsewhere
        shutil.copytree(RECORD, tmp_path / "elsewhere")
        run.parent.mkdir(parents=True)
        run.symlink_to(tmp_path / "elsewhere")
    else:
        shutil.copytree(RECORD, run)
        (run / linked).unlink()
        (run / linked).symlink_to(secret if linked == "adversary.pt" else RECORD / linked)
    dest = tmp_path / "records"
    with pytest.raises(ImapError, match="is a symbolic link"):
        copy_records([tmp_path / "study"], dest)
    assert not dest.exists() or not any(dest.rglob("*"))
