"""Studies end to end: spec parsing and its errors, the local and Ray backends, resume, failures, the report."""

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from imap_rl.errors import ImapError
from imap_rl.studies.report import Row, report
from imap_rl.studies.spec import StudySpec, cell_name
from imap_rl.studies.study import run_study

TINY_OPTIONS = """
[options]
envs = 8
steps_per_update = 1024
eval_episodes = 3
eval_envs = 3
checkpoint_every = 1
[options.ppo]
minibatch = 256
epochs = 2
"""


def spec_text(
    attacks='["sa-rl", "pc"]',
    seeds="[0, 1]",
    steps="[2048]",
    victims='["builtin:hopper"]',
    tasks='["hopper"]',
    extra="",
    options=TINY_OPTIONS,
):
    return (
        f'[study]\nname = "tiny"\ntasks = {tasks}\nvictims = {victims}\nattacks = {attacks}\n'
        f"seeds = {seeds}\nsteps = {steps}\n{extra}\n{options}"
    )


def write_spec(tmp_path, **kw):
    p = tmp_path / "spec.toml"
    p.write_text(spec_text(**kw))
    return p


def imap_rl(*args, **kw):
    """``python -m imap_rl ARGS`` in a subprocess, its output captured as text."""
    return subprocess.run([sys.executable, "-m", "imap_rl", *map(str, args)], capture_output=True, text=True, **kw)


def test_spec_expands_to_named_cells(tmp_path):
    spec = StudySpec.from_toml(write_spec(tmp_path, attacks='["sa-rl", "pc+br"]', victims='["builtin:{task}"]'))
    cells = spec.cells()
    assert [c.name for c in cells] == [
        "hopper-builtin-hopper-sa-rl-2048-s0",
        "hopper-builtin-hopper-sa-rl-2048-s1",
        "hopper-builtin-hopper-pc+br-2048-s0",
        "hopper-builtin-hopper-pc+br-2048-s1",
    ]
    c = cells[2].config
    assert (c.method, c.schedule, c.seed, c.steps, c.envs, c.ppo.minibatch) == ("pc", "br", 0, 2048, 8, 256)
    assert cell_name(c) == cells[2].name


def test_extra_grids_add_cells_to_the_same_study(tmp_path):
    more = '[[study.extra]]\nattacks = ["d+br"]\ntasks = ["hopper"]\nseeds = [2]\n'
    more += '[[study.extra]]\ntasks = ["walker2d"]\nvictims = []\nattacks = ["sa-rl"]\nsteps = [4096]\n'
    spec = StudySpec.from_toml(write_spec(tmp_path, attacks='["pc"]', victims='["builtin:{task}"]', extra=more))
    assert [c.name for c in spec.cells()] == [
        "hopper-builtin-hopper-pc-2048-s0",
        "hopper-builtin-hopper-pc-2048-s1",
        "hopper-builtin-hopper-d+br-2048-s2",  # victims and steps: the study's
        "walker2d-default-sa-rl-4096-s0",  # victims = []: the task's default victim; seeds: the study's
        "walker2d-default-sa-rl-4096-s1",
    ]


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(extra="colour = 1"), "unknown key 'colour'"),
        (dict(extra="extra = 3"), "extra must be tables"),
        (dict(extra='[[study.extra]]\ntasks = ["hopper"]\nname = "x"'), "#1: unknown key 'name'"),
        (dict(extra='[[study.extra]]\ntasks = ["hopper"]'), "#1 lacks attacks"),
        (dict(extra='[[study.extra]]\ntasks = ["hopper"]\nattacks = ["pc"]'), "share the name"),
        (dict(extra='[[study.extra]]\ntasks = ["hopper"]\nattacks = ["pc"]\nseeds = []'), "#1: seeds is empty"),
        (dict(options="[options]\nlearning_rate = 1"), "unknown key 'learning_rate'"),
        (dict(options="[options.ppo]\nlrate = 1"), "unknown key 'lrate'"),
        (dict(options="[options]\nseed = 3"), "set it in \\[study\\]"),
        (dict(tasks='["swimmer"]'), "unknown task 'swimmer'"),
        (dict(attacks='["pgd"]'), "unknown method 'pgd'"),
        (dict(attacks='["pc+sometimes"]'), "unknown schedule 'sometimes'"),
        (dict(attacks="[]"), "attacks is empty"),
        (dict(seeds="[]"), "seeds is empty"),
        (dict(steps="[0]"), "budget 0 must be ≥ 1"),
        (dict(steps="[-5]"), "budget -5 must be ≥ 1"),
        (dict(steps='["2M"]'), "steps must be a list of integers"),
        (dict(seeds="[0, 0]"), "share the name"),
        # the victim specs are checked as far as they can be without their files (--dry-run included)
        (dict(victims='["zoo:PPO/hoper"]'), "victim zoo:PPO/hoper: unknown zoo victim 'PPO/hoper'"),
        (dict(victims='["waypoints:builtin:walker"]'), "no built-in victim for 'walker'"),
        (dict(victims='["hopper"]'), "victim spec 'hopper' needs a scheme"),
    ],
)
def test_bad_specs_are_refused(tmp_path, kw, msg):
    with pytest.raises(ImapError, match=msg):
        StudySpec.from_toml(write_spec(tmp_path, **kw))


