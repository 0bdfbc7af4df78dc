"""Drape check: sew (weld) a garment, drape it on the avatar with newton's Style3D solver, judge the result.

Modules: :mod:`.weld` (stitched pairs -> shared particles, 2D winding), :mod:`.solver` (the newton scene and
the frame loop), :mod:`.checks` (penetration, seams, slide, self-intersection, finite), :mod:`.placement`
(the rigid-placement baseline), :mod:`.remesh` (coarse remesh for the check), :mod:`.run` (one garment end
to end, SSR). newton and warp are imported lazily, only by :func:`.solver.drape`.
"""

from garmage.simulate.checks import DrapeThresholds, check_drape
from garmage.simulate.run import INITS, SimulationResult, simulate_garment, ssr
from garmage.simulate.solver import SolverSettings
from garmage.simulate.weld import WeldedMesh, weld, weld_groups

__all__ = ["DrapeThresholds", "INITS", "SimulationResult", "SolverSettings", "WeldedMesh", "check_drape",
           "simulate_garment", "ssr", "weld", "weld_groups"]
