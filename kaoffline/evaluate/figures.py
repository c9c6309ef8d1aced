"""Figures for the notebooks and the quickstart report: predicted-reward tables and key actions
(the paper's Figs. 5-9) from an annotated dataset, and goal-zone comparisons of `ka eval` runs.
A dataset annotated with `ka annotate --decisive` also has each episode's decisive step (found by
exact replay, docs/decisive.md); the per-episode figures mark it beside the key action, and
datasets without it are drawn without the mark.

    from kaoffline.evaluate import figures
    ds = figures.load_annotated("datasets/sample-push-ca1")
    ep = figures.episode_view(ds, figures.successful_episodes(ds)[0])
    figures.plot_tables(ep)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kaoffline.credit import assign_ca1, assign_ca2, differential_table, key_action_candidates
from kaoffline.envs import contact_bounds
from kaoffline.envs.zones import goal_zone, reach_x
from kaoffline.plotting import pyplot as _plt

# -- annotated datasets -------------------------------------------------------------------------

DECISIVE = "decisive step (replay)"  # the label every figure gives the decisive step's mark
_DECISIVE_STYLE = {"color": "tab:green", "ls": "--", "lw": 1.2}


def load_annotated(root: str | Path) -> dict:
    """Episodes (E, T, ...) of an annotated dataset and its annotation settings; `decisive`: the
    goal variants with a stored decisive step (annotation.<v>.decisive), () for none."""
    from kaoffline.data.episodes import episodes_array
    from kaoffline.data.reader import read_frames, read_provenance

    root = Path(root)
    meta = read_provenance(root)
    if "annotation" not in meta:
        from kaoffline.data.schema import DataError

        raise DataError(
            f"{root / 'meta/kaoffline.json'}: no 'annotation' (expected a dataset written by `ka annotate`)"
        )
    episodes = episodes_array(read_frames(root), str(root))
    decisive = tuple(
        v for v in meta["annotation"].get("variants", ("orig", "final")) if f"annotation.{v}.decisive" in episodes
    )
    return {
        "episodes": episodes,
        "annotation": meta["annotation"],
        "meta": meta,
        "root": str(root),
        "decisive": decisive,
    }


def successful_episodes(ds: dict, variant: str = "orig") -> np.ndarray:
    """Episodes with a key action under `variant`."""
    return np.flatnonzero(ds["episodes"][f"annotation.{variant}.key_action"][..., 0].any(axis=1))


def decisive_steps(ds: dict, variant: str = "orig") -> np.ndarray | None:
    """(E,) int64 decisive step of each episode under `variant`, -1 where the episode does not end
    in success under its goal; None when the dataset has no decisive steps for it."""
    flags = ds["episodes"].get(f"annotation.{variant}.decisive")
    if flags is None:
        return None
    flags = flags[..., 0].astype(bool)
    return np.where(flags.any(axis=1), np.argmax(flags, axis=1), -1).astype(np.int64)


def episode_view(ds: dict, e: int, variant: str = "orig") -> dict:
    """Everything the per-episode figures draw, recomputed from the stored table with
    `kaoffline.credit` (candidates, nominations, CA_1 and CA_2 of the same key action), and the
    stored decisive step (`decisive`: None without one, or in a dataset annotated without it)."""
    ep, ann = ds["episodes"], ds["annotation"]
    table = ep[f"annotation.{variant}.predicted_reward"][e]
    if variant == "orig":
        rewards = ep["next.reward"][e, :, 0]
    else:
        from kaoffline.envs import compute_reward

        rewards = compute_reward(ep["next.observation.achieved_goal"][e], ep["next.observation.achieved_goal"][e, -1])
    r01 = (rewards == ann.get("r_s", 0.0)).astype(np.float32)
    candidates = key_action_candidates(table, r01)
    keys = np.flatnonzero(ep[f"annotation.{variant}.key_action"][e, :, 0])
    key = int(keys[0]) if len(keys) else None
    nominations = (
        np.bincount(list(candidates.values()), minlength=len(rewards)) if candidates else np.zeros(len(rewards), int)
    )
    contact = (
        ep["complementary_info.contact"][e, :, 0]
        if "complementary_info.contact" in ep
        else np.zeros(len(rewards), bool)
    )
    view = {
        "episode": e,
        "variant": variant,
        "table": table,
        "diff": differential_table(table),
        "rewards": rewards,
        "rewards01": r01,
        "candidates": candidates,
        "nominations": nominations,
        "key": key,
        "contact": contact,
        "reassigned": ep[f"annotation.{variant}.reward"][e, :, 0],
        "strategy": ann.get("strategy"),
        "gripper": ep["observation.state"][e, :, 0:3],
        "object": ep["observation.achieved_goal"][e],
        "goal": ep["observation.desired_goal"][e, 0]
        if variant == "orig"
        else ep["next.observation.achieved_goal"][e, -1],
    }
    steps = decisive_steps(ds, variant)
    view["decisive"] = int(steps[e]) if steps is not None and steps[e] >= 0 else None
    view["continuation"] = (ds["annotation"].get("decisive") or {}).get("continuation")
    if key is not None:
        view["ca1"] = assign_ca1(rewards, key, ann.get("distribution_length", 5))
        view["ca2"] = assign_ca2(rewards, key, ann.get("offset_length"))
    return view


def by_reward_index(table: np.ndarray) -> np.ndarray:
    """(t, j) table -> (t, i) matrix, i = t + j, NaN where input t does not predict reward i."""
    t_len, p = table.shape
    out = np.full((t_len, t_len), np.nan, np.float32)
    for t in range(t_len):
        n = min(p, t_len - t)
        out[t, t : t + n] = table[t, :n]
    return out


def plot_tables(view: dict, axes=None):
    """P and dP as heatmaps (input t x reward index i), candidates (dots), the key action (red line)
    and the decisive step (dashed green line) where the dataset has one."""
    plt = _plt()
    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    P, D = by_reward_index(view["table"]), by_reward_index(view["diff"])
    im = axes[0].imshow(P, origin="lower", aspect="auto", cmap="viridis", vmin=0, vmax=1)
    plt.colorbar(im, ax=axes[0], label="P (predicted success)")
    lim = np.nanmax(np.abs(D)) or 1.0
    im = axes[1].imshow(D, origin="lower", aspect="auto", cmap="coolwarm", vmin=-lim, vmax=lim)
    plt.colorbar(im, ax=axes[1], label="dP (eq. 1)")
    for ax, title in zip(axes, ("predicted-reward table P (Fig. 5)", "differential table dP (Fig. 6)")):
        ax.set(
            xlabel="predicted reward index i", ylabel="input timestep t", title=f"episode {view['episode']}: {title}"
        )
        if view["candidates"]:
            i, t = zip(*view["candidates"].items())
            ax.scatter(i, t, s=8, c="white", edgecolors="k", linewidths=0.3, label="candidate c_i")
        if view["key"] is not None:
            ax.axhline(view["key"], color="red", lw=1, label=f"key action t={view['key']}")
        if view.get("decisive") is not None:
            ax.axhline(view["decisive"], **_DECISIVE_STYLE, label=_decisive_label(view))
    axes[1].legend(loc="upper left", fontsize=7)
    return axes


def _decisive_label(view: dict) -> str:
    return f"{DECISIVE} t={view['decisive']}"


def plot_nominations(view: dict, ax=None):
    plt = _plt()
    ax = ax or plt.subplots(figsize=(6, 2.6))[1]
    ax.bar(np.arange(len(view["nominations"])), view["nominations"], color="tab:gray")
    if view["key"] is not None:
        ax.bar([view["key"]], [view["nominations"][view["key"]]], color="red", label="key action")
    if view.get("decisive") is not None:
        ax.axvline(view["decisive"], **_DECISIVE_STYLE, label=_decisive_label(view))
    if view["key"] is not None or view.get("decisive") is not None:
        ax.legend(fontsize=7)
    ax.set(xlabel="timestep t", ylabel="nominations", title="how often each action is a candidate")
    return ax


def plot_rewards(view: dict, ax=None):
    """Original rewards against CA_1 (eq. 2, Fig. 7) and CA_2 (Fig. 8) of the same key action (red
    line), and the decisive step (dashed green line) where the dataset has one."""
    plt = _plt()
    ax = ax or plt.subplots(figsize=(7, 2.8))[1]
    t = np.arange(len(view["rewards"]))
    ax.step(t, view["rewards"], where="mid", color="k", label="original")
    if "ca1" in view:
        ax.step(t, view["ca1"], where="mid", color="tab:blue", label="CA_1")
        ax.step(t, view["ca2"], where="mid", color="tab:orange", ls="--", label="CA_2")
        ax.axvline(view["key"], color="red", lw=0.8, label=f"key action t={view['key']}")
    if view.get("decisive") is not None:
        ax.axvline(view["decisive"], **_DECISIVE_STYLE, label=_decisive_label(view))
    ax.set(xlabel="timestep t", ylabel="reward", title=f"rewards (stored: {view['strategy']})", ylim=(-1.1, 0.1))
    ax.legend(fontsize=7)
    return ax


def plot_trajectory(view: dict, ax=None):
    """Gripper and object on the table with contact steps and the key action (Fig. 9 as a plot);
    where the dataset has a decisive step d, the gripper (diamond) and the object (square) at
    observation d, the state the decisive action a_d is taken in (as the key action's star)."""
    plt = _plt()
    ax = ax or plt.subplots(figsize=(5, 4.2))[1]
    g, o = view["gripper"], view["object"]
    ax.plot(g[:, 0], g[:, 1], "-", color="tab:gray", lw=1, label="gripper")
    ax.plot(o[:, 0], o[:, 1], "-", color="tab:green", lw=1.5, label="object")
    c = np.flatnonzero(view["contact"])
    if len(c):
        ax.scatter(g[c, 0], g[c, 1], s=14, c="tab:purple", label="contact steps", zorder=3)
    if view["key"] is not None:
        k = view["key"]
        ax.scatter([g[k, 0]], [g[k, 1]], s=90, marker="*", c="red", label=f"key action t={k}", zorder=4)
    if view.get("decisive") is not None:
        d = view["decisive"]
        ax.scatter(
            [g[d, 0]],
            [g[d, 1]],
            s=55,
            marker="D",
            facecolors="none",
            edgecolors="tab:green",
            linewidths=1.5,
            label=f"{_decisive_label(view)}: gripper",
            zorder=5,
        )
        ax.scatter(
            [o[d, 0]],
            [o[d, 1]],
            s=55,
            marker="s",
            facecolors="none",
            edgecolors="tab:green",
            linewidths=1.5,
            label=f"{_decisive_label(view)}: object",
            zorder=5,
        )
    ax.scatter([view["goal"][0]], [view["goal"][1]], s=60, marker="x", c="k", label="goal")
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title=f"episode {view['episode']} on the table")
    ax.legend(fontsize=7)
    return ax


