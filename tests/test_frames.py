"""kaoffline.episodes_frame / steps_frame / eval_frame against the stored columns, read here with
pyarrow and numpy directly (never through kaoffline's reader), and against hand-worked episodes."""

from __future__ import annotations

import importlib
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import tiny_dataset

import kaoffline
from kaoffline.data.schema import DataError

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "datasets/sample-push-ca1"
EVALS = sorted(p for p in (ROOT / "datasets/sample-evals").iterdir() if (p / "eval.json").is_file())
# the measured reach table as the sample's provenance stores it (docs/benchmarks.md, "Goal zones")
REACH = json.loads((SAMPLE / "meta/kaoffline.json").read_text())["reach_threshold"]


def hand_zone(x: float, y: float) -> str:
    """near iff x <= the reach at y, linear between the stored sweep points (flat beyond them)."""
    ys, xs = REACH["y"], REACH["x"]
    if y <= ys[0]:
        reach = xs[0]
    elif y >= ys[-1]:
        reach = xs[-1]
    else:
        k = next(k for k in range(len(ys) - 1) if ys[k] <= y <= ys[k + 1])
        reach = xs[k] + (xs[k + 1] - xs[k]) * (y - ys[k]) / (ys[k + 1] - ys[k])
    return "near" if x <= reach else "far"


def raw_episodes(root: Path) -> dict[int, dict[str, list]]:
    """{episode_index: {column: values in frame order}} straight from the parquet files."""
    total = json.loads((root / "meta/info.json").read_text())["total_episodes"]
    rows: dict[int, list[dict]] = {}
    for f in sorted((root / "data").glob("*/*.parquet")):
        for r in pq.ParquetFile(f).read().to_pylist():
            if r["episode_index"] < total:
                rows.setdefault(r["episode_index"], []).append(r)
    out = {}
    for e, rs in rows.items():
        rs.sort(key=lambda r: r["frame_index"])
        out[e] = {k: [r[k] for r in rs] for k in rs[0]}
    return out


def first(flags) -> int | None:
    return next((t for t, f in enumerate(flags) if f), None)


def last(flags) -> int | None:
    hits = [t for t, f in enumerate(flags) if f]
    return hits[-1] if hits else None


def na(v):
    return None if v is pd.NA else int(v)


# -- the committed annotated sample --------------------------------------------------------------


@pytest.fixture(scope="module")
def sample():
    return kaoffline.episodes_frame(SAMPLE), raw_episodes(SAMPLE)


def test_episodes_frame_matches_the_parquet_columns(sample):
    df, raw = sample
    assert list(df.episode) == sorted(raw)
    for row in df.itertuples():
        ep = raw[row.episode]
        contact = ep["complementary_info.contact"]
        goal = ep["observation.desired_goal"][0]
        assert row.steps == len(ep["next.success"])
        assert row.success == ep["next.success"][-1]
        assert na(row.first_success) == first(ep["next.success"])
        assert row.final_distance == pytest.approx(math.dist(ep["next.observation.achieved_goal"][-1], goal), abs=1e-6)
        assert (row.goal_x, row.goal_y) == pytest.approx(goal[:2])
        assert row.zone == hand_zone(goal[0], goal[1])
        assert row.contact_steps == sum(contact)
        assert na(row.first_contact) == first(contact) and na(row.last_contact) == last(contact)
        final = ep["next.observation.achieved_goal"][-1]
        for v in ("orig", "final"):
            keys = [t for t, k in enumerate(ep[f"annotation.{v}.key_action"]) if k]
            assert len(keys) <= 1
            key = keys[0] if keys else None
            assert na(getattr(row, f"key_action_{v}")) == key
            assert getattr(row, f"credited_{v}") == sum(ep[f"annotation.{v}.credited"])
            lc = last(contact)
            assert na(getattr(row, f"key_minus_last_contact_{v}")) == (None if key is None or lc is None else key - lc)
            reached = (
                [r == 0.0 for r in ep["next.reward"]]
                if v == "orig"
                else [math.dist(ag, final) <= 0.05 for ag in ep["next.observation.achieved_goal"]]
            )
            assert getattr(row, f"successful_{v}") == any(reached)
            assert na(getattr(row, f"first_success_{v}")) == first(reached)


