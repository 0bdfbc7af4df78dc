"""The layers hold at module level and below: core <- models <- stages <- tasks <- flows <- CLI.

Every import statement anywhere in a module (lazy ones inside functions included) is checked against the
packages its layer may use; orchestration libraries (Prefect, MLflow, DVC) belong to tasks/ and above.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ORCHESTRATION = {"prefect", "mlflow", "dvc"}
#: layer -> top-level names it must never import
FORBIDDEN = {
    "garmage": {"models", "stages", "tasks", "flows", "cli"} | ORCHESTRATION,
    "models": {"stages", "tasks", "flows", "cli"} | ORCHESTRATION,
    "stages": {"tasks", "flows", "cli"} | ORCHESTRATION,
    "tasks": {"flows", "cli"},
    "flows": {"cli"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_no_module_imports_a_layer_above_it(layer):
    bad = []
    for f in sorted((REPO / layer).rglob("*.py")):
        hit = _imports(f) & FORBIDDEN[layer]
        if hit:
            bad.append(f"{f.relative_to(REPO)} imports {sorted(hit)}")
    assert not bad, "; ".join(bad)


def test_the_check_catches_a_violation(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    import mlflow\n    from tasks.runner import run_stage\n")
    assert _imports(f) & FORBIDDEN["garmage"] == {"mlflow", "tasks"}


def test_no_absolute_machine_path_in_the_repository():
    """No file of the repository names a path of one machine (a checkout elsewhere would silently differ)."""
    import re
    import subprocess

    root = Path(__file__).resolve().parents[1]
    files = subprocess.run(["git", "-C", str(root), "ls-files"], capture_output=True, text=True, check=True).stdout.split()
    pat = re.compile(r"(?<![\w.~$])/(?:work|root|home/\w+|Users/\w+)/")
    bad = []
    for f in files:
        p = root / f
        if p.suffix not in (".py", ".sh", ".yaml", ".yml", ".toml", ".md", ".cfg", ".txt", "") or not p.is_file():
            continue
        for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if pat.search(line):
                bad.append(f"{f}:{i}: {line.strip()[:100]}")
    assert not bad, bad
