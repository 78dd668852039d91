"""Every Python block of the README runs as written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_python_examples():
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize("k", range(len(BLOCKS)))
def test_readme_block_runs(k, monkeypatch):
    monkeypatch.chdir(README.parent)  # as a user runs them: from the checkout (its robots/, tests/data/)
    before = set(README.parent.iterdir())
    try:
        exec(compile(BLOCKS[k], f"README.md block {k}", "exec"), {})
    finally:  # what a block wrote into the checkout (paper.gpc) is not left there
        for path in set(README.parent.iterdir()) - before:
            if path.is_file():
                path.unlink()
