"""Publishing a dataset with LeRobot's own hub upload, kaoffline's card included."""

from __future__ import annotations

from pathlib import Path

from kaoffline.data.card import dataset_card, write_card
from kaoffline.data.reader import read_provenance
from kaoffline.data.schema import DataError


def push_dataset(root: str | Path, repo_id: str, private: bool | None = None, branch: str | None = None) -> None:
    """`LeRobotDataset(repo_id, root).push_to_hub(...)`: uploads the folder (README.md card and
    meta/kaoffline.json included); LeRobot then writes the hub card with ours as its description.
    Anyone can then load it with `LeRobotDataset(repo_id)`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if "/" not in repo_id or repo_id.count("/") != 1:
        raise DataError(f"--repo-id {repo_id}: expected ORG/NAME")
    meta = read_provenance(root)
    write_card(root, repo_id)
    body = dataset_card(root, repo_id)
    ds = LeRobotDataset(repo_id, root=root)
    tags = ["kaoffline", "credit-assignment", meta.get("env_id", "fetch"), meta.get("kind", "collected")]
    ds.push_to_hub(branch=branch, tags=tags, private=private, dataset_description=body)
