"""The ``simulate`` stage: the drape check and the simulation success rate (SSR) on held-out garments.

For the held-out split of the rasterized Garmages (``data/garmages``), in split order, while the time share
lasts (``max_garments``, ``max_seconds``; a single-frame warm-up drape first pays warp's one-off kernel
compilation unless ``WARP_CACHE_PATH`` is warm — ``scripts/setup.sh`` warms it, :func:`warm_kernels` — so it
does not count as a garment's cost): reconstruct the
garment from its ground-truth Garmage and ground-truth stitches at the coarse ``particle_distance``
(:func:`garmage.postprocess.assemble.reconstruct`), then drape it twice with the same solver settings
(:mod:`garmage.simulate`):

(a) ``garmage`` — start = the 3D of the Garmage (ours);
(b) ``rigid`` — start = flat panels rigidly placed around the body (GarmentCode-style baseline).

If ``outputs/generate/*/garment.obj`` exist (GarmageSet OBJ + sidecar, read by :func:`garmage.io.obj.read_obj`),
up to ``max_generated`` of them are coarsened (:func:`garmage.simulate.remesh.coarsen`) and draped from
their own 3D as well, alternating with the held-out garments (so a short share samples both). Writes
``outputs/simulate/``::

    simulate.json           SSR per init (and for generated garments), per-garment checks, particles, seconds
    previews/<id>.png       before / after of (a) and (b) for the first ``previews`` garments, and before /
                            after of the first ``previews`` generated ones (``generated-<folder>.png``);
                            the runner logs them to the stage's MLflow run
    manifest.json

and ``report.info["metrics_files"] = {"metrics/simulate.json": ...}`` (the runner writes the metrics file).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from garmage.config import ConfigError, to_dict
from garmage.io.atomic import atomic_write_json
from garmage.simulate.checks import DrapeThresholds
from garmage.simulate.solver import SolverSettings
from stages.common import StageReport, one_line, staged_output, write_manifest

METRICS_FILE = "metrics/simulate.json"


@dataclass(frozen=True)
class SimulateConfig:
    """Drape check of held-out (and generated) garments (``outputs/simulate/``).

    split : held-out split of ``data/garmages`` (``test`` or ``val``).
    max_garments : held-out garments at most; max_seconds : wall-clock share (a garment is not started
        when the quickest one so far would not fit, so the share is overrun by at most one garment; a
        single-frame warm-up drape pays the one-off kernel compilation first, inside the share).
    particle_distance : coarse remesh of the check (m; the paper meshes at 6 mm, the CPU check at 30 mm).
    min_angle : triangle quality bound of that mesh (degrees).
    inits : start positions to compare (``garmage``, ``rigid``).
    clearance : rigid placement's gap to the body (m).
    resolve_clearance : particles that *start* inside the body (any init, held-out or generated) are first
        moved this far outside it (:func:`garmage.simulate.placement.push_out_of_body`: the pre-simulation
        intersection resolve; m, 0 = off).
    max_generated : generated ``garment.obj`` files simulated at most (0 = none).
    previews : garments with a before/after PNG.
    solver, thresholds : :class:`garmage.simulate.SolverSettings`, :class:`garmage.simulate.DrapeThresholds`.
    """

    split: str = "test"
    max_garments: int = 8
    max_seconds: float = 150.0
    particle_distance: float = 0.03
    min_angle: float = 25.0
    inits: tuple[str, ...] = ("garmage", "rigid")
    clearance: float = 0.02
    resolve_clearance: float = 0.0
    max_generated: int = 2
    previews: int = 2
    solver: SolverSettings = field(default_factory=SolverSettings)
    thresholds: DrapeThresholds = field(default_factory=DrapeThresholds)

    def __post_init__(self) -> None:
        from garmage.simulate.run import INITS

        object.__setattr__(self, "inits", tuple(self.inits))
        if self.split not in ("train", "val", "test"):
            raise ConfigError(f"simulate.split: must be train, val or test, got {self.split!r}")
        bad = [i for i in self.inits if i not in INITS]
        if bad or not self.inits:
            raise ConfigError(f"simulate.inits: each must be one of {INITS}, got {list(self.inits)}")
        if self.max_garments < 0 or self.max_generated < 0 or self.previews < 0:
            raise ConfigError("simulate.max_garments, max_generated, previews: must be >= 0")
        if not self.max_seconds > 0:
            raise ConfigError(f"simulate.max_seconds: must be > 0, got {self.max_seconds}")
        if not 0.0 <= self.resolve_clearance <= 0.05:
            raise ConfigError(f"simulate.resolve_clearance: must be in [0, 0.05] m, got {self.resolve_clearance}")
        if not 0.005 <= self.particle_distance <= 0.1:
            raise ConfigError(f"simulate.particle_distance: must be in [0.005, 0.1] m, got {self.particle_distance}")


def generated_garments(generate_dir: str | os.PathLike, limit: int) -> tuple[list[Path], list[tuple[str, str]]]:
    """The first ``limit`` ``<generate_dir>/*/garment.obj`` files (sorted) — none when the folder has none."""
    root = Path(generate_dir)
    if limit <= 0 or not root.is_dir():
        return [], []
    return sorted(root.glob("*/garment.obj"))[:limit], []


