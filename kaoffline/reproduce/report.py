"""The report of a grid, from whatever its run directories (and the spec's records) hold: tables
next to the paper's numbers, median-over-seeds curves, dot maps, failure distances, per-zone
success, the paper's guideline checked claim by claim (paired by goal where both evaluations'
episodes exist, else unpaired and said so), an experiment beside the one it repeats
(`compare_with`), budget.

    --out/report/report.md        every table, the figures linked
    --out/report/results.csv      one row per experiment and method (the table of report.md)
    --out/report/runs.csv         one row per run (epochs, evaluations, zones, wall time, CPU-hours)
    --out/report/<experiment>/    curves.png, dot-maps-<method>.png, failure-distance-<method>.png
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kaoffline.data.atomic import atomic_dir
from kaoffline.data.schema import DataError
from kaoffline.reproduce.runs import eval_dir, progress_rows, read_eval, results_dir, run_state
from kaoffline.reproduce.spec import FREE_KEYS, Run

MA_WINDOW = 50  # the paper's curves: 50-epoch moving average
# The paper's guideline (its contribution 5, Experiments C-E): CA_1 beats CA_2 and DDPG+HER on goals
# within the arm's reach, CA_2 beats both beyond it, so switching by zone beats all three overall.
# (zone of the goals, the method said to win, the method said to lose)
GUIDELINE = (
    ("near", "ca1", "ca2"),
    ("near", "ca1", "none"),
    ("far", "ca2", "ca1"),
    ("far", "ca2", "none"),
    ("all", "zone", "none"),
    ("all", "zone", "ca1"),
    ("all", "zone", "ca2"),
)


# -- numbers ------------------------------------------------------------------------------------
def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Mean of the last n values at each epoch (fewer at the start), as scripts/seed_curves.py."""
    c = np.cumsum(np.insert(np.asarray(x, float), 0, 0.0))
    lo = np.maximum(np.arange(1, len(x) + 1) - n, 0)
    return (c[1:] - c[lo]) / (np.arange(1, len(x) + 1) - lo)


