"""The report of a grid, from whatever its run directories hold: tables next to the paper's
numbers, median-over-seeds curves, dot maps, failure distances, per-zone success, the paper's
guideline checked claim by claim (paired by goal), budget.

    --out/report/report.md        every table, the figures linked
    --out/report/results.csv      one row per experiment and method (the table of report.md)
    --out/report/runs.csv         one row per run (epochs, evaluations, zones, wall time, CPU-hours)
    --out/report/<experiment>/    curves.png, dot-maps-<method>.png, failure-distance-<method>.png
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from kaoffline.reproduce.runs import eval_dir, progress_rows, read_eval, run_state
from kaoffline.reproduce.spec import Run

MA_WINDOW = 50   # the paper's curves: 50-epoch moving average
# The paper's guideline (its contribution 5, Experiments C-E): CA_1 beats CA_2 and DDPG+HER on goals
# within the arm's reach, CA_2 beats both beyond it, so switching by zone beats all three overall.
# (zone of the goals, the method said to win, the method said to lose)
GUIDELINE = (("near", "ca1", "ca2"), ("near", "ca1", "none"), ("far", "ca2", "ca1"), ("far", "ca2", "none"),
             ("all", "zone", "none"), ("all", "zone", "ca1"), ("all", "zone", "ca2"))


# -- numbers ------------------------------------------------------------------------------------
def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Mean of the last n values at each epoch (fewer at the start), as scripts/seed_curves.py."""
    c = np.cumsum(np.insert(np.asarray(x, float), 0, 0.0))
    lo = np.maximum(np.arange(1, len(x) + 1) - n, 0)
    return (c[1:] - c[lo]) / (np.arange(1, len(x) + 1) - lo)


