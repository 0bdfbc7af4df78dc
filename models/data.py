"""Training data streamed from the Garmage shards: panels in deterministic per-epoch batches.

:class:`ShardPanels` reads the panels of one split of a sharded dataset folder (:mod:`garmage.shards`:
``index.json`` + ``shards/<split>-<k>.npz``, one member per garment and array) without holding the split in
memory — GarmageSet at 256² is ~1 MB per panel, hundreds of GB in all. One epoch is planned from the
index alone (the panel count of a garment is the first dimension in the ``.npy`` header of its ``images``
member, read without decompressing the images):

1. the shard order and the slot order inside each shard are a permutation drawn from ``(seed, epoch)``;
2. the panels of the garments in that order are cut into consecutive *windows* of ``window`` panels
   (a multiple of ``batch_size``); the panels of a window are shuffled with ``(seed, epoch, window)``;
3. each window yields ``window // batch_size`` batches; the last, shorter window drops its remainder
   (``drop_last``) or ends with a short batch.

So a batch is a function of ``(seed, epoch, position)`` only: a resumed run sees the same batches, and
:meth:`ShardPanels.iter_from` starts mid-epoch by skipping whole windows unread. Memory is bounded by the
window, not the split: the current window, the previous one while a batch (a view into it) is still
held, the next one with ``prefetch`` (loaded by a background thread), and one garment's arrays — about
``3 * window`` panels (measured: ``benchmarks/bench_data.py``).

DDP: ``rank`` / ``world_size`` give rank ``r`` the windows ``r, r + world_size, ...`` (each rank reads
only its own windows), truncated so every rank yields ``len()`` batches; the plan is the same on every
rank.

The batch type is the caller's: ``make_batch(arrays)`` gets ``{name: (B, ...) array}`` for the requested
per-panel arrays (first dimension = the garment's panels: ``images (B, R, R, 4)``, ``bbox (B, 6)``,
``dims``, ``labels``, ``uv_center``, ``warp_angle``) plus ``"id"`` (``(B,)`` str, the garment) and
``"panel"`` (``(B,)`` int64, the panel's index in its garment), e.g.
``lambda a: PanelBatch.from_numpy(a["images"], a["bbox"][:, 3:6])``.
"""

from __future__ import annotations

import os
import zipfile
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Collection, Iterator, Sequence

import numpy as np

from garmage.shards import GarmageDataset, iter_shard

__all__ = ["ShardPanels", "panel_counts"]


def panel_counts(path: str | os.PathLike, n_garments: int, member: str = "images") -> np.ndarray:
    """Panels per garment of one shard, ``(n_garments,) int64``, from the ``.npy`` headers of ``member``
    (only the header bytes are decompressed)."""
    path = Path(path)
    out = np.zeros(n_garments, np.int64)
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        for slot in range(n_garments):
            name = f"{slot:05d}/{member}.npy"
            if name not in names:
                raise ValueError(f"{path}: garment slot {slot} has no {member!r} array")
            with zf.open(name) as f:
                version = np.lib.format.read_magic(f)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                shape, _, _ = read(f)
            if len(shape) < 1:
                raise ValueError(f"{path}: {name} is a 0-d array, expected one row per panel")
            out[slot] = shape[0]
    return out


