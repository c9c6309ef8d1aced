"""`ka reproduce`: the paper's experiment grid as one resumable command on Ray Tune.

spec       the TOML spec -> a validated, ordered list of runs (pure; no Ray)
runs       what a run directory holds, the resume check, the per-run lock
predictors one predictor per recipe: collect its datasets, train it
trial      one run as a Tune function trainable: train_policy, then evaluate best and last
progress   the live table (a Tune callback)
report     tables next to the paper's, curves, dot maps, per-zone success, budget
driver     reproduce(): the order of work, Ray start-up, the Tuner
"""

from kaoffline.reproduce.spec import SpecError, load_spec, plan_runs, select

__all__ = ["SpecError", "load_spec", "plan_runs", "reproduce", "select"]


def __getattr__(name: str):
    if name == "reproduce":  # the driver pulls in pandas and matplotlib: load it on first use
        from kaoffline.reproduce.driver import reproduce

        return reproduce
    raise AttributeError(f"module 'kaoffline.reproduce' has no attribute {name!r}")