def test_episodes_frame_types_and_the_card_counts(sample):
    df, raw = sample
    types = df.dtypes.astype(str).to_dict()
    assert {types[c] for c in ("episode", "steps", "contact_steps", "credited_orig", "credited_final")} == {"int64"}
    assert {
        types[c]
        for c in ("first_success", "first_contact", "last_contact", "key_action_orig", "key_minus_last_contact_final")
    } == {"Int64"}
    assert {types[c] for c in ("success", "successful_orig", "successful_final")} == {"bool"}
    assert types["goal_x"].startswith("float") and types["final_distance"].startswith("float")
    # what the dataset card says of the sample (datasets/sample-push-ca1/README.md), and what
    # `ka annotate` recorded at annotation time in meta/kaoffline.json
    assert (len(df), df.success.sum(), df.first_success.notna().sum(), (df.contact_steps > 0).sum()) == (16, 8, 9, 15)
    summary = json.loads((SAMPLE / "meta/kaoffline.json").read_text())["annotation"]["summary"]
    for v in ("orig", "final"):
        s = summary[v]
        assert df[f"successful_{v}"].sum() == s["successful_episodes"]
        assert df[f"key_action_{v}"].notna().sum() == s["key_actions"]
        acc = s["key_action_accuracy"]
        assert (df[f"first_success_{v}"] == 0).sum() == s["successful_from_start"]
        eligible = df[f"successful_{v}"] & (df.contact_steps > 0) & (df[f"first_success_{v}"] != 0)
        d = df[f"key_minus_last_contact_{v}"]
        assert eligible.sum() == acc["episodes"]
        assert (eligible & d.notna() & (d.abs() <= 1)).sum() == acc["within_tolerance"]
    # the question the flat layout is for: episodes and successes per goal zone, counted here from
    # the parquet columns (pyarrow) with the hand zone rule, never from the frame's own columns
    hand: dict[str, tuple[int, int]] = {}
    for ep in raw.values():
        goal = ep["observation.desired_goal"][0]
        zone = hand_zone(goal[0], goal[1])
        n, s = hand.get(zone, (0, 0))
        hand[zone] = (n + 1, s + int(ep["next.success"][-1]))
    assert set(hand) == {"near", "far"}  # both zones occur: the split is not trivial
    per_zone = df.groupby("zone").success.agg(["count", "sum"])
    assert {z: (int(r["count"]), int(r["sum"])) for z, r in per_zone.iterrows()} == hand


def hand_candidates(P: list[list[float]], success_i: list[bool]) -> dict[int, int]:
    """Fig. 6 by hand: for each success index i the t <= i (i - t < p) with the largest
    P[t][i-t] - P[t-1][i-t+1] (0 where that does not exist), ties to the later t."""
    p = len(P[0])
    out = {}
    for i, s in enumerate(success_i):
        if not s:
            continue
        best_t, best = None, -math.inf
        for t in range(max(0, i - p + 1), i + 1):
            j = i - t
            d = np.float32(P[t][j]) - np.float32(P[t - 1][j + 1]) if t >= 1 and j + 1 < p else 0.0
            if d >= best:
                best_t, best = t, d
        out[i] = best_t
    return out


def test_steps_frame_matches_the_stored_tables():
    raw = raw_episodes(SAMPLE)
    chosen = [0, 7, 12]
    df = kaoffline.steps_frame(SAMPLE, episodes=chosen)
    assert list(df.columns) == ["variant", "episode", "t", "i", "j", "P", "dP", "success_i", "candidate", "key_action"]
    assert set(df.episode) == set(chosen) and list(df.variant.unique()) == ["orig", "final"]
    for (v, e), g in df.groupby(["variant", "episode"], sort=False):
        ep = raw[e]
        P = ep[f"annotation.{v}.predicted_reward"]
        t_len, p = len(P), len(P[0])
        assert len(g) == sum(min(p, t_len - t) for t in range(t_len))  # 1275 for T = p = 50
        assert list(zip(g.t, g.i)) == [(t, i) for t in range(t_len) for i in range(t, min(t_len, t + p))]
        assert (g.j == g.i - g.t).all()
        assert g.P.tolist() == [np.float32(P[t][i - t]) for t, i in zip(g.t, g.i)]
        hand_dp = [
            np.float32(P[t][i - t]) - np.float32(P[t - 1][i - t + 1]) if t >= 1 and i - t + 1 < p else 0.0
            for t, i in zip(g.t, g.i)
        ]
        assert g.dP.tolist() == hand_dp
        final = ep["next.observation.achieved_goal"][-1]
        success_i = (
            [r == 0.0 for r in ep["next.reward"]]
            if v == "orig"
            else [math.dist(ag, final) <= 0.05 for ag in ep["next.observation.achieved_goal"]]
        )
        assert g.drop_duplicates("i").set_index("i").success_i.tolist() == success_i
        cand = hand_candidates(P, success_i)
        assert sorted(zip(g.i[g.candidate], g.t[g.candidate])) == sorted(cand.items())
        key = first(ep[f"annotation.{v}.key_action"])
        assert set(g.t[g.key_action]) == (set() if key is None else {key})
        if key is not None:  # the stored key action is the most nominated candidate (Fig. 6)
            nominations = g[g.candidate].t.value_counts()
            assert nominations.max() >= 2 and key == max(t for t, n in nominations.items() if n == nominations.max())