def key_minus_last_contact(ds: dict, variant: str = "orig") -> np.ndarray:
    """Key action minus last contact step, over episodes with a key action and some contact."""
    ep = ds["episodes"]
    key = ep[f"annotation.{variant}.key_action"][..., 0]
    has_contact, _, last = contact_bounds(ep["complementary_info.contact"][..., 0])
    ok = key.any(axis=1) & has_contact
    return (np.argmax(key, axis=1) - last)[ok]


def plot_key_contact_histogram(ds: dict, variant: str = "orig", ax=None):
    plt = _plt()
    ax = ax or plt.subplots(figsize=(6, 3))[1]
    d = key_minus_last_contact(ds, variant)
    if len(d):
        ax.hist(d, bins=np.arange(d.min() - 0.5, d.max() + 1.5), color="tab:purple")
    ax.axvspan(-1.5, 1.5, color="tab:green", alpha=0.15, label="within +-1 step")
    ax.set(
        xlabel="key action - last contact (steps)",
        ylabel="episodes",
        title=f"{len(d)} episodes, {np.mean(np.abs(d) <= 1):.0%} within +-1" if len(d) else "no episodes",
    )
    ax.legend(fontsize=7)
    return ax


def key_minus_decisive(ds: dict, variant: str = "orig") -> np.ndarray:
    """Key action minus decisive step, over episodes with both (empty without decisive steps)."""
    steps = decisive_steps(ds, variant)
    if steps is None:
        return np.zeros(0, np.int64)
    key = ds["episodes"][f"annotation.{variant}.key_action"][..., 0].astype(bool)
    ok = key.any(axis=1) & (steps >= 0)
    return (np.argmax(key, axis=1) - steps)[ok]


