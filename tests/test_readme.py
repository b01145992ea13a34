"""The README's Python examples run as written (from the repository root)."""
from __future__ import annotations

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run_block(k: int, capsys) -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) > k, "README lacks a Python example"
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        exec(compile(blocks[k], "README.md", "exec"), {"__name__": "readme"})
    finally:
        os.chdir(cwd)
    return capsys.readouterr().out.strip().splitlines()


def test_readme_python_example_runs(capsys):
    lines = _run_block(0, capsys)
    # the scene-table error against the exact reference, printed by the example
    assert float(lines[-1]) < 1e-4


def test_readme_compiled_code_example_runs(capsys):
    lines = _run_block(1, capsys)
    # a solver's njit loop gets the same numbers as Boundary.evaluate
    assert float(lines[-1]) < 1e-9