def curve_window(epochs: int) -> int:
    """50 epochs as the paper, shorter for short runs (a quarter of them), at least 1."""
    return max(1, min(MA_WINDOW, epochs // 4))


def _config(folder: Path) -> dict:
    path = folder / "config.json"
    return json.loads(path.read_text()) if path.exists() else {}


def _cpus(run: Run, config: dict) -> int:
    """The CPUs the run was given at its start: the rollout processes its config.json records (the
    driver sets them to the trial's CPUs; config.json is written by the first invocation), else what
    the spec asks for (`trial_cpus`, else one per worker; the driver caps it at the cores)."""
    return config.get("rollout_procs", 0) or run.trial_cpus or run.workers


def cpu_seconds(progress: list[dict], first_cpus: int) -> tuple[float, int, bool]:
    """CPU-seconds of training: each epoch's wall time x the rollout processes it ran with
    (progress.csv's `rollout_procs`); the CPUs of its last epoch; whether every epoch recorded its
    own (a progress.csv from before the column gives every epoch `first_cpus`)."""
    wall = np.array([0.0] + [row["wall_time_s"] for row in progress])
    procs = np.array([row.get("rollout_procs", np.nan) for row in progress], dtype=np.float64)
    recorded = bool(np.isfinite(procs).all())
    procs = np.where(np.isfinite(procs), procs, first_cpus)
    return float(np.diff(wall) @ procs), int(procs[-1]) if len(procs) else first_cpus, recorded


def gather(runs: list[Run]) -> pd.DataFrame:
    """One row per run: what its directory holds."""
    rows = []
    for r in runs:
        state, folder = run_state(r), results_dir(r)
        progress, config = progress_rows(folder), _config(folder)
        best, last = read_eval(folder, "best"), read_eval(folder, "last")
        row = {
            "experiment": r.experiment,
            "method": r.method,
            "seed": r.seed,
            "run": r.id,
            "status": state.label,
            "finished": state.finished,
            "epochs_done": state.epochs_done,
            "epochs": r.epochs,
            "source": state.source,
            # what the trainer recorded (auto resolved on its machine), else what the spec asks
            "precision": config.get("precision") or r.train.get("precision", "auto"),
            "episodes_exported": state.finished and (eval_dir(folder, "best") / "episodes.npz").is_file(),
            "best_success": 100 * best["success_rate"] if best and state.finished else np.nan,
            "last_success": 100 * last["success_rate"] if last and state.finished else np.nan,
            "eval_episodes": best["n_episodes"] if best else np.nan,
            "last_test_success": 100 * progress[-1]["test_success_rate"] if progress else np.nan,
            "wall_time_s": progress[-1]["wall_time_s"] if progress else 0.0,
        }
        cpu_s, row["cpus"], row["cpus_recorded"] = cpu_seconds(progress, _cpus(r, config))
        # an unfinished record this run does not continue (its machine went away mid-run): kept in
        # view, with what it cost, until an export replaces it with the run trained again
        row["record_epochs"], row["record_cpu_hours"] = state.record_epochs, 0.0
        if state.record_epochs:
            lost = progress_rows(r.record)
            row["record_cpu_hours"] = cpu_seconds(lost, _cpus(r, _config(Path(r.record))))[0] / 3600
        for zone in ("near", "far"):
            z = (best or {}).get("zones", {}).get(zone) or {}
            n, rate = z.get("n_episodes", 0), z.get("success_rate")
            ok = state.finished and n and rate is not None
            row[f"{zone}_success"] = 100 * rate if ok else np.nan
            row[f"{zone}_episodes"] = n if ok else 0
            row[f"{zone}_successes"] = int(round(rate * n)) if ok else 0
        row["cpu_hours"] = cpu_s / 3600
        rows.append(row)
    return pd.DataFrame(rows)


def mean_std(values: pd.Series) -> tuple[float, float, int]:
    """(mean, sample std (n - 1 in the denominator: with 2-3 seeds the population std understates
    the spread by 1.2-1.4x), n) of the finished seeds; std is NaN for one seed."""
    v = values.dropna().to_numpy()
    if not len(v):
        return (np.nan, np.nan, 0)
    return (float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else np.nan, len(v))


def summarize(spec: dict, runs: pd.DataFrame) -> pd.DataFrame:
    """One row per experiment and method: best and last policy success over the finished seeds
    (mean, sample std, n) next to the paper's, and which runs are not finished."""
    rows = []
    for name, e in spec["experiments"].items():
        for method in e["methods"]:
            mine = runs[(runs.experiment == name) & (runs.method == method)] if len(runs) else runs
            best, last = mean_std(mine.best_success), mean_std(mine.last_success)
            paper = e["paper"].get(method, [np.nan, np.nan])
            unfinished = [f"s{r.seed}: {r.status}" for r in mine.itertuples() if not r.finished]
            started = mine[mine.finished | (mine.epochs_done > 0)] if len(mine) else mine
            precisions = sorted(set(started.precision)) if len(started) else []
            precision = ", ".join(precisions) or e["training"].get("precision", "auto")
            rows.append(
                {
                    "experiment": name,
                    "method": method,
                    "paper_mean": paper[0],
                    "paper_std": paper[1],
                    "best_mean": best[0],
                    "best_std": best[1],
                    "best_n": best[2],
                    "last_mean": last[0],
                    "last_std": last[1],
                    "last_n": last[2],
                    "epochs": e["epochs"],
                    "workers": e["workers"],
                    "seeds": len(e["seeds"]),
                    "eval_episodes": e["eval_episodes"],
                    "precision": precision,
                    "unfinished": "; ".join(unfinished),
                }
            )
    return pd.DataFrame(rows)


# -- markdown -----------------------------------------------------------------------------------
def _pm(mean: float, std: float) -> str:
    if np.isnan(mean):
        return "-"
    return f"{mean:.2f}" if np.isnan(std) else f"{mean:.2f} +- {std:.2f}"


def md_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def results_table(summary: pd.DataFrame, experiment: str) -> str:
    rows = []
    for r in summary[summary.experiment == experiment].itertuples():
        best = f"{_pm(r.best_mean, r.best_std)} (n={r.best_n})" if r.best_n else "-"
        if r.unfinished:
            best += f" ({r.unfinished})"
        budget = (
            f"{r.epochs} epochs x {r.workers} worker{'s' * (r.workers > 1)}, {r.seeds} seed{'s' * (r.seeds > 1)}, "
            f"{r.eval_episodes} eval episodes, {r.precision}"
        )
        rows.append([r.method, _pm(r.paper_mean, r.paper_std), best, _pm(r.last_mean, r.last_std), budget])
    return md_table(["method", "paper", "ours best (mean +- std, n)", "ours last", "budget"], rows)


def zones_table(runs: pd.DataFrame, spec: dict, experiment: str) -> str:
    """Near / far success of the best policies: mean +- std over seeds, and the 95% Wilson
    interval of all their evaluation episodes pooled."""
    from kaoffline.evaluate.core import wilson_interval

    rows = []
    for method in spec["experiments"][experiment]["methods"]:
        mine = runs[(runs.experiment == experiment) & (runs.method == method) & runs.finished]
        cells = [method]
        for zone in ("near", "far"):
            n, k = int(mine[f"{zone}_episodes"].sum()), int(mine[f"{zone}_successes"].sum())
            if not n:
                cells.append("-")
                continue
            mean, std, seeds = mean_std(mine[f"{zone}_success"])
            lo, hi = wilson_interval(k, n)
            spread = f"{mean:.1f}" if np.isnan(std) else f"{mean:.1f} +- {std:.1f}"
            cells.append(f"{spread} (n={seeds}); pooled {100 * k / n:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] of {n}")
        rows.append(cells)
    return md_table(["method", "near: mean +- std over seeds; pooled [95% interval] of episodes", "far"], rows)


@dataclass
class Outcome:
    """A finished run's best-policy evaluation: its eval.json, and its episodes (goals, success,
    final distance) where episodes.npz exists; None for a record exported before it was."""

    summary: dict
    episodes: tuple | None


def best_outcomes(
    runs: list[Run], finished: set[str], experiment: str, which: str = "best"
) -> dict[tuple[str, int], Outcome]:
    """(method, seed) -> each finished run's best-policy evaluation (`which`: or the last one's),
    read once for the guideline table, the comparisons and the dot maps (episodes.npz never
    unpickled, checked against eval.json)."""
    from kaoffline.data.validate import read_eval_episodes

    out = {}
    for r in runs:
        if r.experiment == experiment and r.id in finished:
            folder = eval_dir(results_dir(r), which)
            summary = read_eval(results_dir(r), which)
            episodes = None
            if (folder / "episodes.npz").is_file():
                z = read_eval_episodes(folder, summary["n_episodes"])
                episodes = (z["goal"], z["success"].astype(bool), z["final_distance"])
            out[r.method, r.seed] = Outcome(summary, episodes)
    return out


def unpaired_difference(k_a: int, n_a: int, k_b: int, n_b: int) -> tuple[float, float, float]:
    """k_a / n_a - k_b / n_b with Newcombe's 95% interval for a difference of two independent
    proportions (his method 10: from the two Wilson intervals; sound near 0% and 100%). For
    evaluations whose episodes are not at hand: wider than the paired interval of the same goals."""
    from kaoffline.evaluate.core import wilson_interval

    if not n_a or not n_b:
        return (math.nan, math.nan, math.nan)
    p_a, p_b = k_a / n_a, k_b / n_b
    (lo_a, hi_a), (lo_b, hi_b) = wilson_interval(k_a, n_a), wilson_interval(k_b, n_b)
    d = p_a - p_b
    return (
        d,
        d - math.sqrt((p_a - lo_a) ** 2 + (hi_b - p_b) ** 2),
        d + math.sqrt((hi_a - p_a) ** 2 + (p_b - lo_b) ** 2),
    )


def _counts(summary: dict, zone: str | None) -> tuple[int, int]:
    """(successes, episodes) of an eval.json, on all goals or one zone's."""
    if zone is None:
        n = summary["n_episodes"]
        return int(summary.get("successes", round(summary["success_rate"] * n))), n
    z = (summary.get("zones") or {}).get(zone) or {}
    n = z.get("n_episodes", 0)
    return (int(round(z["success_rate"] * n)) if n else 0), n


def compare(a: dict[int, Outcome], b: dict[int, Outcome], zone: str | None, what: str) -> dict:
    """Success of `a` minus `b` (seed -> Outcome) over the seeds both finished, on the goals of
    `zone` (all when None), in points: paired by goal over the seeds where both have episodes
    ("paired": (seeds, episodes, (d, lo, hi), per-seed d)); unpaired over every seed both finished
    when some lack them ("unpaired": (seeds, episodes of a, of b, (d, lo, hi), per-seed d),
    "unpaired_why": the seeds without episodes)."""
    from kaoffline.envs.zones import goal_zone
    from kaoffline.evaluate.core import paired_difference

    seeds = sorted(set(a) & set(b))
    pairable = [s for s in seeds if a[s].episodes is not None and b[s].episodes is not None]
    out = {"seeds": seeds, "paired": None, "unpaired": None, "unpaired_why": []}
    if pairable:
        xs, ys, per_seed = [], [], []
        for s in pairable:
            (goals, sa, _), (goals_b, sb, _) = a[s].episodes, b[s].episodes
            if not np.array_equal(goals, goals_b):
                raise DataError(f"{what} s{s}: evaluated on different goals, so not paired")
            keep = goal_zone(goals) == zone if zone else np.ones(len(goals), bool)
            xs.append(sa[keep])
            ys.append(sb[keep])
            per_seed.append(100 * paired_difference(sa[keep], sb[keep])[0])
        n = sum(len(x) for x in xs)
        diff = tuple(100 * v for v in paired_difference(np.concatenate(xs), np.concatenate(ys))) if n else None
        out["paired"] = (pairable, n, diff, per_seed) if diff else None
    if len(pairable) < len(seeds):
        ca = {s: _counts(a[s].summary, zone) for s in seeds}
        cb = {s: _counts(b[s].summary, zone) for s in seeds}
        k_a, n_a = sum(c[0] for c in ca.values()), sum(c[1] for c in ca.values())
        k_b, n_b = sum(c[0] for c in cb.values()), sum(c[1] for c in cb.values())
        per_seed = [100 * unpaired_difference(*ca[s], *cb[s])[0] for s in seeds]
        out["unpaired"] = (seeds, n_a, n_b, tuple(100 * v for v in unpaired_difference(k_a, n_a, k_b, n_b)), per_seed)
        out["unpaired_why"] = [s for s in seeds if s not in pairable]
    return out


def _verdict(lo: float, hi: float, words=("holds", "reversed", "not separated")) -> str:
    if math.isnan(lo):
        return "-"
    return words[0] if lo > 0 else words[1] if hi < 0 else words[2]


def points_interval(d: float, lo: float, hi: float) -> str:
    """A difference in points and its 95% interval, as every table prints it: "+3.7 [+1.0, +6.4]"."""
    return "-" if math.isnan(d) else f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}]"


