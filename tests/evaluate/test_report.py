"""`ka report`'s evaluation section from hand-written `ka eval` folders: the paired differences
against hand-worked counts."""

import numpy as np

from kaoffline.data.atomic import write_json_atomic
from kaoffline.evaluate import plots
from kaoffline.evaluate.core import success_summary
from kaoffline.evaluate.report import write_report

GOALS = np.array([[1.30 + 0.01 * i, 0.75, 0.42] for i in range(10)])


def eval_folder(path, success, goals=GOALS):
    """A folder as `ka eval --out` leaves it: eval.json, episodes.npz, dot_maps.png."""
    path.mkdir(parents=True)
    success = np.asarray(success, bool)
    distance = np.where(success, 0.01, 0.3)
    np.savez(path / "episodes.npz", goal=goals, success=success, final_distance=distance)
    write_json_atomic(path / "eval.json", success_summary(success, goals, distance))
    plots.save_dot_maps(goals, success, path / "dot_maps.png")
    return str(path)


def test_the_report_pairs_evaluations_of_the_same_goals(tmp_path):
    a = eval_folder(tmp_path / "a", [1] * 8 + [0, 0])  # goals 0-7
    b = eval_folder(tmp_path / "b", [1] * 5 + [0, 0, 0, 1, 0])  # goals 0-4 and 8
    c = eval_folder(tmp_path / "c", [1] * 8 + [0, 1])  # goals 0-7 and 9
    other = eval_folder(tmp_path / "other", [1] * 10, goals=GOALS + [0, 0.01, 0])
    md = write_report(tmp_path / "report", {}, {"a": a, "b": b, "c": c, "other": other}).read_text()
    # a - b: only a on goals 5, 6, 7, only b on goal 8: d = 2/10 = +20 points, half width
    # 1.959964 x sqrt(4 - 10 x 0.2^2) / 10 = 37.19
    assert "| a - b | 10 | 3 / 1 | +20.0 [-17.2, +57.2] | not separated |" in md
    # b - c: only b on goal 8; only c on 5, 6, 7, 9: d = -3/10, half 1.959964 x sqrt(5 - 0.9) / 10 = 39.69
    assert "| b - c | 10 | 1 / 4 | -30.0 [-69.7, +9.7] | not separated |" in md
    # a - c: only c, on goal 9: -10 points, half 1.959964 x sqrt(1 - 0.1) / 10 = 18.59
    assert "| a - c | 10 | 0 / 1 | -10.0 [-28.6, +8.6] | not separated |" in md
    assert "| a - other | - | - | - | not paired: evaluated on different goals |" in md


def test_a_separated_pair_names_the_one_ahead(tmp_path):
    a = eval_folder(tmp_path / "a", [1] * 10)
    b = eval_folder(tmp_path / "b", [1, 1] + [0] * 8)
    md = write_report(tmp_path / "report", {}, {"a": a, "b": b}).read_text()
    # only a on 8 goals: +80, half 1.959964 x sqrt(8 - 10 x 0.64) / 10 = 24.79 (a Wald interval,
    # not clipped at 100)
    assert "| a - b | 10 | 8 / 0 | +80.0 [+55.2, +104.8] | a ahead |" in md
    one = write_report(tmp_path / "one", {}, {"a": a}).read_text()
    assert "Paired by goal" not in one


def test_a_bad_evaluation_is_refused_before_anything_is_written(tmp_path):
    import pytest

    from kaoffline.data.schema import DataError

    a = eval_folder(tmp_path / "a", [1] * 10)
    b = eval_folder(tmp_path / "b", [1] * 10)
    (tmp_path / "b" / "episodes.npz").write_bytes(b"not a zip")
    with pytest.raises(DataError, match=r"episodes\.npz: not a readable \.npz of plain arrays"):
        write_report(tmp_path / "report", {}, {"a": a, "b": b})
    assert not (tmp_path / "report").exists()


def run_folder(path, success_per_epoch):
    """A run directory as `ka train policy` leaves it: config.json and progress.csv."""
    from kaoffline.rl.progress import write_progress

    path.mkdir(parents=True)
    write_json_atomic(path / "config.json", {"ca": "ca1", "her": "final", "test_episodes": 10, "workers": 2})
    write_progress(
        path,
        [
            {
                "epoch": e,
                "test_success_rate": s,
                "train_success_rate": 0.0,
                "mean_q": -1.5,
                "actor_loss": 0.0,
                "critic_loss": 0.0,
                "env_steps": 100 * e,
                "wall_time_s": 3.0 * e,
                "episodes_stored": e,
                "credited_share": 0.0,
            }
            for e, s in enumerate(success_per_epoch, 1)
        ],
    )
    return str(path)


def test_the_training_section_reads_progress_csv_and_refuses_a_bad_one(tmp_path):
    import pytest

    from kaoffline.data.schema import DataError

    run = run_folder(tmp_path / "run", [0.25, 0.75, 0.5])
    md = write_report(tmp_path / "report", {"a": run}, {}).read_text()
    assert "| a (ca=ca1, her=final) | 3 | 75% | 50% | -1.50 | 9 |" in md
    assert "over 20 deterministic episodes per epoch" in md
    progress = tmp_path / "run" / "progress.csv"
    progress.write_text(progress.read_text()[:-2])
    with pytest.raises(DataError, match=r"progress\.csv: ends inside a row"):
        write_report(tmp_path / "again", {"a": run}, {})
    assert not (tmp_path / "again").exists()
