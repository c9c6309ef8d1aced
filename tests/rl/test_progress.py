"""progress.csv: the one reader against the trainer's writer, an older run's file and damaged ones."""

import math

import pytest

from kaoffline.data.schema import DataError
from kaoffline.rl.config import PROGRESS_COLUMNS
from kaoffline.rl.progress import read_progress, write_progress


def _row(epoch: int, **extra) -> dict:
    return {**{c: float(epoch) for c in PROGRESS_COLUMNS}, "train_success_rate": float("nan"), **extra}


def test_what_the_writer_writes_reads_back(tmp_path):
    write_progress(tmp_path, [_row(1), _row(2)])
    rows = read_progress(tmp_path / "progress.csv")
    assert [list(r) for r in rows] == [list(PROGRESS_COLUMNS)] * 2
    assert rows[1]["epoch"] == 2.0 and rows[1]["wall_time_s"] == 2.0 and math.isnan(rows[0]["train_success_rate"])


def test_an_older_runs_file_reads_nan_for_the_later_columns(tmp_path):
    old = [c for c in PROGRESS_COLUMNS if c != "rollout_procs"]
    (tmp_path / "progress.csv").write_text(",".join(old) + "\n" + ",".join("1" for _ in old) + "\n")
    assert math.isnan(read_progress(tmp_path / "progress.csv")[0]["rollout_procs"])
    # rewritten from a history of before the column: there, but empty
    write_progress(tmp_path, [{c: 1 for c in old}])
    assert math.isnan(read_progress(tmp_path / "progress.csv")[0]["rollout_procs"])


def test_no_file(tmp_path):
    assert read_progress(tmp_path / "progress.csv", missing_ok=True) == []
    with pytest.raises(DataError, match="progress.csv: no such file"):
        read_progress(tmp_path / "progress.csv")


@pytest.mark.parametrize(
    "damage, words",
    [
        (lambda t: t[:-3], "ends inside a row (truncated?)"),
        (lambda t: "", "is empty"),
        (lambda t: t.replace("mean_q", "mean_z"), "no column 'mean_q' in its header"),
        (lambda t: t.replace(",1.0,", ",x,", 1), "row 1 column 'test_success_rate' is 'x', expected a number"),
        (lambda t: t.rsplit(",", 1)[0] + "\n", "row 1 column 'rollout_procs' is None, expected a number"),
        (lambda t: t.encode("utf-16"), "not a readable CSV file"),
    ],
)
def test_a_damaged_file_is_one_line_naming_it(tmp_path, damage, words):
    write_progress(tmp_path, [_row(1)])
    path = tmp_path / "progress.csv"
    bad = damage(path.read_text())
    path.write_bytes(bad if isinstance(bad, bytes) else bad.encode())
    with pytest.raises(DataError) as e:
        read_progress(path)
    assert str(e.value).startswith(f"{path}: ") and words in str(e.value) and "\n" not in str(e.value)
