"""The dataset contract: feature names, dtypes and shapes of one frame = one transition.

An episode in memory is a dict of numpy arrays, one row per frame, keyed by the names below.
"""

from __future__ import annotations

import numpy as np

from kaoffline.errors import KaError

FPS = 25  # env dt = 20 substeps x 2 ms = 0.04 s
TASK = "reach the desired goal"


class DataError(KaError, ValueError):
    """Bad dataset input: the message names the file, the field and what was expected."""


def collect_features(obs_dim: int = 25) -> dict[str, dict]:
    """LeRobot feature spec of a collected dataset: the data contract (README, "A frame is one transition")."""
    f32, boolean = "float32", "bool"
    return {
        "observation.state": {"dtype": f32, "shape": (obs_dim,), "names": None},
        "observation.achieved_goal": {"dtype": f32, "shape": (3,), "names": ["x", "y", "z"]},
        "observation.desired_goal": {"dtype": f32, "shape": (3,), "names": ["x", "y", "z"]},
        "action": {"dtype": f32, "shape": (4,), "names": ["dx", "dy", "dz", "gripper"]},
        "next.observation.state": {"dtype": f32, "shape": (obs_dim,), "names": None},
        "next.observation.achieved_goal": {"dtype": f32, "shape": (3,), "names": ["x", "y", "z"]},
        "next.reward": {"dtype": f32, "shape": (1,), "names": None},
        "next.success": {"dtype": boolean, "shape": (1,), "names": None},
        "next.done": {"dtype": boolean, "shape": (1,), "names": None},
        "complementary_info.contact": {"dtype": boolean, "shape": (1,), "names": None},
    }


CONTRACT_KEYS = tuple(collect_features())

# The simulator state at reset (`FetchEnv.get_sim_state`: MuJoCo's integration state and the
# float64 goal), the same on every frame of an episode: what `kaoffline.envs.replay` restores
# before replaying the episode's actions. A frame column, so that LeRobot's merge, split and
# delete_episodes carry it with the episode; on every frame rather than the first, so that no
# frame holds a placeholder and the per-episode stats describe a real value. Collected datasets
# have it; the contract (CONTRACT_KEYS) does not require it, and only replay asks for it.
SIM_STATE_KEY = "complementary_info.initial_sim_state"


def sim_state_feature(names: list[str]) -> dict[str, dict]:
    """The feature spec of SIM_STATE_KEY for a state of these value names (`FetchEnv.sim_state_names`)."""
    return {SIM_STATE_KEY: {"dtype": "float64", "shape": (len(names),), "names": list(names)}}


def check_episode(episode: dict[str, np.ndarray], features: dict[str, dict], where: str = "episode") -> int:
    """Raise DataError unless every feature is present with its dtype and shape; return T."""
    lengths = set()
    for key, spec in features.items():
        if key not in episode:
            raise DataError(f"{where}: missing field {key!r}")
        value = episode[key]
        want = (len(value),) + tuple(spec["shape"])
        if value.shape != want or value.dtype != np.dtype(spec["dtype"]):
            raise DataError(f"{where}: field {key!r} is {value.dtype}{value.shape}, expected {spec['dtype']}{want}")
        lengths.add(len(value))
    if len(lengths) != 1:
        raise DataError(f"{where}: fields have different lengths {sorted(lengths)}")
    return lengths.pop()
