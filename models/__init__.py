"""``torch.nn.Module``s and their losses, one model per file, and the one training loop (:mod:`models.train`).

No tracking/orchestration imports here: :mod:`tasks.registry` (MLflow) is imported explicitly by the
callers that need it.
"""

from models.train import CheckpointMismatchError, NonFiniteLossError, TrainConfig, TrainResult, train
from models.vae import (VAE_SIZES, GarmageVAE, PanelBatch, VAEConfig, VAELoss, VAELossConfig,
                        evaluate_reconstruction, vae_config)

__all__ = [
    "GarmageVAE", "VAEConfig", "VAE_SIZES", "vae_config", "VAELoss", "VAELossConfig", "PanelBatch",
    "evaluate_reconstruction", "train", "TrainConfig", "TrainResult", "NonFiniteLossError", "CheckpointMismatchError",
]