def plot_key_decisive_histogram(ds: dict, variant: str = "orig", ax=None):
    """Key action minus the decisive step found by replay, one bar per difference in steps; a
    dataset annotated without --decisive gives an empty plot that says so."""
    plt = _plt()
    ax = ax or plt.subplots(figsize=(6, 3))[1]
    d = key_minus_decisive(ds, variant)
    if len(d):
        ax.hist(d, bins=np.arange(d.min() - 0.5, d.max() + 1.5), color="tab:green")
        title = f"{variant}: {len(d)} episodes, {np.mean(d == 0):.0%} exact, {np.mean(np.abs(d) <= 1):.0%} within +-1"
    elif variant in ds.get("decisive", ()):
        title = f"{variant}: no episode with both a key action and a decisive step"
    else:
        title = f"{variant}: no decisive steps (annotate with `ka annotate --decisive`)"
    ax.axvspan(-1.5, 1.5, color="tab:green", alpha=0.15, label="within +-1 step")
    ax.set(xlabel="key action - decisive step (steps)", ylabel="episodes", title=title)
    ax.legend(fontsize=7)
    return ax


# -- goal zones of `ka eval` outputs --------------------------------------------------------------


def load_eval(path: str | Path) -> dict:
    from kaoffline.data.validate import read_eval_episodes, read_eval_summary

    path = Path(path)
    summary = read_eval_summary(path)
    return {"name": path.name, "summary": summary, **read_eval_episodes(path, summary["n_episodes"])}


