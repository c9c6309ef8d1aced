"""The offline study's table: one row per dataset, the data's own success, then each objective x
credit method's last policy (the offline number) and, labelled, its best-by-test policy, then the
d3rlpy peers (scripts/peer_d3rlpy.py), all on the same 1000 goals.

    .venv/bin/python scripts/offline_table.py --spec experiments/offline.toml --grid runs/offline \\
        --peers results/offline/peer --full-budget results/offline/full-budget --out results/offline/table.md

--grid is a `ka reproduce --out` or the exported records (results/offline); a run counts once its
last policy is evaluated. Cells: mean over seeds (n), pooled successes of all seeds' episodes with
the 95% Wilson interval. Beside each dataset: the best cell's last policy against the data,
unpaired (other goals: Newcombe's interval), and each peer against our best objective's `none`
and against our objective of its algorithm (d3rlpy's TD3+BC against our `td3bc`), paired by goal.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _eval(folder: Path) -> tuple[dict, dict | None] | None:
    if not (folder / "eval.json").is_file():
        return None
    z = np.load(folder / "episodes.npz", allow_pickle=False) if (folder / "episodes.npz").is_file() else None
    return json.loads((folder / "eval.json").read_text()), (dict(z) if z is not None else None)


def _run_folders(grid: Path, experiment: str, method: str, seeds: list[int]) -> list[tuple[int, Path]]:
    """(seed, run folder) of the runs in a --out or in exported records that have one."""
    found = []
    for s in seeds:
        for folder in (grid / "runs" / experiment / f"{method}-s{s}", grid / experiment / f"{method}-s{s}"):
            if folder.is_dir():
                found.append((s, folder))
                break
    return found


def _evals(grid: Path, experiment: str, method: str, seeds: list[int], which: str) -> list:
    """(seed, evaluation) of an experiment's runs that have one."""
    found = [(s, _eval(folder / f"eval-{which}")) for s, folder in _run_folders(grid, experiment, method, seeds)]
    return [(s, x) for s, x in found if x]


def _epochs(grid: Path, experiment: str, method: str, seeds: list[int]) -> str:
    """The epochs the evaluated runs trained (their config.json), e.g. "10": a cut budget shows in each row."""
    found = {
        json.loads((folder / "config.json").read_text())["epochs"]
        for _, folder in _run_folders(grid, experiment, method, seeds)
        if (folder / "eval-last" / "eval.json").is_file()
    }
    return ", ".join(str(e) for e in sorted(found)) or "-"


def _full_budget(folder: str | None, experiment: str, method: str, seeds: list[int]) -> list[tuple[int, dict]]:
    """(seed, {"epochs", "last", "best"}) of the runs in `folder` (a grid or its records, as --grid)
    whose last policy is evaluated: runs trained to the spec's own budget beside a grid cut short."""
    found = []
    for s, run in _run_folders(Path(folder), experiment, method, seeds) if folder else []:
        last = _eval(run / "eval-last")
        if last is not None:
            epochs = json.loads((run / "config.json").read_text())["epochs"]
            found.append((s, {"epochs": epochs, "last": last, "best": _eval(run / "eval-best")}))
    return found


def _row(cells: list) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _vs_data(k: int, n: int, data: dict | None) -> str:
    """Successes k of n against the data's own, unpaired (other goals), Newcombe's 95% interval."""
    from kaoffline.reproduce.report import unpaired_difference

    if not n or not data:
        return "-"
    return _points(unpaired_difference(k, n, data["success_last_step"], data["episodes_collected"]))


def _points(difference: tuple[float, float, float]) -> str:
    """A difference of success rates (fractions) and its 95% interval, in points."""
    from kaoffline.reproduce.report import points_interval

    return points_interval(*(100 * v for v in difference))


def _paired(a: dict, b: dict) -> str:
    """a - b on the same goals (two evaluations' episodes), in points with its 95% interval."""
    from kaoffline.evaluate.core import paired_difference

    return _points(paired_difference(a["success"], b["success"]))


def _cell(evals: list[tuple[dict, dict | None]]) -> tuple[str, int, int]:
    from kaoffline.evaluate.core import wilson_interval

    if not evals:
        return "-", 0, 0
    k = sum(round(e["success_rate"] * e["n_episodes"]) for e, _ in evals)
    n = sum(e["n_episodes"] for e, _ in evals)
    lo, hi = wilson_interval(k, n)
    # with equal episodes per seed the mean over seeds is the pooled k / n: computed as that, so it
    # rounds as the report's pooled cell does (3.55 is 3.5 there, not 3.6 from a mean of rates)
    same_n = len({e["n_episodes"] for e, _ in evals}) == 1
    mean = 100 * k / n if same_n else 100 * np.mean([e["success_rate"] for e, _ in evals])
    return f"{mean:.1f} (n={len(evals)}) [{100 * lo:.1f}, {100 * hi:.1f}]", k, n