class ShardPanels:
    """The panels of a split of a sharded Garmage dataset in deterministic per-epoch batches.

    ``ShardPanels(root, "train", 32, make_batch, seed=0)(epoch)`` yields ``make_batch(arrays)``; see the
    module docstring for the order. ``len()`` = batches per epoch of this rank (from the index alone).

    Parameters
    ----------
    root : the dataset folder (``index.json``).
    split : ``train`` / ``val`` / ``test`` (None = every shard).
    batch_size : panels per batch.
    make_batch : ``make_batch({name: (B, ...) array, "id": (B,) str, "panel": (B,) int64}) -> batch``
        (default: the dict itself).
    names : the per-panel arrays to read (default ``images`` and ``bbox``).
    seed : the seed of the shard, slot and window permutations.
    shuffle : False: shard order, slot order and panel order as stored.
    window : panels held (and shuffled) together, rounded down to a multiple of ``batch_size`` (at least
        one batch). The memory bound: about ``2 * window`` panels (``3 * window`` with ``prefetch``). The
        batches' arrays are views into the window: ``make_batch`` copies what it keeps.
    drop_last : drop the remainder of the last window that does not fill a batch.
    rank, world_size : the DDP split (module docstring).
    prefetch : load the next window in a background thread while the current one is consumed.
    ids : only these garments of the split (e.g. a held-out part of a tiny corpus); None = all.
    """

    def __init__(self, root: str | os.PathLike, split: str | None = "train", batch_size: int = 32,
                 make_batch: Callable[[dict[str, np.ndarray]], Any] | None = None, *,
                 names: Sequence[str] = ("images", "bbox"), seed: int = 0, shuffle: bool = True,
                 window: int = 2048, drop_last: bool = True, rank: int = 0, world_size: int = 1,
                 prefetch: bool = True, ids: Collection[str] | None = None) -> None:
        if batch_size < 1:
            raise ValueError(f"ShardPanels: batch_size must be >= 1, got {batch_size}")
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"ShardPanels: rank {rank} is not in [0, world_size={world_size})")
        if not names:
            raise ValueError("ShardPanels: names must list at least one per-panel array")
        self.ds = GarmageDataset(root)
        self.root = self.ds.root
        self.split, self.batch_size, self.make_batch = split, int(batch_size), make_batch
        self.names = tuple(names)
        self.seed, self.shuffle, self.drop_last = seed, shuffle, drop_last
        self.rank, self.world_size, self.prefetch = rank, world_size, prefetch
        self.window = max(self.batch_size, int(window) // self.batch_size * self.batch_size)
        self.shards = [s for s in self.ds.shards if split is None or s["split"] == split]
        # panels per garment, per shard: from the index when it lists them, else from the .npy headers
        self.counts = [np.asarray(s["panels"], np.int64) if "panels" in s
                       else panel_counts(self.root / s["file"], len(s["ids"]), self.names[0]) for s in self.shards]
        if ids is not None:                                                # other garments: no panels
            keep = set(ids)
            self.counts = [np.where([g in keep for g in s["ids"]], c, 0) for s, c in zip(self.shards, self.counts)]
        self.n_panels = int(sum(int(c.sum()) for c in self.counts))
        if self.n_panels == 0:
            raise ValueError(f"{self.root}: split {split!r} holds no panels")

    # -- the plan ----------------------------------------------------------------------------------------

    def _window_sizes(self) -> list[int]:
        full, rest = divmod(self.n_panels, self.window)
        return [self.window] * full + ([rest] if rest else [])

    def _batches_in(self, size: int) -> int:
        return size // self.batch_size if self.drop_last else -(-size // self.batch_size)

    def _rank_windows(self) -> list[int]:
        return list(range(self.rank, len(self._window_sizes()), self.world_size))

    def __len__(self) -> int:
        sizes = self._window_sizes()
        per_rank = [sum(self._batches_in(sizes[w]) for w in range(r, len(sizes), self.world_size))
                    for r in range(self.world_size)]
        return min(per_rank)

    def _plan(self, epoch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every panel of the epoch in order, as ``(shard, slot, panel)`` arrays of ``(P,) int64``."""
        rng = np.random.default_rng([self.seed, epoch])
        order = rng.permutation(len(self.shards)) if self.shuffle else np.arange(len(self.shards))
        sh, sl, pa = [], [], []
        for k in order:
            c = self.counts[k]
            slots = rng.permutation(len(c)) if self.shuffle else np.arange(len(c))
            n = c[slots]                                                   # (G,) panels per garment
            sh.append(np.full(int(n.sum()), k, np.int64))
            sl.append(np.repeat(slots, n))
            starts = np.repeat(np.cumsum(n) - n, n)                        # (P_k,) first panel of each garment
            pa.append(np.arange(int(n.sum()), dtype=np.int64) - starts)
        return np.concatenate(sh), np.concatenate(sl), np.concatenate(pa)

    def _window_refs(self, plan: tuple[np.ndarray, ...], epoch: int, w: int) -> tuple[np.ndarray, ...]:
        lo = w * self.window
        hi = min(lo + self.window, self.n_panels)
        perm = (np.random.default_rng([self.seed, epoch, w]).permutation(hi - lo) if self.shuffle
                else np.arange(hi - lo))
        return tuple(a[lo:hi][perm] for a in plan)

    # -- reading -----------------------------------------------------------------------------------------

    def _load(self, refs: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
        """The arrays of the window's panels, in the window's order (reads each needed garment once)."""
        shard, slot, panel = refs
        out: dict[str, np.ndarray] = {}
        ids = np.empty(len(shard), dtype=object)
        for k in np.unique(shard):
            in_k = np.flatnonzero(shard == k)                              # window positions from shard k
            s = self.shards[int(k)]
            path = self.root / s["file"]
            slots = np.unique(slot[in_k])
            for g_slot, (gid, arrays) in zip(slots, iter_shard(path, self.names, [int(x) for x in slots])):
                pos = in_k[slot[in_k] == g_slot]                           # window positions of this garment
                want = panel[pos]
                for name in self.names:
                    if name not in arrays:
                        raise ValueError(f"{path}: garment {gid} has no {name!r} array")
                    a = arrays[name]
                    if a.ndim < 1 or a.shape[0] != int(self.counts[int(k)][g_slot]):
                        raise ValueError(f"{path}: {gid}/{name} has shape {a.shape}, expected one row per panel "
                                         f"({int(self.counts[int(k)][g_slot])})")
                    if name not in out:
                        out[name] = np.empty((len(shard),) + a.shape[1:], a.dtype)
                    out[name][pos] = a[want]
                ids[pos] = gid
        out["id"] = ids.astype(str)
        out["panel"] = panel.copy()
        return out

    def __call__(self, epoch: int) -> Iterator[Any]:
        return self.iter_from(epoch, 0)

    def iter_from(self, epoch: int, start: int) -> Iterator[Any]:
        """The batches of ``epoch`` from its ``start``-th on; whole windows before it are not read."""
        n = len(self)
        sizes = self._window_sizes()
        todo: list[tuple[int, int]] = []                                   # (window, first batch to yield)
        seen = 0
        for w in self._rank_windows():
            nb = self._batches_in(sizes[w])
            if seen + nb > start and seen < n:
                todo.append((w, max(start - seen, 0)))
            seen += nb
        if not todo:
            return
        plan = self._plan(epoch)
        left = n - start
        pool = ThreadPoolExecutor(1, thread_name_prefix="ShardPanels") if self.prefetch else None
        submit = (lambda w: pool.submit(self._load, self._window_refs(plan, epoch, w))) if pool is not None else None
        try:
            nxt: Future | None = submit(todo[0][0]) if submit else None
            for i, (w, first) in enumerate(todo):
                win = nxt.result() if nxt is not None else self._load(self._window_refs(plan, epoch, w))
                nxt = submit(todo[i + 1][0]) if submit and i + 1 < len(todo) else None
                size = len(win["panel"])
                for b in range(first, self._batches_in(size)):
                    if left <= 0:
                        return
                    sl = slice(b * self.batch_size, min((b + 1) * self.batch_size, size))
                    part = {k: v[sl] for k, v in win.items()}
                    yield self.make_batch(part) if self.make_batch is not None else part
                    left -= 1
                del win
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
