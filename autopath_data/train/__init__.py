"""Stage I of AutoPath: the Gaussian path prior and its maximum-likelihood trainer.

``GaussianPathPrior`` (model), ``train_stage1`` / ``Stage1Config`` (trainer),
``evaluate_prior`` (NLL + geometric checks), ``autopath-train`` (CLI).
"""

from autopath_data.train.model import GaussianPathPrior, PriorConfig, tanh_gaussian_log_prob
from autopath_data.train.stage1 import (
    PairSplits,
    Stage1Config,
    Stage1Result,
    TensorPairs,
    load_checkpoint,
    load_pairs,
    make_config,
    model_from_checkpoint,
    splits_from_tensors,
    train_stage1,
)

__all__ = [
    "GaussianPathPrior",
    "PairSplits",
    "PriorConfig",
    "Stage1Config",
    "Stage1Result",
    "TensorPairs",
    "load_checkpoint",
    "load_pairs",
    "make_config",
    "model_from_checkpoint",
    "splits_from_tensors",
    "tanh_gaussian_log_prob",
    "train_stage1",
]
