"""Raw sewing pattern -> garment, and progressive editing (paper §6), on the trained generator.

Both run :class:`stages.generate.GarmentGenerator`'s sampler with inpainting (:mod:`models.inpaint`):

* :func:`pattern_garments` — a :class:`garmage.io.flat_pattern.FlatPattern` (GarmentCode JSON, GarmageSet
  OBJ ``vt``, DXF-AAMA): D and the silhouette of each panel from the pattern
  (:func:`garmage.pattern_raster.rasterize_pattern`), Z₀ from the VAE on the silhouette alone, the DiT
  generates B only (optionally guided by a prompt; without one the unconditional branch), the VAE decodes
  Z₀ into the geometry images. Panel ``i`` of the result is panel ``i`` of the pattern.
* the *pattern DiT* (our addition, :func:`finetune_known`, :func:`save_pattern_dit`): the DiT fine-tuned
  for B given clean D and Z (:class:`models.inpaint.KnownDiTLoss`); a checkpoint folder whose
  ``generator.json`` says ``"pattern_known": "clean"`` is sampled that way, by :func:`pattern_garments` and
  :func:`edit_garment` alike (fine-tuned with caption conditions and editing masks too, see
  :func:`finetune_known`).
* :func:`edit_garment` — a garment's tokens and a new prompt: the kept panels (given, or the paper's
  similarity rule) are known, the rest is regenerated.

``garmage generate --pattern F --out DIR [--prompt ...]`` and ``garmage edit --garment G.npz --prompt ...
[--keep 0,3] --out DIR`` (:mod:`cli.main`) write, per garment, what ``garmage generate`` writes
(:func:`stages.generate.write_garment`: ``garmage.npz``, ``tokens.npz``, ``preview.png``) plus ``index.json``.
Stitches: ``garmage stitch --input DIR/<garment>/garmage.npz`` (GarmageJigsaw) as for any Garmage.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from stages.generate import DEFAULT_FORMATS, GarmentGenerator, batches, slug, write_garment

__all__ = ["PatternResult", "pattern_garments", "garment_tokens", "edit_garment", "write_pattern_outputs",
           "write_edit_outputs", "parse_keep"]


@dataclass
class PatternResult:
    """Garments from one pattern: ``garments`` (as :meth:`GarmentGenerator.to_garments`), the pattern's D and
    silhouettes (``raster``), and the Z₀ of the silhouettes ``(P, 64)``."""

    garments: list[dict[str, np.ndarray]]
    raster: Any
    latents: np.ndarray


def pattern_garments(gen: GarmentGenerator, pattern, prompt: str | None = None, *, n: int = 1, seed: int = 0,
                     steps: int = 50, guidance: float = 2.0, sampler: str = "ddim") -> PatternResult:
    """``n`` garments for a flat pattern (see the module docstring); one generator seeded ``seed``."""
    import torch

    from garmage.pattern_raster import rasterize_pattern
    from models.inpaint import pattern_known, silhouette_latents

    N = int(gen.gen["max_panels"])
    if len(pattern.panels) > N:
        raise ValueError(f"{pattern.source or pattern.id}: {len(pattern.panels)} panels, the DiT takes at most {N}")
    R = int(gen.vae.config.resolution)
    raster = rasterize_pattern(pattern, resolution=R)
    z = silhouette_latents(gen.vae, raster.alpha)                                      # (P, 64)
    known, mask = pattern_known(raster.dims, z, gen.stats, N)                          # (N, 72) each
    cond = cond_mask = None
    clean = gen.gen.get("pattern_known") == "clean"
    if prompt:
        emb = gen.encode([prompt])
        cond, cond_mask = emb.tokens, emb.mask
    with torch.no_grad():
        if clean:   # a pattern DiT (finetune_known): the known D, Z given clean at every step
            toks = _clean_sample(gen, known, mask, n, cond, cond_mask, seed, steps, guidance if prompt else 1.0)
        else:
            toks = gen.sample_tokens(cond, cond_mask, n, seed=seed, steps=steps,
                                     guidance=guidance if prompt else 1.0, sampler=sampler, known=known,
                                     known_mask=mask)
        keep = torch.zeros(n, N, dtype=torch.bool)
        keep[:, :len(pattern.panels)] = True
        gs = gen.to_garments(toks, keep=keep)
    return PatternResult(gs, raster, z.numpy())


def _clean_sample(gen: GarmentGenerator, known, mask, n: int, cond, cond_mask, seed: int, steps: int, guidance: float):
    """DDIM with the known entries given clean at every step (a checkpoint of :func:`save_pattern_dit`)."""
    import torch

    from models.diffusion import Diffusion, DiffusionConfig
    from models.inpaint import repaint_sample

    return repaint_sample(Diffusion(DiffusionConfig(**gen.gen["diffusion"])), gen.model, known, mask, n, cond=cond,
                          cond_mask=cond_mask, steps=steps, guidance=guidance,
                          generator=torch.Generator().manual_seed(int(seed)), clip=float(gen.gen["clip"]),
                          renoise=False)


def garment_tokens(gen: GarmentGenerator, garmage_path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """A garment's normalised tokens ``(N, 72)`` float32 and real-slot mask ``(N,)`` bool: from the
    ``tokens.npz`` beside a generated ``garmage.npz`` when there is one (exact), else encoded like the
    ``encode`` stage (D, B from the Garmage, Z from the VAE on its images)."""
    import torch

    from garmage.garmage_image import load_garmage
    from models.inpaint import garmage_latents, raw_tokens

    path = Path(garmage_path)
    g = load_garmage(path)                           # checked (garmage.io.garmage_npz) even when tokens.npz is used
    side = path.parent / "tokens.npz"
    N = int(gen.gen["max_panels"])
    if side.is_file():
        with np.load(side, allow_pickle=False) as t:
            tok, keep = np.asarray(t["tokens"], np.float32), np.asarray(t["keep"], bool)
        if tok.shape == (N, 72) and keep.shape == (N,) and np.isfinite(tok).all() and int(keep.sum()) == g.n_panels:
            return tok, keep
    if g.n_panels > N:
        raise ValueError(f"{path}: {g.n_panels} panels, the DiT takes at most {N}")
    if g.resolution != int(gen.vae.config.resolution):
        raise ValueError(f"{path}: a {g.resolution}² Garmage, the VAE takes {int(gen.vae.config.resolution)}²")
    raw = raw_tokens(g.dims, g.bbox, garmage_latents(gen.vae, g.images), N)
    keep = np.zeros(N, bool)
    keep[:g.n_panels] = True
    return gen.stats.normalise(raw).float().numpy(), keep


def edit_garment(gen: GarmentGenerator, tokens: np.ndarray, real: np.ndarray, prompt: str, *,
                 keep: Sequence[int] | None = None, tol: float = 0.05, seed: int = 0, steps: int = 50,
                 guidance: float = 2.0, sampler: str = "ddim") -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Edit a garment (normalised ``tokens (N, 72)``, real slots ``real (N,)``) towards ``prompt``.

    keep : indices of the garment's panels (0 .. P-1, in slot order) to keep; None = the paper's rule
        (:func:`models.inpaint.similar_panels` against a fresh sample for the prompt, within ``tol`` m).
    Returns the edited garment (:meth:`GarmentGenerator.to_garments`) and the kept slots ``(N,)`` bool.
    """
    import torch

    from models.inpaint import panel_known, similar_panels

    tok = torch.as_tensor(tokens, dtype=torch.float32)
    slots = np.flatnonzero(real)
    emb = gen.encode([prompt])
    kept = np.zeros(len(tok), bool)
    if keep is None:
        with torch.no_grad():
            fresh = gen.sample_tokens(emb.tokens, emb.mask, 1, seed=seed, steps=steps, guidance=guidance,
                                      sampler=sampler)
        fg = gen.to_garments(fresh)[0]
        old = gen.stats.denormalise(tok.double()).numpy()[slots, :8]
        new = fg["raw"][fg["keep"], :8]
        kept[slots[similar_panels(old, new, tol)]] = True
    else:
        idx = np.asarray(list(keep), np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= len(slots)):
            raise ValueError(f"--keep: panel indices must be in [0, {len(slots) - 1}], got {list(keep)}")
        kept[slots[idx]] = True
    known, mask = panel_known(tok, kept)
    with torch.no_grad():
        if gen.gen.get("pattern_known") == "clean":       # an inpainting-tuned DiT: kept panels given clean
            out = _clean_sample(gen, known, mask, 1, emb.tokens, emb.mask, seed, steps, guidance)
        else:
            out = gen.sample_tokens(emb.tokens, emb.mask, 1, seed=seed, steps=steps, guidance=guidance,
                                    sampler=sampler, known=known, known_mask=mask)
        k = None
        if kept.any():  # kept panels stay panels whatever the latent-variance rule says of them
            from models.dit import keep_mask

            k = keep_mask(out.double(), gen.stats, latent_var=float(gen.gen["latent_var"])) | torch.from_numpy(kept)
        g = gen.to_garments(out, keep=k)[0]
    return g, kept


