"""What draping one corpus garment in newton (Style3D cloth solver) costs on CPU: wall time and particles.

The corpus is drafted, not simulated (README: no cloth solver in the corpus). This script measures what a
solver pass would cost: one garment's panels, welded at their stitches (stitched vertices coincide, so a
seam becomes shared particles), rest shape = the 2D pattern, start = the drafted 3D drape, the avatar as a
static collision mesh, gravity along -y. It times the model build, the first frame (kernel compilation,
cached afterwards under ``WARP_CACHE_PATH``) and steady frames, and prints one JSON object.

Run: ``PYTHONPATH=. python benchmarks/bench_newton_drape.py [--index 0 --seed 2468 --frames 10]``
(not part of the tests). The weld is :func:`garmage.simulate.weld.weld`.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--index", type=int, default=0)
    ap.add_argument("--seed", type=int, default=2468)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--substeps", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=4)
    args = ap.parse_args()
    import tasks.env  # noqa: F401  (WARP_CACHE_PATH -> the checkout's .state/warp)

    import warp as wp

    wp.config.quiet = True
    wp.init()
    wp.set_device("cpu")
    import newton
    from newton import Mesh
    from newton.solvers import style3d

    from garmage.simulate.weld import weld
    from garmage.synthetic import generate_garment
    from garmage.synthetic.body import get_body

    t0 = time.perf_counter()
    g = generate_garment(args.index, args.seed)
    t_gen = time.perf_counter() - t0
    t_w = time.perf_counter()
    mesh = weld(g)  # vectorised: connected components of the stitch graph, 2D winding fixed
    t_weld = time.perf_counter() - t_w
    xyz, faces, uv, uv_faces = mesh.particles, mesh.faces, mesh.uv, mesh.uv_faces
    body = get_body()
    t1 = time.perf_counter()
    builder = newton.ModelBuilder(up_axis=newton.Axis.Y)
    newton.solvers.SolverStyle3D.register_custom_attributes(builder)
    style3d.add_cloth_mesh(builder, pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), vel=wp.vec3(0.0, 0.0, 0.0),
                           panel_verts=uv.tolist(), panel_indices=uv_faces.ravel().tolist(),
                           vertices=xyz.tolist(), indices=faces.ravel().tolist(), density=0.3, scale=1.0,
                           particle_radius=3.0e-3, tri_aniso_ke=wp.vec3(1.0e2, 1.0e2, 1.0e1),
                           edge_aniso_ke=wp.vec3(2.0e-5, 1.0e-5, 5.0e-6))
    builder.add_shape_mesh(body=-1, mesh=Mesh(np.asarray(body.vertices, np.float32),
                                              np.asarray(body.faces, np.int32).ravel()))
    model = builder.finalize(device="cpu")
    model.soft_contact_ke, model.soft_contact_kd, model.soft_contact_mu = 1.0e1, 1.0e-5, 0.2
    model.set_gravity((0.0, -9.81, 0.0))
    solver = newton.solvers.SolverStyle3D(model=model, config=newton.solvers.SolverStyle3D.Config(
        iterations=args.iterations))
    s0, s1, control = model.state(), model.state(), model.control()
    pipeline = newton.CollisionPipeline(model)
    contacts = pipeline.contacts()
    t_build = time.perf_counter() - t1
    dt = 1.0 / 60 / args.substeps

    def frame():
        nonlocal s0, s1
        pipeline.collide(s0, contacts)
        for _ in range(args.substeps):
            s0.clear_forces()
            solver.step(s0, s1, control, contacts, dt)
            s0, s1 = s1, s0

    t2 = time.perf_counter()
    frame()
    wp.synchronize()
    t_first = time.perf_counter() - t2
    t3 = time.perf_counter()
    for _ in range(args.frames):
        frame()
    wp.synchronize()
    per_frame = (time.perf_counter() - t3) / args.frames
    q = s0.particle_q.numpy()
    moved = float(np.linalg.norm(q - xyz, axis=1).max())
    print(json.dumps({
        "garment": g.id, "category": g.meta.category, "panels": len(g.panels),
        "vertices_unwelded": int(g.n_vertices), "particles": int(len(xyz)), "triangles": int(len(faces)),
        "generate_s": t_gen, "weld_s": t_weld, "build_s": t_build, "first_frame_s_incl_compile": t_first,
        "seconds_per_frame": per_frame, "substeps": args.substeps, "iterations": args.iterations,
        "seconds_per_simulated_second": per_frame * 60,
        "max_displacement_m_after": moved, "frames_timed": args.frames, "device": "cpu",
        "threads_note": "warp CPU kernels run single-threaded",
    }, indent=1))


if __name__ == "__main__":
    main()
