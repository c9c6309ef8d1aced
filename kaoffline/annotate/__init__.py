"""Dataset -> annotated dataset (`ka annotate`): key actions and reassigned rewards per goal variant.

Names load on first use: `annotate.run` pulls in the predictor and torch, which the simulator-only
modules here (`continuations`, the decisive-step search) do not need.
"""

from kaoffline.lazy import lazy_exports

_WHERE = {
    "STRATEGIES": "core",
    "VARIANTS": "core",
    "AnnotateConfig": "core",
    "annotate_episodes": "core",
    "annotation_features": "core",
    "key_action_accuracy": "core",
    "DecisiveConfig": "decisive",
    "DecisiveError": "decisive",
    "decisive_accuracy": "decisive",
    "find_decisive": "decisive",
    "annotate_dataset": "run",
}

__all__ = sorted(_WHERE)


__getattr__ = lazy_exports(__name__, _WHERE)
