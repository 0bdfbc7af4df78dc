"""The shared training loop (models/train.py): schedule, clipping, resume, non-finite stop, checkpoints."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from models.train import (EpochBatches, NonFiniteLossError, TrainConfig, atomic_save, batch_size_of, load_weights,
                          lr_at, move_batch, seed_everything, train)
from models.vae import GarmageVAE, PanelBatch, VAELoss, vae_config

torch.set_num_threads(1)


@dataclass
class XYBatch:
    x: torch.Tensor       # (B, D)
    y: torch.Tensor       # (B,)
    mask: torch.Tensor    # (B,) bool

    def __len__(self) -> int:
        return int(self.mask.sum())


class Reg(nn.Module):
    def __init__(self, d: int = 8):
        super().__init__()
        self.lin = nn.Linear(d, 16)
        self.drop = nn.Dropout(0.2)      # consumes the RNG: resume must restore it
        self.out = nn.Linear(16, 1)

    def forward(self, x):
        return self.out(self.drop(torch.relu(self.lin(x))))[:, 0]


def reg_loss(model, b: XYBatch):
    err = (model(b.x) - b.y) ** 2 * b.mask
    mse = err.sum() / b.mask.sum()
    noise = torch.rand(()) * 1e-3        # a random term in the loss itself
    return {"loss": mse + noise, "mse": mse.detach()}


def reg_data(n: int = 64, batch: int = 8, seed: int = 0) -> EpochBatches:
    g = np.random.default_rng(seed)
    X = torch.from_numpy(g.normal(size=(n, 8)).astype(np.float32))
    Y = X @ torch.arange(8, dtype=torch.float32) / 8
    return EpochBatches(n, batch, lambda i: XYBatch(X[i], Y[i], torch.ones(len(i), dtype=torch.bool)), seed=seed)


def quiet(**kw) -> TrainConfig:
    kw.setdefault("precision", "fp32")       # the same numbers on every machine (auto is bf16 where native)
    return TrainConfig(progress=False, **kw)


def test_lr_schedule_known_values():
    cfg = quiet(lr=1.0, warmup_steps=10, warmup_fraction=1.0, steps=110, schedule="cosine", min_lr_ratio=0.1)
    assert lr_at(0, cfg, 110) == pytest.approx(0.1)
    assert lr_at(4, cfg, 110) == pytest.approx(0.5)
    assert lr_at(9, cfg, 110) == pytest.approx(1.0)
    assert lr_at(10, cfg, 110) == pytest.approx(1.0)                       # cosine starts at the peak
    mid = 10 + 99 / 2
    assert lr_at(int(mid), cfg, 110) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * int(mid - 10) / 99)))
    assert lr_at(109, cfg, 110) == pytest.approx(0.1)                      # floor at the last step
    assert lr_at(500, cfg, 110) == pytest.approx(0.1)
    const = quiet(lr=2.0, warmup_steps=4, warmup_fraction=1.0, schedule="constant", steps=50)
    assert [lr_at(s, const, 50) for s in (0, 3, 4, 49)] == pytest.approx([0.5, 2.0, 2.0, 2.0])
    # the loop applies exactly these values
    seen = {}
    train(Reg(), reg_loss, reg_data(), quiet(lr=1e-2, warmup_steps=3, warmup_fraction=0.25, steps=12, min_lr_ratio=0.2),
          on_metrics=lambda s, m: seen.__setitem__(s, m["lr"]) if "lr" in m else None)
    want = quiet(lr=1e-2, warmup_steps=3, warmup_fraction=0.25, steps=12, min_lr_ratio=0.2)
    assert [seen[s] for s in range(1, 13)] == pytest.approx([lr_at(s - 1, want, 12) for s in range(1, 13)])


def test_grad_clipping_applied():
    torch.manual_seed(0)
    model = nn.Linear(4, 1)
    before = torch.cat([p.detach().flatten() for p in model.parameters()]).clone()
    data = [torch.ones(2, 4)]
    reported = {}

    def loss(m, x):
        return {"loss": 1000.0 * m(x).sum()}                               # grad norm >> 5

    opt = torch.optim.SGD(model.parameters(), lr=1.0)
    train(model, loss, data, quiet(steps=1, lr=1.0, grad_clip=5.0, schedule="constant"), optimizer=opt,
          on_metrics=lambda s, m: reported.update(m))
    after = torch.cat([p.detach().flatten() for p in model.parameters()])
    assert reported["grad_norm"] > 100                                      # the pre-clip norm is reported
    assert torch.linalg.vector_norm(after - before).item() == pytest.approx(5.0, rel=1e-5)  # SGD step = clipped grad


def test_resume_reproduces_uninterrupted_run(tmp_path: Path):
    cfg = quiet(steps=14, lr=3e-3, warmup_steps=3, checkpoint_every=3, ema_decay=0.9, val_every=4, seed=7)
    val = lambda m: {"mse": float(reg_loss(m, next(reg_data()(0)))["mse"]), "r": float(torch.rand(()))}  # noqa: E731

    seed_everything(7)                                                      # the init is the caller's
    full = train(Reg(), reg_loss, reg_data(), cfg, out_dir=tmp_path / "a", val_fn=val)
    ref = [h["loss"] for h in full.history]

    class Crash(Exception):
        pass

    def crash_at_8(step, m):
        if step == 8 and "loss" in m:
            raise Crash

    seed_everything(7)
    with pytest.raises(Crash):
        train(Reg(), reg_loss, reg_data(), cfg, out_dir=tmp_path / "b", val_fn=val, on_metrics=crash_at_8)
    st = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)      # tensors and plain values only
    assert st["step"] == 6                                                  # last checkpoint before the crash
    torch.manual_seed(123)                                                  # a different fresh init: must not matter
    resumed = train(Reg(), reg_loss, reg_data(), cfg, out_dir=tmp_path / "b", val_fn=val)
    assert resumed.step == 14 and resumed.resumed_from == 6 and full.resumed_from is None
    assert [h["step"] for h in resumed.history] == [float(s) for s in range(1, 15)]  # the history continues
    assert [h["loss"] for h in resumed.history] == ref                      # bit-identical
    a = torch.load(tmp_path / "a" / "model.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "model.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert resumed.val == full.val


def test_resume_vae_with_masking_and_bf16(tmp_path: Path):
    """The VAE loss draws masks and posterior samples; bf16 + channels-last; resume is still exact."""
    g = torch.Generator().manual_seed(0)
    X = torch.rand(32, 4, 16, 16, generator=g)
    data = EpochBatches(32, 8, lambda i: PanelBatch(X[i]), seed=1)
    cfg = quiet(steps=8, checkpoint_every=4, precision="bf16", channels_last=True, warmup_steps=2)
    mk = lambda: (seed_everything(0), GarmageVAE(vae_config("tiny", 16)))[1]  # noqa: E731
    full = train(mk(), VAELoss(), data, cfg, out_dir=tmp_path / "a")
    with pytest.raises(KeyboardInterrupt):
        train(mk(), VAELoss(), data, cfg, out_dir=tmp_path / "b",
              on_metrics=lambda s, m: (_ for _ in ()).throw(KeyboardInterrupt) if s == 5 else None)
    res = train(mk(), VAELoss(), data, cfg, out_dir=tmp_path / "b")
    assert [h["loss"] for h in res.history] == [h["loss"] for h in full.history]
    assert res.precision == full.precision == "bf16"
    assert all(math.isfinite(h["loss"]) for h in full.history)


def test_non_finite_loss_stops_with_one_line(tmp_path: Path):
    calls = {"n": 0}

    def loss(m, b):
        calls["n"] += 1
        out = reg_loss(m, b)
        if calls["n"] == 3:
            out["mse"] = out["mse"] * float("nan")
        return out

    model = Reg()
    with pytest.raises(NonFiniteLossError) as e:
        train(model, loss, reg_data(), quiet(steps=10, checkpoint_every=1), out_dir=tmp_path)
    msg = str(e.value)
    assert "\n" not in msg and "non-finite loss at step 3" in msg and "mse=nan" in msg and "checkpoint" in msg
    st = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert st["step"] == 2                                                  # the bad step was never applied
    assert all(torch.equal(st["model"][k], v) for k, v in model.state_dict().items())


def test_checkpoint_write_is_atomic(tmp_path: Path):
    p = tmp_path / "ck.pt"
    atomic_save({"a": torch.ones(3)}, p)

    class Unpicklable:
        def __reduce__(self):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        atomic_save({"a": torch.zeros(3), "bad": Unpicklable()}, p)
    assert torch.equal(torch.load(p, weights_only=True)["a"], torch.ones(3))  # previous version intact
    assert sorted(x.name for x in tmp_path.iterdir()) == ["ck.pt"]           # no temp file left


def test_outputs_config_beside_weights_and_epochs(tmp_path: Path):
    import json

    cfg_m = vae_config("tiny", 16)
    data = reg_data(n=40, batch=8)                                          # 5 batches per epoch
    r = train(Reg(), reg_loss, data, quiet(epochs=2, steps=1), out_dir=tmp_path, model_config=cfg_m)
    assert r.step == 10 and r.metrics["epoch"] == 1.0
    conf = json.loads((tmp_path / "config.json").read_text())
    assert conf["train"]["epochs"] == 2 and conf["model"]["block_out_channels"] == list(cfg_m.block_out_channels)
    m = load_weights(Reg(), tmp_path)
    assert isinstance(m, Reg)


def test_validation_hook_and_early_stop():
    vals = iter([1.0, 0.5, 0.6, 0.7, 0.8, 0.9])
    got = []
    r = train(Reg(), reg_loss, reg_data(), quiet(steps=100, val_every=2, early_stop_patience=2,
                                                 early_stop_metric="mse"),
              val_fn=lambda m: {"mse": next(vals)}, on_metrics=lambda s, m: got.append((s, m)))
    assert r.stopped_early and r.step == 8 and r.best_val == 0.5
    assert [m["val/mse"] for s, m in got if "val/mse" in m] == [1.0, 0.5, 0.6, 0.7]


def test_batch_helpers_and_config_errors():
    b = XYBatch(torch.zeros(4, 8), torch.zeros(4), torch.tensor([1, 1, 0, 1], dtype=torch.bool))
    assert batch_size_of(b) == 3
    pb = move_batch(PanelBatch(torch.zeros(2, 4, 8, 8)), "cpu", channels_last=True)
    assert pb.images.is_contiguous(memory_format=torch.channels_last)
    for bad in (dict(precision="fp16"), dict(schedule="step"), dict(ema_decay=1.0), dict(warmup_steps=-1)):
        with pytest.raises(ValueError):
            TrainConfig(**bad)


def test_time_schedule_ends_the_cosine_inside_the_budget(tmp_path: Path):
    cfg = quiet(lr=1.0, warmup_steps=2, steps=102, max_seconds=10.0, time_schedule=True)
    assert lr_at(2, cfg, 102, elapsed=0.0) == pytest.approx(1.0)
    assert lr_at(2, cfg, 102, elapsed=5.0) == pytest.approx(0.5)             # half the time: cosine midpoint
    assert lr_at(52, cfg, 102, elapsed=1.0) == pytest.approx(lr_at(52, cfg, 102))  # steps bind first
    assert lr_at(2, cfg, 102, elapsed=20.0) == pytest.approx(0.0)
    assert lr_at(2, quiet(lr=1.0, warmup_steps=2, steps=102, max_seconds=10.0), 102, elapsed=5.0) == 1.0

    class Slow(Reg):
        def forward(self, x):
            import time as _t
            _t.sleep(0.02)
            return super().forward(x)

    # a step budget far beyond the clock: the run stops on time with the LR at the cosine's floor
    seed_everything(0)
    r = train(Slow(), reg_loss, reg_data(), quiet(lr=1e-2, steps=100_000, warmup_steps=2, max_seconds=1.0,
                                                   time_schedule=True, checkpoint_every=5),
              out_dir=tmp_path / "t")
    lrs = [h["lr"] for h in r.history]
    assert 5 < r.step < 1000 and r.stopped_early
    assert lrs[-1] < 0.05 * 1e-2 and max(lrs) > 0.5 * 1e-2
    assert np.all(np.diff(lrs[2:]) <= 1e-12)                                 # monotone decay after warmup
    st = torch.load(tmp_path / "t" / "checkpoint.pt", weights_only=True)
    assert st["elapsed"] >= 1.0                                              # the clock survives a resume
    again = train(Slow(), reg_loss, reg_data(), quiet(lr=1e-2, steps=100_000, warmup_steps=2, max_seconds=1.0,
                                                       time_schedule=True, checkpoint_every=5),
                  out_dir=tmp_path / "t")
    assert again.step <= r.step + 1                                          # budget already spent: no new run


def test_ema_weights_are_returned_and_saved(tmp_path: Path):
    seed_everything(0)
    plain = Reg()
    seed_everything(0)
    averaged = Reg()
    train(plain, reg_loss, reg_data(), quiet(steps=30, lr=1e-2, seed=0))
    train(averaged, reg_loss, reg_data(), quiet(steps=30, lr=1e-2, seed=0, ema_decay=0.9), out_dir=tmp_path)
    saved = torch.load(tmp_path / "model.pt", weights_only=True)
    assert all(torch.equal(saved[k], v) for k, v in averaged.state_dict().items())   # model == model.pt
    diff = max(float((a - b).abs().max()) for a, b in zip(plain.state_dict().values(), averaged.state_dict().values()))
    assert diff > 1e-4                                                       # and it is the average, not the last