def per_seed_signs(per_seed: list[float], d: float) -> str:
    """Each seed's difference, and with two or more how many share the sign of the pooled one."""
    text = ", ".join(f"{x:+.1f}" for x in per_seed)
    if len(per_seed) < 2 or math.isnan(d):
        return text
    same = sum(1 for x in per_seed if x != 0 and (x > 0) == (d > 0))
    return f"{text} ({same} of {len(per_seed)} seeds of its sign)"


def comparison_rows(cells: list, c: dict, words=("holds", "reversed", "not separated")) -> list[list]:
    """The table rows of one comparison (`compare`): the paired one; an unpaired one, labelled,
    over every seed where some seed's episodes were not exported; or a wait for both runs."""
    if not c["seeds"]:
        return [cells + [0, 0, "-", "-", "waiting for both runs"]]
    rows = []
    if c["paired"]:
        seeds, n, (d, lo, hi), per_seed = c["paired"]
        rows.append(
            cells + [len(seeds), n, points_interval(d, lo, hi), per_seed_signs(per_seed, d), _verdict(lo, hi, words)]
        )
    if c["unpaired"]:
        seeds, n_a, n_b, (d, lo, hi), per_seed = c["unpaired"]
        missing = ", ".join(f"s{s}" for s in c["unpaired_why"])
        rows.append(
            cells
            + [
                len(seeds),
                f"not paired ({missing}: episodes not exported); {n_a} + {n_b} unpaired",
                points_interval(d, lo, hi) + " unpaired",
                per_seed_signs(per_seed, d),
                _verdict(lo, hi, words) + (" (unpaired)" if not math.isnan(lo) else ""),
            ]
        )
    return rows or [cells + [len(c["seeds"]), 0, "-", "-", "no goals of that zone"]]