def _objective_label(training: dict, her: str = "final") -> str:
    """The objective, with any setting of it the spec changes from its default (e.g. td3bc without
    the action penalty) and HER other than `final` (the paper's, the annotated rewards'): two
    experiments of one objective are two rows that say how they differ."""
    from kaoffline.reproduce.spec import OBJECTIVE_KEYS
    from kaoffline.rl.objectives import CRITIC_OPTIONS

    # the objective's own, then the targets' schedule (updates per cycle, then the critic's settings)
    keys = (*(k for k in OBJECTIVE_KEYS if k not in CRITIC_OPTIONS), "batches", *CRITIC_OPTIONS)
    changed = [
        f"{k} {str(training[k]).lower() if isinstance(training[k], bool) else f'{training[k]:g}'}"
        for k in keys
        if k in training
    ]
    changed += [f"her {her}"] if her != "final" else []
    return training.get("objective", "ddpg") + (f" ({', '.join(changed)})" if changed else "")


def _spec_epochs(spec: dict) -> str:
    return ", ".join(str(e) for e in sorted({e["epochs"] for e in spec["experiments"].values()}))


def _peer_pairs(config, ev, best_none, none_of) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """One peer seed's goals paired with our best `none` and our own objective of its algorithm
    (TD3+BC against our `td3bc`; `none_of` is keyed by row label, so only our objective at its
    default settings matches), each on the same seed: (our experiment, the peer's successes, ours)."""
    against = {best_none[2]: best_none[1]} if best_none else {}
    if config["algo"] in none_of:
        episodes, name = none_of[config["algo"]]
        against.setdefault(name, episodes)
    pairs = []
    for name, episodes in against.items():
        ours = episodes.get(config["seed"])
        if ours is not None and ev[1] is not None and np.array_equal(ev[1]["goal"], ours["goal"]):
            pairs.append((name, ev[1]["success"], ours["success"]))
    return pairs


def _pair_lines(dname: str, algo: str, name: str, pairs: list[tuple[int, np.ndarray, np.ndarray]]) -> list[str]:
    """A peer against one of ours: each seed paired by goal, then with two or more seeds all their
    goals pooled, with each seed's difference and how many share the pooled one's sign."""
    from kaoffline.evaluate.core import paired_difference
    from kaoffline.reproduce.report import per_seed_signs

    each = [paired_difference(x, y) for _, x, y in pairs]  # once per seed: its row and the pooled row's list
    lines = [_row([dname, f"{algo} s{s} - ours {name} none s{s}", _points(d)]) for (s, _, _), d in zip(pairs, each)]
    if len(pairs) > 1:
        pooled = paired_difference(np.concatenate([x for _, x, _ in pairs]), np.concatenate([y for _, _, y in pairs]))
        seeds = ",".join(str(s) for s, _, _ in pairs)
        per_seed = per_seed_signs([100 * d[0] for d in each], 100 * pooled[0])
        what = f"{algo} - ours {name} none, seeds {seeds} pooled: per seed {per_seed}"
        lines.append(_row([dname, what, _points(pooled)]))
    return lines


def _peer_rows(peers, dname, data_cell, data, best_none, none_of) -> tuple[list[str], list[str]]:
    """The table rows of `dname`'s d3rlpy peers, one per algorithm with its seeds pooled as our
    cells are, and the peer paired by goal with our best `none` and with our objective of its
    algorithm (d3rlpy's TD3+BC against our `td3bc`): per seed, then pooled over the seeds."""
    lines, peer_lines = [], []
    runs: dict[tuple[str, int], list] = {}  # (algo, epochs) -> [(config, evaluation)], by seed
    for folder in sorted(Path(peers).glob(f"{dname}-*")) if peers else []:
        ev = _eval(folder / "eval-last")
        if ev is not None:
            config = json.loads((folder / "config.json").read_text())
            runs.setdefault((config["algo"], config["epochs"]), []).append((config, ev))
    for (algo_name, epochs), seeds in runs.items():
        cell, k, n = _cell([ev for _, ev in seeds])
        algo = f"d3rlpy {algo_name}"
        lines.append(_row([dname, data_cell, algo, "none", epochs, cell, "-", _vs_data(k, n, data)]))
        against: dict[str, list] = {}  # our experiment -> [(seed, the peer's successes, ours)]
        for config, ev in sorted(seeds, key=lambda se: se[0]["seed"]):
            for name, x, y in _peer_pairs(config, ev, best_none, none_of):
                against.setdefault(name, []).append((config["seed"], x, y))
        for name, pairs in against.items():
            peer_lines += _pair_lines(dname, algo, name, pairs)
    return lines, peer_lines


