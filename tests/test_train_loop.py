"""The shared training loop (models/train.py): schedule, clipping, resume, non-finite stop, checkpoints."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from models.train import (EpochBatches, NonFiniteLossError, TrainConfig, TrainWarning, atomic_save, batch_size_of,
                          load_weights, lr_at, move_batch, seed_everything, train)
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
    with pytest.warns(TrainWarning, match="UNDERTRAINED"):
        r = train(Slow(), reg_loss, reg_data(), quiet(lr=1e-2, steps=100_000, warmup_steps=2, max_seconds=1.0,
                                                       time_schedule=True, checkpoint_every=5),
                  out_dir=tmp_path / "t")
    assert r.clock_bound and r.warnings[-1].startswith("UNDERTRAINED")    # warned (TrainWarning by default)
    lrs = [h["lr"] for h in r.history]
    assert 5 < r.step < 1000 and r.stopped_early
    assert lrs[-1] < 0.05 * 1e-2 and max(lrs) > 0.5 * 1e-2
    assert np.all(np.diff(lrs[2:]) <= 1e-12)                                 # monotone decay after warmup
    st = torch.load(tmp_path / "t" / "checkpoint.pt", weights_only=True)
    assert st["elapsed"] >= 1.0                                              # the clock survives a resume
    again = train(Slow(), reg_loss, reg_data(), quiet(lr=1e-2, steps=100_000, warmup_steps=2, max_seconds=1.0,
                                                       time_schedule=True, checkpoint_every=5),
                  out_dir=tmp_path / "t", warn=lambda line: None)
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


#################################################################################
#            precision, warmup and the clock, resume safety, accumulation, DDP    #
#################################################################################

def test_precision_auto_is_bf16_only_where_native(monkeypatch):
    from models.train import native_bf16, resolve_precision

    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False)
    assert not native_bf16("cpu")
    assert resolve_precision("auto", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    said = []
    r = train(Reg(), reg_loss, reg_data(), quiet(steps=2, precision="auto"), warn=said.append)
    assert r.precision == "fp32" and said == []
    r = train(Reg(), reg_loss, reg_data(), quiet(steps=2, precision="bf16"), warn=said.append)
    assert r.precision == "bf16" and len(said) == 1 and "emulated" in said[0]          # one line about it
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)
    assert resolve_precision("auto", "cpu") == "bf16"
    assert train(Reg(), reg_loss, reg_data(), quiet(steps=2, precision="auto")).precision == "bf16"

    def broken():
        raise RuntimeError("no oneDNN")

    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", broken)
    assert resolve_precision("auto", "cpu") == "fp32"                                   # guarded
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert resolve_precision("auto", "cuda") == "fp32"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert resolve_precision("auto", "cuda:0") == "bf16"
    assert TrainConfig().precision == "auto"
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)
    monkeypatch.setenv("GARMAGE_NATIVE_BF16", "0")                                    # reported unavailable
    assert resolve_precision("auto", "cpu") == "fp32"


def test_warmup_is_a_small_fraction_of_the_steps_run(monkeypatch):
    from models.train import warmup_of

    assert warmup_of(quiet(warmup_steps=100, steps=1000), 1000) == 50                  # 5 % cap
    assert warmup_of(quiet(warmup_steps=20, steps=1000), 1000) == 20
    assert warmup_of(quiet(warmup_steps=20, steps=10), 10) == 0

    import importlib
    import types

    mt = importlib.import_module("models.train")        # the module (models.train is also the function)

    clock = [0.0]                                       # a fake clock: each forward takes 1/64 s
    monkeypatch.setattr(mt, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))

    class Ticking(Reg):
        def forward(self, x):
            clock[0] += 1 / 64
            return super().forward(x)

    said = []
    seed_everything(0)
    r = train(Ticking(), reg_loss, reg_data(), quiet(lr=1e-2, steps=20_000, warmup_steps=5_000, max_seconds=1.25),
              warn=said.append)
    # 80 steps fit the clock; after 1 + 3 timed steps the loop sees it and cuts the warmup to 5 % of 80
    assert r.clock_bound and r.stopped_early and r.planned_steps == 20_000 and r.step == 80
    assert r.warmup_steps == 4                                                          # not 1,000 (5 % of plan)
    lrs = [h["lr"] for h in r.history]
    assert lrs[:4] == pytest.approx([1e-5, 2e-5, 3e-5, 4e-5])                      # the probe's steps: 1/1000 ...
    assert lrs[4] == pytest.approx(1e-2, rel=1e-6) and lrs[-1] < lrs[5]             # ... then the peak, cosine
    assert len(said) == 2 and "~80 of 20000 planned steps; warmup cut from 1000 to 4" in said[0]
    assert said[1].startswith("UNDERTRAINED: train: only 80 of 20000 planned steps ran (0 %)")
    assert all("\n" not in x for x in said) and r.warnings == said
    # a clock that binds past half the plan: one plain line, no alarm
    said.clear()
    r = train(Ticking(), reg_loss, reg_data(), quiet(steps=100, max_seconds=60 / 64), warn=said.append)
    assert r.clock_bound and r.step == 60
    assert said == ["train: the clock bound: max_seconds=0.9375 stopped the run after 60 of 100 planned steps "
                    "(60 %); the weights depend on this machine's speed"]
    monkeypatch.undo()
    # a step-bound run: the clock guard changes nothing, not a bit
    seed_everything(0)
    a = train(Reg(), reg_loss, reg_data(), quiet(steps=30, warmup_steps=10, warmup_fraction=0.5, max_seconds=600))
    seed_everything(0)
    m = Reg()
    b = train(m, reg_loss, reg_data(), quiet(steps=30, warmup_steps=10, warmup_fraction=0.5))
    assert not a.clock_bound and a.warnings == [] and a.warmup_steps == b.warmup_steps == 10
    assert [h["loss"] for h in a.history] == [h["loss"] for h in b.history]


def test_checkpoint_in_state_dir_and_mismatch_refused(tmp_path: Path):
    from models.train import CheckpointMismatchError, fingerprint

    out, state = tmp_path / "out", tmp_path / "state"
    fp = fingerprint(vae_config("tiny", 16), "data-v1")
    cfg = quiet(steps=6, checkpoint_every=3)
    train(Reg(), reg_loss, reg_data(), cfg, out_dir=out, state_dir=state, fingerprint=fp)
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.pt"]
    assert sorted(p.name for p in state.iterdir()) == ["checkpoint.pt"]
    import json
    assert json.loads((out / "config.json").read_text())["resolved"]["precision"] == "fp32"
    for bad, word in ((dict(cfg=quiet(steps=6, checkpoint_every=3, lr=1e-3)), "lr: 0.0005 -> 0.001"),
                      (dict(fp=fingerprint(vae_config("tiny", 16), "data-v2")), "fingerprint"),
                      (dict(cfg=quiet(steps=8, checkpoint_every=3)), "steps: 6 -> 8")):
        with pytest.raises(CheckpointMismatchError) as e:
            train(Reg(), reg_loss, reg_data(), bad.get("cfg", cfg), out_dir=out, state_dir=state,
                  fingerprint=bad.get("fp", fp))
        assert "\n" not in str(e.value) and word in str(e.value) and "checkpoint.pt" in str(e.value)
    # fields that cannot change the weights are exempt: a finished run resumes to no new step
    r = train(Reg(), reg_loss, reg_data(), quiet(steps=6, checkpoint_every=2, log_every=3, max_seconds=99),
              out_dir=out, state_dir=state, fingerprint=fp)
    assert r.step == 6 and r.resumed_from == 6
    # a checkpoint that needs pickle (an older loop's numpy RNG state) is refused, not unpickled
    torch.save({"format": 2, "rng": np.random.get_state()}, state / "checkpoint.pt")
    with pytest.raises(CheckpointMismatchError, match="weights_only"):
        train(Reg(), reg_loss, reg_data(), cfg, out_dir=out, state_dir=state, fingerprint=fp)
    assert train(Reg(), reg_loss, reg_data(), cfg, out_dir=out, state_dir=state, resume=False).step == 6


_CHILD = r'''
import os, signal, sys
import torch
sys.path.insert(0, {tests!r})
torch.set_num_threads(1)
from test_train_loop import Reg, quiet, reg_data, reg_loss
from models.train import seed_everything, train

def kill_at(step, m):
    if step == int(sys.argv[2]) and "loss" in m:
        os.kill(os.getpid(), signal.SIGKILL)             # no cleanup, no flush: a real kill

seed_everything(3)
train(Reg(), reg_loss, reg_data(), quiet(**{cfg}), out_dir=sys.argv[1] + "/out", state_dir=sys.argv[1] + "/state",
      on_metrics=kill_at)
'''


def test_sigkilled_subprocess_resumes_to_the_same_bits(tmp_path: Path):
    import signal
    import subprocess
    import sys

    kw = dict(steps=100, lr=3e-3, warmup_steps=10, checkpoint_every=10, ema_decay=0.9, seed=3)
    script = tmp_path / "child.py"
    script.write_text(_CHILD.format(tests=str(Path(__file__).parent), cfg=kw))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]),
                                                        os.environ.get("PYTHONPATH", "")]), "OMP_NUM_THREADS": "1"}
    p = subprocess.run([sys.executable, str(script), str(tmp_path), "55"], env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
    st = torch.load(tmp_path / "state" / "checkpoint.pt", weights_only=True)
    assert st["step"] == 50 and not (tmp_path / "out" / "model.pt").exists()
    torch.manual_seed(99)                                                    # another init: must not matter
    resumed = train(Reg(), reg_loss, reg_data(), quiet(**kw), out_dir=tmp_path / "out", state_dir=tmp_path / "state")
    seed_everything(3)
    train(Reg(), reg_loss, reg_data(), quiet(**kw), out_dir=tmp_path / "ref")
    assert resumed.resumed_from == 50 and resumed.step == 100
    a = torch.load(tmp_path / "out" / "model.pt", weights_only=True)
    b = torch.load(tmp_path / "ref" / "model.pt", weights_only=True)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_grad_accumulation_equals_a_bigger_batch():
    g = np.random.default_rng(0)
    X = torch.from_numpy(g.normal(size=(64, 8)).astype(np.float32))
    Y = X @ torch.linspace(-1, 1, 8) + 0.1 * torch.from_numpy(g.normal(size=64).astype(np.float32))

    def loss(m, b):
        x, y = b
        return {"loss": ((m(x)[:, 0] - y) ** 2).mean()}

    def run(bs, k):
        torch.manual_seed(0)
        m = nn.Linear(8, 1)
        data = EpochBatches(64, bs, lambda i: (X[i], Y[i]), seed=5)
        r = train(m, loss, data, quiet(steps=12, lr=5e-2, grad_accum_steps=k, warmup_steps=2, warmup_fraction=0.2))
        return m, r

    big, rb = run(32, 1)
    acc, ra = run(8, 4)
    assert rb.step == ra.step == 12
    for p, q in zip(big.parameters(), acc.parameters()):
        assert float((p - q).detach().abs().max()) < 1e-6
    assert [h["loss"] for h in ra.history] == pytest.approx([h["loss"] for h in rb.history], abs=1e-6)
    assert ra.history[0]["loss"] > 2 * ra.history[-1]["loss"]                            # it learns
    # epochs count optimizer steps: 64 / 8 = 8 batches per epoch, 4 per step -> 2 steps per epoch
    assert train(nn.Linear(8, 1), loss, EpochBatches(64, 8, lambda i: (X[i], Y[i])),
                 quiet(epochs=3, grad_accum_steps=4)).step == 6


def test_move_batch_nested_and_rank_split():
    @dataclass
    class Inner:
        a: torch.Tensor
        tag: str

    @dataclass
    class Outer:
        img: torch.Tensor
        inner: Inner
        extra: dict
        seq: tuple

    b = Outer(torch.zeros(3, 4, 8, 8), Inner(torch.ones(3, 2), "x"), {"m": [torch.zeros(3)], "n": 5},
              (torch.zeros(3, 4, 8, 8), None))
    m = move_batch(b, "cpu", channels_last=True)
    assert isinstance(m.inner, Inner) and m.inner.tag == "x" and m.extra["n"] == 5
    assert m.img.is_contiguous(memory_format=torch.channels_last)
    assert m.seq[0].is_contiguous(memory_format=torch.channels_last) and m.seq[1] is None
    assert batch_size_of(b) == 3 and batch_size_of((torch.zeros(5, 2), 1)) == 5
    assert batch_size_of({"x": torch.zeros(7)}) == 7
    # EpochBatches(rank, world_size): same permutation, disjoint batches, equal counts
    parts = [list(EpochBatches(50, 4, lambda i: i.tolist(), seed=2, rank=r, world_size=3)(1)) for r in range(3)]
    assert [len(p) for p in parts] == [4, 4, 4]
    flat = [x for p in parts for bb in p for x in bb]
    assert len(set(flat)) == len(flat) == 48
    whole = list(EpochBatches(50, 4, lambda i: i.tolist(), seed=2)(1))
    assert parts[1][0] == whole[1] and parts[0][1] == whole[3]
    assert list(EpochBatches(50, 4, lambda i: i.tolist(), seed=2).iter_from(1, 5)) == whole[5:]


_DDP_CHILD = r'''
import os, sys
import torch
import torch.distributed as dist
sys.path.insert(0, {tests!r})
torch.set_num_threads(1)
from test_train_loop import Reg, quiet, reg_loss, XYBatch
from models.train import EpochBatches, seed_everything, train
import numpy as np

dist.init_process_group("gloo")
rank, world = dist.get_rank(), dist.get_world_size()
g = np.random.default_rng(0)
X = torch.from_numpy(g.normal(size=(64, 8)).astype(np.float32))
Y = X @ torch.arange(8, dtype=torch.float32) / 8
data = EpochBatches(64, 4, lambda i: XYBatch(X[i], Y[i], torch.ones(len(i), dtype=torch.bool)), seed=0,
                    rank=rank, world_size=world)
seed_everything(100 + rank)                              # different inits: DDP starts every rank from rank 0's
root = sys.argv[1]
m = Reg()
r = train(m, reg_loss, data, quiet(steps=8, lr=1e-2, grad_accum_steps=2, checkpoint_every=4),
          out_dir=f"{{root}}/out{{rank}}", state_dir=f"{{root}}/state{{rank}}", on_metrics=lambda s, m: open(
              f"{{root}}/metrics{{rank}}.txt", "a").write(f"{{s}}\n"))
torch.save({{"step": r.step, "world": r.world_size, "weights": m.state_dict()}},
           f"{{root}}/result{{rank}}.pt")
dist.destroy_process_group()
'''


@pytest.mark.timeout(180)                                 # 2 processes + torchrun: ~10 s on 2 cores
def test_ddp_two_gloo_ranks_agree_and_rank0_alone_writes(tmp_path: Path):
    import shutil
    import subprocess
    import sys

    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent)) or shutil.which("torchrun")
    if torchrun is None:
        pytest.skip("torchrun is not installed")
    script = tmp_path / "ddp.py"
    script.write_text(_DDP_CHILD.format(tests=str(Path(__file__).parent)))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]),
                                                        os.environ.get("PYTHONPATH", "")]), "OMP_NUM_THREADS": "1"}
    p = subprocess.run([torchrun, "--standalone", "--nproc_per_node", "2", str(script), str(tmp_path)], env=env,
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-3000:]
    assert sorted(x.name for x in (tmp_path / "out0").iterdir()) == ["config.json", "model.pt"]
    assert (tmp_path / "state0" / "checkpoint.pt").is_file()
    assert not (tmp_path / "out1").exists() and not (tmp_path / "state1").exists()         # rank 1 wrote nothing
    assert (tmp_path / "metrics0.txt").read_text().split() == [str(s) for s in range(1, 9)]
    assert not (tmp_path / "metrics1.txt").exists()
    r0, r1 = (torch.load(tmp_path / f"result{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["step"] == r1["step"] == 8 and r0["world"] == 2
    assert all(torch.equal(r0["weights"][k], r1["weights"][k]) for k in r0["weights"])    # the ranks agree
    st = torch.load(tmp_path / "state0" / "checkpoint.pt", weights_only=True)
    assert len(st["rng"]) == 2 and st["world_size"] == 2
    w = torch.load(tmp_path / "out0" / "model.pt", weights_only=True)
    assert all(torch.equal(w[k], v) for k, v in st["model"].items())
    assert all(torch.equal(w[k], v) for k, v in r0["weights"].items())
    seed_everything(100)                                                       # rank 0's init
    init = Reg()
    assert max(float((init.state_dict()[k] - w[k]).abs().max()) for k in w) > 1e-4          # it trained
