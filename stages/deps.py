"""The code a stage depends on: the import closure of its stage function inside the repository.

A stage's result is a function of its params, its input data and the code that computes it. That code is
the module of the stage function plus every repository module it imports, directly or through others, at
module level or inside a function (lazy imports count: they run when the stage runs), plus the
``__init__.py`` of every package on the way (importing ``garmage.io.obj`` executes ``garmage/__init__.py``
and ``garmage/io/__init__.py``). The closure is computed from the source (``ast``), without importing
anything, so it is cheap and never runs code. Only the packages in :data:`CODE_PACKAGES` are followed:
third-party modules are pinned by the environment, not by file hashes.

Both ``dvc.yaml`` (a stage's code ``deps``) and the Prefect cache key (:mod:`tasks.cached`) use it, and a
test runs each stage and checks that every repository module it loaded is covered.
"""

from __future__ import annotations

import ast
import hashlib
import threading
from functools import lru_cache
from pathlib import Path

#: Top-level packages of the repository whose modules count as a stage's code.
CODE_PACKAGES = ("garmage", "models", "stages")
#: Modules that declare the DAG or assemble params rather than compute a stage (imported by every entry
#: point; a change to them alone must not re-run every stage).
DAG_MODULES = ("stages.registry", "stages.params", "stages.deps")

REPO = Path(__file__).resolve().parents[1]

#: CPython 3.11 keeps ``ast``'s recursion-depth counter per interpreter, not per thread: two threads building
#: ASTs at once (a flow's stage threads) can fail with ``SystemError: AST constructor recursion depth
#: mismatch``. Every parse here holds this lock, and the flow computes all fingerprints before it starts a
#: task (:func:`tasks.cached.warm_code_fingerprints`), so no stage thread parses while another compiles.
_AST_LOCK = threading.Lock()


def module_file(name: str, repo: Path = REPO) -> Path | None:
    """The source file of module ``name`` inside ``repo`` (a package's ``__init__.py``), or ``None``."""
    parts = name.split(".")
    if parts[0] not in CODE_PACKAGES:
        return None
    base = repo.joinpath(*parts)
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    f = base.with_suffix(".py")
    return f if f.is_file() else None


def _imports(path: Path, name: str, repo: Path) -> set[str]:
    """Repository modules imported anywhere in ``path`` (module ``name``)."""
    src = path.read_text(encoding="utf-8")
    with _AST_LOCK:
        tree = ast.parse(src, str(path))
    is_pkg = path.name == "__init__.py"
    pkg = name if is_pkg else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = pkg.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            found.add(base)
            for a in node.names:                       # `from pkg import submodule`
                if a.name != "*" and module_file(f"{base}.{a.name}", repo) is not None:
                    found.add(f"{base}.{a.name}")
    out = set()
    for m in found:
        parts = m.split(".")
        for k in range(1, len(parts) + 1):             # the packages on the way are executed too
            sub = ".".join(parts[:k])
            if module_file(sub, repo) is not None:
                out.add(sub)
    return out


@lru_cache(maxsize=None)
def _closure(module: str, repo: Path) -> tuple[str, ...]:
    seen: set[str] = set()
    todo = [module]
    parts = module.split(".")
    todo += [".".join(parts[:k]) for k in range(1, len(parts))]
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        f = module_file(m, repo)
        if f is None:
            continue
        seen.add(m)
        todo.extend(_imports(f, m, repo) - seen)
    return tuple(sorted(seen - set(DAG_MODULES)))


def import_closure(module: str, repo: Path = REPO) -> list[str]:
    """Sorted repository modules that ``module`` needs (itself included), DAG-declaration modules excluded."""
    return list(_closure(module, Path(repo).resolve()))


def code_files(module: str, repo: Path = REPO) -> list[str]:
    """Repo-relative source files of :func:`import_closure` (``garmage/io/obj.py``, ...), sorted."""
    repo = Path(repo).resolve()
    return sorted(str(module_file(m, repo).relative_to(repo)) for m in import_closure(module, repo))


def code_fingerprint(module: str, repo: Path = REPO) -> str:
    """SHA-256 over the path and bytes of every file of the closure (the Prefect cache key's code part)."""
    repo = Path(repo).resolve()
    h = hashlib.sha256()
    for rel in code_files(module, repo):
        h.update(rel.encode() + b"\0" + (repo / rel).read_bytes() + b"\0")
    return h.hexdigest()
