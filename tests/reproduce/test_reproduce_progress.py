"""The live view's epoch time and ETA: from the latest epochs, not the run's mean since epoch 0."""

from types import SimpleNamespace

from kaoffline.reproduce.progress import GridProgress, recent_epoch_s


def test_the_epoch_time_is_the_latest_epochs_not_the_runs_mean():
    # 10 epochs took 1000 s on a busy machine; the 11th took 30 s
    assert recent_epoch_s(10, 1000.0, 11, 1030.0) == 30.0
    assert recent_epoch_s(10, 1000.0, 12, 1060.0) == 30.0  # two epochs since the last result seen
    assert recent_epoch_s(0, 0.0, 1, 42.0) == 42.0  # the first result
    assert recent_epoch_s(10, 1000.0, 4, 200.0) == 50.0  # a retry from an earlier checkpoint: the mean


def test_the_eta_follows_a_machine_that_got_faster():
    progress = GridProgress([], {}, set(), live=False, max_failures=3)
    progress.say = lambda *_: None
    # resumed at epoch 100 of 200 after 100 epochs of 66 s (its progress.csv)
    progress.rows["slide/none-s1"] = {
        "epoch": 100,
        "epochs": 200,
        "success": 0.7,
        "epoch_s": 66.0,
        "status": "training",
        "wall_s": 6600.0,
    }
    trial = SimpleNamespace(config={"run": "slide/none-s1"})
    for epoch, wall in ((101, 6633.0), (102, 6666.0)):
        progress.on_trial_result(
            0, [], trial, {"phase": "train", "epoch": epoch, "wall_time_s": wall, "test_success_rate": 0.7}
        )
    row = progress.rows["slide/none-s1"]
    assert row["epoch_s"] == 33.0
    assert GridProgress.eta(row) == 98 * 33.0  # not 98 x 65.4, the mean since epoch 0
