"""Dead imports, unused names and undefined names stay gone: ruff's pyflakes checks
(pyproject.toml, [tool.ruff]) over the packages and the tests."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--output-format", "concise", "harness", "drivers",
                           "tests"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ruff_would_find_an_unused_import(tmp_path):
    """The check can fail: a module with an unused import and an undefined name."""
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\n\ndef f():\n    return undefined_name\n")
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--output-format", "concise",
                           "--config", str(REPO / "pyproject.toml"), str(bad)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 1 and "F401" in proc.stdout and "F821" in proc.stdout, proc.stdout
