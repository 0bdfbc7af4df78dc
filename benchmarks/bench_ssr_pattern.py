"""Drape check (SSR) of raw-pattern outputs: flat sewing pattern -> garment (paper §6) -> newton drape.

For each flat pattern — the held-out garments' GarmageSet OBJs read by their ``vt`` alone (no 3D enters),
the same patterns written to and read back from DXF-AAMA, and the embedded GarmentCode samples
(``garmage/data/garmentcode``, out of the corpus' distribution) — the product path of ``garmage generate
--pattern F``: D and silhouettes from the pattern, B from the DiT (the pattern DiT of ``garmage pattern-dit``
with ``--pattern-dit``), decode, the Jigsaw's predicted stitches, post-processing to ``garment.obj``. Each
garment is then coarsened to the drape check's particle distance (:func:`garmage.simulate.remesh.coarsen`,
as the ``simulate`` stage does for generated garments) and draped with newton's Style3D solver from
(a) the generated 3D and (b) the rigid placement of the same panels (:mod:`garmage.simulate`), with the
success checks of :mod:`garmage.simulate.checks`. Prints one JSON line per drape and the summary: SSR per
source and start, the failed checks, particles and seconds per garment; ``--out`` also keeps the garments
and before / after pictures of the first ``--previews`` drapes.

Run: ``PYTHONPATH=. python benchmarks/bench_ssr_pattern.py --art ART [--pattern-dit DIR] [--garments 20]``
(``ART`` holds ``checkpoints/{dit,vae,jigsaw}`` and ``data/{garmages,garments}`` of a ``dvc repro``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import tasks.env  # noqa: F401  (WARP_CACHE_PATH -> the checkout's .state/warp)
from benchmarks._emit import Report

GARMENTCODE = Path(__file__).resolve().parents[1] / "garmage" / "data" / "garmentcode"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--art", default=".", help="folder with checkpoints/ and data/ of a dvc repro")
    ap.add_argument("--pattern-dit", default="", help="a pattern DiT folder (garmage pattern-dit); default ART/checkpoints/dit")
    ap.add_argument("--garments", type=int, default=20, help="held-out patterns (test, then val)")
    ap.add_argument("--dxf", type=int, default=4, help="of those, how many also go through DXF-AAMA")
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--particle-distance", type=float, default=0.03)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--inits", default="garmage,rigid")
    ap.add_argument("--previews", type=int, default=6)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--out", default="", help="keep the garments, previews and report.json here")
    args = ap.parse_args()

    import torch

    from garmage.export import ExportConfig, parse_formats
    from garmage.io.dxf import write_dxf
    from garmage.io.flat_pattern import read_flat_pattern
    from garmage.io.obj import read_obj
    from garmage.shards import GarmageDataset
    from garmage.simulate import SolverSettings, simulate_garment, ssr
    from garmage.simulate.remesh import coarsen
    from garmage.synthetic.body import get_body
    from stages.generate import GarmentGenerator, Stitcher
    from stages.pattern import write_pattern_outputs
    from stages.simulate import _preview

    if args.threads:
        torch.set_num_threads(args.threads)
    art = Path(args.art)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_ssr_pattern-"))
    out.mkdir(parents=True, exist_ok=True)
    rep = Report()
    t0 = time.perf_counter()
    gen = GarmentGenerator.from_dirs(Path(args.pattern_dit) if args.pattern_dit else art / "checkpoints/dit",
                                     art / "checkpoints/vae")
    stitcher = Stitcher.from_dir(art / "checkpoints/jigsaw")
    export = ExportConfig(particle_distance=0.01, min_angle=25.0, alpha="soft")
    formats = parse_formats("obj,npz")
    ds = GarmageDataset(art / "data/garmages")
    held = (ds.ids("test") + ds.ids("val"))[:args.garments]
    sources: list[tuple[str, str, Path]] = [("heldout_obj_vt", gid, art / "data/garments/raw" / f"{gid}.obj")
                                            for gid in held]
    dxf_dir = out / "dxf"
    dxf_dir.mkdir(exist_ok=True)
    for gid in held[:args.dxf]:
        write_dxf(read_flat_pattern(art / "data/garments/raw" / f"{gid}.obj"), dxf_dir / f"{gid}.dxf")
        sources.append(("heldout_dxf", gid, dxf_dir / f"{gid}.dxf"))
    sources += [("garmentcode", p.stem, p) for p in sorted(GARMENTCODE.glob("*.json"))]
    rep["setup"] = {"patterns": len(sources), "held_out": len(held), "pattern_dit": bool(args.pattern_dit),
                    "seconds": round(time.perf_counter() - t0, 1)}

    body = get_body()
    settings = SolverSettings(frames=args.frames)
    inits = tuple(x for x in args.inits.split(",") if x)
    rows: list[dict] = []
    failures: list[dict] = []
    shown = 0
    for kind, name, path in sources:
        a = time.perf_counter()
        folder = out / "garments" / kind
        try:
            pattern = read_flat_pattern(path)
            items = write_pattern_outputs(folder, gen, pattern, None, 1, args.seed, args.steps, 1.0,
                                          stitcher=stitcher, export=export, formats=formats)
        except (ValueError, OSError, RuntimeError) as e:
            failures.append({"source": kind, "pattern": name, "stage": "generate", "error": str(e)[:300]})
            continue
        t_gen = time.perf_counter() - a
        for it in items:
            obj = folder / it["id"] / "garment.obj"
            if it.get("error") or not obj.is_file():
                failures.append({"source": kind, "pattern": name, "stage": "export", "error": str(it.get("error"))[:300]})
                continue
            try:
                g = coarsen(read_obj(obj), args.particle_distance, 25.0)
                results = [simulate_garment(g, init, body=body, settings=settings) for init in inits]
            except (ValueError, RuntimeError, AttributeError) as e:
                failures.append({"source": kind, "pattern": name, "stage": "simulate", "error": str(e)[:300]})
                continue
            for init, r in zip(inits, results):
                s = r.summary()
                row = {"source": kind, "pattern": name, "garment": it["id"], "init": init,
                       "panels": int(it["panels"]), "particles": s["particles"], "success": s["success"],
                       "failed": s["failed"], "generate_s": round(t_gen, 3),
                       "simulate_s": s["seconds"]["simulate_s"], "total_s": s["seconds"]["total_s"]}
                rows.append(row)
                print(json.dumps(row), flush=True)
            if shown < args.previews:
                (out / "previews").mkdir(exist_ok=True)
                _preview(results, out / "previews" / f"{kind}-{name}.png")
                shown += 1

    summary: dict = {}
    for kind in dict.fromkeys(k for k, _, _ in sources):
        for init in inits:
            sel = [r for r in rows if r["source"] == kind and r["init"] == init]
            if not sel:
                continue
            summary[f"{kind}/{init}"] = {
                "garments": len(sel), "ssr": round(ssr(sel), 4),
                "failed_checks": {c: int(sum(c in r["failed"] for r in sel))
                                  for c in ("penetration", "seams", "slide", "self_intersection", "finite")},
                "particles_mean": round(float(np.mean([r["particles"] for r in sel])), 1),
                "simulate_s_mean": round(float(np.mean([r["simulate_s"] for r in sel])), 2)}
    rep["ssr"] = summary
    rep["failures"] = failures
    rep["seconds"] = round(time.perf_counter() - t0, 1)
    (out / "report.json").write_text(json.dumps({"rows": rows, **rep}, indent=1, default=float))
    print(json.dumps({"out": str(out)}))


if __name__ == "__main__":
    main()
