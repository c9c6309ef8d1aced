"""Dataset -> annotated dataset (`ka annotate`): key actions and reassigned rewards per goal variant."""

from kaoffline.annotate.core import (
    STRATEGIES,
    VARIANTS,
    AnnotateConfig,
    annotate_episodes,
    annotation_features,
    key_action_accuracy,
)
from kaoffline.annotate.decisive import DecisiveConfig, DecisiveError, decisive_accuracy, find_decisive
from kaoffline.annotate.run import annotate_dataset

__all__ = ["STRATEGIES", "VARIANTS", "AnnotateConfig", "DecisiveConfig", "DecisiveError", "annotate_dataset",
           "annotate_episodes", "annotation_features", "decisive_accuracy", "find_decisive", "key_action_accuracy"]