def _by_seed(outcomes: dict[tuple[str, int], Outcome], method: str) -> dict[int, Outcome]:
    return {s: o for (m, s), o in outcomes.items() if m == method}


def guideline_table(outcomes: dict[tuple[str, int], Outcome], spec: dict, experiment: str) -> str | None:
    """Each claim of GUIDELINE this experiment can test, on the best policies' evaluations
    (`best_outcomes`): the success difference paired by goal (the same goals for every run; the
    seeds both methods finished pooled), its 95% interval, and whether the claim holds, is
    reversed or is not separated; unpaired where episodes were not exported. An environment
    without zones (FetchPush) gets the near claims on all its goals: the paper counts it with the
    near zone, as a task where every action moves the object (EDAR)."""
    from kaoffline.envs import ZONED_ENV_IDS

    e = spec["experiments"][experiment]
    zoned = e["env"] in ZONED_ENV_IDS
    rows = []
    for zone, win, lose in GUIDELINE:
        if win not in e["methods"] or lose not in e["methods"]:
            continue
        if (not zoned and zone == "far") or (zoned and e["zone"] != "all" and zone not in ("all", e["zone"])):
            continue  # no goals of that zone here: far-zone FetchSlide tests the far claims only
        c = compare(
            _by_seed(outcomes, win),
            _by_seed(outcomes, lose),
            zone if zoned and zone != "all" else None,
            f"{experiment} {win} and {lose}",
        )
        rows += comparison_rows([zone if zoned else "all (EDAR, as near)", f"{win} > {lose}"], c)
    if not rows:
        return None
    return md_table(
        ["goals", "claim", "seeds", "paired episodes", "difference, points [95% interval]", "per seed", "verdict"], rows
    )


