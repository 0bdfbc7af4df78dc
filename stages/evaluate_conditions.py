"""Sketch- and point-cloud-conditioned generation, scored for ``evaluate`` (key ``conditions`` of its report).

For every held-out garment (the ``evaluate`` reference set: val + test) its front sketch (view 0, the raw
render, prepared exactly as a user's PNG) and its point cloud (prepared as a user's ``.ply``) are encoded
by the DiT folder's own encoders, and one garment is generated from that condition alone (guidance
``guidance``, seed ``seed``). Per condition:

* the generation metrics of the text path (Chamfer MMD ×1e-3 / COV % / occupancy JSD vs the reference set);
* **fidelity**: Chamfer (mm, symmetric mean of nearest distances, :func:`garmage.metrics.chamfer_distance`)
  of each generated garment to the garment its sketch / points came from, mean and median, against
  - ``unconditional``: the same DiT with no condition (the level of "any plausible garment");
  - ``retrieval``: the training garment whose tokens from the *same encoder* are nearest (cosine of the
    mean token) — what the encoder alone knows, without generation.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["evaluate_conditions", "chamfer_mm"]


def chamfer_mm(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance in millimetres of two (n, 3) point sets in metres (nan if one is empty)."""
    from garmage.metrics import chamfer_distance

    if len(a) == 0 or len(b) == 0:
        return float("nan")
    return 1e3 * chamfer_distance(a, b)


def _inputs(garmages_dir, splits) -> tuple[list[str], list[np.ndarray], list[np.ndarray]]:
    from garmage.shards import GarmageDataset

    ds = GarmageDataset(garmages_dir)
    ids, sk, pc = [], [], []
    for split in splits:
        for gid, a in ds.iter_arrays(split, names=["sketch_images", "pc_points"]):
            ids.append(gid)
            sk.append(a["sketch_images"][0] if "sketch_images" in a and len(a["sketch_images"]) else None)
            pc.append(np.asarray(a["pc_points"]) if "pc_points" in a else None)
    return ids, sk, pc


def _tokens(gen, name: str, items: list[Any]) -> np.ndarray:
    """(n, L, C) tokens of raw sketches / clouds through the generator's encoder (batched)."""
    from models.point_encoder import prepare_points
    from models.sketch_encoder import prepare_sketch

    enc, info = gen._cond_encoder(name)
    if name == "sketch":
        ink = np.stack([prepare_sketch(x, int(info["size"]), float(info["fill"]), int(info["line_px"])) for x in items])
        return enc.encode(ink)
    n = int(info["n_points"])
    pts = [prepare_points(x, n) for x in items]
    m = min(len(p) for p in pts)
    return enc.encode(np.stack([p[:m] for p in pts]))


def evaluate_conditions(gen, garmages_dir, ref: list[dict[str, Any]], train: list[dict[str, Any]],
                        ref_pts: list[np.ndarray], box: tuple[np.ndarray, np.ndarray], ref_occ: np.ndarray, *,
                        points: int, grid: int, steps: int, guidance: float, seed: int,
                        garments: int = 0) -> dict[str, Any]:
    """Per condition (sketch, points) the generation metrics and the fidelity table (module docstring).

    ref / train : ``evaluate``'s garments (``id``, ``panels``); ref_pts : (points, 3) per reference garment;
    box, ref_occ : the JSD grid's box and the reference occupancy. garments : condition only the first this
    many reference garments (evenly spread over the reference order; 0 = all). Returns ``{}`` for a DiT without these
    conditions, else ``{name: {...}, "seconds": s}``.
    """
    import time

    import torch

    from garmage import generation_metrics as gm
    from models.conditions import pack_conditions
    from stages.evaluate import _generated_panels

    conds = [c for c in ("sketch", "points") if c in gen.conditions and gen.segments]
    if not conds:
        return {}
    t0 = time.perf_counter()
    ref_ids, ref_sk, ref_pc = _inputs(garmages_dir, ("val", "test"))
    tr_ids, tr_sk, tr_pc = _inputs(garmages_dir, ("train",))
    where = {g: i for i, g in enumerate(ref_ids)}
    twhere = {g: i for i, g in enumerate(tr_ids)}
    pick = [j for j, r in enumerate(ref) if r["id"] in where]
    if garments and len(pick) > garments:
        pick = [pick[int(k)] for k in np.linspace(0, len(pick) - 1, garments).round().astype(int)]
    rows = [where[ref[j]["id"]] for j in pick]
    trows = [twhere[t["id"]] for t in train if t["id"] in twhere]
    rng = np.random.default_rng([seed, 31])
    src_pts = [ref_pts[j] for j in pick]
    n = len(rows)
    if n == 0 or not trows:
        return {"skipped": "no held-out (val/test) or training garments with sketches and point clouds"}
    out: dict[str, Any] = {}
    with torch.no_grad():
        unc = gen.to_garments(gen.sample_tokens(None, None, n, seed=seed + 50, steps=steps, guidance=1.0))
    unc_pts = [gm.panel_points(_generated_panels(g), points, rng) for g in unc]
    for name in conds:
        raw = ref_sk if name == "sketch" else ref_pc
        traw = tr_sk if name == "sketch" else tr_pc
        if any(raw[i] is None for i in rows) or any(traw[i] is None for i in trows):
            out[name] = {"skipped": f"the dataset has no {name} for every garment"}
            continue
        tok = _tokens(gen, name, [raw[i] for i in rows])                            # (n, L, C)
        ttok = _tokens(gen, name, [traw[i] for i in trows])                         # (T, L, C)
        cond, mask = pack_conditions(gen.segments, {name: torch.from_numpy(tok)}, n)
        with torch.no_grad():
            gs = gen.to_garments(gen.sample_tokens(cond, mask, n, seed=seed, steps=steps, guidance=guidance))
        g_pts = [gm.panel_points(_generated_panels(g), points, rng) for g in gs]
        a = tok.mean(1)
        b = ttok.mean(1)
        a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
        b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
        nearest = (a @ b.T).argmax(1)                                               # (n,) into trows
        tr_by_row = {twhere[t["id"]]: t for t in train if t["id"] in twhere}
        ret_pts = [gm.panel_points(tr_by_row[trows[k]]["panels"], points, rng) for k in nearest]
        fid = {k: [chamfer_mm(p, s) for p, s in zip(v, src_pts)]
               for k, v in (("generated", g_pts), ("unconditional", unc_pts), ("retrieval", ret_pts))}
        ok = [c if len(c) else np.zeros((1, 3)) for c in g_pts]
        mmd, cov = gm.mmd_cov_nearest(ok, ref_pts)
        row = {f"chamfer_mm_{k}": float(np.nanmean(v)) for k, v in fid.items()}
        row.update({f"chamfer_mm_{k}_median": float(np.nanmedian(v)) for k, v in fid.items()})
        row.update({"mmd": mmd * 1e3, "cov": cov * 100, "jsd": gm.jsd(gm.occupancy(ok, *box, grid), ref_occ),
                    "garments": float(n),
                    "beats_unconditional": float(row["chamfer_mm_generated"] < row["chamfer_mm_unconditional"]),
                    "beats_retrieval": float(row["chamfer_mm_generated"] < row["chamfer_mm_retrieval"])})
        out[name] = row
    out["seconds"] = time.perf_counter() - t0
    return out
