"""Small synthetic garments shared by the Garmage tests (imported by ``test_*.py``; not a test module)."""

from __future__ import annotations

import numpy as np

from garmage.garment import Garment, GarmentMeta, Panel


def curved_panel(pid, label, size=(0.4, 0.55), n=(13, 17), offset=(0.0, 1.0, 0.12), bulge=0.06, warp_deg=90.0,
                 cut=True, flat=False):
    """A grid panel (optionally with a curved neckline cut), 3D bent into a cylinder-like arc.

    ``warp_deg`` = direction of the warp in the 2D frame (90 = +v); the 2D pattern is built warp-up and
    rotated by ``warp_deg - 90`` so the rasterizer has to undo it.
    """
    w, h = size
    xs, ys = np.meshgrid(np.linspace(0, w, n[0]), np.linspace(0, h, n[1]))
    uv = np.c_[xs.ravel(), ys.ravel()]
    if cut:  # pull the top row down into a concave curve (a neckline)
        top = uv[:, 1] > h - 1e-9
        t = uv[:, 0] / w
        uv[:, 1] -= (uv[:, 1] / h) ** 4 * 0.12 * h * np.sin(np.pi * t) * 1.0
        uv[top, 1] = h - 0.12 * h * np.sin(np.pi * t[top])
    z = 0.0 if flat else bulge * np.sin(np.pi * uv[:, 0] / w)
    xyz = np.c_[uv[:, 0] + offset[0], uv[:, 1] + offset[1], np.zeros(len(uv)) + z + offset[2]]
    idx = np.arange(n[0] * n[1]).reshape(n[1], n[0])
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.c_[a, b, c], np.c_[a, c, d]])
    th = np.deg2rad(warp_deg - 90.0)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    uv2 = uv @ rot.T + np.array([0.3, -0.2])
    warp = rot @ np.array([0.0, 1.0])
    return Panel(pid, label, uv2, xyz, faces, warp)


def synthetic_garment():
    """Front (warp rotated 30 degrees in 2D) and back panels stitched along both side edges."""
    n = (13, 17)
    f = curved_panel("front", "body_front", warp_deg=120.0, n=n)
    b = curved_panel("back", "body_back", size=(0.42, 0.6), offset=(0.0, 1.0, -0.12), bulge=-0.05, n=n)
    left = np.arange(n[1] - 1) * n[0]  # the top row moves with the cut; stitch all but the top vertex
    right = left + n[0] - 1
    st = [[[0, int(i)], [1, int(i)]] for i in left] + [[[0, int(i)], [1, int(i)]] for i in right]
    return Garment("synthetic", (f, b), np.array(st), GarmentMeta("tops", {}, "tops, test", "test"))


def tiny_jigsaw(out) -> None:
    """A freshly initialised tiny GarmageJigsaw (seeded) in the ``train_jigsaw`` checkpoint layout."""
    import json

    import torch

    from models.jigsaw import GarmageJigsaw, jigsaw_config

    torch.manual_seed(0)
    cfg = jigsaw_config("tiny")
    out.mkdir(parents=True, exist_ok=True)
    torch.save(GarmageJigsaw(cfg).state_dict(), out / "model.pt")
    (out / "config.json").write_text(json.dumps({"model": {"model": cfg.to_dict(), "model_class": "GarmageJigsaw",
                                                           "stage": {"cls_threshold": 0.5, "min_prob": 0.0,
                                                                     "max_length": 0.5, "spacing": 0.02}}}))


class FakeText:
    """A deterministic ``dim``-d text encoder for tests: one token per comma-separated tag (hash-seeded)."""

    max_tokens = 16

    def __init__(self, dim: int = 8):
        self.dim = dim

    def encode(self, prompts):
        import torch

        from models.text import TextEmbedding

        L = max(len(p.split(",")) for p in prompts)
        tok = torch.zeros(len(prompts), L, self.dim)
        mask = torch.zeros(len(prompts), L, dtype=torch.bool)
        for i, p in enumerate(prompts):
            for j, t in enumerate(p.split(",")):
                g = torch.Generator().manual_seed(sum(map(ord, t.strip())))
                tok[i, j], mask[i, j] = torch.randn(self.dim, generator=g), True
        return TextEmbedding(tok, mask, tok.mean(1), torch.zeros(len(prompts), dtype=torch.bool))


def tiny_generator(max_panels: int = 6, cond_dim: int = 8, resolution: int = 16):
    """An untrained tiny :class:`stages.generate.GarmentGenerator` (seeded) with a :class:`FakeText` encoder."""
    import torch

    from models.dit import GarmentDiT, TokenStats, dit_config
    from models.vae import GarmageVAE, vae_config
    from stages.generate import GarmentGenerator

    torch.manual_seed(0)
    dit = GarmentDiT(dit_config("tiny", cond_dim=cond_dim, max_panels=max_panels))
    vae = GarmageVAE(vae_config("tiny", resolution=resolution))
    rng = np.random.default_rng(0)
    stats = TokenStats(rng.normal(0, 0.1, 72), rng.uniform(0.5, 2.0, 72))
    gen = {"diffusion": {"prediction": "sample"}, "max_panels": max_panels, "token_dim": 72, "clip": 8.0,
           "latent_var": 1e-6}
    return GarmentGenerator(dit, gen, stats, {"encoder": "minilm"}, vae, encoder=FakeText(cond_dim))


def write_checkpoint(gen, root):
    """``gen``'s DiT / VAE as train_dit / train_vae folders (text.json names MiniLM, dim 384) + a tiny
    untrained Jigsaw: ``root/{dit,vae,jigsaw}``, what ``--model`` takes. Returns ``root``."""
    import json
    from dataclasses import replace

    import torch

    from models.dit import GarmentDiT

    dit = GarmentDiT(replace(gen.model.config, cond_dim=384))
    (root / "dit").mkdir(parents=True)
    (root / "vae").mkdir()
    torch.save(dit.state_dict(), root / "dit" / "model.pt")
    (root / "dit" / "config.json").write_text(json.dumps({"model": {"model": dit.config.to_dict()}}))
    (root / "dit" / "generator.json").write_text(json.dumps(gen.gen))
    (root / "dit" / "stats.json").write_text(json.dumps({"mean": gen.stats.mean.tolist(), "std": gen.stats.std.tolist()}))
    (root / "dit" / "text.json").write_text(json.dumps({"encoder": "minilm", "max_tokens": 64}))
    torch.save(gen.vae.state_dict(), root / "vae" / "model.pt")
    tiny_jigsaw(root / "jigsaw")                                  # generate / edit stitch their garments
    (root / "vae" / "config.json").write_text(json.dumps({"model": {"model": gen.vae.config.to_dict()}}))
    return root
