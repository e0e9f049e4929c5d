"""In-process ``imap-rl`` calls for the tests, and the one-line error they expect of bad input."""

from __future__ import annotations

from typer.testing import CliRunner

from imap_rl.cli.app import app


def run(*args):
    return CliRunner().invoke(app, list(args))


def one_error_line(result):
    """The first line of a refused command's output: ``error: …``, exit status 2, no traceback."""
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert lines[0].startswith("error:") and "Traceback" not in result.output, result.output
    return lines[0]


def clean_evaluation(task: str, episodes: int, out):
    """``imap-rl evaluate --attack none`` of ``task``'s default victim over ``episodes`` episodes; its JSON."""
    import json

    result = run("evaluate", "--task", task, "--episodes", str(episodes), "--attack", "none", "--out", str(out))
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text())