def curve_window(epochs: int) -> int:
    """50 epochs as the paper, shorter for short runs (a quarter of them), at least 1."""
    return max(1, min(MA_WINDOW, epochs // 4))


def _cpus(run: Run) -> int:
    """The CPUs the run was given at its start: the rollout processes its config.json records (the
    driver sets them to the trial's CPUs; config.json is written by the first invocation), else what
    the spec asks for (`trial_cpus`, else one per worker; the driver caps it at the cores)."""
    import json

    path = Path(run.dir) / "config.json"
    procs = json.loads(path.read_text()).get("rollout_procs", 0) if path.exists() else 0
    return procs or run.trial_cpus or run.workers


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
        state, progress = run_state(r), progress_rows(r.dir)
        best, last = read_eval(r.dir, "best"), read_eval(r.dir, "last")
        row = {"experiment": r.experiment, "method": r.method, "seed": r.seed, "run": r.id, "status": state.label,
               "finished": state.finished, "epochs_done": state.epochs_done, "epochs": r.epochs,
               "best_success": 100 * best["success_rate"] if best and state.finished else np.nan,
               "last_success": 100 * last["success_rate"] if last and state.finished else np.nan,
               "eval_episodes": best["n_episodes"] if best else np.nan,
               "last_test_success": 100 * progress[-1]["test_success_rate"] if progress else np.nan,
               "wall_time_s": progress[-1]["wall_time_s"] if progress else 0.0}
        cpu_s, row["cpus"], row["cpus_recorded"] = cpu_seconds(progress, _cpus(r))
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
            rows.append({"experiment": name, "method": method, "paper_mean": paper[0], "paper_std": paper[1],
                         "best_mean": best[0], "best_std": best[1], "best_n": best[2],
                         "last_mean": last[0], "last_std": last[1], "last_n": last[2],
                         "epochs": e["epochs"], "workers": e["workers"], "seeds": len(e["seeds"]),
                         "eval_episodes": e["eval_episodes"], "unfinished": "; ".join(unfinished)})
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
        budget = (f"{r.epochs} epochs x {r.workers} worker{'s' * (r.workers > 1)}, {r.seeds} seed{'s' * (r.seeds > 1)}, "
                  f"{r.eval_episodes} eval episodes")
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


def best_episodes(runs: list[Run], finished: set[str], experiment: str) -> dict[tuple[str, int], tuple]:
    """(method, seed) -> (goals, success, final distance) of each finished run's best-policy
    evaluation, read once for the guideline table and the dot maps."""
    out = {}
    for r in runs:
        if r.experiment == experiment and r.id in finished:
            with np.load(eval_dir(r.dir, "best") / "episodes.npz") as z:
                out[r.method, r.seed] = (z["goal"], z["success"].astype(bool), z["final_distance"])
    return out


def _paired(episodes: dict[tuple[str, int], tuple], experiment: str, win: str, lose: str,
            keep=None):
    """The paired success difference win - lose over the seeds both finished, on the goals `keep`
    selects (all when None): (seeds, episodes, (d, lo, hi) in points or None, per-seed differences in points)."""
    from kaoffline.evaluate.core import paired_difference

    seeds = sorted(s for (m, s) in episodes if m == win and (lose, s) in episodes)
    a, b, per_seed = [], [], []
    for s in seeds:
        (goals, sa, _), (goals_b, sb, _) = episodes[win, s], episodes[lose, s]
        if not np.array_equal(goals, goals_b):
            raise ValueError(f"{experiment} {win}-s{s} and {lose}-s{s}: evaluated on different goals, so not paired")
        k = keep(goals) if keep else np.ones(len(goals), bool)
        a.append(sa[k])
        b.append(sb[k])
        per_seed.append(100 * paired_difference(sa[k], sb[k])[0])
    n = sum(len(x) for x in a)
    diff = tuple(100 * v for v in paired_difference(np.concatenate(a), np.concatenate(b))) if n else None
    return seeds, n, diff, per_seed


def _verdict(lo: float, hi: float) -> str:
    return "holds" if lo > 0 else "reversed" if hi < 0 else "not separated"


def guideline_table(episodes: dict[tuple[str, int], tuple], spec: dict, experiment: str) -> str | None:
    """Each claim of GUIDELINE this experiment can test, on the best policies' evaluation episodes
    (`best_episodes`):
    the paired success difference (the same goals for every run; the seeds both methods finished
    pooled), its 95% interval, and whether the claim holds, is reversed or is not separated. An
    environment without zones (FetchPush) gets the near claims on all its goals: the paper counts
    it with the near zone, as a task where every action moves the object (EDAR)."""
    from kaoffline.envs import ZONED_ENV_IDS
    from kaoffline.envs.zones import goal_zone

    e = spec["experiments"][experiment]
    zoned = e["env"] in ZONED_ENV_IDS
    rows = []
    for zone, win, lose in GUIDELINE:
        if win not in e["methods"] or lose not in e["methods"]:
            continue
        if (not zoned and zone == "far") or (zoned and e["zone"] != "all" and zone not in ("all", e["zone"])):
            continue   # no goals of that zone here: far-zone FetchSlide tests the far claims only
        keep = (lambda goals: goal_zone(goals) == zone) if zoned and zone != "all" else None
        seeds, n, diff, per_seed = _paired(episodes, experiment, win, lose, keep)
        label = zone if zoned else "all (EDAR, as near)"
        if diff is None:
            rows.append([label, f"{win} > {lose}", 0, 0, "-", "-", "waiting for both runs"])
            continue
        d, lo, hi = diff
        rows.append([label, f"{win} > {lose}", len(seeds), n, f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}]",
                     ", ".join(f"{x:+.1f}" for x in per_seed), _verdict(lo, hi)])
    if not rows:
        return None
    return md_table(["goals", "claim", "seeds", "paired episodes", "difference, points [95% interval]",
                     "per seed", "verdict"], rows)