def paper_order_table(outcomes: dict[tuple[str, int], Outcome], spec: dict, experiment: str) -> str | None:
    """Every pair of methods the paper has numbers for, ordered as its table orders them (the
    higher mean first): its difference of means beside ours, paired by goal on all the
    experiment's goals (unpaired where episodes were not exported), and whether its order holds
    here, is reversed or is not separated."""
    e = spec["experiments"][experiment]
    paper = {m: v[0] for m, v in e.get("paper", {}).items() if m in e["methods"]}
    rows = []
    names = sorted(paper, key=lambda m: (-paper[m], e["methods"].index(m)))
    for i, win in enumerate(names):
        for lose in names[i + 1 :]:
            c = compare(_by_seed(outcomes, win), _by_seed(outcomes, lose), None, f"{experiment} {win} and {lose}")
            rows += comparison_rows([f"{win} > {lose}", f"{paper[win] - paper[lose]:+.2f}"], c)
    if not rows:
        return None
    return md_table(
        [
            "the paper's order",
            "the paper, points",
            "seeds",
            "paired episodes",
            "ours, points [95% interval]",
            "per seed",
            "verdict",
        ],
        rows,
    )


def setting_differences(spec: dict, experiment: str, other: str) -> list[str]:
    """What `experiment` sets otherwise than `other`, as `key value (other: value)`: the keys that
    decide a run (not those that only add or drop runs, FREE_KEYS)."""

    def flat(e: dict) -> dict:
        out = {k: v for k, v in e.items() if k not in (*FREE_KEYS, "training")}
        return {**out, **e.get("training", {})}

    from dataclasses import fields

    from kaoffline.rl.config import PolicyTrainConfig

    # a setting one experiment leaves out is the trainer's default: shown as its value
    trainer = {f.name: f.default for f in fields(PolicyTrainConfig)}
    a, b = flat(spec["experiments"][experiment]), flat(spec["experiments"][other])
    keys = list(a) + [k for k in b if k not in a]
    a, b = ({k: e.get(k, trainer.get(k, "default")) for k in keys} for e in (a, b))
    return [f"{k} {json.dumps(a[k])} ({other}: {json.dumps(b[k])})" for k in keys if a[k] != b[k]]


def compare_table(
    outcomes: dict[tuple[str, int], Outcome], base: dict[tuple[str, int], Outcome], spec: dict, experiment: str
) -> str:
    """Each run of `experiment` beside the run of the same method and seed of its `compare_with`
    experiment: both successes, the difference (paired by goal where both have episodes), and
    whether this one is higher, lower or not separated."""
    e = spec["experiments"][experiment]
    other = e["compare_with"]
    rows = []
    for method in [m for m in e["methods"] if m in spec["experiments"][other]["methods"]]:
        mine = {s: o for s, o in _by_seed(outcomes, method).items() if s in e["seeds"]}
        theirs = {s: o for s, o in _by_seed(base, method).items() if s in e["seeds"]}
        cells = [
            method,
            ", ".join(f"{100 * mine[s].summary['success_rate']:.1f}" if s in mine else "-" for s in e["seeds"]),
            ", ".join(f"{100 * theirs[s].summary['success_rate']:.1f}" if s in theirs else "-" for s in e["seeds"]),
        ]
        rows += comparison_rows(
            cells,
            compare(mine, theirs, None, f"{experiment} and {other} {method}"),
            words=("higher", "lower", "not separated"),
        )
    seeds = ", ".join(f"s{s}" for s in e["seeds"])
    return md_table(
        [
            "method",
            f"{experiment} ({seeds})",
            f"{other} ({seeds})",
            "seeds",
            "paired episodes",
            f"{experiment} - {other}, points [95% interval]",
            "per seed",
            f"{experiment} is",
        ],
        rows,
    )