def main(argv=None) -> int:
    from kaoffline.reproduce.spec import dataset_key, load_spec

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spec", default="experiments/offline.toml")
    p.add_argument("--grid", required=True, help="the ka reproduce --out, or the exported records")
    p.add_argument("--peers", help="folder of scripts/peer_d3rlpy.py outputs (<dataset>-<algo>-s<seed>)")
    p.add_argument(
        "--full-budget",
        help="the records (or --out) of runs trained to the spec's own epochs beside a cut --grid, e.g. "
        "results/offline/full-budget (experiments/offline-full-budget.toml)",
    )
    p.add_argument("--out", required=True, help="the markdown file to write")
    args = p.parse_args(argv)
    spec, grid = load_spec(args.spec), Path(args.grid)
    header = ["dataset", "data's own success", "objective", "method", "epochs", "last policy (the offline number)"]
    header += ["best by test (not offline)", "last - data, points"]
    lines = [_row(header), "|" + " --- |" * len(header)]
    peer_lines, budget_lines = [], []
    for dname in dict.fromkeys(e["dataset"]["name"] for e in spec["experiments"].values() if e.get("dataset")):
        exps = {n: e for n, e in spec["experiments"].items() if e.get("dataset") and e["dataset"]["name"] == dname}
        first = next(iter(exps.values()))
        recipe = {k: first["dataset"][k] for k in ("policy", "episodes", "seed", "noise_std", "random_eps", "zone")}
        found = grid / "datasets" / dataset_key(recipe, first["env"]) / "recipe.json"
        data = json.loads(found.read_text()) if found.is_file() else None
        data_cell = f"{100 * data['success_rate']:.1f}% of {data['episodes_collected']}" if data else "not built"
        best_none = None  # (success, {seed: episodes}, experiment) of our best `none`: what the peers are paired with
        none_of = {}  # objective label -> ({seed: episodes}, experiment) of its `none`: a peer of the same algorithm
        for name, e in exps.items():
            for method in e["methods"]:
                last = _evals(grid, name, method, e["seeds"], "last")
                cell, k, n = _cell([x for _, x in last])
                objective = _objective_label(e["training"], e.get("her", "final"))
                best = _cell([x for _, x in _evals(grid, name, method, e["seeds"], "best")])[0]
                epochs = _epochs(grid, name, method, e["seeds"])
                lines.append(_row([dname, data_cell, objective, method, epochs, cell, best, _vs_data(k, n, data)]))
                for s, full in _full_budget(args.full_budget, name, method, e["seeds"]):
                    f_cell, f_k, f_n = _cell([full["last"]])
                    f_best = _cell([full["best"]])[0] if full["best"] else "-"
                    row = [dname, data_cell, objective, f"{method} (s{s})", full["epochs"], f_cell, f_best]
                    lines.append(_row([*row, _vs_data(f_k, f_n, data)]))
                    cut = dict(last).get(s)
                    if cut is not None and cut[1] is not None and full["last"][1] is not None:
                        a, b = full["last"][1], cut[1]
                        if np.array_equal(a["goal"], b["goal"]):
                            what = f"{name} {method} s{s}: {full['epochs']} - {epochs} epochs"
                            budget_lines.append(_row([dname, what, _paired(a, b)]))
                if method == "none" and n:
                    episodes = {s: x[1] for s, x in last if x[1] is not None}
                    none_of.setdefault(objective, (episodes, name))
                    if best_none is None or k / n > best_none[0]:
                        best_none = (k / n, episodes, name)
        rows, pairs = _peer_rows(args.peers, dname, data_cell, data, best_none, none_of)
        lines += rows
        peer_lines += pairs
    md = [
        "# The offline table",
        "",
        f"Made by `scripts/offline_table.py --spec {args.spec} --grid {args.grid}`. Cells: mean success over",
        f"seeds (n), pooled 95% Wilson interval; epochs of 2000 updates (the spec's budget: {_spec_epochs(spec)}).",
        "",
        *lines,
        "",
    ]
    if budget_lines:
        md += [
            "The cut budget against the spec's (`--full-budget` runs, one row each above), last policies,",
            "paired by goal, 95% interval:",
            "",
            "| dataset | comparison | points |",
            "| --- | --- | --- |",
            *budget_lines,
            "",
        ]
    if peer_lines:
        md += [
            "Peers against our best objective's `none`, and against our objective of the same algorithm",
            "where there is one (last policies), paired by goal, 95% interval: each seed, then the seeds'",
            "goals pooled:",
            "",
            "| dataset | comparison | points |",
            "| --- | --- | --- |",
            *peer_lines,
            "",
        ]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(md))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
