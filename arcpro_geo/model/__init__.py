"""The learned model (the only package that imports torch): config, sparse-conv encoder,
transformer decoder, grammar-constrained decoding, training, checkpoints and the predictor.

Entry points: :class:`Predictor` (points -> programs), :func:`arcpro_geo.model.train.train`
(``arcpro train``), :func:`load_model` / :func:`save_checkpoint`.
"""
from .checkpoint import CheckpointError, export_fp16, load_model, read_metadata, save_checkpoint
from .config import MODEL_CONFIGS, ModelConfig, RunConfig, TrainConfig, load_run_config, model_config
from .decode import Strategy, generate, tokens_to_program
from .net import ArcProModel
from .predictor import DEFAULT_WEIGHTS, Prediction, Predictor

__all__ = [
    "ArcProModel", "CheckpointError", "DEFAULT_WEIGHTS", "MODEL_CONFIGS", "ModelConfig", "Prediction", "Predictor",
    "RunConfig", "Strategy", "TrainConfig", "export_fp16", "generate", "load_model", "load_run_config",
    "model_config", "read_metadata", "save_checkpoint", "tokens_to_program",
]