def offline_section(runs: list[Run], finished: set[str], spec: dict, experiment: str) -> list[str]:
    """An offline experiment: the data's own success, each method's last policy against it (the
    offline number: no test episode chose it), and the credit methods against none and the oracle
    against CA_1, paired by goal on the last policies."""
    from kaoffline.evaluate.core import wilson_interval
    from kaoffline.reproduce.datasets import data_success

    e = spec["experiments"][experiment]
    d = e["dataset"]
    mine = [r for r in runs if r.experiment == experiment]
    built = data_success(mine[0].dataset, spec.get("records")) if mine and mine[0].dataset else None
    policy = d["policy"]
    what = (
        f"{d['episodes']} episodes of `{policy}` (noise N(0, {d['noise_std']:g}), random actions {d['random_eps']:g}, "
        f"seed {d['seed']}, zone {d['zone']})"
    )
    md = [
        f"Offline: `{e['training'].get('objective', 'ddpg')}` trained from the dataset `{d['name']}` alone, {what}.",
        "",
    ]
    last = best_outcomes(runs, finished, experiment, "last")
    if built is None:
        return md + ["The dataset is not built yet.", ""]
    k_d, n_d = built["success_last_step"], built["episodes_collected"]
    lo, hi = wilson_interval(k_d, n_d)
    md += [
        f"The data's own success: {100 * k_d / n_d:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] of {n_d} episodes. "
        "`ours last` is the offline number (checkpoints/last: no test episode chose it); `ours best` chose its "
        "epoch by online test episodes, so it is not an offline result. Last policy against the data: "
        "pooled over seeds, unpaired (other goals), Newcombe's 95% interval.",
        "",
    ]
    rows = []
    for method in e["methods"]:
        by_seed = _by_seed(last, method)
        if not by_seed:
            rows.append([method, "-", "-", "-", "waiting for a finished run"])
            continue
        counts = [_counts(o.summary, None) for o in by_seed.values()]
        k, n = sum(c[0] for c in counts), sum(c[1] for c in counts)
        diff, d_lo, d_hi = (100 * v for v in unpaired_difference(k, n, k_d, n_d))
        seeds = ", ".join(f"{100 * o.summary['success_rate']:.1f}" for o in by_seed.values())
        rows.append(
            [
                method,
                f"{seeds} (n={len(by_seed)})",
                f"{100 * k / n:.1f}% of {n}",
                points_interval(diff, d_lo, d_hi),
                _verdict(d_lo, d_hi, ("beats the data", "below the data", "not separated")),
            ]
        )
    md += [
        md_table(["method", "last policy, per seed", "pooled", "last - data, points [95% interval]", "verdict"], rows),
        "",
    ]
    pairs = [(m, "none") for m in e["methods"] if m != "none" and "none" in e["methods"]]
    pairs += [(m, m.removeprefix("oracle-")) for m in e["methods"] if m.startswith("oracle-") and m[7:] in e["methods"]]
    if pairs:
        rows = []
        for a, b in pairs:
            rows += comparison_rows([f"{a} - {b}"], compare(_by_seed(last, a), _by_seed(last, b), None, experiment))
        md += [
            "Last policies, paired by goal over the seeds both finished (the interval is over episodes; the "
            "per-seed column shows the seeds' spread):",
            "",
            md_table(["comparison", "seeds", "paired episodes", "points [95% interval]", "per seed", "claim"], rows),
            "",
        ]
    return md


def budget_section(runs: pd.DataFrame, spec: dict) -> str:
    rows = [
        [
            r.run,
            f"{r.epochs_done}/{r.epochs}",
            hms(r.wall_time_s),
            f"{r.wall_time_s / r.epochs_done:.1f}" if r.epochs_done else "-",
            r.cpus,
            r.precision,
            f"{r.cpu_hours:.2f}",
        ]
        for r in runs.itertuples()
    ]
    text = [md_table(["run", "epochs", "training wall time", "s / epoch", "CPUs", "precision", "CPU-hours"], rows), ""]
    started = runs[runs.epochs_done > 0]
    text.append(
        f"Total so far: {runs.cpu_hours.sum():.2f} CPU-hours of training over {len(started)} runs (the evaluations "
        "and predictor builds come on top; CPU-hours = each epoch's wall time x the CPUs it ran with, the last "
        "epoch's in the CPUs column)."
    )
    old = started[~started.cpus_recorded.astype(bool)]
    if len(old):
        which = "All of these runs" if len(old) == len(started) else f"{len(old)} of the runs ({', '.join(old.run)})"
        text.append(
            f"{which} trained before progress.csv recorded each epoch's CPUs: theirs are the CPUs of the "
            "first invocation, an overcount for a run continued with fewer."
        )
    lost = runs[runs.record_epochs > 0] if "record_epochs" in runs else runs.iloc[:0]
    if len(lost):
        text.append(
            "Started again at epoch 0 (their records stopped mid-run, and a record has no checkpoints to "
            "continue from): "
            + ", ".join(
                f"{r.run} ({r.record_epochs}/{r.epochs} epochs, {r.record_cpu_hours:.2f} CPU-hours, not counted above)"
                for r in lost.itertuples()
            )
            + "."
        )
    est = []
    for name, e in spec["experiments"].items():
        mine = runs[(runs.experiment == name) & (runs.epochs_done > 0)]
        if not len(mine):
            continue
        per_epoch = float((mine.wall_time_s / mine.epochs_done).mean())
        # each run's own CPUs times its own speed: a run given more CPUs is faster, not dearer by their ratio
        cpu_per_epoch = float((mine.cpu_hours * 3600 / mine.epochs_done).mean())
        n_runs = len(e["methods"]) * len(e["seeds"])
        lo, hi = int(mine.cpus.min()), int(mine.cpus.max())
        est.append(
            [
                name,
                f"{per_epoch:.1f}",
                n_runs,
                str(lo) if lo == hi else f"{lo}-{hi}",
                f"{cpu_per_epoch * e['epochs'] * n_runs / 3600:.1f}",
                f"{per_epoch * e['epochs'] / 3600:.1f}",
            ]
        )
    if est:
        text += [
            "",
            "Planning the whole grid at the speed measured here (means over the runs that trained: s / epoch, "
            "and CPU-seconds / epoch for the CPU-hours):",
            "",
            md_table(["experiment", "s / epoch", "runs", "CPUs per run", "CPU-hours, all runs", "hours per run"], est),
        ]
    return "\n".join(text)