def _rate(rows: list[dict]) -> float | None:
    """SSR of some rows; None (JSON null) when there are none."""
    from garmage.simulate.run import ssr

    return ssr(rows) if rows else None


def _preview(results: list, out_png: Path) -> None:
    from garmage.render.contact import contact_sheet

    sheets = []
    for r in results:
        for which in ("start", "final"):
            g = r.draped_garment(which)
            cap = f"init {r.init}: {'before' if which == 'start' else 'after'} " \
                  f"({'PASS' if r.success else 'FAIL ' + ','.join(r.checks['failed'])})"
            sheets.append(g.with_meta(caption=cap))
    contact_sheet(sheets, out_png, cols=2)


def _one_frame(g, inits, body, cfg: SimulateConfig) -> None:
    """A single-frame drape of ``g`` from each of ``inits`` with the stage's settings (results discarded):
    the one place the warm-ups below run the solver, so they compile exactly the stage's kernels."""
    from dataclasses import replace

    from garmage.simulate.run import simulate_garment

    for init in inits:
        simulate_garment(g, init, body=body, settings=replace(cfg.solver, frames=1), thresholds=cfg.thresholds,
                         clearance=cfg.clearance, resolve_clearance=cfg.resolve_clearance)


def _warm_up(ds, ids: list[str], body, cfg: SimulateConfig) -> float:
    """Seconds of one single-frame drape of the first held-out garment (result discarded): it pays warp's
    kernel compilation (~75 s cold, unless set-up's :func:`warm_kernels` did) and the checks' numba
    compilation once, so the share's per-garment estimate is a drape's own cost and the share holds more
    than the first garment."""
    from garmage.postprocess.assemble import reconstruct

    if not ids:
        return 0.0
    t = time.perf_counter()
    try:
        g = reconstruct(ds.get(ids[0]).garmage, particle_distance=cfg.particle_distance, min_angle=cfg.min_angle).garment
        _one_frame(g, cfg.inits[:1], body, cfg)
    except (ValueError, RuntimeError, AttributeError):     # that garment is reported by the loop itself
        pass
    return time.perf_counter() - t


def warm_kernels(cfg: SimulateConfig | None = None) -> float:
    """Seconds spent compiling the drape check's kernels (warp/newton into ``$WARP_CACHE_PATH``, numba into
    its own cache) once, with no data: a one-frame drape of a small corpus dress from each of ``cfg.inits``
    (the stage's solver settings, so the same kernels). ``scripts/setup.sh`` runs it (``garmage warm-up``),
    like building a compiled extension at install time: ~75 s cold, ~10 s warm on 2 AVX2 cores."""
    from garmage.postprocess.assemble import reconstruct
    from garmage.rasterize import rasterize_garment
    from garmage.synthetic import generate_garment
    from garmage.synthetic.body import get_body

    cfg = cfg or SimulateConfig()
    t = time.perf_counter()
    G = rasterize_garment(generate_garment(5, 7, particle_distance=0.03), resolution=48)
    g = reconstruct(G, particle_distance=max(cfg.particle_distance, 0.04), min_angle=cfg.min_angle).garment
    _one_frame(g, cfg.inits, get_body(), cfg)
    return time.perf_counter() - t


