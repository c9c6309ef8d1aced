"""`evaluate_actions`: any policy given as a batch of actions (a peer library's) is evaluated on
`ka eval`'s goals, so its episodes pair by goal with ours."""

import json
from pathlib import Path

import numpy as np

from kaoffline.evaluate.run import evaluate_actions, evaluate_policy
from kaoffline.policies.trained import read_policy

ZOO = Path(__file__).resolve().parents[2] / "policies" / "fetchpush-ca1-200ep"


def test_a_policy_given_by_its_actions_scores_as_ka_eval_on_the_same_goals(tmp_path):
    ours = evaluate_policy(str(ZOO), "FetchPush-v4", out=str(tmp_path / "eval"), episodes=12)
    pi = read_policy(ZOO, "FetchPush-v4")
    theirs = evaluate_actions(
        pi.act_batch, "the zoo policy, by its actions", "FetchPush-v4", str(tmp_path / "peer"), 12
    )
    a, b = np.load(tmp_path / "eval" / "episodes.npz"), np.load(tmp_path / "peer" / "episodes.npz")
    for k in ("goal", "success", "final_distance"):
        assert np.array_equal(a[k], b[k]), k
    assert theirs["success_rate"] == ours["success_rate"] and theirs["n_episodes"] == 12
    assert json.loads((tmp_path / "peer" / "eval.json").read_text())["policy"] == "the zoo policy, by its actions"
    # another policy on the same goals: the goals are the stream's, not the policy's
    zero = evaluate_actions(
        lambda obs, rngs: np.zeros((len(obs), 4), np.float32), "zero", "FetchPush-v4", str(tmp_path / "z"), 12
    )
    z = np.load(tmp_path / "z" / "episodes.npz")
    assert np.array_equal(z["goal"], a["goal"]) and zero["success_rate"] <= ours["success_rate"]
