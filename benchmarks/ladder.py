"""The compute ladder: the same garment and generation metrics for each rung, a table and a plot.

Each rung is a checkout (or a copy of one) where ``dvc repro`` ran under that rung's params: its
``metrics/{generation,garment,simulate,jigsaw}.json``, ``checkpoints/*/manifest.json`` (training seconds) and
``outputs/generate/*/garment.obj`` (the one-piece rate of the generated garments,
:func:`garmage.postprocess.metrics.one_piece_fraction`). Prints one JSON object per rung, then the markdown
table (``docs/ladder.md`` holds it), and writes the plot of quality against training compute (``--png``;
with ``--mlflow`` also logged to the tracking store as an artifact of a run named ``ladder``).

Run: ``PYTHONPATH=. python benchmarks/ladder.py --rung "rung 0=/path/to/default-run" --rung "rung 1=/path/to/
release-run" [--wall "rung 0=1500"] [--extra "rung 1=partswap.json"] --png docs/ladder.png [--mlflow]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

TRAIN_STAGES = ("train_vae", "train_jigsaw", "train_sketch", "train_points", "train_dit")


def _load(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _one_piece(root: Path) -> tuple[float | None, int]:
    from garmage.io.obj import read_obj
    from garmage.postprocess.metrics import ONE_PIECE, one_piece_fraction

    objs = sorted((root / "outputs" / "generate").glob("*/garment.obj"))
    fr = []
    for o in objs:
        try:
            fr.append(one_piece_fraction(read_obj(o)))
        except (ValueError, OSError):
            fr.append(0.0)
    idx = _load(root / "outputs" / "generate" / "index.json").get("garments", [])
    n = max(len(idx), len(objs))            # a garment that failed post-processing is not one piece
    return (float(np.sum(np.asarray(fr) >= ONE_PIECE) / n) if n else None), n


def stage_seconds(log: Path) -> dict[str, dict[str, float]]:
    """Per stage, the ``seconds`` / ``train_seconds`` of the stage's JSON line in a ``dvc repro`` log."""
    out: dict[str, dict[str, float]] = {}
    for line in log.read_text(errors="replace").splitlines():
        line = line.strip()
        if not (line.startswith("{") and '"stage"' in line):
            continue
        try:
            d = json.loads(line)
        except json.JSONDecodeError:
            continue
        out[str(d["stage"])] = {k: float(d[k]) for k in ("seconds", "train_seconds") if k in d}
    return out


def rung_figures(root: Path) -> dict[str, Any]:
    gen = _load(root / "metrics" / "generation.json")
    gar = _load(root / "metrics" / "garment.json").get("generated", {})
    sim = _load(root / "metrics" / "simulate.json")
    jig = _load(root / "metrics" / "jigsaw.json")
    train_s = {}
    for st in TRAIN_STAGES:
        d = {"train_vae": "vae", "train_jigsaw": "jigsaw", "train_sketch": "sketch", "train_points": "points",
             "train_dit": "dit"}[st]
        fig = _load(root / "checkpoints" / d / "manifest.json").get("figures", {})
        s = fig.get("train_seconds", fig.get("seconds"))
        if s is not None:
            train_s[st] = float(s)
    one, n_gen = _one_piece(root)
    dit_samples = None
    try:
        import yaml

        pt = yaml.safe_load((root / "params.yaml").read_text())["train_dit"]["train"]
        dit_samples = float(pt["steps"]) * float(pt["batch_size"])
    except (OSError, KeyError, TypeError, ValueError):
        pass
    g = lambda k: gen.get(k)  # noqa: E731
    return {
        "mmd": g("dit_mmd"), "cov": g("dit_cov"), "jsd": g("dit_jsd"),
        "train_copy_mmd": g("train_copy_mmd"), "train_copy_cov": g("train_copy_cov"), "train_copy_jsd": g("train_copy_jsd"),
        "panel_shuffle_mmd": g("panel_shuffle_mmd"), "panel_shuffle_cov": g("panel_shuffle_cov"),
        "panel_shuffle_jsd": g("panel_shuffle_jsd"),
        "panel_count_accuracy": gar.get("panel_count_accuracy"), "panel_iou": gar.get("panel_iou"),
        "stitch_f1": gar.get("stitch_f1"), "chamfer_mm": gar.get("chamfer_mm"), "garment_samples": gar.get("garments"),
        "category": g("category_accuracy_guided"), "length_rho": g("length_spearman_guided"),
        "sleeve": g("sleeve_accuracy_guided"),
        "sketch_cd_mm": g("cond_sketch_chamfer_mm_generated"), "sketch_retrieval_mm": g("cond_sketch_chamfer_mm_retrieval"),
        "points_cd_mm": g("cond_points_chamfer_mm_generated"), "points_retrieval_mm": g("cond_points_chamfer_mm_retrieval"),
        "ssr_generated": sim.get("ssr_generated"), "generated_draped": sim.get("generated_garments"),
        "ssr_heldout": (sim.get("ssr") or {}).get("garmage"),
        "one_piece_rate": one, "generated_garments": n_gen,
        "jigsaw_roundtrip_stitch_f1": ((jig.get("test") or {}).get("roundtrip") or {}).get("model", {}).get("stitch_f1")
        if isinstance(jig.get("test"), dict) else None,
        "reference_garments": g("reference_garments"),
        "train_seconds": train_s, "train_seconds_total": float(sum(train_s.values())) if train_s else None,
        "dit_samples": dit_samples,
    }


