import os
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True, scope="session")
def _hf_cache(tmp_path_factory):
    # LeRobot's reader builds an Arrow copy of the data under HF_DATASETS_CACHE: keep it in tmp
    os.environ["HF_DATASETS_CACHE"] = str(tmp_path_factory.mktemp("hf-datasets-cache"))


def _scheduling() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


def _put_back(before: tuple[int, int]) -> tuple[int, int] | None:
    """Restore this thread's scheduling to `before`; what it had found instead, or None."""
    after = _scheduling()
    if after == before:
        return None
    os.sched_setscheduler(0, before[0], os.sched_param(before[1]))
    return after


@pytest.fixture(autouse=True)
def _scheduling_kept():
    # SVT-AV1 (LeRobot's default video codec) makes the thread that opens an encoder SCHED_FIFO 99
    # when run as root, and every thread started after inherits it: a real-time test process whose
    # OpenMP threads spin-wait starves the rest of the machine, and pinned to one core it livelocks.
    # A test that changes the process's scheduling fails here, and the policy is put back.
    before = _scheduling()
    yield
    if (after := _put_back(before)) is not None:
        pytest.fail(f"the test left this thread's scheduling at {after} (policy, priority), not {before}")


@contextmanager
def keep_scheduling():
    """Put the calling thread's scheduling back after the block (see `_scheduling_kept`)."""
    before = _scheduling()
    try:
        yield
    finally:
        _put_back(before)


def ka(*args, check=True, **kw) -> subprocess.CompletedProcess:
    """Run the real `ka` command line in a subprocess."""
    r = subprocess.run(
        [sys.executable, "-m", "kaoffline.cli.main", *map(str, args)], capture_output=True, text=True, **kw
    )
    if check and r.returncode != 0:
        raise AssertionError(f"ka {' '.join(map(str, args))} failed:\n{r.stdout}\n{r.stderr}")
    return r


def tree_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


def load_lerobot(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("kaoffline/test", root=root)


def tiny_dataset(
    root: Path, mutate=lambda episode, features: None, obs_dim: int = 25, env_id: str = "FetchPush-v4"
) -> None:
    """A one-episode LeRobot dataset of random values (real format), after `mutate(episode, features)`."""
    import numpy as np

    from kaoffline.data import LeRobotWriter, collect_features

    features = collect_features(obs_dim)
    rng = np.random.default_rng(0)
    episode = {
        k: (np.zeros((50, 1), bool) if v["dtype"] == "bool" else rng.random((50, *v["shape"])).astype(np.float32))
        for k, v in features.items()
    }
    episode["next.reward"] = -np.ones((50, 1), np.float32)
    mutate(episode, features)
    LeRobotWriter(root, features, "t/x", meta={"env_id": env_id}).append([episode])
