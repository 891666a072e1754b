"""core/ stays transport-free: no zenoh, mcap, argparse or socket anywhere in it."""

from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[2] / "core"
FORBIDDEN = {"zenoh", "mcap", "argparse", "socket"}


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "id", None) == "__import__"
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            roots.add(str(node.args[0].value).split(".")[0])
    return roots


def test_core_imports_no_transport() -> None:
    files = sorted(CORE.rglob("*.py"))
    assert files, "core/ has no Python files"
    found = {str(f.relative_to(CORE)): _imported_roots(f) & FORBIDDEN for f in files}
    bad = {name: roots for name, roots in found.items() if roots}
    assert not bad, f"core/ must import none of {sorted(FORBIDDEN)}; found {bad}"


def test_checker_catches_a_forbidden_import(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("import os\nfrom zenoh import Config\n")
    assert _imported_roots(f) & FORBIDDEN == {"zenoh"}