def _fmt(v: Any, nd: int = 3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{nd}g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


ROWS = [
    ("MMD ×1e-3 (train-copy / panel-shuffle)", lambda f: f"{_fmt(f['mmd'])} ({_fmt(f['train_copy_mmd'])} / {_fmt(f['panel_shuffle_mmd'])})"),
    ("COV % (train-copy / panel-shuffle)", lambda f: f"{_fmt(f['cov'])} ({_fmt(f['train_copy_cov'])} / {_fmt(f['panel_shuffle_cov'])})"),
    ("JSD (train-copy / panel-shuffle)", lambda f: f"{_fmt(f['jsd'])} ({_fmt(f['train_copy_jsd'])} / {_fmt(f['panel_shuffle_jsd'])})"),
    ("#Panels accuracy", lambda f: _fmt(f["panel_count_accuracy"])),
    ("Panel-IoU", lambda f: _fmt(f["panel_iou"])),
    ("stitch F1 (seam graph)", lambda f: _fmt(f["stitch_f1"])),
    ("Chamfer mm", lambda f: _fmt(f["chamfer_mm"])),
    ("category / length ρ / sleeve", lambda f: f"{_fmt(f['category'])} / {_fmt(f['length_rho'])} / {_fmt(f['sleeve'])}"),
    ("sketch CD mm (retrieval)", lambda f: f"{_fmt(f['sketch_cd_mm'])} ({_fmt(f['sketch_retrieval_mm'])})"),
    ("points CD mm (retrieval)", lambda f: f"{_fmt(f['points_cd_mm'])} ({_fmt(f['points_retrieval_mm'])})"),
    ("SSR generated (draped)", lambda f: f"{_fmt(f['ssr_generated'])} ({_fmt(f['generated_draped'])})"),
    ("one-piece rate (garments)", lambda f: f"{_fmt(f['one_piece_rate'])} ({_fmt(f['generated_garments'])})"),
    ("reference garments", lambda f: _fmt(f["reference_garments"])),
    ("DiT training samples (steps × batch)", lambda f: _fmt(f.get("dit_samples"))),
    ("training wall s (VAE+Jigsaw+sketch+points+DiT)", lambda f: _fmt(f["train_seconds_total"])),
    ("wall s (dvc repro)", lambda f: _fmt(f.get("wall_seconds"))),
]


def table(rungs: dict[str, dict]) -> str:
    names = list(rungs)
    lines = ["| measure | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for label, fn in ROWS:
        lines.append(f"| {label} | " + " | ".join(fn(rungs[n]) for n in names) + " |")
    return "\n".join(lines)


def plot(rungs: dict[str, dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in rungs if rungs[n].get("dit_samples")]
    x = [rungs[n]["dit_samples"] for n in names]
    series = [("MMD ×1e-3 (↓)", "mmd", 0), ("JSD (↓)", "jsd", 0), ("Chamfer mm (↓)", "chamfer_mm", 0),
              ("one-piece rate (↑)", "one_piece_rate", 1), ("SSR generated (↑)", "ssr_generated", 1),
              ("sleeve / category (↑)", "sleeve", 1), ("Panel-IoU (↑)", "panel_iou", 1), ("stitch F1 (↑)", "stitch_f1", 1)]
    fig, axes = plt.subplots(2, 4, figsize=(14, 6))
    for ax, (title, key, _) in zip(axes.ravel(), series):
        y = [rungs[n].get(key) for n in names]
        ax.plot(x, [v if v is not None else np.nan for v in y], "o-")
        if key == "sleeve":
            ax.plot(x, [rungs[n].get("category") or np.nan for n in names], "s--", label="category")
            ax.legend(fontsize=7)
        for xi, yi, n in zip(x, y, names):
            if yi is not None:
                ax.annotate(n, (xi, yi), fontsize=7, textcoords="offset points", xytext=(3, 3))
        ax.set_title(title, fontsize=9)
        ax.set_xscale("log")
        ax.set_xlabel("DiT training samples", fontsize=8)
    fig.suptitle("GarmageNet pipeline: quality against training compute (one rung per point)")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rung", action="append", default=[], help="NAME=DIR (a checkout that ran dvc repro)")
    ap.add_argument("--wall", action="append", default=[], help="NAME=SECONDS: the rung's measured dvc repro wall time")
    ap.add_argument("--log", action="append", default=[], help="NAME=FILE: the rung's dvc repro log (stage seconds)")
    ap.add_argument("--figures", action="append", default=[],
                    help="NAME=JSON: figures measured elsewhere for that rung (override; say where in the docs)")
    ap.add_argument("--png", default="", help="write the plot here")
    ap.add_argument("--json", default="", help="write the figures here")
    ap.add_argument("--mlflow", action="store_true", help="log the plot and figures to MLflow (run 'ladder')")
    args = ap.parse_args()
    rungs: dict[str, dict] = {}
    for spec in args.rung:
        name, _, d = spec.partition("=")
        rungs[name] = rung_figures(Path(d))
    for spec in args.log:
        name, _, f = spec.partition("=")
        st = stage_seconds(Path(f))
        rungs[name]["stage_seconds"] = st
        tr = {k: v.get("train_seconds", v.get("seconds", 0.0)) for k, v in st.items() if k in TRAIN_STAGES}
        if tr:
            rungs[name]["train_seconds"] = tr
            rungs[name]["train_seconds_total"] = float(sum(tr.values()))
        rungs[name]["wall_seconds"] = float(sum(v.get("seconds", 0.0) for v in st.values()))
    for spec in args.figures:
        name, _, f = spec.partition("=")
        rungs.setdefault(name, {k: None for k in rung_figures(Path("/nonexistent"))})
        rungs[name].update(json.loads(Path(f).read_text()))
    for spec in args.wall:
        name, _, s = spec.partition("=")
        rungs[name]["wall_seconds"] = float(s)
    for n, f in rungs.items():
        print(json.dumps({n: f}, default=float))
    print(table(rungs))
    if args.json:
        Path(args.json).write_text(json.dumps(rungs, indent=1, default=float) + "\n")
    if args.png:
        plot(rungs, Path(args.png))
        if args.mlflow:
            import tasks.env  # noqa: F401
            from tasks.tracking import _mlflow

            ml = _mlflow(None)
            with ml.start_run(run_name="ladder", tags={"stage": "ladder"}):
                ml.log_artifact(args.png)
                for n, f in rungs.items():
                    ml.log_metrics({f"{n.replace(' ', '_')}.{k}": float(v) for k, v in f.items()
                                    if isinstance(v, (int, float)) and v is not None and np.isfinite(v)})


if __name__ == "__main__":
    main()
