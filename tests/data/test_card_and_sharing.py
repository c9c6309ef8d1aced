import shutil
from pathlib import Path

import numpy as np
from conftest import ka, load_lerobot

from kaoffline.data import read_frames

EVAL = Path(__file__).parents[2] / "datasets/sample-evals/push-ca1-final-s0"


def collect(out, n, policy="scripted", seed=0):
    ka("collect", "--env", "FetchPush-v4", "--policy", policy, "--episodes", n, "--seed", seed, "--out", out)


def test_card_reflects_the_data_and_follows_every_write(tmp_path):
    d = tmp_path / "push"
    collect(d, 4)
    card = (d / "README.md").read_text()
    frames = read_frames(d, columns=["next.success"])
    last = np.r_[frames["episode_index"][1:] != frames["episode_index"][:-1], True]
    k = int(frames["next.success"][last, 0].sum())
    assert "episodes: 4, frames: 200" in card and f"successful at the last step: {k} (" in card
    assert "`FetchPush-v4`" in card and "`scripted`" in card
    collect(d, 7)  # continue: the card follows
    assert "episodes: 7, frames: 350" in (d / "README.md").read_text()
    before = (d / "README.md").read_bytes()
    ka("card", d)
    assert (d / "README.md").read_bytes() == before  # same data, same card bytes
    assert load_lerobot(d).num_episodes == 7  # the card does not disturb LeRobot


def test_copied_dataset_loads_and_reannotates(tmp_path):
    d = tmp_path / "made-here"
    collect(d, 6)
    ka("train", "predictor", "--dataset", d, "--out", tmp_path / "pred", "--epochs", "1", "--no-progress")
    ka("annotate", "--dataset", d, "--predictor", tmp_path / "pred", "--strategy", "ca1", "--out", tmp_path / "ann")
    elsewhere = tmp_path / "other-machine" / "copy"
    shutil.copytree(tmp_path / "ann", elsewhere)
    shutil.rmtree(d)  # nothing may point back at the source
    shutil.rmtree(tmp_path / "ann")
    assert load_lerobot(elsewhere).num_episodes == 6
    ka(
        "annotate",
        "--dataset",
        elsewhere,
        "--predictor",
        tmp_path / "pred",
        "--strategy",
        "ca2",
        "--out",
        tmp_path / "re",
    )
    card = (tmp_path / "re/README.md").read_text()
    assert "strategy: `ca2`" in card and "episodes: 6" in card
    assert load_lerobot(tmp_path / "re").num_episodes == 6


def test_push_goes_through_lerobot_up_to_the_upload(tmp_path, monkeypatch):
    import huggingface_hub
    from huggingface_hub import DatasetCard

    collect(tmp_path / "d", 3)
    calls = []
    for name in ("create_repo", "upload_folder", "create_tag", "delete_tag", "create_branch"):
        monkeypatch.setattr(huggingface_hub.HfApi, name, lambda self, *a, _n=name, **kw: calls.append((_n, kw)))
    monkeypatch.setattr(DatasetCard, "push_to_hub", lambda self, *a, **kw: calls.append(("card", {"text": str(self)})))
    from kaoffline.data.hub import push_dataset

    push_dataset(tmp_path / "d", "someone/push-sample")
    names = [c[0] for c in calls]
    assert names[:2] == ["create_repo", "upload_folder"] and "card" in names
    upload = dict(calls)["upload_folder"]
    assert upload["repo_id"] == "someone/push-sample" and str(upload["folder_path"]) == str(tmp_path / "d")
    assert "# someone/push-sample" in (tmp_path / "d/README.md").read_text()
    card = dict(calls)["card"]["text"]
    assert "kaoffline" in card and "episodes: 3" in card  # our card inside LeRobot's


def test_info_on_datasets_runs_and_other_things(tmp_path):
    collect(tmp_path / "d", 2)
    r = ka("info", tmp_path / "d")
    assert "episodes: 2" in r.stdout
    (tmp_path / "junk").mkdir()
    # the folder, then what it is not: the kinds of input `ka info` reads
    assert _one_line_exit_2("info", tmp_path / "junk") == (
        f"ka info: error: {tmp_path / 'junk'}: not a kaoffline dataset, "
        "MCAP recording, run directory, predictor or eval output"
    )
    # `ka card` writes dataset cards only: an eval output is refused as no dataset, and no card is written
    ev = tmp_path / "ev"
    shutil.copytree(EVAL, ev)
    before = sorted(p.name for p in ev.iterdir())
    assert _one_line_exit_2("card", ev) == (
        f"ka card: error: {ev}: not a kaoffline LeRobot dataset (ka card writes dataset cards)"
    )
    assert sorted(p.name for p in ev.iterdir()) == before


def _one_line_exit_2(*argv) -> str:
    r = ka(*argv, check=False)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def test_card_on_a_folder_of_no_kind_says_it_wants_a_dataset(tmp_path):
    (tmp_path / "junk").mkdir()
    assert _one_line_exit_2("card", tmp_path / "junk") == (
        f"ka card: error: {tmp_path / 'junk'}: not a kaoffline LeRobot dataset (ka card writes dataset cards)"
    )
    assert not list((tmp_path / "junk").iterdir())  # no card written


def test_accuracy_phrases_from_a_hand_written_summary():
    from kaoffline.data.card import accuracy_phrases

    # 8 successful episodes touch the object; 6 keys within +-1 of the last contact, 7 inside the span
    acc = {
        "episodes": 8,
        "within_tolerance": 6,
        "accuracy": 0.75,
        "tolerance_steps": 1,
        "within_contact_span": 7,
        "span_accuracy": 0.875,
    }
    dec = {
        "episodes": 5,
        "with_key_action": 4,
        "tolerance_steps": 1,
        "exact": 1,
        "exact_share": 0.25,
        "within_tolerance": 3,
        "accuracy": 0.75,
        "contact": {"episodes": 5, "decisive_within_last_contact": 4, "agreement": 0.8},
    }
    contact, decisive = accuracy_phrases({"key_action_accuracy": acc, "decisive_accuracy": dec}, "hold")
    assert contact == (
        "of 8 successful episodes that touch the object, key action within +-1 step of the last "
        "contact in 6 (75.0%), inside the contact span in 7 (87.5%)"
    )
    assert decisive == (
        "against the decisive step (`hold` continuation, 5 episodes, 4 with a key action): exactly "
        "on it 1 (25.0%), within +-1 3 (75.0%); decisive step within +-1 of the last contact in "
        "4/5 (80.0%)"
    )
    # nothing to score (no successful episode touched the object): no phrase, not "0 of 0"
    empty = {
        "episodes": 0,
        "within_tolerance": 0,
        "accuracy": None,
        "tolerance_steps": 1,
        "within_contact_span": 0,
        "span_accuracy": None,
    }
    assert accuracy_phrases({"key_action_accuracy": empty}) == (None, None)
