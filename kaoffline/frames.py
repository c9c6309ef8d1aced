"""pandas tables of kaoffline datasets and `ka eval` outputs, for analysis and the notebooks.

    import kaoffline
    eps = kaoffline.episodes_frame("datasets/sample-push-ca1")      # one row per episode
    eps.groupby("zone").success.mean()
    steps = kaoffline.steps_frame("datasets/sample-push-ca1", episodes=[0, 3], variant="orig")
    steps[steps.candidate]                                           # c_i of every success index i
    ev = kaoffline.eval_frame("runs/slide-far-ca2/eval")             # one row per evaluation episode

Every value is read from the stored columns (README, "A frame is one transition"; the
`annotation.<variant>.*` columns of `ka annotate`) or computed from them with the functions the
pipeline itself uses: `kaoffline.credit` for dP and the candidates, `kaoffline.envs.contact_bounds`
for the contact span, `kaoffline.envs.goal_zone` for the zone. Steps are int64; a step that may
not exist (no success, no contact, no key action) is pandas' nullable Int64, <NA> where absent.
Nothing here imports torch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from kaoffline.credit import converted_rewards, differential_tables, key_action_candidates_batch
from kaoffline.data.schema import DataError
from kaoffline.envs import compute_reward, contact_bounds, goal_zone

# the goal variants `ka annotate` writes (kaoffline.annotate.VARIANTS; importing it loads torch)
VARIANTS = ("orig", "final")
CONTACT = "complementary_info.contact"


def _nullable(values: np.ndarray, present: np.ndarray) -> pd.arrays.IntegerArray:
    """int steps -> pandas Int64, <NA> where `present` is False."""
    return pd.arrays.IntegerArray(np.where(present, values, 0).astype(np.int64), ~np.asarray(present, bool))


def _zone(goals: np.ndarray) -> np.ndarray:
    # plain strings, not a Categorical: pandas warns on `groupby` over a categorical column
    return goal_zone(goals).astype(object)


def _open(root: Path, need_annotation: bool = False) -> tuple[dict, dict, tuple[str, ...]]:
    """(info.json, annotation settings or {}, stored goal variants) of a kaoffline dataset."""
    from kaoffline.data.reader import read_info, read_provenance

    if not root.is_dir():
        raise DataError(f"{root}: no such dataset folder")
    info, meta = read_info(root), read_provenance(root)
    ann = meta.get("annotation") or {}
    if need_annotation and not ann:
        raise DataError(
            f"{root / 'meta/kaoffline.json'}: no 'annotation' (expected a dataset written by `ka annotate`)"
        )
    if not info.get("total_episodes"):
        raise DataError(
            f"{root / 'meta/info.json'}: total_episodes is {info.get('total_episodes')}, expected at least 1"
        )
    variants = tuple(ann.get("variants", VARIANTS)) if ann else ()
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise DataError(
            f"{root / 'meta/kaoffline.json'}: annotation variant {unknown[0]!r}, expected one of {VARIANTS}"
        )
    return info, ann, variants


def _read(root: Path, info: dict, columns: list[str]) -> dict[str, np.ndarray]:
    """Episodes (E, T, ...) of `columns` (and episode_index); every episode must have one length."""
    from kaoffline.data.episodes import episodes_array
    from kaoffline.data.reader import read_frames

    names = set(info.get("features", {}))
    missing = [c for c in columns if c not in names]
    if missing:
        annotation = missing[0].startswith("annotation.")
        what = "the annotation columns of `ka annotate`" if annotation else "the kaoffline data contract"
        raise DataError(f"{root / 'meta/info.json'}: no feature {missing[0]!r} (expected {what})")
    return episodes_array(read_frames(root, columns=columns), str(root))


def _rewards01(ep: dict, variant: str, ann: dict) -> np.ndarray:
    """(E, T) converted rewards under the variant's goal, as `ka annotate` made them: the stored
    rewards for the episode goal, the sparse reward against the last next achieved goal for `final`."""
    if variant == "orig":
        rewards = ep["next.reward"][..., 0]
    else:
        ag = ep["next.observation.achieved_goal"]
        rewards = compute_reward(ag, ag[:, -1:, :], ann.get("threshold", 0.05))
    return converted_rewards(rewards, ann.get("r_s", 0.0))


def episodes_frame(path: str | Path) -> pd.DataFrame:
    """One row per episode of a kaoffline LeRobot dataset (annotated or not).

    Columns: `episode` (episode_index), `steps` (T), `success` (next.success at the last step:
    Fetch's success, what `ka eval` counts), `first_success` (first t with next.success, Int64),
    `final_distance` (m, last next achieved goal to the episode goal), `goal_x`, `goal_y` (the
    episode goal), `zone` ("near" / "far" by the arm's reach), and from the contact
    column `contact_steps`, `first_contact`, `last_contact` (the contact span, Int64). For each
    stored goal variant v (`orig`, `final`) of an annotated dataset: `successful_v` (at least one
    success reward under the variant's goal: the episodes key actions are detected in),
    `first_success_v` (the first such step, Int64; 0 = at the goal from the start, nothing to
    credit: `ka annotate`'s key-action accuracy leaves those out), `key_action_v` (the step
    flagged in annotation.v.key_action, Int64), `credited_v` (how many steps annotation.v.credited
    flags) and `key_minus_last_contact_v` (Int64; <NA> without a key action or without contact).
    Annotated with `--decisive` (or an oracle strategy): `decisive_v` (the step flagged in
    annotation.v.decisive, Int64; <NA> where the episode does not end in success under the goal)
    and `key_minus_decisive_v` (Int64).
    """
    root = Path(path)
    info, ann, variants = _open(root)
    decisive = [v for v in variants if f"annotation.{v}.decisive" in info["features"]]
    ep = _read(
        root,
        info,
        [
            "next.success",
            "next.reward",
            "observation.desired_goal",
            "next.observation.achieved_goal",
            CONTACT,
            *(f"annotation.{v}.{c}" for v in variants for c in ("key_action", "credited")),
            *(f"annotation.{v}.decisive" for v in decisive),
        ],
    )
    e, t_len = ep["next.success"].shape[:2]
    success = ep["next.success"][..., 0].astype(bool)
    goal = ep["observation.desired_goal"][:, 0]
    has_contact, first_contact, last_contact = contact_bounds(ep[CONTACT][..., 0].astype(bool))
    out = {
        "episode": ep["episode_index"][:, 0].astype(np.int64),
        "steps": np.full(e, t_len, np.int64),
        "success": success[:, -1],
        "first_success": _nullable(np.argmax(success, axis=1), success.any(axis=1)),
        "final_distance": np.linalg.norm(ep["next.observation.achieved_goal"][:, -1] - goal, axis=1),
        "goal_x": goal[:, 0],
        "goal_y": goal[:, 1],
        "zone": _zone(goal),
        "contact_steps": ep[CONTACT][..., 0].astype(bool).sum(axis=1).astype(np.int64),
        "first_contact": _nullable(first_contact, has_contact),
        "last_contact": _nullable(last_contact, has_contact),
    }
    for v in variants:
        keys = ep[f"annotation.{v}.key_action"][..., 0].astype(bool)
        has_key, key = keys.any(axis=1), np.argmax(keys, axis=1)
        r01 = _rewards01(ep, v, ann) == 1
        out[f"successful_{v}"] = r01.any(axis=1)
        out[f"first_success_{v}"] = _nullable(np.argmax(r01, axis=1), r01.any(axis=1))
        out[f"key_action_{v}"] = _nullable(key, has_key)
        out[f"credited_{v}"] = ep[f"annotation.{v}.credited"][..., 0].astype(bool).sum(axis=1).astype(np.int64)
        out[f"key_minus_last_contact_{v}"] = _nullable(key - last_contact, has_key & has_contact)
        if v in decisive:
            flags = ep[f"annotation.{v}.decisive"][..., 0].astype(bool)
            has_d, d = flags.any(axis=1), np.argmax(flags, axis=1)
            out[f"decisive_{v}"] = _nullable(d, has_d)
            out[f"key_minus_decisive_{v}"] = _nullable(key - d, has_key & has_d)
    return pd.DataFrame(out)


def steps_frame(path: str | Path, episodes=None, variant: str | None = None) -> pd.DataFrame:
    """The predicted-reward tables of an annotated dataset as one long table.

    One row per (variant, episode, t, i) with t <= i < min(T, t + p): the prediction made from
    input t = (s_t, g, a_t) of the converted reward at index i, i.e. what `ka annotate` stores as
    annotation.<variant>.predicted_reward[t][j] with offset j = i - t (p = the prediction length).
    An episode of T = p = 50 steps has 1275 rows per variant. Columns: `variant`,
    `episode`, `t`, `i`, `j`, `P`, `dP` (eq. 1 as `kaoffline.credit.differential_tables` computes
    it: P_{t,i} - P_{t-1,i}, 0 where P_{t-1,i} does not exist, i.e. t = 0 or j = p - 1),
    `success_i` (r01_i = 1: reward i is a success under the variant's goal), `candidate` (t is
    the candidate c_i of success index i: the largest dP in column i, ties to the later t) and
    `key_action` (t is the episode's stored key action). Rows are in (variant, episode, t, i) order.

    `episodes`: episode indices to keep (default: all); `variant`: "orig", "final" or None (both).
    """
    root = Path(path)
    if variant is not None and variant not in VARIANTS:
        raise DataError(f"steps_frame: variant {variant!r}, expected one of {VARIANTS} or None")
    info, ann, stored = _open(root, need_annotation=True)
    if variant is not None and variant not in stored:
        raise DataError(f"{root / 'meta/kaoffline.json'}: no goal variant {variant!r} annotated (it holds {stored})")
    variants = stored if variant is None else (variant,)
    cols = ["next.reward", *(f"annotation.{v}.{c}" for v in variants for c in ("predicted_reward", "key_action"))]
    if "final" in variants:
        cols.append("next.observation.achieved_goal")
    ep = _read(root, info, cols)
    ids = ep["episode_index"][:, 0].astype(np.int64)
    keep = np.ones(len(ids), bool)
    if episodes is not None:
        wanted = np.atleast_1d(np.asarray(episodes))
        if wanted.dtype.kind not in "iu":
            raise DataError(f"steps_frame: episodes must be episode indices (integers), got {wanted.dtype}")
        absent = np.setdiff1d(wanted, ids)
        if len(absent):
            raise DataError(
                f"{root}: no episode {int(absent[0])} (the dataset holds episodes {ids.min()}..{ids.max()})"
            )
        keep = np.isin(ids, wanted)
    sel = np.flatnonzero(keep)
    t_len = ep["next.reward"].shape[1]
    parts = []
    for v in variants:
        tables = ep[f"annotation.{v}.predicted_reward"][sel]
        p = tables.shape[2]
        # the (t, j) cells of the table whose reward index i = t + j lies inside the episode
        tt, jj = np.meshgrid(np.arange(t_len), np.arange(p), indexing="ij")
        inside = tt + jj < t_len
        t, j = tt[inside], jj[inside]
        i = t + j
        r01 = _rewards01({k: ep[k][sel] for k in ("next.reward", "next.observation.achieved_goal") if k in ep}, v, ann)
        cand = key_action_candidates_batch(tables, r01)  # (E, T): c_i per reward index i
        n = len(sel)
        parts.append(
            pd.DataFrame(
                {
                    "variant": np.full(n * len(t), v, dtype=object),
                    "episode": np.repeat(ids[sel], len(t)),
                    "t": np.tile(t, n).astype(np.int64),
                    "i": np.tile(i, n).astype(np.int64),
                    "j": np.tile(j, n).astype(np.int64),
                    "P": tables[:, t, j].ravel(),
                    "dP": differential_tables(tables)[:, t, j].ravel(),
                    "success_i": (r01[:, i] == 1).ravel(),
                    "candidate": (cand[:, i] == t).ravel(),
                    "key_action": ep[f"annotation.{v}.key_action"][sel][:, t, 0].astype(bool).ravel(),
                }
            )
        )
    return pd.concat(parts, ignore_index=True)


def eval_frame(eval_dir: str | Path) -> pd.DataFrame:
    """One row per episode of a `ka eval --out` folder (its episodes.npz, checked against eval.json).

    Columns: `run` (the folder's name, to tell runs apart after `pd.concat`), `episode`, `goal_x`,
    `goal_y`, `goal_z`, `final_distance` (m, final achieved goal to goal), `success` (at the last
    step) and `zone` ("near" / "far" by the arm's reach).
    """
    from kaoffline.data.validate import read_eval_episodes, read_eval_summary

    path = Path(eval_dir)
    for f in (path / "eval.json", path / "episodes.npz"):  # both named before either is read
        if not f.is_file():
            raise DataError(f"{f}: no such file (expected a `ka eval --out` folder with eval.json and episodes.npz)")
    summary = read_eval_summary(path)
    arrays = read_eval_episodes(path, summary["n_episodes"])
    goal, success, dist = arrays["goal"], arrays["success"], arrays["final_distance"]
    n = len(success)
    return pd.DataFrame(
        {
            "run": np.full(n, path.name, dtype=object),
            "episode": np.arange(n, dtype=np.int64),
            "goal_x": goal[:, 0],
            "goal_y": goal[:, 1],
            "goal_z": goal[:, 2],
            "final_distance": dist,
            "success": success,
            "zone": _zone(goal),
        }
    )