def test_steps_frame_one_variant_and_all_episodes():
    df = kaoffline.steps_frame(SAMPLE, variant="final")
    assert set(df.variant) == {"final"} and sorted(set(df.episode)) == list(range(16)) and len(df) == 16 * 1275
    types = df.dtypes.astype(str).to_dict()
    assert [types[c] for c in ("episode", "t", "i", "j")] == ["int64"] * 4
    assert [types[c] for c in ("success_i", "candidate", "key_action")] == ["bool"] * 3


# -- a hand-worked tiny annotated dataset ----------------------------------------------------------

T, P_LEN = 6, 4
# episode 0's predicted-reward table under its own goal, rows t, columns j (reward i = t + j);
# dyadic values so that dP is exact. Success rewards at i = 3, 4, 5. dP (eq. 1) by hand, column i:
#   i=3: t0 0 (j = p-1), t1 .25, t2 .5, t3 .25      -> c_3 = 2
#   i=4: t1 0, t2 .5, t3 .125, t4 .125              -> c_4 = 2
#   i=5: t2 0, t3 .125, t4 .125, t5 0               -> c_5 = 4 (tie: the later t)
# nominations: t2 twice -> key action 2.
TABLE0 = [
    [0, 0, 0, 0],
    [0, 0.25, 0.25, 0.25],
    [0.25, 0.75, 0.75, 0.75],
    [1, 0.875, 0.875, 0.875],
    [1, 1, 1, 1],
    [1, 1, 1, 1],
]