def test_unknown_or_unfitting_victim_is_refused_before_any_cell_starts(tmp_path):
    for victims, msg in (
        ('["nonsense:x"]', "unknown victim scheme"),
        ('["builtin:hopper"]', "expects 11-dim observations, but task walker2d gives 17"),
    ):
        with pytest.raises(ImapError, match=msg):  # the scheme when the spec is read, the fit before any cell
            spec = StudySpec.from_toml(write_spec(tmp_path, tasks='["walker2d"]', victims=victims))
            run_study(spec, tmp_path / "study", backend="local")
        assert not (tmp_path / "study").exists()  # nothing written


def test_cli_sweep_bad_input_is_one_error_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(spec_text(steps="[0]"))
    for args in (
        ["sweep", str(bad), "--dir", str(tmp_path / "s")],
        ["sweep", str(tmp_path / "missing.toml"), "--dir", str(tmp_path / "s")],
        ["sweep", str(write_spec(tmp_path)), "--dir", str(tmp_path / "s"), "--backend", "slurm"],
        ["report", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r")],
    ):
        p = imap_rl(*args)
        assert p.returncode == 2, (args, p.stdout, p.stderr)
        assert p.stderr.strip().startswith("error:") and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert "Traceback" not in p.stderr
    assert not (tmp_path / "s").exists() and not (tmp_path / "r").exists()


def _evaluations(study):
    return {
        d.name: json.loads((d / "evaluation.json").read_text())["results"]["adversary"]["returns"]
        for d in sorted((study / "runs").iterdir())
    }


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    """A finished 4-cell study (built-in Hopper victim; SA-RL and IMAP-PC; two seeds) on the local backend."""
    tmp_path = tmp_path_factory.mktemp("tiny")
    spec = StudySpec.from_toml(write_spec(tmp_path))
    result = run_study(spec, tmp_path / "study", backend="local", parallel=2)
    assert [o.status for o in result.outcomes] == ["done"] * 4
    return tmp_path, spec


def test_local_sweep_resumes_and_reports(tiny_study):
    tmp_path, spec = tiny_study
    mtimes = {p: p.stat().st_mtime_ns for p in (tmp_path / "study" / "runs").glob("*/evaluation.json")}
    again = run_study(spec, tmp_path / "study", backend="local")  # the same command: nothing redone
    assert [o.status for o in again.outcomes] == ["skipped"] * 4
    assert mtimes == {p: p.stat().st_mtime_ns for p in mtimes}

    rep = report([tmp_path / "study"], tmp_path / "report", videos=False)
    names = {p.name for p in rep.files}
    assert {"table.md", "table.csv", "table.json", "table.tex", "index.html"} <= names
    assert any(n.startswith("curves-") for n in names) and any(n.startswith("bars-") for n in names)
    rows = json.loads((tmp_path / "report" / "table.json").read_text())["rows"]
    by = {(r["attack"], r["steps"]): r for r in rows}
    assert set(by) == {("none", None), ("random", None), ("sa-rl", 2048), ("pc", 2048)}
    for r in rows:
        assert {
            "task",
            "victim",
            "attack",
            "steps",
            "seeds",
            "mean",
            "ci_low",
            "ci_high",
            "clean",
            "metric",
            "run_dirs",
        } <= set(r)
        assert r["ci_low"] <= r["mean"] <= r["ci_high"] and r["metric"] == "return" and r["task"] == "hopper"
    assert by[("pc", 2048)]["seeds"] == 2 and len(by[("pc", 2048)]["run_dirs"]) == 2
    evals = _evaluations(tmp_path / "study")
    want = sum(sum(evals[f"hopper-builtin-hopper-pc-2048-s{s}"]) / 3 for s in (0, 1)) / 2
    assert by[("pc", 2048)]["mean"] == pytest.approx(want)
    md = (tmp_path / "report" / "table.md").read_text()
    line = next(ln for ln in md.splitlines() if ln.startswith("| builtin:hopper |"))
    assert line.count("**") == 2  # one bold cell: the row's strongest attack


def test_only_runs_the_matching_cells_and_checks_only_their_victims(tmp_path, monkeypatch):
    monkeypatch.setenv("IMAP_RL_VICTIMS", str(tmp_path / "registry"))
    extra = '[[study.extra]]\ntasks = ["hopper"]\nvictims = ["trained:not-trained-yet"]\nattacks = ["sa-rl"]\n'
    spec = StudySpec.from_toml(write_spec(tmp_path, seeds="[0]", extra=extra))
    assert len(spec.cells()) == 3
    with pytest.raises(ImapError, match="not-trained-yet"):  # the whole study: that victim does not exist
        run_study(spec, tmp_path / "all", backend="local")
    assert not (tmp_path / "all").exists()
    result = run_study(spec, tmp_path / "study", backend="local", only=("*-pc-*",))
    assert [(o.name, o.status) for o in result.outcomes] == [("hopper-builtin-hopper-pc-2048-s0", "done")]
    assert [d.name for d in (tmp_path / "study" / "runs").iterdir()] == ["hopper-builtin-hopper-pc-2048-s0"]
    marker = json.loads((tmp_path / "study" / "study.json").read_text())
    assert len(marker["cells"]) == 3  # the folder still holds the whole study
    p = imap_rl("sweep", tmp_path / "spec.toml", "--dir", tmp_path / "x", "--only", "ant-*")
    assert p.returncode == 2 and p.stderr.startswith("error: --only ant-* matches none of the study's 3 cells")
    assert not (tmp_path / "x").exists()


def test_each_cell_logs_one_line_per_update(tiny_study):
    """A sweep worker has no terminal: its progress is one line per update in the cell's log.txt."""
    tmp_path, _ = tiny_study
    for cell in (tmp_path / "study" / "runs").iterdir():
        lines = (cell / "log.txt").read_text().splitlines()
        assert "started:" in lines[0] and "2,048 steps" in lines[0]
        updates = [ln for ln in lines if " update " in ln]
        assert [ln.split(" update ")[1].split(" ")[0] for ln in updates] == ["1", "2"]
        for ln in updates:
            assert "step " in ln and "victim " in ln and "τ " in ln and "steps/s" in ln and "ETA " in ln
        assert any("evaluate · adversary: 3/3 episodes" in ln for ln in lines)


def test_ray_backend_gives_the_local_backend_numbers(tmp_path):
    pytest.importorskip("ray")
    spec = StudySpec.from_toml(write_spec(tmp_path, attacks='["sc"]'))
    run_study(spec, tmp_path / "local", backend="local")
    result = run_study(spec, tmp_path / "ray", backend="ray", cpus_per_cell=1)
    assert [o.status for o in result.outcomes] == ["done", "done"]
    assert _evaluations(tmp_path / "local") == _evaluations(tmp_path / "ray")


def test_a_failing_cell_is_reported_and_the_others_finish(tmp_path, monkeypatch):
    (tmp_path / "brittle_victim.py").write_text(
        textwrap.dedent("""
        import numpy as np
        calls = [0]
        def policy(obs):
            calls[0] += 1
            if calls[0] > 5:  # loads and passes the pre-flight check, then breaks during training
                raise RuntimeError("victim crashed")
            return np.zeros((len(obs), 3), np.float32)
    """)
    )
    monkeypatch.setenv("PYTHONPATH", str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.syspath_prepend(str(tmp_path))
    spec = StudySpec.from_toml(
        write_spec(tmp_path, attacks='["sa-rl"]', seeds="[0]", victims='["py:brittle_victim:policy", "builtin:hopper"]')
    )
    result = run_study(spec, tmp_path / "study", backend="local", parallel=2)
    status = {o.name: o for o in result.outcomes}
    bad = status["hopper-py-brittle-victim-policy-sa-rl-2048-s0"]
    assert bad.status == "failed" and "victim crashed" in bad.error
    assert status["hopper-builtin-hopper-sa-rl-2048-s0"].status == "done"
    p = imap_rl(
        "sweep",
        tmp_path / "spec.toml",
        "--dir",
        tmp_path / "study",
        "--backend",
        "local",
        env={**os.environ, "PYTHONPATH": str(tmp_path)},
    )
    assert p.returncode == 2 and "1 of 2 cells failed" in p.stderr and "Traceback" not in p.stderr


def test_report_keeps_tasks_and_eps_apart(tmp_path):
    spec = StudySpec.from_toml(write_spec(tmp_path, attacks='["sa-rl"]', seeds="[0]"))
    run_study(spec, tmp_path / "a", backend="local")
    other = tmp_path / "other.toml"
    other.write_text(
        spec_text(attacks='["sa-rl"]', seeds="[0]", options=TINY_OPTIONS.replace("[options]", "[options]\neps = 0.2"))
    )
    run_study(StudySpec.from_toml(other), tmp_path / "b", backend="local")
    report([tmp_path / "a", tmp_path / "b"], tmp_path / "r", videos=False, plots=False)
    md = (tmp_path / "r" / "table.md").read_text()
    assert "ε = 0.075 (linf)" in md and "ε = 0.2 (linf)" in md  # two labelled tables, never one
    rows = json.loads((tmp_path / "r" / "table.json").read_text())["rows"]
    assert {r["eps"] for r in rows} == {0.075, 0.2}


@pytest.mark.slow
def test_sigkill_of_the_driver_loses_no_finished_cell(tmp_path):
    """Kill -9 the sweep driver while cells run; the same command finishes without redoing finished cells."""
    spec = write_spec(tmp_path, attacks='["sa-rl", "sc"]', steps="[4096]")
    cmd = [
        sys.executable,
        "-m",
        "imap_rl",
        "sweep",
        str(spec),
        "--dir",
        str(tmp_path / "study"),
        "--backend",
        "local",
        "--parallel",
        "1",
    ]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    runs = tmp_path / "study" / "runs"
    deadline = time.time() + 300
    while time.time() < deadline and len(list(runs.glob("*/evaluation.json"))) < 1:
        time.sleep(0.2)
    while (
        time.time() < deadline
        and not list(runs.glob("*/checkpoint.pt"))
        or len(list(runs.glob("*/checkpoint.pt"))) <= len(list(runs.glob("*/evaluation.json")))
    ):
        time.sleep(0.2)
    p.send_signal(signal.SIGKILL)
    p.wait()
    time.sleep(1.0)  # the pool worker ends with its parent (PR_SET_PDEATHSIG)
    finished = {
        d.name: (d / "evaluation.json").stat().st_mtime_ns for d in runs.iterdir() if (d / "evaluation.json").exists()
    }
    assert finished and len(finished) < 4
    q = subprocess.run(cmd, capture_output=True, text=True)
    assert q.returncode == 0, q.stderr
    assert len(list(runs.glob("*/evaluation.json"))) == 4
    assert finished == {n: (runs / n / "evaluation.json").stat().st_mtime_ns for n in finished}
    # the interrupted study equals the same study run without interruption, cell for cell
    plain = subprocess.run([*cmd[:6], str(tmp_path / "plain"), *cmd[7:]], capture_output=True, text=True)
    assert plain.returncode == 0, plain.stderr
    assert _evaluations(tmp_path / "study") == _evaluations(tmp_path / "plain")
    for d in runs.iterdir():
        assert _metric_rows(d) == _metric_rows(tmp_path / "plain" / "runs" / d.name), d.name


def test_report_page_shows_its_table_and_images_in_a_headless_browser(tiny_study, tmp_path):
    import shutil

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: .ci/run installs Debian's chromium for this test")
        pytest.skip("no chromium here (apt-get install chromium)")
    study, _ = tiny_study
    report([study / "study"], tmp_path / "r", videos=True)
    page = (tmp_path / "r" / "index.html").as_uri()
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"]
    dom = subprocess.run(
        [browser, *flags, "--virtual-time-budget=10000", "--dump-dom", page],
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    assert '<table class="results">' in dom and "builtin:hopper" in dom and '<td class="best">' in dom
    assert 'data-images-loaded="3/3"' in dom  # curves, bars and the victim's video all decoded
    shot = tmp_path / "shot.png"
    subprocess.run(
        [browser, *flags, "--window-size=1300,1800", f"--screenshot={shot}", page],
        capture_output=True,
        timeout=120,
        check=True,
    )
    from PIL import Image

    img = Image.open(shot).convert("L")
    assert img.size == (1300, 1800) and len(set(img.getdata())) > 50  # a rendered page, not a blank one


def test_report_never_averages_runs_with_different_settings(tmp_path):
    for name, units in (("raw", "raw"), ("per", "per-stream")):
        p = tmp_path / f"{name}.toml"
        p.write_text(
            spec_text(
                attacks='["pc"]',
                seeds="[0]",
                options=TINY_OPTIONS.replace("[options]", f'[options]\nadvantage_units = "{units}"'),
            )
        )
        run_study(StudySpec.from_toml(p), tmp_path / name, backend="local")
    report([tmp_path / "raw", tmp_path / "per"], tmp_path / "r", videos=False, plots=False)
    attacks = {r["attack"] for r in json.loads((tmp_path / "r" / "table.json").read_text())["rows"]}
    assert attacks == {"none", "random", "pc [advantage_units=raw]", "pc [advantage_units=per-stream]"}


def test_a_cell_folder_with_other_settings_is_refused(tmp_path):
    spec = StudySpec.from_toml(write_spec(tmp_path, attacks='["sa-rl"]', seeds="[0]"))
    run_study(spec, tmp_path / "study", backend="local")
    changed = tmp_path / "changed.toml"
    changed.write_text(
        spec_text(
            attacks='["sa-rl"]', seeds="[0]", options=TINY_OPTIONS.replace("eval_episodes = 3", "eval_episodes = 4")
        )
    )
    with pytest.raises(ImapError, match="other settings \\(eval_episodes: 3 in the folder, 4 in the spec\\)"):
        run_study(StudySpec.from_toml(changed), tmp_path / "study", backend="local")


def test_reuse_copies_finished_cells_with_the_same_settings_only(tiny_study, tmp_path):
    """``reuse``: a finished cell of another folder with the same name and settings is copied as a record (and
    never trained again); one with other settings is not; a missing reuse folder is an error."""
    src, _ = tiny_study
    records = tmp_path / "records"
    from imap_rl.studies.records import copy_records

    copy_records([src / "study"], records / "runs")
    (tmp_path / "s").mkdir()
    extra = f'reuse = ["{records}"]'
    spec = StudySpec.from_toml(write_spec(tmp_path / "s", extra=extra))
    result = run_study(spec, tmp_path / "study", backend="local")
    assert [o.status for o in result.outcomes] == ["skipped"] * 4  # all four copied, none trained
    for c in spec.cells():
        copied = tmp_path / "study" / "runs" / c.name
        assert (copied / "evaluation.json").read_bytes() == (records / "runs" / c.name / "evaluation.json").read_bytes()
        assert not (copied / "checkpoint.pt").exists()
    assert not list((tmp_path / "study" / "runs").glob(".*.tmp"))  # no staging folder left

    other = StudySpec.from_toml(
        write_spec(
            tmp_path / "s",
            extra=extra,
            attacks='["sa-rl"]',
            seeds="[0]",
            options=TINY_OPTIONS.replace("eval_episodes = 3", "eval_episodes = 4"),
        )
    )
    from imap_rl.studies.study import prepare_study

    prepare_study(other, tmp_path / "other")
    assert not (tmp_path / "other" / "runs" / other.cells()[0].name).exists()  # other settings: not reused

    relative = StudySpec.from_toml(write_spec(tmp_path / "s", extra='reuse = ["no-such-folder"]'))
    assert relative.reuse == (tmp_path / "s" / "no-such-folder",)  # relative to the spec file
    with pytest.raises(ImapError, match="reuse folder .*no-such-folder does not exist"):
        prepare_study(relative, tmp_path / "third")


def test_a_record_keeps_its_metrics_thinned_and_compressed_and_reads_them_back(tiny_study, tmp_path):
    """``records`` writes ``metrics.csv.gz`` (6 significant digits, integers exact, the same bytes each time) and
    no ``metrics.csv``; the run directory reads it as the run's own metrics; a study reusing it copies it."""
    import gzip

    from imap_rl.rundir import RunDir
    from imap_rl.studies.records import copy_records

    src, _ = tiny_study
    first, again = tmp_path / "a", tmp_path / "b"
    copy_records([src / "study"], first)
    copy_records([src / "study"], again)
    for record in first.iterdir():
        assert (record / "metrics.csv.gz").is_file() and not (record / "metrics.csv").exists()
        assert (record / "metrics.csv.gz").read_bytes() == (again / record.name / "metrics.csv.gz").read_bytes()
        live = RunDir(src / "study" / "runs" / record.name).read_metrics()
        kept = RunDir(record).read_metrics()
        assert [r["step"] for r in kept] == [r["step"] for r in live] and len(kept) > 1
        for a, b in zip(live, kept):
            assert a.keys() == b.keys()
            for k in a:
                assert (math.isnan(a[k]) and math.isnan(b[k])) or math.isclose(a[k], b[k], rel_tol=1e-5), k
        text = gzip.decompress((record / "metrics.csv.gz").read_bytes()).decode()
        assert (
            text.splitlines()[0] == (src / "study" / "runs" / record.name / "metrics.csv").read_text().splitlines()[0]
        )
    again_into = tmp_path / "c"
    assert copy_records([first], again_into) and all((r / "metrics.csv.gz").is_file() for r in again_into.iterdir())


def _metric_rows(run):
    """metrics.csv without the columns that measure time or memory."""
    import csv

    clock = {"time_s", "fps", "t_collect", "t_bonus", "t_learn", "rss_mb"}
    with (run / "metrics.csv").open() as f:
        return [{k: v for k, v in r.items() if k not in clock} for r in csv.DictReader(f)]


def test_an_unfinished_cell_moves_to_another_machine_and_resumes_there(tiny_study, tmp_path):
    """`records --unfinished` copies a stopped cell's checkpoint; a study that reuses that folder resumes the cell
    and ends with the numbers of the cell that was never stopped."""
    from imap_rl.algo.config import AttackConfig
    from imap_rl.attack import attack
    from imap_rl.studies.records import copy_records

    study_tmp, spec = tiny_study
    cell = next(c for c in spec.cells() if c.config.method == "pc" and c.config.seed == 1)
    stopped = tmp_path / "elsewhere" / "runs" / cell.name

    def stop(row, cfg):
        raise KeyboardInterrupt  # the machine goes away after the first update (checkpointed)

    with pytest.raises(KeyboardInterrupt):
        attack(AttackConfig.from_dict(cell.config.to_dict()), run_dir=stopped, on_update=stop)
    assert (stopped / "checkpoint.pt").exists() and not (stopped / "evaluation.json").exists()
    records = tmp_path / "records"
    assert copy_records([tmp_path / "elsewhere"], records) == []  # finished records only, by default
    assert copy_records([tmp_path / "elsewhere"], records, unfinished=True) == [records / cell.name]
    assert copy_records([tmp_path / "elsewhere"], records, unfinished=True) == []  # that checkpoint is there already
    (tmp_path / "spec.toml").write_text(spec_text(attacks='["pc"]', seeds="[1]", extra=f'reuse = ["{records}"]'))
    resumed = run_study(StudySpec.from_toml(tmp_path / "spec.toml"), tmp_path / "study", backend="local")
    assert [o.status for o in resumed.outcomes] == ["done"]
    log = (tmp_path / "study" / "runs" / cell.name / "log.txt").read_text()
    assert "resumed at step 1024" in log
    assert _evaluations(tmp_path / "study")[cell.name] == _evaluations(study_tmp / "study")[cell.name]
    # once finished, its record replaces the checkpoint in the records folder
    copy_records([tmp_path / "study"], records, unfinished=True)
    assert (records / cell.name / "evaluation.json").exists() and not (records / cell.name / "checkpoint.pt").exists()


@pytest.mark.parametrize("name", ["dense-zoo", "sparse", "smoke", "ysnp", "walker-methods", "pc-5m", "atla-5m"])
def test_the_committed_study_specs_expand(name):
    spec = StudySpec.from_toml(Path(__file__).parent.parent / "experiments" / f"{name}.toml")
    cells = spec.cells()
    assert cells and all(c.name == cell_name(c.config) for c in cells)
    if name == "dense-zoo":  # 12 victims × 5 attacks × 2 seeds, the other 10 likewise, then the follow-ups
        assert len(spec.grid.tasks) * len(spec.grid.victims) * len(spec.grid.attacks) * len(spec.grid.seeds) == 120
        victims = {c.config.victim for c in cells}
        assert len(victims) == 22 and len({c.config.victim for c in cells if c.config.steps == 2_000_000}) == 22
        grid = [c for c in cells if c.config.seed in (0, 1) and "+br" not in c.name]
        ten = ("RADIAL", "WocaR-PPO", "ATLA-LSTM-SAPPO")
        first = [c for c in cells if not str(c.config.victim).startswith(tuple(f"zoo:{m}/" for m in ten))]
        assert len(grid) == 22 * 5 * 2 and len(first) == 168 and sum("+br" in c.name for c in first) == 28


def _dir(victim: str) -> str:
    return victim.replace("zoo:", "zoo-").replace("/", "-")


def test_every_follow_up_the_report_lists_for_the_committed_dense_zoo_records_is_in_the_spec():
    """The spec's [[study.extra]] cells are the protocol's follow-ups of its finished rows, none forgotten."""
    from imap_rl.studies.report import build_rows, find_runs, follow_ups

    root = Path(__file__).parent.parent / "experiments"
    cells = StudySpec.from_toml(root / "dense-zoo.toml").cells()
    names = {c.name for c in cells}
    runs, _ = find_runs([root / "dense-zoo"])
    items = follow_ups(build_rows(runs), runs)
    rows_with_br = {(c.config.task, c.config.victim) for c in cells if "+br-" in c.name}
    done = {(r.config["task"], r.config["victim"], r.config["method"], r.config["seed"]) for r in runs}
    complete = {
        (t, v)
        for t, v, _, _ in done
        if all((t, v, m, s) in done for m in ("sa-rl", "sc", "pc", "r", "d") for s in (0, 1))
    }
    assert len(complete) >= 13 and complete <= rows_with_br  # every finished row has its strongest with BR
    for it in items:
        victim = _dir(it["victim"])
        wanted = [f"{it['br']}-2M-s{s}" for s in (0, 1) if it["br"]]
        wanted += [f"{a}-2M-s{it['next_seed']}" for a in it["third_seed"]]
        missing = [w for w in wanted if f"{it['task']}-{victim}-{w}" not in names]
        assert not missing, f"{it['task']} {it['victim']}: the spec lacks {missing}"


def _row(attack, values, metric="return", victim="zoo:X/hopper"):
    return Row(
        "hopper",
        "observation",
        0.075,
        "linf",
        victim,
        attack,
        2_000_000,
        metric,
        values,
        [f"{attack}-{i}" for i in range(len(values))],
    )


def _runs(rows):
    from types import SimpleNamespace

    return [SimpleNamespace(path=d, config={"seed": int(d.rsplit("-", 1)[1])}) for r in rows for d in r.run_dirs]


def test_follow_ups_are_the_strongest_regulariser_with_br_and_another_seed_where_the_top_two_overlap():
    from imap_rl.studies.report import follow_ups

    base = [_row("none", [1000.0]), _row("sc", [500.0, 520.0]), _row("r", [900.0, 950.0]), _row("d", [800.0, 810.0])]
    base[0].steps = None
    rows = [*base, _row("sa-rl", [300.0, 600.0]), _row("pc", [400.0, 450.0])]
    runs = _runs(rows)
    (it,) = follow_ups(rows, runs)
    # pc [400, 450] is the strongest regulariser; sa-rl's [300, 600] overlaps it: a third seed of both
    assert it["br"] == "pc+br" and it["third_seed"] == ["pc", "sa-rl"] and it["next_seed"] == 2
    # seeds 0-2 of pc in, sa-rl's third is seed 2 too, whatever other attacks of the row have used
    three = [*base, _row("sa-rl", [300.0, 600.0]), _row("pc", [400.0, 450.0, 420.0]), _row("pc+br", [800.0, 820.0])]
    (it,) = follow_ups(three, _runs(three))
    assert it["br"] is None and it["third_seed"] == ["sa-rl"] and it["next_seed"] == 2
    # sc's third seed brings it level with pc, whose BR is in: BR is not asked for again, of sc
    level = [base[0], _row("sc", [380.0, 420.0, 440.0]), *base[2:], _row("sa-rl", [700.0, 720.0])]
    level += [_row("pc", [400.0, 450.0, 430.0]), _row("pc+br", [600.0, 610.0])]
    assert follow_ups(level, _runs(level)) == []
    # the two strongest closer than 1 % of the clean return (10 of 1000) are level: no third seed
    tied = [*base, _row("sa-rl", [300.0, 320.0]), _row("pc", [305.0, 318.0]), _row("pc+br", [600.0, 610.0])]
    assert follow_ups(tied, _runs(tied)) == []
    apart = [*base, _row("sa-rl", [700.0, 720.0]), _row("pc", [400.0, 450.0]), _row("pc+br", [100.0, 110.0])]
    assert follow_ups(apart, runs) == []  # BR is in, and pc+br [100, 110] stands clear of pc: nothing more
    assert follow_ups([r for r in rows if r.attack != "d"], runs) == []  # a row not yet complete has none
    # a higher ASR is the stronger attack (games: AP-MARL is the baseline)
    game = [
        _row(a, v, "asr")
        for a, v in (
            ("ap-marl", [0.5, 0.6]),
            ("sc", [0.9, 0.95]),
            ("pc", [0.1, 0.2]),
            ("r", [0.3, 0.3]),
            ("d", [0.2, 0.2]),
        )
    ]
    (it,) = follow_ups(game, runs)
    assert it["br"] == "sc+br" and it["third_seed"] == []


@pytest.mark.parametrize(
    "file, text, message",
    [
        ("evaluation.json", '{"results": 5}', 'not an evaluation \\(no "results" table\\)'),
        ("evaluation.json", "[1, 2]", 'not an evaluation \\(no "results" table\\)'),
        ("evaluation.json", '{"results": {"none": 3}}', "result 'none' has no summary of finite numbers"),
        ("evaluation.json", '{"results": {"none": {"summary": {"mean": "x"}}}}', "no summary of finite numbers"),
        ("evaluation.json", '{"results": {}, "eps": "wide"}', '"eps" must be a number'),
        ("config.json", None, '"seed" is missing or not an integer'),
    ],
)
def test_a_record_of_the_wrong_shape_is_one_error_naming_its_file_and_nothing_is_written(tmp_path, file, text, message):
    import shutil
    from pathlib import Path

    from imap_rl.studies.report import report

    src = Path(__file__).parent.parent / "experiments" / "dense-zoo" / "runs" / "hopper-zoo-PPO-hopper-pc-2M-s0"
    run = tmp_path / "runs" / src.name
    shutil.copytree(src, run, ignore=shutil.ignore_patterns("*.pt"))
    if text is None:  # a config whose seed is a string
        doc = json.loads((run / file).read_text())
        doc["config"]["seed"] = "0"
        text = json.dumps(doc)
    (run / file).write_text(text)
    with pytest.raises(ImapError, match=f"{file}.*{message}|{message}"):
        report([tmp_path / "runs"], tmp_path / "out", videos=False, plots=False)
    assert not (tmp_path / "out").exists()


def test_a_row_where_no_attack_moves_the_victim_has_no_bold_cell():
    from imap_rl.studies.report import render_markdown

    def row(attack, values, metric):
        r = _row(attack, values, metric)
        r.steps = None if attack in ("none", "random") else r.steps
        return r

    def bold(rows):
        line = next(ln for ln in render_markdown(rows, []).splitlines() if ln.startswith("| zoo:X/hopper |"))
        return [cell.strip() for cell in line.split("|") if "**" in cell]

    still = [row("none", [1.0], "success"), row("random", [1.0], "success"), row("sa-rl", [1.0, 1.0], "success")]
    assert bold(still) == []  # every attack leaves the victim at its goal: nothing is the strongest
    moved = [*still, row("r", [0.0, 1.0], "success")]
    assert len(bold(moved)) == 1 and bold(moved)[0].startswith("**0.5 ")
    game = [row("none", [0.01], "asr"), row("ap-marl", [0.6, 0.7], "asr"), row("pc", [0.2, 0.3], "asr")]
    assert len(bold(game)) == 1 and bold(game)[0].startswith("**0.6 ")  # the higher ASR
