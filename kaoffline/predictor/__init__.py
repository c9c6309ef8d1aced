"""The rewards-prediction model and its offline training (`ka train predictor`)."""

from kaoffline.predictor.model import PredictorConfig, RewardPredictor, load_predictor, model_inputs, save_predictor
from kaoffline.predictor.train import TrainConfig, episodes_by_index, fit, offset_metrics, training_examples

__all__ = [
    "PredictorConfig",
    "RewardPredictor",
    "TrainConfig",
    "episodes_by_index",
    "fit",
    "load_predictor",
    "model_inputs",
    "offset_metrics",
    "save_predictor",
    "training_examples",
]
