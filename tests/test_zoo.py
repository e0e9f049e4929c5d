import csv
import hashlib
import http.server
import shutil
import threading
from pathlib import Path

import pytest

from imap_rl.envs.tasks import get_task
from imap_rl.envs.victims import load_victim
from imap_rl.envs.zoo import entries, fetch, find_entry, read_verified, resolve_alias, victim_aliases
from imap_rl.envs.zoo.manifest import MANIFEST
from imap_rl.errors import ImapError

SHARED_MANIFEST = Path(__file__).resolve().parents[1].parent / "shared" / "zoo" / "MANIFEST.tsv"


def test_manifest_covers_every_shared_row(zoo):
    with (zoo / "MANIFEST.tsv").open() as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    ours = {e.path: e for e in entries()}
    assert len(rows) == len(ours)
    for r in rows:
        e = ours[r["path"]]
        assert (e.sha256, e.size, e.upstream_repo, e.upstream_commit, e.upstream_path) == (
            r["sha256"],
            int(r["bytes"]),
            r["upstream_repo"],
            r["upstream_commit"],
            r["upstream_path"],
        )


def test_every_present_file_matches_its_sha256(zoo):
    for e in entries():
        p = zoo / e.path
        if p.is_file():
            assert hashlib.sha256(p.read_bytes()).hexdigest() == e.sha256, e.path


def test_aliases():
    assert resolve_alias("PPO/hopper") == "mujoco_robust/PPO/model-ppo-hopper.model"
    assert resolve_alias("sappo/walker") == "mujoco_robust/SAPPO/model-sappo-convex-walker.model"
    assert resolve_alias("RADIAL/halfcheetah") == "mujoco_robust/RADIAL/half_cheetah.model"
    assert len(victim_aliases()) == 4 * 3 + 3 + 3 + 4  # PPO, ATLA, SA x4; RADIAL, WocaR x3; LSTM x4
    with pytest.raises(ImapError, match="unknown zoo victim"):
        resolve_alias("PPO/humanoid")


def _tampered_zoo(zoo: Path, tmp_path: Path, rel: str) -> Path:
    dst = tmp_path / "zoo" / rel
    dst.parent.mkdir(parents=True)
    data = bytearray((zoo / rel).read_bytes())
    data[len(data) // 2] ^= 0x01
    dst.write_bytes(bytes(data))
    return tmp_path / "zoo"


def test_tampered_file_is_refused_before_deserialisation(zoo, tmp_path, monkeypatch):
    rel = "mujoco_robust/PPO/model-ppo-hopper.model"
    tampered = _tampered_zoo(zoo, tmp_path, rel)
    import torch

    def no_load(*a, **k):
        raise AssertionError("torch.load must not run on an unverified file")

    monkeypatch.setattr(torch, "load", no_load)
    with pytest.raises(ImapError, match="sha256 mismatch"):
        load_victim("zoo:PPO/hopper", get_task("hopper"), zoo_dir=tampered)


def test_missing_zoo_file_names_the_fix(tmp_path, monkeypatch):
    # no zoo anywhere: neither $IMAP_RL_ZOO nor ../shared/zoo beside the checkout holds the file
    monkeypatch.setenv("IMAP_RL_ZOO", str(tmp_path))
    monkeypatch.setattr("imap_rl.envs.zoo.manifest._beside_checkout", lambda: tmp_path / "no-shared-zoo")
    entry = find_entry("mujoco_robust/RADIAL/hopper.model")
    with pytest.raises(ImapError, match="not found.*imap-rl zoo fetch"):
        read_verified(entry, tmp_path)


class _Server:
    """A loopback HTTP server laid out like raw.githubusercontent.com (repo/commit/path)."""

    def __init__(self, root: Path):
        handler = lambda *a, **k: http.server.SimpleHTTPRequestHandler(*a, directory=str(root), **k)  # noqa: E731
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def upstream(zoo, tmp_path):
    root = tmp_path / "upstream"
    entry = find_entry("mujoco_robust/PPO/model-ppo-hopper.model")
    src = root / entry.url_path
    src.parent.mkdir(parents=True)
    shutil.copy(zoo / entry.path, src)
    server = _Server(root)
    yield server, entry, src
    server.close()


def test_fetch_downloads_verifies_and_loads(upstream, tmp_path):
    server, entry, _ = upstream
    dest = tmp_path / "cache"
    path = fetch(entry, dest=dest, url=server.url)
    assert path == dest / entry.path and hashlib.sha256(path.read_bytes()).hexdigest() == entry.sha256
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    victim = load_victim("zoo:PPO/hopper", get_task("hopper"), zoo_dir=dest)
    assert victim.obs_dim == 11


def test_fetch_of_corrupt_upstream_writes_nothing(upstream, tmp_path):
    server, entry, src = upstream
    data = bytearray(src.read_bytes())
    data[100] ^= 0xFF
    src.write_bytes(bytes(data))
    dest = tmp_path / "cache"
    with pytest.raises(ImapError, match="does not match the manifest .*; nothing written"):
        fetch(entry, dest=dest, url=server.url)
    assert not (dest / entry.path).exists()
    assert not dest.exists() or not any(p.is_file() for p in dest.rglob("*"))


def test_fetch_http_error(upstream, tmp_path):
    server, _, _ = upstream
    with pytest.raises(ImapError, match="HTTP 404"):
        fetch(find_entry("mujoco_robust/RADIAL/hopper.model"), dest=tmp_path / "c", url=server.url)


def test_manifest_is_packaged():
    assert MANIFEST.is_file()