def hms(seconds: float) -> str:
    """h:mm:ss (also the grid's live view's)."""
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# -- figures ------------------------------------------------------------------------------------
def plot_curves(runs: list[Run], spec: dict, experiment: str, path: Path) -> int:
    """Test success and mean Q per epoch: the w-epoch moving average of every seed (thin) and
    their median (thick) per method; the median at an epoch is over the seeds that reached it."""
    from kaoffline.plotting import pyplot

    e = spec["experiments"][experiment]
    w = curve_window(e["epochs"])
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for color, method in zip(colors, e["methods"]):
        series = [progress_rows(results_dir(r)) for r in runs if r.experiment == experiment and r.method == method]
        series = [s for s in series if s]
        if not series:
            continue
        for ax, key in ((a, "test_success_rate"), (b, "mean_q")):
            smoothed = [moving_average([row[key] for row in s], w) for s in series]
            for s, ma in zip(series, smoothed):
                ax.plot([row["epoch"] for row in s], ma, color=color, alpha=0.3, lw=1)
            longest = max(len(m) for m in smoothed)
            padded = np.full((len(smoothed), longest), np.nan)
            for i, m in enumerate(smoothed):
                padded[i, : len(m)] = m
            ax.plot(
                np.arange(1, longest + 1),
                np.nanmedian(padded, axis=0),
                color=color,
                lw=2.2,
                label=f"{method} (median of {len(series)})",
            )
    a.set(
        xlabel="epoch",
        ylabel=f"test success, {w}-epoch moving average",
        ylim=(-0.02, 1.02),
        title=f"{experiment}: success",
    )
    b.set(xlabel="epoch", ylabel=f"mean Q, {w}-epoch moving average", title=f"{experiment}: mean Q")
    for ax in (a, b):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return w


def plot_episodes(outcomes: dict[tuple[str, int], Outcome], experiment: str, method: str, folder: Path) -> list[str]:
    """Dot maps of the best policy's evaluation goals (the lowest finished seed whose episodes
    exist) and the failures' final distances (every such seed pooled): the paper's Figs. 16-17."""
    from kaoffline.evaluate.plots import save_distance_histogram, save_dot_maps

    seeds = sorted(s for (m, s), o in outcomes.items() if m == method and o.episodes is not None)
    if not seeds:
        return []
    goals, success, _ = outcomes[method, seeds[0]].episodes
    save_dot_maps(goals, success, folder / f"dot-maps-{method}.png", f"{experiment} {method} s{seeds[0]}")
    mine = [outcomes[method, s].episodes for s in seeds]
    save_distance_histogram(
        np.concatenate([e[2] for e in mine]),
        np.concatenate([e[1] for e in mine]),
        folder / f"failure-distance-{method}.png",
        f"{experiment} {method} ({len(seeds)} seeds)",
    )
    return [f"dot-maps-{method}.png", f"failure-distance-{method}.png"]


# -- the report ---------------------------------------------------------------------------------
UNPAIRED_NOTE = (
    "Rows marked unpaired compare runs whose records hold no per-episode outcomes (exported before "
    "episodes.npz was): the difference of the two success rates with Newcombe's 95% interval (from the "
    "two Wilson intervals), as a rule wider than a paired one on the same goals."
)


def _where(path: str) -> str:
    """A folder as the report names it: relative to the working directory when under it (a report
    committed from a checkout names no machine's paths)."""
    rel = os.path.relpath(path)
    return path if rel.startswith("..") else rel


def write_report(spec: dict, runs: list[Run], out: str | Path, spec_path: str) -> Path:
    """Build `--out/report` beside and swap it in (atomic_dir): a reader never sees half a report.
    Every evaluation is read (and refused, if bad) before anything is written."""
    out = Path(out)
    table = gather(runs)
    summary = summarize(spec, table)
    finished = set(table.run[table.finished]) if len(table) else set()
    outcomes = {name: best_outcomes(runs, finished, name) for name in spec["experiments"]}
    # names of this process: a --report-only may build while a running invocation builds too
    atomic_dir(
        out / "report",
        lambda tmp: _write_report(tmp, spec, runs, spec_path, table, summary, finished, outcomes),
        tag=f"-{os.getpid()}",
    )
    return out / "report"


