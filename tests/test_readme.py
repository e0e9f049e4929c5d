"""The README's Python example runs as written."""

import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs_as_written(tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    example = next(b for b in blocks if "from imap_rl import" in b)
    assert len(example.strip().splitlines()) <= 6
    p = subprocess.run([sys.executable, "-c", example], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    m = re.search(r"victim return (\d+) -> (\d+) \((\d+)% of clean\)", p.stdout)
    assert m, p.stdout
    clean, attacked, rel = int(m[1]), int(m[2]), int(m[3])
    assert clean > 3000 and abs(rel - 100 * attacked / clean) <= 1  # the built-in Hopper victim's clean return
    run_dir = Path(p.stdout.split("run directory:")[1].strip())
    assert (tmp_path / run_dir / "evaluation.json").exists()
