"""The README's Python snippets run as written (on the CPU)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_python_snippets():
    assert python_blocks(), "README.md has no ```python block"


def test_the_readme_snippets_run(capsys):
    for i, code in enumerate(python_blocks()):
        exec(compile(code, f"README.md python block {i}", "exec"), {"__name__": "__readme__"})
    assert "tensor(" in capsys.readouterr().out