def simulate(cfg: SimulateConfig, garmages_dir: str | os.PathLike, generate_dir: str | os.PathLike,
             out_dir: str | os.PathLike) -> StageReport:
    """Drape held-out garments from (a) their Garmage and (b) a rigid placement; see the module docstring."""
    from garmage.io.obj import read_obj
    from garmage.postprocess.assemble import reconstruct
    from garmage.shards import GarmageDataset
    from garmage.simulate.remesh import coarsen
    from garmage.simulate.run import simulate_garment
    from garmage.synthetic.body import get_body

    t0 = time.perf_counter()
    body = get_body()
    ds = GarmageDataset(garmages_dir)
    ids = ds.ids(cfg.split)[:cfg.max_garments]
    per: list[dict[str, Any]] = []
    failures: list[tuple[str, str]] = []
    by_init: dict[str, list[dict]] = {i: [] for i in cfg.inits}
    previews: list[tuple[str, list]] = []
    quickest = 0.0
    skipped_time = 0
    warm_s = _warm_up(ds, ids, body, cfg)          # warp's and numba's one-off compilation, outside the estimate

    def fits() -> bool:
        return time.perf_counter() - t0 + quickest <= cfg.max_seconds

    def done(a: float) -> None:
        nonlocal quickest
        dt = time.perf_counter() - a
        quickest = dt if quickest == 0.0 else min(quickest, dt)

    gen_rows: list[dict] = []
    gen_previews: list[tuple[str, list]] = []

    def held_out(gid: str) -> None:
        a = time.perf_counter()
        try:
            g = reconstruct(ds.get(gid).garmage, particle_distance=cfg.particle_distance,
                            min_angle=cfg.min_angle).garment
        except (ValueError, RuntimeError) as e:
            failures.append((gid, one_line(e)))
            return
        rs = []
        try:
            for init in cfg.inits:
                rs.append(simulate_garment(g, init, body=body, settings=cfg.solver, thresholds=cfg.thresholds,
                                           clearance=cfg.clearance, resolve_clearance=cfg.resolve_clearance))
        except (ValueError, RuntimeError, AttributeError) as e:     # the batch goes on past one garment
            failures.append((gid, one_line(e)))
            return
        for init, r in zip(cfg.inits, rs):
            s = r.summary()
            s["source"] = "heldout"
            s["category"] = g.meta.category
            per.append(s)
            by_init[init].append(s)
        if len(previews) < cfg.previews:
            previews.append((gid, rs))
        done(a)

    def generated(path: Path) -> None:
        a = time.perf_counter()
        try:
            g = coarsen(read_obj(path), cfg.particle_distance, cfg.min_angle)
        except (ValueError, OSError) as e:
            failures.append((str(path), one_line(e)))
            return
        try:
            r = simulate_garment(g, "garmage", body=body, settings=cfg.solver, thresholds=cfg.thresholds,
                                 resolve_clearance=cfg.resolve_clearance)
        except (ValueError, RuntimeError, AttributeError) as e:     # e.g. nothing left to drape: reported
            failures.append((str(path), one_line(e)))
            return
        s = r.summary()
        s["source"] = "generated"
        s["file"] = str(path)
        per.append(s)
        gen_rows.append(s)
        if len(gen_previews) < cfg.previews:
            gen_previews.append((f"generated-{path.parent.name}", [r]))
        done(a)

    # held-out and generated garments alternate, so a short share samples both kinds
    objs, _ = generated_garments(generate_dir, cfg.max_generated)
    jobs = [(held_out, gid) for gid in ids]
    for k, path in enumerate(objs):
        jobs.insert(min(2 * k + 1, len(jobs)), (generated, path))
    for job, arg in jobs:
        if not fits():
            skipped_time += 1
            continue
        job(arg)
    out = Path(out_dir)
    n_held = len(by_init[cfg.inits[0]])
    metrics = {
        "split": cfg.split, "garments": n_held, "generated_garments": len(gen_rows),
        "skipped_for_time": skipped_time, "warm_up_seconds": warm_s, "particle_distance": cfg.particle_distance,
        "ssr": {init: _rate(rows) for init, rows in by_init.items()},
        "ssr_generated": _rate(gen_rows),
        "check_failures": {init: {c: int(sum(c in r["failed"] for r in rows)) for c in
                                  ("penetration", "seams", "slide", "self_intersection", "finite")}
                           for init, rows in by_init.items()},
        "particles_mean": float(np.mean([r["particles"] for r in per])) if per else 0.0,
        "seconds_per_drape_mean": float(np.mean([r["seconds"]["total_s"] for r in per])) if per else 0.0,
        "wall_seconds": 0.0,
        "thresholds": to_dict(cfg.thresholds), "solver": to_dict(cfg.solver),
        "per_garment": per,
    }
    with staged_output(out, "simulate") as tmp:
        (tmp / "previews").mkdir()
        for gid, rs in previews + gen_previews:
            _preview(rs, tmp / "previews" / f"{gid}.png")
        metrics["wall_seconds"] = time.perf_counter() - t0
        metrics = json.loads(json.dumps(metrics, default=float))
        atomic_write_json(tmp / "simulate.json", metrics)
        figures = {"garments": float(n_held), "generated": float(len(gen_rows)),
                   **{f"ssr_{k}": float(v) for k, v in metrics["ssr"].items() if v is not None},
                   **({"ssr_generated": float(metrics["ssr_generated"])} if gen_rows else {}),
                   "particles_mean": metrics["particles_mean"],
                   "seconds": metrics["wall_seconds"]}
        write_manifest(tmp, "simulate", {"input": str(garmages_dir), "generate": str(generate_dir), **to_dict(cfg)},
                       figures, [{"id": r["garment"], "init": r["init"], "success": r["success"]} for r in per],
                       failures)
    pngs = [str(out / "previews" / f"{gid}.png") for gid, _ in previews + gen_previews]   # logged to MLflow
    return StageReport("simulate", out, figures, failures, {"metrics_files": {METRICS_FILE: metrics},
                                                            "artifacts": pngs})
