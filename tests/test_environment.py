"""The environment variables: one table (dualwarp.environment), read only through env_value."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

from dualwarp.environment import ENVIRONMENT, LAUNCHER, env_value, help_text

PACKAGE = Path(__file__).resolve().parents[1] / "dualwarp"


def _environ_reads(tree: ast.AST):
    """Line numbers of ``os.environ`` / ``os.getenv`` uses other than an item assignment."""
    stored = {id(t.value) for node in ast.walk(tree) if isinstance(node, ast.Assign)
              for t in node.targets if isinstance(t, ast.Subscript)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "os":
            if node.attr == "getenv" or (node.attr == "environ" and id(node) not in stored):
                yield node.lineno


def test_only_the_environment_module_reads_the_environment():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "environment.py" and path.parent == PACKAGE:
            continue
        found += [f"{path.relative_to(PACKAGE.parent)}:{line}"
                  for line in _environ_reads(ast.parse(path.read_text(), filename=str(path)))]
    assert not found, f"read the environment through dualwarp.environment.env_value: {found}"


def test_every_dualwarp_variable_named_in_the_package_is_in_the_table():
    named = set()
    for path in PACKAGE.rglob("*.py"):
        named |= set(re.findall(r"\bDUALWARP_[A-Z_]+\b", path.read_text()))
    assert named <= set(ENVIRONMENT), sorted(named - set(ENVIRONMENT))


def test_env_value(monkeypatch):
    monkeypatch.setenv("DUALWARP_CATALOG", "/tmp/elsewhere.json")
    assert env_value("DUALWARP_CATALOG") == "/tmp/elsewhere.json"
    monkeypatch.setenv("DUALWARP_CATALOG", "")
    assert env_value("DUALWARP_CATALOG", "fallback") == "fallback"  # empty counts as unset
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert env_value("WORLD_SIZE", "1") == "1"
    with pytest.raises(KeyError, match="DUALWARP_TYPO"):
        env_value("DUALWARP_TYPO")


def test_the_catalog_variable_sets_the_default_catalog(monkeypatch, tmp_path):
    from dualwarp.scenes.catalog import REPO_CATALOG, default_catalog_path

    monkeypatch.setenv("DUALWARP_CATALOG", str(tmp_path / "c.json"))
    assert default_catalog_path() == (tmp_path / "c.json").resolve()
    monkeypatch.delenv("DUALWARP_CATALOG")
    assert default_catalog_path() == REPO_CATALOG


def test_top_level_help_lists_every_variable():
    text = help_text()
    assert all(name in text for name in ENVIRONMENT)
    assert not set(LAUNCHER) & set(ENVIRONMENT)
    out = subprocess.run([sys.executable, "-m", "dualwarp", "--help"], capture_output=True, text=True,
                         check=True).stdout
    assert all(name in out for name in ENVIRONMENT)