def plot_dot_maps(evals: list[dict]):
    """Success (top) and failure (bottom) dot maps of several runs side by side (Figs. 16-17)."""
    plt = _plt()
    from kaoffline.evaluate.plots import dot_map

    allg = np.concatenate([e["goal"] for e in evals])
    xlim = (min(allg[:, 0].min(), reach_x(0.75) - 0.1) - 0.05, allg[:, 0].max() + 0.05)
    ylim = (allg[:, 1].min() - 0.05, allg[:, 1].max() + 0.05)
    fig, axes = plt.subplots(2, len(evals), figsize=(4.2 * len(evals), 7), squeeze=False)
    for j, e in enumerate(evals):
        s = e["success"].astype(bool)
        dot_map(axes[0, j], e["goal"], s, "tab:blue", f"{e['name']} success", xlim, ylim)
        dot_map(axes[1, j], e["goal"], ~s, "tab:red", f"{e['name']} failure", xlim, ylim)
    fig.tight_layout()
    return fig


def success_by_goal_x(e: dict, bins: np.ndarray) -> np.ndarray:
    idx = np.digitize(e["goal"][:, 0], bins) - 1
    return np.array([e["success"][idx == b].mean() if (idx == b).any() else np.nan for b in range(len(bins) - 1)])


def plot_success_by_goal_x(evals: list[dict], n_bins: int = 8, ax=None):
    plt = _plt()
    ax = ax or plt.subplots(figsize=(6.5, 3.4))[1]
    allx = np.concatenate([e["goal"][:, 0] for e in evals])
    bins = np.linspace(allx.min(), allx.max() + 1e-9, n_bins + 1)
    mid = (bins[:-1] + bins[1:]) / 2
    for e in evals:
        ax.plot(mid, success_by_goal_x(e, bins), marker="o", label=e["name"])
    ax.axvline(float(reach_x(0.75)), color="k", ls="--", lw=1, label="arm's reach at y = 0.75")
    ax.set(xlabel="goal x (m)", ylabel="success rate", ylim=(-0.02, 1.02), title="success against goal x")
    ax.legend(fontsize=7)
    return ax


def zone_table(evals: list[dict]) -> list[dict]:
    """Per run and zone: episodes and success rate, and which run wins each zone."""
    rows = []
    for e in evals:
        zones = goal_zone(e["goal"])
        for z in ("near", "far"):
            m = zones == z
            rows.append(
                {
                    "run": e["name"],
                    "zone": z,
                    "episodes": int(m.sum()),
                    "success_rate": float(e["success"][m].mean()) if m.any() else None,
                }
            )
    for z in ("near", "far"):
        scored = [r for r in rows if r["zone"] == z and r["success_rate"] is not None and r["episodes"] >= 20]
        best = max(scored, key=lambda r: r["success_rate"]) if scored else None
        for r in rows:
            if r["zone"] == z:
                r["wins_zone"] = best is not None and r is best
    return rows
