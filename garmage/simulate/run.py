"""One garment through the drape check: weld, start positions (Garmage or rigid placement), solve, check.

:func:`simulate_garment` is what the ``simulate`` stage and ``benchmarks/bench_ssr.py`` call per garment and
initialisation; :func:`ssr` is the simulation success rate over a list of results.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace

import numpy as np

from garmage.garment import Garment
from garmage.simulate.checks import DrapeThresholds, check_drape
from garmage.simulate.placement import push_out_of_body, rigid_placement
from garmage.simulate.solver import SolverSettings, drape
from garmage.simulate.weld import WeldedMesh, weld

INITS = ("garmage", "rigid")


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """A garment's drape under one initialisation.

    garment : Garment — as simulated (the coarse mesh)
    init : str — ``garmage`` (3D from the Garmage) or ``rigid`` (flat rigid placement)
    mesh : WeldedMesh
    start, final : (n, 3) float64 — garment-vertex positions before / after
    checks : dict — :func:`garmage.simulate.checks.check_drape`
    timings : dict — seconds (placement, build, simulate, check, total)
    """

    garment: Garment
    init: str
    mesh: WeldedMesh
    start: np.ndarray
    final: np.ndarray
    checks: dict
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return bool(self.checks["success"])

    def summary(self) -> dict:
        """JSON-ready per-garment record."""
        return {"garment": self.garment.id, "init": self.init, "particles": self.mesh.n_particles,
                "triangles": int(len(self.mesh.faces)), "success": self.success, "failed": self.checks["failed"],
                "measures": self.checks["measures"], "seconds": {k: round(v, 4) for k, v in self.timings.items()}}

    def draped_garment(self, which: str = "final") -> Garment:
        """The garment with its 3D replaced by the start or final positions (for previews and writers)."""
        from garmage.garment import Panel

        pos = self.final if which == "final" else self.start
        off = self.garment.panel_offsets()
        panels = [Panel(p.id, p.label, p.uv, np.nan_to_num(pos[off[k]:off[k + 1]]), p.faces, p.warp)
                  for k, p in enumerate(self.garment.panels)]
        return Garment(self.garment.id, tuple(panels), self.garment.stitches, self.garment.meta,
                       self.garment.max_panels)


def simulate_garment(g: Garment, init: str = "garmage", *, body=None, settings: SolverSettings = SolverSettings(),
                     thresholds: DrapeThresholds = DrapeThresholds(), sew: np.ndarray | None = None,
                     with_body: bool = True, clearance: float = 0.02, resolve_clearance: float = 0.0,
                     cache_dir: str | os.PathLike | None = None) -> SimulationResult:
    """Weld, place, drape and check one garment.

    Parameters
    ----------
    g : Garment
        The (coarse) garment; its stitches are the intended seams the checks measure.
    init : {"garmage", "rigid"}
        Start positions: the garment's own 3D (reconstructed from its Garmage) or the rigid placement.
    body : object with ``vertices (v, 3)`` and ``faces (t, 3)``, optional
        The avatar (default :func:`garmage.synthetic.body.get_body`).
    settings, thresholds : solver settings and success thresholds.
    sew : (k, 2) int, optional
        The garment-wide vertex pairs the run welds (default all stitches); fewer leaves seams open.
    with_body : bool
        False simulates without the avatar (the garment falls; a test case) but checks against it.
    clearance : float
        Rigid placement's body clearance (m).
    resolve_clearance : float
        > 0: particles that start inside the body are first moved this far outside it
        (:func:`garmage.simulate.placement.push_out_of_body`; counted in ``checks["measures"]["resolved_particles"]``);
        0 = off.
    cache_dir : warp kernel cache (default ``$WARP_CACHE_PATH``).
    """
    if init not in INITS:
        raise ValueError(f"simulate: init must be one of {INITS}, got {init!r}")
    if body is None:
        from garmage.synthetic.body import get_body

        body = get_body()
    bv, bf = np.asarray(body.vertices, np.float64), np.asarray(body.faces, np.int64)
    t0 = time.perf_counter()
    xyz = rigid_placement(g, bv, bf, clearance=clearance) if init == "rigid" else None
    mesh = weld(g, sew, xyz)
    own = weld(g, sew) if xyz is not None else mesh      # the garment's own 3D, before any start change
    resolved = 0
    if resolve_clearance > 0 and with_body:
        q, resolved = push_out_of_body(mesh.particles, bv, bf, resolve_clearance)
        mesh = replace(mesh, particles=q)
    t_place = time.perf_counter() - t0
    run = drape(mesh, bv if with_body else None, bf if with_body else None, settings, cache_dir)
    t1 = time.perf_counter()
    final = mesh.vertex_positions(run.positions)
    start = mesh.vertex_positions(run.start)
    ref = own.vertex_positions(own.particles)  # where it is meant to hang: the garment's own 3D
    checks = check_drape(final, start, mesh.uv, mesh.uv_faces, g.global_stitches(), bv, bf,
                         groups=mesh.vertex_particle, thresholds=thresholds, reference=ref)
    t_check = time.perf_counter() - t1
    checks["measures"]["resolved_particles"] = resolved
    tim = {"placement_s": t_place, **run.timings, "check_s": t_check, "total_s": time.perf_counter() - t0}
    return SimulationResult(g, init, mesh, start, final, checks, tim)


def ssr(results: list[SimulationResult] | list[dict]) -> float:
    """Simulation success rate: the fraction of results whose every check passed (nan when empty)."""
    if not results:
        return float("nan")
    ok = [r.success if isinstance(r, SimulationResult) else bool(r["success"]) for r in results]
    return float(np.mean(ok))