def paper_order_table(episodes: dict[tuple[str, int], tuple], spec: dict, experiment: str) -> str | None:
    """Every pair of methods the paper has numbers for, ordered as its table orders them (the
    higher mean first): its difference of means beside ours, paired by goal on all the
    experiment's goals, and whether its order holds here, is reversed or is not separated."""
    e = spec["experiments"][experiment]
    paper = {m: v[0] for m, v in e.get("paper", {}).items() if m in e["methods"]}
    rows = []
    names = sorted(paper, key=lambda m: (-paper[m], e["methods"].index(m)))
    for i, win in enumerate(names):
        for lose in names[i + 1:]:
            seeds, n, diff, per_seed = _paired(episodes, experiment, win, lose)
            cells = [f"{win} > {lose}", f"{paper[win] - paper[lose]:+.2f}"]
            if diff is None:
                rows.append(cells + [0, 0, "-", "-", "waiting for both runs"])
                continue
            d, lo, hi = diff
            rows.append(cells + [len(seeds), n, f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}]",
                                 ", ".join(f"{x:+.1f}" for x in per_seed), _verdict(lo, hi)])
    if not rows:
        return None
    return md_table(["the paper's order", "the paper, points", "seeds", "paired episodes",
                     "ours, points [95% interval]", "per seed", "verdict"], rows)


def budget_section(runs: pd.DataFrame, spec: dict) -> str:
    rows = [[r.run, f"{r.epochs_done}/{r.epochs}", _hms(r.wall_time_s),
             f"{r.wall_time_s / r.epochs_done:.1f}" if r.epochs_done else "-", r.cpus, f"{r.cpu_hours:.2f}"]
            for r in runs.itertuples()]
    text = [md_table(["run", "epochs", "training wall time", "s / epoch", "CPUs", "CPU-hours"], rows), ""]
    started = runs[runs.epochs_done > 0]
    text.append(f"Total so far: {runs.cpu_hours.sum():.2f} CPU-hours of training over {len(started)} runs (the evaluations "
                "and predictor builds come on top; CPU-hours = each epoch's wall time x the CPUs it ran with, the last "
                "epoch's in the CPUs column).")
    old = started[~started.cpus_recorded.astype(bool)]
    if len(old):
        which = "All of these runs" if len(old) == len(started) else f"{len(old)} of the runs ({', '.join(old.run)})"
        text.append(f"{which} trained before progress.csv recorded each epoch's CPUs: theirs are the CPUs of the "
                    "first invocation, an overcount for a run continued with fewer.")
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
        est.append([name, f"{per_epoch:.1f}", n_runs, str(lo) if lo == hi else f"{lo}-{hi}",
                    f"{cpu_per_epoch * e['epochs'] * n_runs / 3600:.1f}", f"{per_epoch * e['epochs'] / 3600:.1f}"])
    if est:
        text += ["", "Planning the whole grid at the speed measured here (means over the runs that trained: s / epoch, "
                 "and CPU-seconds / epoch for the CPU-hours):", "",
                 md_table(["experiment", "s / epoch", "runs", "CPUs per run", "CPU-hours, all runs", "hours per run"], est)]
    return "\n".join(text)


def _hms(seconds: float) -> str:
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
        series = [progress_rows(r.dir) for r in runs if r.experiment == experiment and r.method == method]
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
                padded[i, :len(m)] = m
            ax.plot(np.arange(1, longest + 1), np.nanmedian(padded, axis=0), color=color, lw=2.2,
                    label=f"{method} (median of {len(series)})")
    a.set(xlabel="epoch", ylabel=f"test success, {w}-epoch moving average", ylim=(-0.02, 1.02), title=f"{experiment}: success")
    b.set(xlabel="epoch", ylabel=f"mean Q, {w}-epoch moving average", title=f"{experiment}: mean Q")
    for ax in (a, b):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return w


