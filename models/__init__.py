"""``torch.nn.Module``s and their losses, one model per file, and the one training loop (:mod:`models.train`).

No tracking/orchestration imports here: :mod:`tasks.registry` (MLflow) is imported explicitly by the
callers that need it; the loop is ``models.train.train``. The names below load on first use (PEP 562), so importing a torch-free submodule such
as :mod:`models.train_config` (the stage configs, the CLI) does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "TrainConfig": "models.train_config", "TrainResult": "models.train",
    "NonFiniteLossError": "models.train", "CheckpointMismatchError": "models.train",
    "GarmageVAE": "models.vae", "VAEConfig": "models.vae", "VAE_SIZES": "models.vae", "vae_config": "models.vae",
    "VAELoss": "models.vae", "VAELossConfig": "models.vae", "PanelBatch": "models.vae",
    "evaluate_reconstruction": "models.vae",
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'models' has no attribute {name!r}")
    mod = importlib.import_module(_LAZY[name])
    return getattr(mod, name)
