"""experiments/pacer.py and the grid's --lockstep / SIGTERM: leaders wait, paced runs compute the same numbers."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"
sys.path.insert(0, str(EXPERIMENTS))
import pacer  # noqa: E402

TINY = ["--task", "hopper", "--method", "pc", "--seed", "3", "--envs", "2", "--steps-per-update", "256",
        "--minibatch", "128", "--epochs", "1", "--eval-episodes", "1", "--checkpoint-every", "1", "--sim-threads", "1"]
TIME_COLUMNS = {"time_s", "fps", "t_collect", "t_bonus", "t_learn", "rss_mb"}


def state(pid: int, want: str = "T") -> str:
    """The process's state letter, after waiting up to 2 s for ``want`` (signals arrive asynchronously)."""
    for _ in range(200):
        s = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        if (s == "T") == (want == "T"):
            break
        time.sleep(0.01)
    return s


def write_metrics(run_dir: Path, steps: list[int]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    lines = ["update,step,time_s"] + [f"{i + 1},{s},1.0" for i, s in enumerate(steps)]
    (run_dir / "metrics.csv").write_text("\n".join(lines) + "\n")


def test_last_step_reads_the_last_logged_update(tmp_path):
    assert pacer.last_step(tmp_path) == 0  # no metrics yet
    (tmp_path / "metrics.csv").write_text("update,step,time_s\n")
    assert pacer.last_step(tmp_path) == 0  # header only
    write_metrics(tmp_path, [8192 * (i + 1) for i in range(2000)])  # longer than the tail read
    assert pacer.last_step(tmp_path) == 8192 * 2000
    with (tmp_path / "metrics.csv").open("a") as f:
        f.write("2001,16")  # a row being written
    assert pacer.last_step(tmp_path) == 0


def test_pacer_pauses_the_leader_with_its_children_and_continues_it(tmp_path):
    procs = {n: subprocess.Popen(["bash", "-c", "sleep 60 & wait", str(tmp_path / n)])  # the run dir as argument
             for n in ("lead", "slow")}
    try:
        time.sleep(0.3)
        tree = pacer.process_tree(procs["lead"].pid)
        assert len(tree) == 2  # bash and its sleep
        p = pacer.Pacer(lead=1000)
        for n, proc in procs.items():
            p.start(n, tmp_path / n, lambda: proc)
        write_metrics(tmp_path / "lead", [5000])
        write_metrics(tmp_path / "slow", [3000])
        assert p.tick() == ["lead: paused at 5,000 steps, 2,000 ahead of the slowest run"]
        assert p.paused == {"lead"} and [state(q) for q in tree] == ["T", "T"]
        assert state(procs["slow"].pid, "S") != "T"
        assert pacer.run_state(tmp_path / "lead") == "paused"  # progress.md: "paused"
        assert pacer.run_state(tmp_path / "slow") == "running" and pacer.run_state(tmp_path / "none") is None
        write_metrics(tmp_path / "slow", [4400])  # within the lead, not yet within half of it
        for q in tree:
            os.kill(q, signal.SIGCONT)  # continued from outside (a grid paused and continued by hand)
        assert p.tick() == [] and p.paused == {"lead"} and [state(q) for q in tree] == ["T", "T"]
        write_metrics(tmp_path / "slow", [4600])
        assert p.tick() == ["lead: continued at 5,000 steps, 400 ahead of the slowest run"]
        assert p.paused == set() and all(state(q, "S") != "T" for q in tree)
        assert pacer.run_state(tmp_path / "lead") == "running"
        write_metrics(tmp_path / "slow", [3000])
        p.tick()
        procs["slow"].kill()  # the slowest run ends: the leader is the only live run and goes on
        procs["slow"].wait()
        p.remove("slow")
        assert p.tick() == ["lead: continued at 5,000 steps, 0 ahead of the slowest run"]
        p.tick()
        write_metrics(tmp_path / "slow", [0])
        p.start("slow", tmp_path / "slow", lambda: subprocess.Popen(["sleep", "60"]))  # a fresh run: the leader waits again
        p.tick()
        assert p.paused == {"lead"}
        p.release()
        assert p.paused == set() and all(state(q, "S") != "T" for q in tree)
        p.tick()
        assert p.paused == {"lead"}
        assert sorted(p.terminate()) == ["lead", "slow"]  # the grid's SIGTERM: the paused run is continued to end
        assert procs["lead"].wait(timeout=10) == -signal.SIGTERM and p.paused == set()
        assert p.start("late", tmp_path / "late", lambda: pytest.fail("a run spawned after terminate")) is None
    finally:
        for proc in procs.values():
            proc.kill()
            proc.wait()
    with pytest.raises(ValueError, match="lead must be"):
        pacer.Pacer(-1)


def metric_rows(run_dir: Path) -> list[dict]:
    with (run_dir / "metrics.csv").open() as f:
        return [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in csv.DictReader(f)]


def test_a_paused_run_computes_what_an_unpaused_one_does(tmp_path):
    """A real IMAP-PC attack (critics in their worker process) stopped and continued by the pacer twice
    logs the same numbers, update by update, as the same run left alone."""
    cmd = [sys.executable, "-m", "imap_rl", "attack", *TINY, "--steps", "2048"]
    subprocess.run([*cmd, "--run-dir", str(tmp_path / "alone")], check=True, capture_output=True)
    proc = subprocess.Popen([*cmd, "--run-dir", str(tmp_path / "paced")], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    p = pacer.Pacer(lead=1)
    p.start("paced", tmp_path / "paced", lambda: proc)
    p.start("slow", tmp_path / "never", lambda: subprocess.Popen(["sleep", "120"]))
    pauses = 0
    while proc.poll() is None and pauses < 2:
        if pacer.last_step(tmp_path / "paced") > 256 * (1 + 3 * pauses):
            assert p.tick()[0].startswith("paced: paused")
            assert len(pacer.process_tree(proc.pid)) >= 2  # the critics' worker is stopped with it
            assert all(state(q) == "T" for q in pacer.process_tree(proc.pid))
            time.sleep(2)
            p.release()
            pauses += 1
        time.sleep(0.05)
    assert proc.wait(timeout=300) == 0 and pauses == 2
    p._runs["slow"][0].kill()
    assert metric_rows(tmp_path / "paced") == metric_rows(tmp_path / "alone")
    assert len(metric_rows(tmp_path / "alone")) == 8
    a, b = ({k: {f: v for f, v in r.items() if f != "seconds"} for k, r in
             json.loads((tmp_path / d / "evaluation.json").read_text())["results"].items()} for d in ("alone", "paced"))
    assert a == b and set(a) == {"none", "random", "adversary"}


def test_sigterm_ends_the_grid_its_paused_runs_and_carries(tmp_path):
    """`kill <grid pid>` with --lockstep: every run ends (the paused one too), no queued run starts, the
    last checkpoints are carried, the grid exits 143."""
    script = f"""
import importlib.util, sys
from pathlib import Path
spec = importlib.util.spec_from_file_location("g", {str(EXPERIMENTS / 'grid.py')!r})
g = importlib.util.module_from_spec(spec); spec.loader.exec_module(g)
g.RUNS = Path({str(tmp_path / 'runs')!r}); g.ROOT = Path({str(tmp_path / 'experiments')!r})
tiny = {TINY!r}
g.GRIDS["t"] = [("a", [*tiny, "--steps", "200000"]), ("b", [*tiny, "--steps", "200000", "--seed", "4"]),
                ("queued", [*tiny, "--steps", "2048"])]
g.PACE_EVERY_S = 0.5
sys.argv = ["grid.py", "t", "--parallel", "2", "--lockstep", "1"]
g.main()
"""
    log = tmp_path / "grid.log"
    with log.open("w") as f:
        grid = subprocess.Popen([sys.executable, "-c", script], stdout=f, stderr=subprocess.STDOUT)
    runs = tmp_path / "runs" / "t"
    deadline = time.time() + 240
    while not ((runs / "a" / "checkpoint.pt").exists() and (runs / "b" / "checkpoint.pt").exists()
               and "paused at" in log.read_text()):  # the run ahead waits
        assert time.time() < deadline and grid.poll() is None, log.read_text()
        time.sleep(0.2)
    grid.send_signal(signal.SIGTERM)
    assert grid.wait(timeout=120) == 143, log.read_text()
    assert not (runs / "queued").exists()
    assert not list(runs.glob("*.lock"))
    leftover = subprocess.run(["pgrep", "-f", str(runs)], capture_output=True, text=True).stdout.split()
    assert leftover == [], "runs outlived the grid"
    for name in ("a", "b"):
        assert (tmp_path / "experiments" / "t" / "carry" / name / "checkpoint.pt").exists()


@pytest.mark.parametrize("flags, message", [(["--lockstep", "-1"], "--lockstep must be ≥ 0"),
                                            (["--parallel", "0"], "--parallel must be ≥ 1")])
def test_bad_grid_options_exit_2_before_any_run(tmp_path, flags, message):
    r = subprocess.run([sys.executable, str(EXPERIMENTS / "grid.py"), "ysnp-20m", *flags], capture_output=True,
                       text=True, cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr
