"""Line-art sketch -> patch tokens for the DiT's cross-attention (paper §4.2.3: DINOv2 patch features).

Reads top to bottom: the preprocessing every sketch goes through (the corpus' renders and a user's own
drawing alike), the training targets, the batch, the network, the loss, the DINOv2 alternative and the
loader.

**Preprocessing** (:func:`prepare_sketch`; any size, black lines on white, PNG/JPEG or an array): grey
(an alpha channel is composited on white) -> ink = grey < 50 % -> cropped to the ink's bounding box,
centred, padded to a square whose side is ``1 / fill`` (``fill`` = 0.9) of the box's longer side (the
corpus' cameras frame a garment so that it "nearly fills the frame") -> area-resized to ``size`` (128)
-> binarised, thinned to 1-px strokes (scikit-image ``skeletonize``) and dilated to ``line_px`` (2) px. So
stroke width, resolution, margins and position of a user's drawing do not matter, and the corpus' 256²
1-px renders look the same after it.

**The default encoder** (:class:`SketchEncoder`, trained here on the corpus' sketches): a small residual
CNN (4 stride-2 stages, GroupNorm) -> an ``8 x 8`` grid of 128-d tokens + a learnt position embedding -> one
transformer layer (tokens see the whole drawing) -> ``(B, 64, 128)`` patch tokens. Objective, chosen so
that the tokens say what the DiT needs (which panels, where): **supervised dense panel-label
presence** — for every patch, which of the 16 panel labels are visible there, from the garment's labelled
point cloud projected through the view's own camera (stored with the sketch) with a coarse z-buffer — plus
the garment's category and its set of panel labels from the mean token. No external data or weights;
the same labels as the point-cloud encoder's segmentation. Self-supervised or contrastive-to-text
objectives were not chosen: text captions carry only the design tags, while the patch targets tie each
token to the panel structure at its place in the drawing.

**DINOv2** (the paper's): :class:`DinoSketchEncoder` loads a ``transformers`` ``Dinov2Model`` folder from
disk (``config.json`` + weights; nothing is downloaded): the ink is drawn black on white at 224² with the
ImageNet normalisation, the 16 x 16 patch features are average-pooled to the same ``token_grid``. A missing
folder is a one-line :class:`FileNotFoundError` naming it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "prepare_sketch", "read_sketch", "patch_label_targets", "SketchBatch", "SketchEncoderConfig", "SketchEncoder",
    "SketchLoss", "DinoSketchEncoder", "load_sketch_encoder", "SKETCH_ENCODERS",
]

SKETCH_ENCODERS = ("trained", "dinov2", "auto")


#################################################################################
#                                 Preprocessing                                  #
#################################################################################

def _grey(image: np.ndarray) -> np.ndarray:
    """Any image array -> (H, W) float32 grey in [0, 1] (alpha composited on white)."""
    a = np.asarray(image)
    if a.dtype == np.bool_:
        a = np.where(a, 0.0, 1.0)                       # a boolean array is taken as ink = True
    a = a.astype(np.float32)
    if a.size and a.max() > 1.0:
        a = a / (65535.0 if a.max() > 255.0 else 255.0)
    if a.ndim == 3:
        if a.shape[-1] == 4:
            rgb, al = a[..., :3], a[..., 3:]
            a = rgb * al + (1.0 - al)
        elif a.shape[-1] not in (1, 3):
            raise ValueError(f"prepare_sketch: an image needs 1, 3 or 4 channels, got shape {a.shape}")
        a = a[..., :3].mean(-1) if a.shape[-1] >= 3 else a[..., 0]
    if a.ndim != 2 or min(a.shape) < 8:
        raise ValueError(f"prepare_sketch: need an (H, W[, C]) image of at least 8 x 8 pixels, got {a.shape}")
    return a


def prepare_sketch(image: np.ndarray, size: int = 128, fill: float = 0.9, line_px: int = 2,
                   return_transform: bool = False):
    """A line drawing as the encoders see it (rule: module docstring).

    Parameters
    ----------
    image : (H, W) or (H, W, 3|4) uint8 / uint16 / float in [0, 1] / bool (True = ink)
        Dark lines on a light background, any size.
    size : output side (pixels).
    fill : the ink's bounding box' longer side as a fraction of the output side.
    line_px : stroke width after thinning (pixels).
    return_transform : also return ``(scale, ox, oy)`` mapping an input pixel position ``(x, y)`` (x =
        column + 0.5, y = row + 0.5) to the output's ``(x * scale + ox, y * scale + oy)``.

    Returns
    -------
    (size, size) float32 in {0, 1} (1 = ink), and the transform when asked. A blank image is a ValueError.
    """
    import cv2
    from skimage.morphology import skeletonize

    from garmage.io.inputs import check_sketch_array

    check_sketch_array(np.shape(image))
    g = _grey(image)
    ink = g < 0.5
    if not ink.any():
        raise ValueError("prepare_sketch: the image has no dark lines (black lines on white expected)")
    rows, cols = np.flatnonzero(ink.any(1)), np.flatnonzero(ink.any(0))
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    side = max(y1 - y0, x1 - x0) / fill
    side_i = int(np.ceil(side))
    cy, cx = (y0 + y1) / 2.0, (x0 + x1) / 2.0
    top, left = int(np.floor(cy - side_i / 2.0)), int(np.floor(cx - side_i / 2.0))
    canvas = np.zeros((side_i, side_i), np.float32)                # crop with zero padding outside the image
    sy0, sx0 = max(top, 0), max(left, 0)
    sy1, sx1 = min(top + side_i, g.shape[0]), min(left + side_i, g.shape[1])
    canvas[sy0 - top:sy1 - top, sx0 - left:sx1 - left] = ink[sy0:sy1, sx0:sx1]
    small = cv2.resize(canvas, (size, size), interpolation=cv2.INTER_AREA)
    lines = skeletonize(small > 0.05)
    if line_px > 1:
        lines = cv2.dilate(lines.astype(np.uint8), np.ones((line_px, line_px), np.uint8)) > 0
    out = lines.astype(np.float32)
    if not return_transform:
        return out
    s = size / side_i
    return out, (float(s), float(-left * s), float(-top * s))


def read_sketch(path: str | os.PathLike, size: int = 128, fill: float = 0.9, line_px: int = 2) -> np.ndarray:
    """:func:`prepare_sketch` of an image file (PNG, JPEG, ... any size). An unreadable or blank file is a
    one-line ValueError naming it."""
    from garmage.io.inputs import check_sketch_file

    p = Path(path)
    if not os.path.lexists(p):
        raise FileNotFoundError(f"{p}: no such sketch file")
    check_sketch_file(p)                 # a regular file, an image, pixels within the limit: header only
    from PIL import Image

    try:                                 # PIL, not cv2.imread: libpng's messages would reach stderr
        with Image.open(p) as im:
            im.load()
            if im.mode not in ("L", "RGB", "RGBA", "I;16"):
                im = im.convert("RGBA")
            img = np.asarray(im)
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as e:
        raise ValueError(f"{p}: not a readable image (PNG/JPEG/BMP/TIFF): {str(e).strip() or type(e).__name__}") from None
    try:
        return prepare_sketch(img, size, fill, line_px)
    except ValueError as e:
        raise ValueError(f"{p}: {str(e).removeprefix('prepare_sketch: ')}") from None


#################################################################################
#                                 Training targets                               #
#################################################################################

def patch_label_targets(points: np.ndarray, point_labels: np.ndarray, c2w: np.ndarray, fov_x: float,
                        src_size: int, transform: tuple[float, float, float], out_size: int = 128, grid: int = 8,
                        n_labels: int = 16, zbuffer: int = 32, depth_tol: float = 0.03) -> np.ndarray:
    """Which panel labels are visible in each patch of a prepared sketch.

    points : (P, 3) float — the garment's point cloud (metres); point_labels : (P,) int in [0, n_labels).
    c2w : (4, 4) camera-to-world of the view (OpenGL: looks along its -z); fov_x : horizontal field of view
    (radians) of the ``src_size`` x ``src_size`` render; transform : :func:`prepare_sketch`'s
    ``(scale, ox, oy)`` from the render's pixels to the prepared ``out_size`` image.
    A point is visible when its depth is within ``depth_tol`` (m) of the nearest point in its cell of a
    ``zbuffer`` x ``zbuffer`` grid. Returns (grid * grid, n_labels) bool, patches in row-major order.
    """
    P = np.asarray(points, np.float64)
    R, eye = np.asarray(c2w)[:3, :3], np.asarray(c2w)[:3, 3]
    cam = (P - eye) @ R                                                         # (P, 3) camera coordinates
    depth = -cam[:, 2]
    ok = depth > 1e-6
    fx = src_size / 2.0 / np.tan(fov_x / 2.0)
    x = fx * cam[:, 0] / np.maximum(depth, 1e-6) + src_size / 2.0
    y = -fx * cam[:, 1] / np.maximum(depth, 1e-6) + src_size / 2.0
    s, ox, oy = transform
    u, v = x * s + ox, y * s + oy                                               # prepared-image pixels
    ok &= (u >= 0) & (u < out_size) & (v >= 0) & (v < out_size)
    out = np.zeros((grid * grid, n_labels), bool)
    if not ok.any():
        return out
    u, v, depth, lab = u[ok], v[ok], depth[ok], np.asarray(point_labels)[ok]
    zc = (np.clip((v * zbuffer / out_size).astype(np.int64), 0, zbuffer - 1) * zbuffer
          + np.clip((u * zbuffer / out_size).astype(np.int64), 0, zbuffer - 1))
    zmin = np.full(zbuffer * zbuffer, np.inf)
    np.minimum.at(zmin, zc, depth)
    vis = depth <= zmin[zc] + depth_tol
    pc = (np.clip((v[vis] * grid / out_size).astype(np.int64), 0, grid - 1) * grid
          + np.clip((u[vis] * grid / out_size).astype(np.int64), 0, grid - 1))
    out[pc, np.clip(lab[vis], 0, n_labels - 1)] = True
    return out


#################################################################################
#                                     Batch                                      #
#################################################################################

@dataclass
class SketchBatch:
    """images : (B, 1, S, S) float32 ink; patch : (B, grid², n_labels) float32 visible-label targets;
    category : (B,) int64; presence : (B, n_labels) float32 the garment's labels."""

    images: Tensor
    patch: Tensor
    category: Tensor
    presence: Tensor

    def __len__(self) -> int:
        return int(self.images.shape[0])


#################################################################################
#                                    Network                                     #
#################################################################################

def _pool_tokens(t: Tensor, grid: int, token_grid: int) -> Tensor:
    """(B, grid², C) row-major tokens -> (B, token_grid², C) by average pooling of the grid."""
    if token_grid == grid:
        return t
    B, _, C = t.shape
    h = t.transpose(1, 2).reshape(B, C, grid, grid)
    return F.adaptive_avg_pool2d(h, token_grid).flatten(2).transpose(1, 2)


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, c), c)


class _Down(nn.Module):
    """stride-2 conv + GN + SiLU, then a residual 3x3-3x3 block."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 3, 2, 1), _gn(c_out), nn.SiLU())
        self.res = nn.Sequential(nn.Conv2d(c_out, c_out, 3, 1, 1), _gn(c_out), nn.SiLU(),
                                 nn.Conv2d(c_out, c_out, 3, 1, 1), _gn(c_out))

    def forward(self, x: Tensor) -> Tensor:
        x = self.down(x)                                                        # (B, C, H/2, W/2)
        return F.silu(x + self.res(x))


@dataclass(frozen=True)
class SketchEncoderConfig:
    """Constructor arguments of :class:`SketchEncoder` (saved beside the weights).

    size : input side (pixels; ``size / 2**len(widths)`` must equal ``grid``). widths : channels of the
        stride-2 stages. dim : token width. grid : dense tokens per side (the training targets' patches).
    token_grid : condition tokens per side: the dense grid average-pooled (``grid`` divisible by it; 4 =
        16 tokens, so the DiT's context stays short: its key/value projections grow with the context).
    heads : attention heads of the token layer (0 = no token layer). n_labels, n_categories : heads'
        classes (the 16 panel labels, the 7 categories). fill, line_px : :func:`prepare_sketch`.
    """

    size: int = 128
    widths: tuple[int, ...] = (32, 64, 96, 128)
    dim: int = 128
    grid: int = 8
    token_grid: int = 4
    heads: int = 4
    n_labels: int = 16
    n_categories: int = 7
    fill: float = 0.9
    line_px: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
        if self.size // 2 ** len(self.widths) != self.grid or self.size % 2 ** len(self.widths):
            raise ValueError(f"SketchEncoderConfig: size {self.size} / 2^{len(self.widths)} stages must be grid "
                             f"{self.grid}")
        if self.token_grid < 1 or self.grid % self.token_grid:
            raise ValueError(f"SketchEncoderConfig: grid {self.grid} is not divisible by token_grid {self.token_grid}")
        if self.heads and self.dim % self.heads:
            raise ValueError(f"SketchEncoderConfig: dim {self.dim} is not divisible by heads {self.heads}")

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SketchEncoderConfig":
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"SketchEncoderConfig: unknown keys {sorted(unknown)}")
        return cls(**d)


class SketchEncoder(nn.Module):
    """Prepared ink images (B, 1, S, S) -> patch tokens (B, grid², dim); heads for training."""

    def __init__(self, config: SketchEncoderConfig = SketchEncoderConfig()):
        super().__init__()
        self.config = c = config
        chans = (1, *c.widths)
        self.stages = nn.Sequential(*[_Down(a, b) for a, b in zip(chans[:-1], chans[1:])])
        self.proj = nn.Conv2d(c.widths[-1], c.dim, 1)
        self.pos = nn.Parameter(torch.zeros(1, c.grid * c.grid, c.dim))
        self.mixer = (nn.TransformerEncoderLayer(c.dim, c.heads, 2 * c.dim, dropout=0.0, batch_first=True,
                                                 norm_first=True) if c.heads else None)
        self.norm = nn.LayerNorm(c.dim)
        self.patch_head = nn.Linear(c.dim, c.n_labels)
        self.category_head = nn.Linear(c.dim, c.n_categories)
        self.presence_head = nn.Linear(c.dim, c.n_labels)
        nn.init.normal_(self.pos, std=0.02)

    @property
    def dim(self) -> int:
        return self.config.dim

    def dense(self, images: Tensor) -> Tensor:
        """images : (B, 1, S, S) float ink in [0, 1] -> dense tokens (B, grid², dim) (what the heads read)."""
        h = self.proj(self.stages(images))                                      # (B, dim, grid, grid)
        t = h.flatten(2).transpose(1, 2) + self.pos                             # (B, grid², dim)
        if self.mixer is not None:
            t = self.mixer(t)                                                   # (B, grid², dim)
        return self.norm(t)                                                     # (B, grid², dim)

    def forward(self, images: Tensor) -> Tensor:
        """images : (B, 1, S, S) -> condition tokens (B, token_grid², dim): the dense grid average-pooled."""
        return _pool_tokens(self.dense(images), self.config.grid, self.config.token_grid)

    def heads(self, tokens: Tensor) -> dict[str, Tensor]:
        """tokens (B, L, dim) -> logits ``patch (B, L, n_labels)``, ``category (B, n_categories)``,
        ``presence (B, n_labels)``."""
        g = tokens.mean(1)                                                      # (B, dim)
        return {"patch": self.patch_head(tokens), "category": self.category_head(g),
                "presence": self.presence_head(g)}

    @torch.no_grad()
    def encode(self, ink: np.ndarray | Tensor, batch: int = 64) -> np.ndarray:
        """Prepared sketches (B, S, S) float -> condition tokens (B, token_grid², dim) float32 (eval, no grad)."""
        was = self.training
        self.eval()
        x = torch.as_tensor(np.asarray(ink, np.float32)).reshape(-1, 1, self.config.size, self.config.size)
        dev = next(self.parameters()).device
        out = torch.cat([self(x[i:i + batch].to(dev)).float().cpu() for i in range(0, len(x), batch)]) \
            if len(x) else torch.zeros(0, self.config.token_grid ** 2, self.dim)
        self.train(was)
        return out.numpy()


class SketchLoss:
    """``loss_fn(model, SketchBatch)`` for :func:`models.train.train`: BCE of the per-patch visible labels
    + ``category_weight`` x CE of the category + ``presence_weight`` x BCE of the garment's label set.
    Returns ``{"loss", "patch", "category", "presence", "patch_f1"}`` (``patch_f1``: micro F1 at 0.5)."""

    def __init__(self, category_weight: float = 0.5, presence_weight: float = 0.5):
        self.cw, self.pw = category_weight, presence_weight

    def __call__(self, model: nn.Module, batch: SketchBatch) -> dict[str, Tensor]:
        core = getattr(model, "module", model)
        tokens = core.dense(batch.images)                                       # (B, grid², dim)
        out = core.heads(tokens)
        patch = F.binary_cross_entropy_with_logits(out["patch"].float(), batch.patch)
        cat = F.cross_entropy(out["category"].float(), batch.category)
        pres = F.binary_cross_entropy_with_logits(out["presence"].float(), batch.presence)
        with torch.no_grad():
            pred = out["patch"] > 0
            tgt = batch.patch > 0.5
            tp = (pred & tgt).sum().float()
            f1 = 2 * tp / (pred.sum() + tgt.sum()).clamp_min(1).float()
        return {"loss": patch + self.cw * cat + self.pw * pres, "patch": patch.detach(), "category": cat.detach(),
                "presence": pres.detach(), "patch_f1": f1}


#################################################################################
#                                 DINOv2 (paper)                                 #
#################################################################################

class DinoSketchEncoder(nn.Module):
    """A frozen ``transformers`` ``Dinov2Model`` from a folder on disk -> (B, grid², hidden) patch tokens.

    weights : a folder with ``config.json`` and ``model.safetensors`` / ``pytorch_model.bin`` (e.g. a
    ``facebook/dinov2-large`` snapshot). The prepared ink is drawn black on white at ``input_size`` (224,
    16 x 16 patches of 14 px), ImageNet-normalised; the patch features are average-pooled to ``grid``².
    """

    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, weights: str | os.PathLike, grid: int = 4, size: int = 128, input_size: int = 224):
        super().__init__()
        w = Path(weights) if weights else None
        if w is None or not (w / "config.json").is_file():
            raise FileNotFoundError(f"{w or '(sketch.dinov2_weights not set)'}: DINOv2 weights not found (a "
                                    f"transformers Dinov2Model folder with config.json; nothing is downloaded)")
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        from transformers import Dinov2Model

        self.model = Dinov2Model.from_pretrained(str(w), local_files_only=True).eval()
        self.grid, self.size, self.input_size = grid, size, input_size
        self.config = SketchEncoderConfig(size=size, grid=grid, token_grid=grid, widths=(1,) * int(np.log2(size // grid)),
                                          dim=int(self.model.config.hidden_size), heads=0)

    @property
    def dim(self) -> int:
        return int(self.model.config.hidden_size)

    def forward(self, images: Tensor) -> Tensor:
        """images : (B, 1, S, S) ink -> (B, grid², hidden)."""
        x = 1.0 - F.interpolate(images.float(), size=(self.input_size, self.input_size), mode="bilinear",
                                align_corners=False)                            # (B, 1, 224, 224) black on white
        mean = torch.tensor(self.MEAN, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(self.STD, device=x.device).view(1, 3, 1, 1)
        x = (x.expand(-1, 3, -1, -1) - mean) / std
        h = self.model(pixel_values=x).last_hidden_state[:, 1:]                 # (B, n², hidden), CLS dropped
        n = int(round(h.shape[1] ** 0.5))
        h = h[:, : n * n].transpose(1, 2).reshape(h.shape[0], -1, n, n)         # (B, hidden, n, n)
        return F.adaptive_avg_pool2d(h, self.grid).flatten(2).transpose(1, 2)   # (B, grid², hidden)

    encode = SketchEncoder.encode


def load_sketch_encoder(encoder: str = "trained", weights_dir: str | os.PathLike | None = None,
                        dinov2_weights: str | os.PathLike | None = None, warn=None, grid: int = 4):
    """The sketch encoder a config names.

    encoder : ``"trained"`` (a :class:`SketchEncoder` from ``weights_dir``: ``model.pt`` + ``config.json``
    as the training loop writes them), ``"dinov2"`` (:class:`DinoSketchEncoder` from ``dinov2_weights``; a
    missing folder is a one-line FileNotFoundError) or ``"auto"`` (DINOv2 when its folder exists, else
    ``"trained"``, saying so in one line through ``warn``). grid : DINOv2's pooled tokens per side.
    """
    if encoder not in SKETCH_ENCODERS:
        raise ValueError(f"sketch encoder {encoder!r} is not one of {', '.join(SKETCH_ENCODERS)}")
    if encoder in ("dinov2", "auto"):
        try:
            return DinoSketchEncoder(dinov2_weights or "", grid=grid)
        except FileNotFoundError as e:
            if encoder == "dinov2":
                raise
            (warn or (lambda m: None))(f"{e}; using the trained sketch encoder")
    if weights_dir is None:
        raise ValueError("load_sketch_encoder: the trained encoder needs weights_dir")
    import json

    from models.train import load_weights

    d = Path(weights_dir)
    if not (d / "model.pt").is_file() or not (d / "config.json").is_file():
        raise FileNotFoundError(f"{d / 'model.pt'}: missing (not a trained sketch encoder folder)")
    conf = json.loads((d / "config.json").read_text())["model"]
    return load_weights(SketchEncoder(SketchEncoderConfig.from_dict(conf)), d).eval()


def stack_prepared(images: Sequence[np.ndarray]) -> np.ndarray:
    """Prepared sketches -> (B, S, S) float32."""
    return np.stack([np.asarray(i, np.float32) for i in images]) if len(images) else np.zeros((0, 128, 128), np.float32)
