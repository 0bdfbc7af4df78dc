"""The shipped weights (``release/``) and which trained model a command uses.

``release/`` holds the inference files of the models that ``dvc repro`` trains under
``profiles/release-cpu.yaml`` (rung 1 of the compute ladder, ``docs/ladder.md``): ``dit/`` (with its
condition encoders), ``vae/`` and ``jigsaw/``, plus ``manifest.json`` — the profile, the SHA-256 of the
params file it was trained with (a copy is ``release/params.yaml``), the code commit, the dataset
fingerprint, the stage metrics and the SHA-256 and size of every file. It is the one set of checkpoints
the repository commits (small: :data:`MAX_RELEASE_BYTES`), so a fresh clone generates without training.

:func:`resolve_model` is the order every command that needs a model follows: an explicit ``--model``, else
this checkout's trained ``checkpoints/`` (when every part it needs is there), else ``release/``;
:meth:`ModelSource.describe` is the one line a command prints about it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from stages.common import sha256_file

REPO = Path(__file__).resolve().parents[1]
RELEASE = REPO / "release"
CHECKPOINTS = REPO / "checkpoints"
MANIFEST = "manifest.json"
#: the release's size cap (all files): small enough to commit
MAX_RELEASE_BYTES = 30 * 1024 * 1024
#: the files each part's loader reads (:func:`stages.train_dit.load_dit`, ``load_vae``, ``Stitcher.from_dir``)
REQUIRED = {
    "dit": ("model.pt", "config.json", "generator.json", "stats.json", "text.json"),
    "vae": ("model.pt", "config.json"),
    "jigsaw": ("model.pt", "config.json"),
}
#: files of a checkpoint folder the release leaves out (previews, training curves): not needed to infer
_SKIP_SUFFIXES = (".png", ".jpg", ".tmp")
_SKIP_NAMES = ("history.json", "curves.json")
#: the stage metrics files a release manifest carries
METRICS_FILES = ("metrics/generation.json", "metrics/garment.json", "metrics/jigsaw.json", "metrics/simulate.json")


class ReleaseError(ValueError):
    """A release folder that is missing, incomplete, too large or whose files do not match their hashes."""


@dataclass(frozen=True)
class ModelSource:
    """The model folder a command uses (``dit/``, ``vae/``, ``jigsaw/`` below it) and why that one."""

    path: Path
    kind: str                                   # explicit | checkpoints | release
    note: str = ""

    def describe(self) -> str:
        """One line for stderr: which weights, from where."""
        what = {"explicit": "--model", "checkpoints": "this checkout's trained checkpoints",
                "release": "the shipped release weights"}[self.kind]
        return f"model: {self.path} ({what}{'; ' + self.note if self.note else ''})"


def missing_parts(folder: str | os.PathLike, parts: Sequence[str]) -> list[str]:
    """The files of ``parts`` (``dit``, ``vae``, ``jigsaw``) that ``folder`` lacks, as relative paths."""
    root = Path(folder)
    return [f"{p}/{f}" for p in parts for f in REQUIRED[p] if not (root / p / f).is_file()]


def _release_note(release: Path) -> str:
    man = read_release_manifest(release, check=False)
    if man is None:
        return ""
    return f"profile {man.get('profile', '?')}, commit {str(man.get('code_commit', '?'))[:10]}"


def resolve_model(explicit: str | os.PathLike | None, parts: Sequence[str] = ("dit", "vae", "jigsaw"), *,
                  checkpoints: str | os.PathLike | None = None, release: str | os.PathLike | None = None) -> ModelSource:
    """The model folder for ``parts``: ``explicit`` when given (checked), else ``checkpoints`` when it holds
    every part, else ``release``. FileNotFoundError (one line naming the missing file) when the chosen one
    is incomplete or none is there."""
    if explicit is not None and str(explicit) != "":
        path = Path(explicit)
        miss = missing_parts(path, parts)
        if miss:
            raise FileNotFoundError(f"{path / miss[0]}: missing (--model must hold {', '.join(f'{p}/' for p in parts)})")
        return ModelSource(path, "explicit")
    ck = Path(checkpoints if checkpoints is not None else CHECKPOINTS)
    rel = Path(release if release is not None else RELEASE)
    ck_miss = missing_parts(ck, parts)
    if not ck_miss:
        return ModelSource(ck, "checkpoints")
    rel_miss = missing_parts(rel, parts)
    if not rel_miss:
        note = _release_note(rel)
        if ck.exists():
            note = f"{ck} lacks {ck_miss[0]}; " + note
        return ModelSource(rel, "release", note)
    raise FileNotFoundError(f"no trained model: {ck / ck_miss[0]} and {rel / rel_miss[0]} are missing "
                            f"(run `dvc repro`, or pass --model)")


# ----------------------------------------------------------------------------------------------------------
# Building and checking a release


def _git_commit(repo: Path) -> str:
    try:
        out = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=30, check=True)
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=30, check=True).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _release_files(src: Path) -> list[Path]:
    return sorted(p for p in src.rglob("*") if p.is_file() and p.suffix not in _SKIP_SUFFIXES
                  and p.name not in _SKIP_NAMES and not any(s.startswith(".") for s in p.relative_to(src).parts))


def build_release(checkpoints: str | os.PathLike, out: str | os.PathLike, *, params_file: str | os.PathLike,
                  profile: str, repo: str | os.PathLike = REPO, garmages_dir: str | os.PathLike | None = None,
                  metrics_root: str | os.PathLike | None = None, max_bytes: int = MAX_RELEASE_BYTES,
                  extra_files: Sequence[str | os.PathLike] = ()) -> dict[str, Any]:
    """Copy the inference files of ``checkpoints/{dit,vae,jigsaw}`` into ``out`` (replaced whole, atomically)
    with ``params.yaml``, ``extra_files`` (e.g. the run's ``dvc.lock``, copied to the release's root) and
    ``manifest.json``; returns the manifest. ReleaseError when a part is missing or
    the files exceed ``max_bytes``."""
    from garmage.io.atomic import atomic_write_json
    from stages.common import staged_output

    ck, repo = Path(checkpoints), Path(repo)
    miss = missing_parts(ck, tuple(REQUIRED))
    if miss:
        raise ReleaseError(f"{ck / miss[0]}: missing; a release needs trained dit/, vae/ and jigsaw/")
    params_file = Path(params_file)
    if not params_file.is_file():
        raise ReleaseError(f"{params_file}: no such params file")
    metrics: dict[str, Any] = {}
    mroot = Path(metrics_root) if metrics_root is not None else repo
    for rel in METRICS_FILES:
        p = mroot / rel
        if p.is_file():
            m = json.loads(p.read_text())
            m.pop("per_garment", None)               # the verdict per drape stays in the stage output
            metrics[Path(rel).stem] = m
    fp = "unknown"
    if garmages_dir is not None and Path(garmages_dir).is_dir():
        from stages.train_vae import dataset_fingerprint

        fp = dataset_fingerprint(garmages_dir)
    total = sum(f.stat().st_size for part in REQUIRED for f in _release_files(ck / part))
    if total > max_bytes:
        raise ReleaseError(f"{ck}: the release files take {total / 2**20:.1f} MiB, over the {max_bytes / 2**20:.0f} MiB cap")
    with staged_output(Path(out), "release") as tmp:
        for part in REQUIRED:
            for f in _release_files(ck / part):
                dst = tmp / part / f.relative_to(ck / part)
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, dst)
        shutil.copy2(params_file, tmp / "params.yaml")
        for f in extra_files:
            shutil.copy2(f, tmp / Path(f).name)
        files = {str(p.relative_to(tmp)): {"sha256": sha256_file(p), "bytes": p.stat().st_size}
                 for p in sorted(tmp.rglob("*")) if p.is_file()}
        man = {"stage": "release", "format": 1, "profile": profile, "params_sha256": sha256_file(params_file),
               "code_commit": _git_commit(repo), "dataset_fingerprint": fp,
               "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
               "bytes": sum(v["bytes"] for v in files.values()), "metrics": metrics, "files": files}
        atomic_write_json(tmp / MANIFEST, man)
    return man


def read_release_manifest(release: str | os.PathLike = RELEASE, *, check: bool = True) -> dict[str, Any] | None:
    """The release's manifest (None when there is none); with ``check``, ReleaseError unless every file it
    lists is there with its SHA-256 and no other file sits beside them."""
    root = Path(release)
    p = root / MANIFEST
    if not p.is_file():
        return None
    try:
        man = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ReleaseError(f"{p}: not a JSON manifest ({e})") from None
    if not check:
        return man
    problems = check_release(root, man)
    if problems:
        raise ReleaseError(f"{root}: {problems[0]}" + (f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""))
    return man


def check_release(release: str | os.PathLike, man: dict[str, Any] | None = None) -> list[str]:
    """Every problem of a release folder, one line each (empty: the files match the manifest)."""
    root = Path(release)
    if man is None:
        man = read_release_manifest(root, check=False)
        if man is None:
            return [f"{root / MANIFEST}: missing"]
    listed = man.get("files")
    if not isinstance(listed, dict) or not listed:
        return [f"{root / MANIFEST}: lists no files"]
    problems = []
    for rel, want in sorted(listed.items()):
        f = root / rel
        if not f.is_file():
            problems.append(f"{rel}: missing")
        elif sha256_file(f) != want.get("sha256"):
            problems.append(f"{rel}: SHA-256 differs from the manifest")
    extra = sorted(str(p.relative_to(root)) for p in root.rglob("*")
                   if p.is_file() and p.name != MANIFEST and str(p.relative_to(root)) not in listed)
    problems += [f"{rel}: not in the manifest" for rel in extra]
    miss = missing_parts(root, tuple(REQUIRED))
    problems += [f"{m}: missing (needed to load)" for m in miss]
    return problems