def tiny_annotated(root: Path, drop: str | None = None) -> None:
    from kaoffline.data import LeRobotWriter, collect_features

    features = collect_features()
    for v in ("orig", "final"):
        features[f"annotation.{v}.predicted_reward"] = {"dtype": "float32", "shape": (P_LEN,), "names": None}
        for c in ("key_action", "credited"):
            features[f"annotation.{v}.{c}"] = {"dtype": "bool", "shape": (1,), "names": None}
        features[f"annotation.{v}.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    if drop:
        del features[drop]

    def episode(goal, success_steps, contact_steps, key_orig, credited_orig, key_final, table):
        ep = {k: np.zeros((T, *s["shape"]), np.dtype(s["dtype"])) for k, s in features.items()}
        ep["observation.desired_goal"][:] = goal
        ag = np.array([[1.0, 0.5, 0.42]] * T, np.float32)
        ag[success_steps] = goal  # at the goal exactly at these steps
        ep["next.observation.achieved_goal"][:] = ag
        ep["next.success"][success_steps, 0] = True
        ep["next.reward"][:, 0] = -1.0
        ep["next.reward"][success_steps, 0] = 0.0
        ep["next.done"][-1, 0] = True
        if "complementary_info.contact" in ep:
            ep["complementary_info.contact"][contact_steps, 0] = True
        for v, key in (("orig", key_orig), ("final", key_final)):
            if key is not None:
                ep[f"annotation.{v}.key_action"][key, 0] = True
        ep["annotation.orig.credited"][credited_orig, 0] = True
        ep["annotation.orig.predicted_reward"][:] = table
        return ep

    episodes = [
        # far goal (reach at y = 0.75 is 1.4263), success from t = 3, contact at 1-2, key 2, CA_1 credits 0-2
        episode([1.50, 0.75, 0.42], [3, 4, 5], [1, 2], 2, [0, 1, 2], 5, TABLE0),
        # near goal, never at the goal, no contact, no key action
        episode([1.30, 0.60, 0.42], [], [], None, [], 5, 0.0),
        # near goal reached at t = 1 only (not a success at the last step), contact at 4, key 0
        episode([1.20, 0.70, 0.42], [1], [4], 0, [0], 3, 0.0),
    ]
    ann = {
        "strategy": "ca1",
        "r_s": 0.0,
        "r_f": -1.0,
        "threshold": 0.05,
        "horizon": P_LEN,
        "variants": ["orig", "final"],
    }
    LeRobotWriter(
        root, features, "t/tiny", meta={"env_id": "FetchPush-v4", "kind": "annotated", "annotation": ann}
    ).append(episodes)


def test_episodes_frame_on_hand_worked_episodes(tmp_path):
    tiny_annotated(tmp_path / "d")
    df = kaoffline.episodes_frame(tmp_path / "d").set_index("episode")
    got = df[
        [
            "success",
            "first_success",
            "first_contact",
            "last_contact",
            "contact_steps",
            "key_action_orig",
            "credited_orig",
            "key_minus_last_contact_orig",
            "successful_orig",
            "key_action_final",
            "zone",
        ]
    ]
    assert df.first_success_orig.tolist() == [3, pd.NA, 1] and df.first_success_final.tolist() == [3, 0, 0]
    want = [
        [True, 3, 1, 2, 2, 2, 3, 0, True, 5, "far"],
        [False, None, None, None, 0, None, 0, None, False, 5, "near"],
        [False, 1, 4, 4, 1, 0, 1, -4, True, 3, "near"],
    ]
    assert [[None if x is pd.NA else x for x in r] for r in got.itertuples(index=False)] == want
    assert df.key_minus_last_contact_final.tolist() == [3, pd.NA, -1]
    # the final goal is the last next achieved goal: every episode is at it at its last step
    assert df.successful_final.all()
    assert df.final_distance.tolist() == pytest.approx(
        [0.0, math.dist((1.0, 0.5), (1.30, 0.60)), math.dist((1.0, 0.5), (1.2, 0.7))]
    )


def test_steps_frame_on_the_hand_worked_table(tmp_path):
    tiny_annotated(tmp_path / "d")
    df = kaoffline.steps_frame(tmp_path / "d", episodes=0, variant="orig")
    assert len(df) == 4 + 4 + 4 + 3 + 2 + 1
    at = df.set_index(["t", "i"])
    assert sorted(zip(df.i[df.candidate], df.t[df.candidate])) == [(3, 2), (4, 2), (5, 4)]
    assert at.loc[(2, 3), "dP"] == 0.5 and at.loc[(2, 4), "dP"] == 0.5 and at.loc[(4, 5), "dP"] == 0.125
    assert at.loc[(0, 3), "dP"] == 0 and at.loc[(3, 3), "P"] == 1.0 and at.loc[(1, 2), "P"] == 0.25
    assert (df[df.t == 0].dP == 0).all() and (df[df.j == P_LEN - 1].dP == 0).all()
    assert df.success_i.tolist() == [i >= 3 for i in df.i]
    assert set(df.t[df.key_action]) == {2}
    # final goal of episode 1 (never moving relative to it: the object rests at the final goal
    # all along): every index is a success and every dP is 0, so each c_i is the latest t = i
    fin = kaoffline.steps_frame(tmp_path / "d", episodes=[1], variant="final")
    assert fin.success_i.all() and (fin.dP == 0).all()
    assert sorted(zip(fin.i[fin.candidate], fin.t[fin.candidate])) == [(i, i) for i in range(T)]


def test_frames_refuse_bad_input(tmp_path):
    tiny_annotated(tmp_path / "d")
    with pytest.raises(DataError, match=re.escape(f"{tmp_path / 'nothing'}: no such dataset folder")):
        kaoffline.episodes_frame(tmp_path / "nothing")
    with pytest.raises(DataError, match=re.escape(f"{tmp_path / 'd'}: no episode 7 (the dataset holds episodes 0..2)")):
        kaoffline.steps_frame(tmp_path / "d", episodes=[0, 7])
    with pytest.raises(DataError, match="variant 'goal'"):
        kaoffline.steps_frame(tmp_path / "d", variant="goal")
    tiny_annotated(tmp_path / "nocontact", drop="complementary_info.contact")
    with pytest.raises(DataError, match=r"info\.json: no feature 'complementary_info\.contact'"):
        kaoffline.episodes_frame(tmp_path / "nocontact")
    tiny_dataset(tmp_path / "plain")
    assert len(kaoffline.episodes_frame(tmp_path / "plain")) == 1  # not annotated: no variant columns
    assert not any(c.endswith(("_orig", "_final")) for c in kaoffline.episodes_frame(tmp_path / "plain").columns)
    with pytest.raises(DataError, match=r"kaoffline\.json: no 'annotation'"):
        kaoffline.steps_frame(tmp_path / "plain")


# -- `ka eval` outputs ---------------------------------------------------------------------------------


@pytest.mark.parametrize("path", EVALS, ids=[p.name for p in EVALS])
def test_eval_frame_matches_eval_outputs(path):
    df = kaoffline.eval_frame(path)
    summary = json.loads((path / "eval.json").read_text())
    with np.load(path / "episodes.npz") as z:
        goal, success, dist = z["goal"], z["success"], z["final_distance"]
    assert len(df) == summary["n_episodes"] == len(success)
    assert (df.run == path.name).all() and df.episode.tolist() == list(range(len(df)))
    assert df.goal_x.tolist() == goal[:, 0].tolist() and df.goal_y.tolist() == goal[:, 1].tolist()
    assert df.goal_z.tolist() == goal[:, 2].tolist()
    assert df.final_distance.tolist() == dist.tolist() and df.success.tolist() == success.tolist()
    assert df.zone.tolist() == [hand_zone(float(x), float(y)) for x, y in goal[:, :2]]
    assert df.success.dtype == bool and df.episode.dtype == np.int64
    # `ka eval`'s own summary of the same episodes
    assert df.success.mean() == pytest.approx(summary["success_rate"])
    for zone, s in summary["zones"].items():
        assert (df.zone == zone).sum() == s["n_episodes"]
        if s["n_episodes"]:
            assert df.groupby("zone").success.mean()[zone] == pytest.approx(s["success_rate"])


def test_eval_frame_refuses_bad_input(tmp_path):
    src = EVALS[0]
    d = tmp_path / "e"
    d.mkdir()
    (d / "eval.json").write_text((src / "eval.json").read_text())
    with pytest.raises(DataError, match=r"episodes\.npz: no such file"):
        kaoffline.eval_frame(d)
    np.savez(
        d / "episodes.npz",
        goal=np.zeros((3, 3), np.float32),
        success=np.zeros(3, bool),
        final_distance=np.zeros(3, np.float32),
    )
    with pytest.raises(DataError, match="n_episodes is 300, but episodes.npz holds 3"):
        kaoffline.eval_frame(d)
    np.savez(
        d / "episodes.npz",
        goal=np.array([[{"x": 1}]] * 3, dtype=object),
        success=np.zeros(3, bool),
        final_distance=np.zeros(3, np.float32),
    )
    # an object array would need unpickling: refused, naming the file and the array
    with pytest.raises(
        DataError,
        match=re.escape(
            f"{d / 'episodes.npz'}: array 'goal' is an object array (it would "
            "need unpickling), expected float with 2 dimension(s)"
        ),
    ):
        kaoffline.eval_frame(d)
    np.savez(d / "episodes.npz", goal=np.zeros((3, 3), np.float32), success=np.zeros(3, bool))
    with pytest.raises(DataError, match="no array 'final_distance'"):
        kaoffline.eval_frame(d)


def test_eval_frame_names_the_object_array(tmp_path):
    d = tmp_path / "e"
    d.mkdir()
    (d / "eval.json").write_text((EVALS[0] / "eval.json").read_text())
    np.savez(
        d / "episodes.npz",
        goal=np.array([[{"x": 1}]] * 3, dtype=object),
        success=np.zeros(3, bool),
        final_distance=np.zeros(3, np.float32),
    )
    with pytest.raises(DataError) as e:
        kaoffline.eval_frame(d)
    msg = str(e.value)
    assert msg.startswith(f"{d / 'episodes.npz'}: ")
    assert "goal" in msg.removeprefix(f"{d / 'episodes.npz'}: "), msg  # the field, not just the file


def test_frames_are_lazy_exports_without_torch():
    assert {"episodes_frame", "steps_frame", "eval_frame"} <= set(kaoffline.__all__)
    frames = importlib.import_module("kaoffline.frames")
    assert kaoffline.episodes_frame is frames.episodes_frame and kaoffline.eval_frame is frames.eval_frame
    code = (
        "import sys, kaoffline; kaoffline.episodes_frame(sys.argv[1]); kaoffline.steps_frame(sys.argv[1], episodes=[0]); "
        "kaoffline.eval_frame(sys.argv[2]); assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code, str(SAMPLE), str(EVALS[0])], check=True)
