"""scripts/offline_table.py on the committed offline records: a full-budget run is its own row and is
paired with its cut-budget twin, each number checked against the episodes themselves."""

import importlib.util
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results/offline"


def _table_module():
    spec = importlib.util.spec_from_file_location("offline_table", ROOT / "scripts/offline_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _table_main():
    return _table_module().main


def _peer_table(tmp_path, monkeypatch) -> list[str]:
    """The table of the committed records with the committed peers, as lines."""
    monkeypatch.chdir(ROOT)  # the spec's records and policies are relative to the checkout
    out = tmp_path / "table.md"
    args = ["--spec", "experiments/offline.toml", "--grid", str(RESULTS), "--peers", str(RESULTS / "peer")]
    assert _table_main()([*args, "--out", str(out)]) == 0
    return out.read_text().splitlines()


def test_a_cell_rounds_as_the_reports_pooled_cell():
    # 36 and 35 of 1000: 71 of 2000 is 3.55%, which the report prints as f"{100 * 71 / 2000:.1f}";
    # a mean of the two rates (3.5500000000000003) would print 3.6 beside the report's 3.5
    evals = [({"success_rate": 0.036, "n_episodes": 1000}, None), ({"success_rate": 0.035, "n_episodes": 1000}, None)]
    table = _table_module()
    cell, k, n = table._cell(evals)
    assert (k, n) == (71, 2000)
    assert cell.startswith("3.5 (n=2) [")
    # unequal episode counts: the mean over seeds, as the table's header says (50% and 10%: 30.0)
    cell, _, _ = table._cell(
        [({"success_rate": 0.5, "n_episodes": 1000}, None), ({"success_rate": 0.1, "n_episodes": 20}, None)]
    )
    assert cell.startswith("30.0 (n=2)")


def test_a_full_budget_run_is_a_row_and_paired_with_its_cut_twin(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the spec's records and policies are relative to the checkout
    full = RESULTS / "full-budget/runs/push-medium-td3bc/none-s0"
    out = tmp_path / "table.md"
    args = ["--spec", "experiments/offline.toml", "--grid", str(RESULTS), "--full-budget", str(RESULTS / "full-budget")]
    assert _table_main()([*args, "--out", str(out)]) == 0
    md = out.read_text()
    a = np.load(full / "eval-last/episodes.npz")
    b = np.load(RESULTS / "runs/push-medium-td3bc/none-s0/eval-last/episodes.npz")
    assert np.array_equal(a["goal"], b["goal"])  # the same 1000 goals, so the pairing is possible
    row = next(line for line in md.splitlines() if "| td3bc | none (s0) |" in line)
    assert f"| 100 | {100 * a['success'].mean():.1f} (n=1)" in row
    d = 100 * (a["success"].astype(float).mean() - b["success"].astype(float).mean())
    pair = next(line for line in md.splitlines() if "push-medium-td3bc none s0: 100 - 10 epochs" in line)
    assert f"| {d:+.1f} [" in pair
    lo, hi = (float(x) for x in pair.rsplit("[", 1)[1].rstrip(" |]").split(","))
    assert lo < d < hi and d < 0  # TD3+BC got worse with the full budget (results/offline/README.md)


def test_a_peer_is_paired_with_our_best_none_and_with_our_objective_of_its_algorithm(tmp_path, monkeypatch):
    md = _peer_table(tmp_path, monkeypatch)
    peer = np.load(RESULTS / "peer/push-medium-td3bc-s0/eval-last/episodes.npz")
    for ours in ("push-medium-wgcsl-filter", "push-medium-td3bc"):  # the best none; our td3bc
        b = np.load(RESULTS / f"runs/{ours}/none-s0/eval-last/episodes.npz")
        assert np.array_equal(peer["goal"], b["goal"])
        d = 100 * (peer["success"].astype(float).mean() - b["success"].astype(float).mean())
        line = next(x for x in md if f"| d3rlpy td3bc s0 - ours {ours} none s0 |" in x)
        assert f"| {d:+.1f} [" in line
    # IQL has no objective of its own here: one line, against the best none only
    assert sum("| push-medium | d3rlpy iql s0 - ours" in x for x in md) == 1


def test_a_peer_s_seeds_are_pooled_into_one_row(tmp_path, monkeypatch):
    rows = [
        x for x in _peer_table(tmp_path, monkeypatch) if x.startswith("| slide-medium | 28.1% of 2000 | d3rlpy td3bc |")
    ]
    seeds = sorted((RESULTS / "peer").glob("slide-medium-td3bc-s*"))
    assert len(seeds) >= 2 and len(rows) == 1
    success = np.concatenate([np.load(f / "eval-last/episodes.npz")["success"] for f in seeds]).astype(bool)
    assert f"| {100 * int(success.sum()) / len(success):.1f} (n={len(seeds)}) [" in rows[0]  # pooled k / n


def test_a_rows_label_names_each_setting_that_differs_from_the_default():
    label = _table_module()._objective_label
    assert label({"objective": "td3bc"}) == "td3bc"
    assert label({"objective": "td3bc"}, "final") == "td3bc"
    assert label({"objective": "td3bc", "action_l2": 0.0}, "none") == "td3bc (action_l2 0, her none)"
    assert label({"objective": "wgcsl", "wgcsl_filter": 80.0}) == "wgcsl (wgcsl_filter 80)"


def test_a_peer_s_seeds_are_paired_with_ours_and_pooled_over_their_goals(tmp_path, monkeypatch):
    md = _peer_table(tmp_path, monkeypatch)
    peers = sorted((RESULTS / "peer").glob("slide-medium-iql-s*"))
    assert len(peers) == 3  # IQL has no objective of ours: only against our best none, plain wgcsl
    xs, ys, per_seed = [], [], []
    for s in range(3):
        a = np.load(RESULTS / f"peer/slide-medium-iql-s{s}/eval-last/episodes.npz")
        b = np.load(RESULTS / f"runs/slide-medium-wgcsl/none-s{s}/eval-last/episodes.npz")
        assert np.array_equal(a["goal"], b["goal"])
        xs.append(a["success"].astype(float))
        ys.append(b["success"].astype(float))
        per_seed.append(100 * (xs[-1].mean() - ys[-1].mean()))
    d = 100 * (np.concatenate(xs).mean() - np.concatenate(ys).mean())
    line = next(x for x in md if "| d3rlpy iql - ours slide-medium-wgcsl none, seeds 0,1,2 pooled" in x)
    same = sum((p > 0) == (d > 0) for p in per_seed if p != 0)
    assert f"{same} of 3 seeds of its sign" in line and f"{per_seed[0]:+.1f}, {per_seed[1]:+.1f}" in line
    assert line.split("|")[-2].strip().startswith(f"{d:+.1f} [")
    lo, hi = (float(v) for v in line.rsplit("[", 1)[1].rstrip(" |]").split(","))
    assert lo < d < hi
    # one seed's own row stays, and a peer with one seed gets no pooled row
    assert any("| d3rlpy iql s1 - ours slide-medium-wgcsl none s1 |" in x for x in md)
    assert not any("d3rlpy iql - ours push-medium" in x for x in md)