def parse_keep(text: str | None) -> list[int] | None:
    """``"0,3,4"`` -> [0, 3, 4]; None or "" -> None (the similarity rule); ValueError with one line otherwise."""
    if text is None or not text.strip():
        return None
    try:
        return sorted({int(t) for t in text.split(",") if t.strip()})
    except ValueError:
        raise ValueError(f"--keep: expected comma-separated panel indices, got {text!r}") from None


def write_pattern_outputs(folder: Path, gen: GarmentGenerator, pattern, prompt: str | None, n: int, seed: int,
                          steps: int, guidance: float, sampler: str = "ddim", stitcher=None, export=None,
                          formats: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Garments for one pattern into ``folder/<garment>/`` (as ``garmage generate``: stitched by ``stitcher``,
    post-processed by ``export``); the ``index.json`` items."""
    formats = tuple(formats) if formats is not None else DEFAULT_FORMATS
    items = []
    text = prompt or pattern.caption or pattern.category
    for k0, count, bseed in batches(n, seed):        # written batch by batch: memory bounded in n
        res = pattern_garments(gen, pattern, prompt, n=count, seed=bseed, steps=steps, guidance=guidance,
                               sampler=sampler)
        items += _pattern_items(folder, gen, pattern, prompt, text, seed, k0, res.garments, stitcher, export, formats,
                                steps, guidance, sampler)
    return items


def _pattern_items(folder, gen, pattern, prompt, text, seed, k0, garments, stitcher, export, formats, steps, guidance,
                   sampler) -> list[dict[str, Any]]:
    items = []
    for j, g in enumerate(garments):
        k = k0 + j
        gid = f"{slug(pattern.id)}-s{seed}-{k}"
        info = write_garment(folder, g, gid, text, seed, k, stitcher, export, formats, steps=steps,
                             guidance=guidance, sampler=sampler, pattern=pattern.source or pattern.id,
                             pattern_panels=[p.id for p in pattern.panels], pattern_labels=pattern.labels,
                             prompted=bool(prompt))
        items.append({"id": gid, "prompt": prompt or "", "pattern": pattern.source or pattern.id, "seed": int(seed),
                      "sample": k, "panels": int(len(g["images"])), **info})
    return items


def write_edit_outputs(folder: Path, gen: GarmentGenerator, garmage_path: str | os.PathLike, prompt: str,
                       keep: Sequence[int] | None, seed: int, steps: int, guidance: float, tol: float = 0.05,
                       sampler: str = "ddim", stitcher=None, export=None,
                       formats: Sequence[str] | None = None) -> dict[str, Any]:
    """The edited garment into ``folder/<garment>/`` (stitched by ``stitcher``, post-processed by ``export``);
    its ``index.json`` item (with the kept panels)."""
    formats = tuple(formats) if formats is not None else DEFAULT_FORMATS
    tok, real = garment_tokens(gen, garmage_path)
    g, kept = edit_garment(gen, tok, real, prompt, keep=keep, tol=tol, seed=seed, steps=steps, guidance=guidance,
                           sampler=sampler)
    slots = np.flatnonzero(real)
    kept_idx = [int(i) for i in np.flatnonzero(kept[slots])]
    src = Path(garmage_path)
    gid = f"{slug(src.parent.name if src.name == 'garmage.npz' else src.stem)}-edit-{slug(prompt, 24)}-s{seed}"
    info = write_garment(folder, g, gid, prompt, seed, 0, stitcher, export, formats, steps=steps,
                         guidance=guidance, sampler=sampler, edited_from=str(src), kept_panels=kept_idx,
                         keep_rule="given" if keep is not None else f"similar D+B within {tol} m")
    return {"id": gid, "prompt": prompt, "edited_from": str(src), "seed": int(seed), "kept_panels": kept_idx,
            "panels": int(len(g["images"])), **info}


# ------------------------------------------------------------------ the pattern DiT (our addition)


def known_training_data(gen: GarmentGenerator, garments, cond: np.ndarray | None = None,
                        cond_mask: np.ndarray | None = None) -> dict[str, Any]:
    """Tensors for :class:`models.inpaint.KnownTokenBatch` from garments ``[(dims (P, 2), bbox (P, 6), images
    (P, R, R, 4)), ...]``: ``tokens`` (full Z), ``sil`` (silhouette Z₀), ``known_mask`` (the pattern mask),
    all (G, N, 72), ``real`` (G, N) bool, and ``cond`` (G, V, L, C) / ``cond_mask`` (G, V, L) when given."""
    import torch

    from models.inpaint import garmage_latents, pattern_known, raw_tokens, silhouette_latents

    N = int(gen.gen["max_panels"])
    T, S, K, M = [], [], [], []
    for dims, bbox, images in garments:
        dims, bbox, images = dims[:N], bbox[:N], images[:N]
        zs = silhouette_latents(gen.vae, images[..., 3])
        T.append(gen.stats.normalise(raw_tokens(dims, bbox, garmage_latents(gen.vae, images), N)).float())
        S.append(gen.stats.normalise(raw_tokens(dims, bbox, zs, N)).float())
        K.append(pattern_known(dims, zs, gen.stats, N)[1])
        M.append(torch.arange(N) < len(dims))
    out = {"tokens": torch.stack(T), "sil": torch.stack(S), "known_mask": torch.stack(K), "real": torch.stack(M),
           "cond": None if cond is None else torch.as_tensor(np.asarray(cond, np.float32)),
           "cond_mask": None if cond_mask is None else torch.as_tensor(np.asarray(cond_mask, bool))}
    return out


def dataset_training_data(gen: GarmentGenerator, garmages_dir: str | os.PathLike, text_dir: str | os.PathLike | None,
                          split: str = "train") -> dict[str, Any]:
    """:func:`known_training_data` of a Garmage dataset's ``split``, with the ``embed_text`` caption variants
    (``text_dir/captions.npz``, aligned by garment id) when ``text_dir`` is given."""
    from garmage.shards import GarmageDataset

    ds = GarmageDataset(garmages_dir)
    ids, garments = [], []
    for gid, a in ds.iter_arrays(split, names=["dims", "bbox", "images"]):
        ids.append(gid)
        garments.append((a["dims"], a["bbox"], a["images"]))
    if not ids:
        raise ValueError(f"{garmages_dir}: split {split!r} holds no garments")
    cond = cond_mask = None
    if text_dir is not None:
        from stages.embed_text import load_captions

        cap = load_captions(text_dir)
        where = {g: i for i, g in enumerate(cap["ids"].tolist())}
        miss = [g for g in ids if g not in where]
        if miss:
            raise ValueError(f"{Path(text_dir) / 'captions.npz'}: no caption for {len(miss)} garment(s), e.g. {miss[0]!r}")
        idx = np.array([where[g] for g in ids])
        cond = np.swapaxes(cap["tokens"][:, idx], 0, 1)                                # (G, V, L, C)
        cond_mask = np.swapaxes(cap["mask"][:, idx], 0, 1)
    return known_training_data(gen, garments, cond, cond_mask)


def finetune_known(gen: GarmentGenerator, data: dict[str, Any], cfg, *, sil_prob: float = 0.5,
                   edit_prob: float = 0.5, warn=None):
    """A copy of ``gen.model`` fine-tuned by :class:`models.inpaint.KnownDiTLoss` on ``data``
    (:func:`known_training_data`) under ``cfg`` (:class:`models.train.TrainConfig`); returns (model, result).
    ``edit_prob`` is the share of editing masks (0 without conditions: editing needs the new prompt).
    ``warn`` gets the loop's one-line notices (e.g. the clock cutting the planned steps)."""
    import copy

    import torch

    from models.diffusion import DiffusionConfig
    from models.inpaint import KnownDiTLoss, KnownTokenBatch
    from models.train import EpochBatches, train

    T, S, K, M, C, CM = (data[k] for k in ("tokens", "sil", "known_mask", "real", "cond", "cond_mask"))

    def make(idx: np.ndarray) -> KnownTokenBatch:
        i = torch.from_numpy(idx)
        return KnownTokenBatch(T[i], M[i], None if C is None else C[i], None if CM is None else CM[i],
                               sil=S[i], known_mask=K[i])

    model = copy.deepcopy(gen.model).train()
    loss = KnownDiTLoss(DiffusionConfig(**gen.gen["diffusion"]), sil_prob, edit_prob if C is not None else 0.0)
    res = train(model, loss, EpochBatches(len(T), min(cfg.batch_size, len(T)), make, seed=cfg.seed), cfg, warn=warn)
    return model.eval(), res


def save_pattern_dit(gen: GarmentGenerator, model, dit_dir: str | os.PathLike, out_dir: str | os.PathLike,
                     info: dict[str, Any]) -> Path:
    """``out_dir``: the ``dit_dir`` checkpoint folder with the fine-tuned weights and ``generator.json`` saying
    ``"pattern_known": "clean"`` (:func:`pattern_garments` then gives the known values clean, not re-noised)."""
    import shutil

    import torch

    from garmage.io.atomic import atomic_write_json
    from stages.common import staged_output

    with staged_output(out_dir) as tmp:
        for f in ("config.json", "stats.json", "text.json"):
            shutil.copy2(Path(dit_dir) / f, tmp / f)
        torch.save(model.state_dict(), tmp / "model.pt")
        atomic_write_json(tmp / "generator.json", {**gen.gen, "pattern_known": "clean", "finetune": info})
    return Path(out_dir)


def pattern_metrics(gen: GarmentGenerator, garmages_dir: str | os.PathLike, *, splits: Sequence[str] = ("val", "test"),
                    limit: int = 16, steps: int = 25, seed: int = 0, points: int = 2000) -> dict[str, float]:
    """Pattern -> garment on held-out Garmages (D and the silhouettes read from the Garmage itself, which is
    bit-identical to rasterizing its pattern): 3D Chamfer (mm, ``garmage.metrics.chamfer_distance`` on
    ``points`` points) of the decoded garment to the ground truth, and per-panel bbox centre / half-extent
    errors (mm), without a prompt, over the first ``limit`` garments (0 = all)."""
    import torch

    from garmage.decode import image_points
    from garmage.garmage_image import INSIDE, TOUCHED
    from garmage.generation_metrics import panel_points
    from garmage.metrics import chamfer_distance
    from garmage.shards import GarmageDataset
    from models.inpaint import pattern_known, silhouette_latents

    ds = GarmageDataset(garmages_dir)
    N = int(gen.gen["max_panels"])
    rng = np.random.default_rng(seed)
    cd, ce, se = [], [], []
    k = 0
    for split in splits:
        for gid, a in ds.iter_arrays(split, names=["images", "bbox", "dims"]):
            if limit and k >= limit:
                break
            P = min(len(a["dims"]), N)
            known, mask = pattern_known(a["dims"][:P], silhouette_latents(gen.vae, a["images"][:P, ..., 3]), gen.stats, N)
            with torch.no_grad():
                toks = gen.sample_tokens(None, None, 1, seed=seed + k, steps=steps, guidance=1.0, known=known,
                                         known_mask=mask)
                keep = torch.zeros(1, N, dtype=torch.bool)
                keep[:, :P] = True
                g = gen.to_garments(toks, keep=keep)[0]
            gt = [image_points(im, bb, threshold=TOUCHED) for im, bb in zip(a["images"][:P], a["bbox"][:P])]
            pr = [image_points(im, bb, threshold=INSIDE) for im, bb in zip(g["images"], g["bbox"])]
            pa, pb = panel_points(pr, points, rng), panel_points(gt, points, rng)
            cd.append(1e3 * chamfer_distance(pa if len(pa) else np.zeros((1, 3)), pb))
            ce.append(1e3 * float(np.linalg.norm(g["bbox"][:, :3] - a["bbox"][:P, :3], axis=1).mean()))
            se.append(1e3 * float(np.linalg.norm(g["bbox"][:, 3:] - a["bbox"][:P, 3:], axis=1).mean()))
            k += 1
    if not cd:
        return {}
    return {"pattern_chamfer_mm": float(np.mean(cd)), "pattern_centre_mm": float(np.mean(ce)),
            "pattern_half_extent_mm": float(np.mean(se)), "pattern_garments": float(len(cd))}
