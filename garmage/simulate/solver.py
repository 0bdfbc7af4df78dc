"""Drape a welded garment on the avatar with newton's Style3D cloth solver (CPU).

The scene is built here from our own data (newton's example assets download from the network): the
garment as one Style3D cloth (``newton.solvers.style3d.add_cloth_mesh``: 3D start positions = the welded
particles, rest shape = the 2D pattern, face-varying), the avatar as a static triangle-mesh shape
(``ModelBuilder.add_shape_mesh(body=-1, ...)``), gravity along -y (Y up), no ground plane (a garment that
slides off the body falls freely, which the slide check catches). Each frame runs the collision pipeline
once and ``substeps`` implicit solver steps, as newton's own Style3D example does.

Warp compiles its kernels on first use (30-70 s on CPU) into ``WARP_CACHE_PATH``; this module never picks a
cache folder itself: the caller sets ``WARP_CACHE_PATH`` (``tasks.env`` points it at the checkout's ignored
state folder, ``.state/warp``) or passes ``cache_dir``. Without either it refuses to start, so nothing is
written outside the project's state.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from garmage.config import ConfigError
from garmage.simulate.weld import WeldedMesh


@dataclass(frozen=True)
class SolverSettings:
    """Solver and material settings (the values of newton's Style3D garment example unless noted).

    frames : int — 60 Hz frames simulated
    substeps : int — solver steps per frame
    iterations : int — non-linear (projective-dynamics) iterations per step
    linear_iterations : int — PCG iterations per non-linear iteration
    density : float — kg/m^2 of pattern area
    tri_aniso_ke : (3,) — stretch stiffness (weft, warp, shear)
        ``tri_aniso_ke`` is 1e3 / 1e3 / 1e2, ten times the example's: with 1e2 every skirt and pant of the
        corpus (and some dresses) stretched under its own weight and slid 7-14 cm down the hips in 30 frames
        even with the tightest waist the drafting allows (4.5 mm ease); woven fabric barely stretches. SSR on
        the same 50 garments (30 mm, 30 frames): Garmage start 68 % -> 92 %, rigid start 16 % -> 20 %.
    edge_aniso_ke : (3,) — bending stiffness
    particle_radius : float — m
    contact_ke, contact_kd, contact_mu : float — cloth-body soft contact stiffness, damping, friction.
        ``contact_ke`` is 1e3, not the example's 1e1: with 1e1 vertices of a top sank 60 mm into our avatar
        in 30 frames; with 1e3 none sank more than 1 mm (same garment, 30 mm particles).
    """

    frames: int = 30
    substeps: int = 5
    iterations: int = 4
    linear_iterations: int = 10
    density: float = 0.3
    tri_aniso_ke: tuple[float, float, float] = (1.0e3, 1.0e3, 1.0e2)
    edge_aniso_ke: tuple[float, float, float] = (2.0e-5, 1.0e-5, 5.0e-6)
    particle_radius: float = 3.0e-3
    contact_ke: float = 1.0e3
    contact_kd: float = 1.0e-5
    contact_mu: float = 0.2

    def __post_init__(self) -> None:
        for k in ("frames", "substeps", "iterations", "linear_iterations"):
            if int(getattr(self, k)) < 1:
                raise ConfigError(f"simulate solver.{k}: must be >= 1, got {getattr(self, k)}")
        if not self.density > 0:
            raise ConfigError(f"simulate solver.density: must be > 0, got {self.density}")


@dataclass(frozen=True, eq=False)
class DrapeRun:
    """One solver run: final particle positions and what it cost.

    positions : (p, 3) float64 — particles after the last frame
    start : (p, 3) float64 — particles at the start
    trajectory_centroid_y : (frames + 1,) float64 — mean particle height per frame
    timings : dict — build_s, simulate_s, seconds_per_frame (wall, this process)
    """

    positions: np.ndarray
    start: np.ndarray
    trajectory_centroid_y: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)


_WARP = {}


def load_warp(cache_dir: str | os.PathLike | None = None):
    """Import and initialise warp on the CPU with its kernel cache in ``cache_dir`` (default
    ``$WARP_CACHE_PATH``); returns the ``warp`` module."""
    if "wp" in _WARP:
        return _WARP["wp"]
    cache = str(cache_dir) if cache_dir is not None else os.environ.get("WARP_CACHE_PATH", "")
    if not cache:
        raise RuntimeError("garmage.simulate: WARP_CACHE_PATH is not set (import tasks.env, or pass cache_dir): "
                           "refusing to let warp write its kernel cache outside the project state")
    os.makedirs(cache, exist_ok=True)
    os.environ["WARP_CACHE_PATH"] = cache
    import warp as wp

    wp.config.quiet = True                       # warp < 1.10
    if hasattr(wp.config, "log_level"):          # warp >= 1.10: its init banner and module loads are INFO
        import logging

        wp.config.log_level = logging.ERROR
    wp.config.kernel_cache_dir = cache
    wp.init()
    wp.set_device("cpu")
    _WARP["wp"] = wp
    return wp


def drape(mesh: WeldedMesh, body_vertices: np.ndarray | None, body_faces: np.ndarray | None,
          settings: SolverSettings = SolverSettings(), cache_dir: str | os.PathLike | None = None) -> DrapeRun:
    """Simulate ``settings.frames`` frames of the garment falling onto the avatar.

    Parameters
    ----------
    mesh : WeldedMesh
        Particles (start), triangles over particles, and the 2D rest triangles.
    body_vertices : (v, 3) float or None
        The avatar (metres); None drapes with no body (the garment falls freely).
    body_faces : (t, 3) int or None
    settings : SolverSettings
    cache_dir : path, optional
        Warp kernel cache (default ``$WARP_CACHE_PATH``).
    """
    if len(mesh.faces) == 0 or len(mesh.uv_faces) == 0:
        raise ValueError("garmage.simulate.drape: the garment has no triangles left to drape")
    wp = load_warp(cache_dir)
    import newton
    from newton import Mesh
    from newton.solvers import style3d

    t0 = time.perf_counter()
    builder = newton.ModelBuilder(up_axis=newton.Axis.Y)
    newton.solvers.SolverStyle3D.register_custom_attributes(builder)
    style3d.add_cloth_mesh(
        builder, pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), vel=wp.vec3(0.0, 0.0, 0.0),
        vertices=mesh.particles.tolist(), indices=mesh.faces.ravel().tolist(),
        panel_verts=mesh.uv.tolist(), panel_indices=mesh.uv_faces.ravel().tolist(),
        density=float(settings.density), scale=1.0, particle_radius=float(settings.particle_radius),
        tri_aniso_ke=wp.vec3(*map(float, settings.tri_aniso_ke)),
        edge_aniso_ke=wp.vec3(*map(float, settings.edge_aniso_ke)))
    if body_vertices is not None:
        builder.add_shape_mesh(body=-1, mesh=Mesh(np.asarray(body_vertices, np.float32),
                                                  np.asarray(body_faces, np.int32).ravel()))
    model = builder.finalize(device="cpu")
    model.soft_contact_ke = float(settings.contact_ke)
    model.soft_contact_kd = float(settings.contact_kd)
    model.soft_contact_mu = float(settings.contact_mu)
    model.set_gravity((0.0, -9.81, 0.0))
    solver = newton.solvers.SolverStyle3D(model=model, config=newton.solvers.SolverStyle3D.Config(
        iterations=int(settings.iterations), linear_iterations=int(settings.linear_iterations)))
    s0, s1, control = model.state(), model.state(), model.control()
    pipeline = newton.CollisionPipeline(model)
    contacts = pipeline.contacts()
    t_build = time.perf_counter() - t0
    dt = 1.0 / 60.0 / settings.substeps
    start = s0.particle_q.numpy().astype(np.float64)
    cy = [float(start[:, 1].mean())]
    t1 = time.perf_counter()
    for _ in range(settings.frames):
        pipeline.collide(s0, contacts)
        for _ in range(settings.substeps):
            s0.clear_forces()
            solver.step(s0, s1, control, contacts, dt)
            s0, s1 = s1, s0
        q = s0.particle_q.numpy()
        cy.append(float(q[:, 1].mean()) if np.isfinite(q).all() else float("nan"))
    wp.synchronize()
    t_sim = time.perf_counter() - t1
    pos = s0.particle_q.numpy().astype(np.float64)
    return DrapeRun(pos, start, np.asarray(cy), {"build_s": t_build, "simulate_s": t_sim,
                                                 "seconds_per_frame": t_sim / settings.frames})