def plot_episodes(episodes: dict[tuple[str, int], tuple], experiment: str, method: str, folder: Path) -> list[str]:
    """Dot maps of the best policy's evaluation goals (the lowest finished seed) and the failures'
    final distances (every finished seed pooled): the paper's Figs. 16-17."""
    from kaoffline.evaluate.plots import save_distance_histogram, save_dot_maps

    seeds = sorted(s for (m, s) in episodes if m == method)
    if not seeds:
        return []
    goals, success, _ = episodes[method, seeds[0]]
    save_dot_maps(goals, success, folder / f"dot-maps-{method}.png", f"{experiment} {method} s{seeds[0]}")
    mine = [episodes[method, s] for s in seeds]
    save_distance_histogram(np.concatenate([e[2] for e in mine]), np.concatenate([e[1] for e in mine]),
                            folder / f"failure-distance-{method}.png", f"{experiment} {method} ({len(seeds)} seeds)")
    return [f"dot-maps-{method}.png", f"failure-distance-{method}.png"]


# -- the report ---------------------------------------------------------------------------------
def write_report(spec: dict, runs: list[Run], out: str | Path, spec_path: str) -> Path:
    """Build `--out/report` beside and swap it in: a reader never sees half a report."""
    from kaoffline.envs import ZONED_ENV_IDS

    import os

    out = Path(out)
    # names of this process: a --report-only may build while a running invocation builds too
    final, tmp, old = out / "report", out / f".report.tmp-{os.getpid()}", out / f".report.old-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    table = gather(runs)
    summary = summarize(spec, table)
    table.to_csv(tmp / "runs.csv", index=False)
    summary.to_csv(tmp / "results.csv", index=False)
    finished = set(table.run[table.finished]) if len(table) else set()
    n_done = len(finished)
    md = [f"# ka reproduce: {spec_path}", "",
          f"{n_done} of {len(runs)} runs finished. Success in percent on each run's evaluation episodes "
          "(the same goals for every run: seed 0 of the evaluation stream), mean +- std over the finished seeds "
          "(sample std over seeds), n = seeds; `ours best` is `checkpoints/best` (the epoch of the best test success), "
          "`ours last` is `checkpoints/last`. The paper's numbers are its Tables 1-3.", ""]
    for name, e in spec["experiments"].items():
        folder = tmp / name
        folder.mkdir()
        md += [f"## {name}: {e['env']}, zone {e['zone']}, HER {e['her']}, D = {e['distribution_length']}, "
               f"O = {e['offset_length']}", "", results_table(summary, name), ""]
        w = plot_curves(runs, spec, name, folder / "curves.png")
        md += [f"![{name} curves]({name}/curves.png)", "",
               f"Median over seeds (thick) of the {w}-epoch moving average of test success (left) and mean Q (right); "
               "thin: each seed. Unfinished runs are drawn as far as they got.", ""]
        if e["env"] in ZONED_ENV_IDS:
            md += ["Per-zone success of the best policies (near: goals within the arm's reach):", "",
                   zones_table(table, spec, name), ""]
        episodes = best_episodes(runs, finished, name)
        guideline = guideline_table(episodes, spec, name)
        if guideline:
            md += ["The paper's guideline checked on the best policies: CA_1 wins within the arm's reach, CA_2 "
                   "beyond it, switching by zone wins overall. Differences in success points, paired by goal "
                   "(every run is evaluated on the same goals) over the seeds both methods finished; the interval "
                   "is over episodes, so seed-to-seed spread is not in it (the per-seed column shows it).", "",
                   guideline, ""]
        order = paper_order_table(episodes, spec, name)
        if order:
            md += ["The paper's table, as an order: each pair of methods, the paper's difference of means (its seeds) "
                   "beside ours on the best policies, paired by goal over all of this experiment's goals.", "",
                   order, ""]
        for method in e["methods"]:
            pictures = plot_episodes(episodes, name, method, folder)
            if pictures:
                md += [f"{method}: " + " ".join(f"![{p}]({name}/{p})" for p in pictures), ""]
    md += ["## Budget", "", budget_section(table, spec) if len(table) else "no runs", ""]
    (tmp / "report.md").write_text("\n".join(md))
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return final