def _write_report(
    tmp: Path,
    spec: dict,
    runs: list[Run],
    spec_path: str,
    table: pd.DataFrame,
    summary: pd.DataFrame,
    finished: set[str],
    outcomes: dict,
) -> None:
    """The report's files, into the folder atomic_dir swaps in."""
    from kaoffline.envs import ZONED_ENV_IDS

    table.to_csv(tmp / "runs.csv", index=False)
    summary.to_csv(tmp / "results.csv", index=False)
    n_done = len(finished)
    md = [
        f"# ka reproduce: {_where(spec_path)}",
        "",
        f"{n_done} of {len(runs)} runs finished. Success in percent on each run's evaluation episodes "
        "(the same goals for every run: seed 0 of the evaluation stream), mean +- std over the finished seeds "
        "(sample std over seeds), n = seeds; `ours best` is `checkpoints/best` (the epoch of the best test success), "
        "`ours last` is `checkpoints/last`. The paper's numbers are its Tables 1-3.",
        "",
    ]
    recorded = table[table.source == "record"] if len(table) else table
    if len(recorded):
        bare = recorded[~recorded.episodes_exported.astype(bool)]
        line = (
            f"{len(recorded)} of the finished runs are read from the records in `{_where(spec['records'])}` "
            "(settings, progress and evaluations, as `scripts/grid.sh export` commits them; no checkpoints)."
        )
        if len(bare):
            line += (
                f" {len(bare)} of these records hold no per-episode outcomes (exported before episodes.npz was): "
                f"{', '.join(bare.run)}; they have no dot maps, and comparisons with them are unpaired."
            )
        md += [line, ""]
    for name, e in spec["experiments"].items():
        folder = tmp / name
        folder.mkdir()
        md += [
            f"## {name}: {e['env']}, zone {e['zone']}, HER {e['her']}, D = {e['distribution_length']}, "
            f"O = {e['offset_length']}"
            + (f", offline {e['training'].get('objective', 'ddpg')}" if e.get("dataset") else ""),
            "",
            results_table(summary, name),
            "",
        ]
        if e.get("dataset"):
            md += offline_section(runs, finished, spec, name)
        w = plot_curves(runs, spec, name, folder / "curves.png")
        md += [
            f"![{name} curves]({name}/curves.png)",
            "",
            f"Median over seeds (thick) of the {w}-epoch moving average of test success (left) and mean Q (right); "
            "thin: each seed. Unfinished runs are drawn as far as they got.",
            "",
        ]
        if e["env"] in ZONED_ENV_IDS:
            md += [
                "Per-zone success of the best policies (near: goals within the arm's reach):",
                "",
                zones_table(table, spec, name),
                "",
            ]
        mine = outcomes[name]
        guideline = guideline_table(mine, spec, name)
        if guideline:
            md += [
                "The paper's guideline checked on the best policies: CA_1 wins within the arm's reach, CA_2 "
                "beyond it, switching by zone wins overall. Differences in success points, paired by goal "
                "(every run is evaluated on the same goals) over the seeds both methods finished; the interval "
                "is over episodes, so seed-to-seed spread is not in it (the per-seed column shows it)."
                + (" " + UNPAIRED_NOTE if " unpaired |" in guideline else ""),
                "",
                guideline,
                "",
            ]
        order = paper_order_table(mine, spec, name)
        if order:
            md += [
                "The paper's table, as an order: each pair of methods, the paper's difference of means (its seeds) "
                "beside ours on the best policies, paired by goal over all of this experiment's goals."
                + (" " + UNPAIRED_NOTE if " unpaired |" in order else ""),
                "",
                order,
                "",
            ]
        if e.get("compare_with"):
            other = e["compare_with"]
            differences = setting_differences(spec, name, other) or ["nothing that decides a run"]
            # offline, the last policy is the result (no test episode chose it); online, the best
            which = "last" if e.get("dataset") else "best"
            if which == "last":
                text = compare_table(
                    best_outcomes(runs, finished, name, "last"),
                    best_outcomes(runs, finished, other, "last"),
                    spec,
                    name,
                )
            else:
                text = compare_table(mine, outcomes[other], spec, name)
            md += [
                f"Beside [{other}]: the same runs (method, seed, goals) with {'; '.join(differences)}. "
                f"{which.capitalize()} policies' success, and the difference paired by goal."
                f"{' ' + UNPAIRED_NOTE if ' unpaired |' in text else ''}",
                "",
                text,
                "",
            ]
        for method in e["methods"]:
            pictures = plot_episodes(mine, name, method, folder)
            bare = sorted(s for (m, s), o in mine.items() if m == method and o.episodes is None)
            line = f"{method}: " + " ".join(f"![{p}]({name}/{p})" for p in pictures) if pictures else ""
            if bare:
                line += (
                    "; " if line else f"{method}: no dot maps: "
                ) + f"{', '.join(f's{x}' for x in bare)} without per-episode outcomes (episodes not exported)"
            if line:
                md += [line, ""]
    md += ["## Budget", "", budget_section(table, spec) if len(table) else "no runs", ""]
    (tmp / "report.md").write_text("\n".join(md))
