import numpy as np

from kaoffline.collect.parallel import episode_ranges
from kaoffline.rl import PolicyTrainConfig, Trainer


def test_split_gives_every_process_at_least_two_episodes():
    assert episode_ranges(10, 8, 2) == [(10, 4), (14, 4)]
    assert episode_ranges(0, 5, 4) == [(0, 2), (2, 3)]
    assert episode_ranges(0, 3, 2) == [(0, 3)]
    for n in range(1, 30):
        chunks = episode_ranges(7, n, 3)
        assert sum(c for _, c in chunks) == n and chunks[0][0] == 7
        assert all(c >= 2 for _, c in chunks) or len(chunks) == 1


def test_rollouts_in_processes_are_the_same_training_run(tmp_path):
    """--workers 2 with rollouts in 2 processes stores the same episodes and learns the same
    weights as with every env stepped in this process."""
    runs = []
    for procs in (1, 2):
        cfg = PolicyTrainConfig(
            env_id="FetchPush-v4",
            out=str(tmp_path / f"p{procs}"),
            epochs=1,
            cycles=2,
            batches=2,
            test_episodes=2,
            workers=2,
            seed=5,
            rollout_procs=procs,
        )
        t = Trainer(cfg)
        try:
            assert (t.pool is None) == (procs == 1)
            row = t.run_epoch()
        finally:
            t.close()
        runs.append((t, row))
    (a, row_a), (b, row_b) = runs
    for k in ("o", "ag", "g", "u"):
        np.testing.assert_array_equal(a.replay.episodes()[k], b.replay.episodes()[k])
    for p, q in zip(a.agent.actor.parameters(), b.agent.actor.parameters()):
        assert (p == q).all()
    assert {k: row_a[k] for k in ("test_success_rate", "mean_q", "env_steps")} == {
        k: row_b[k] for k in ("test_success_rate", "mean_q", "env_steps")
    }


def test_rollouts_are_the_same_with_onednn_and_mkl_on_their_avx2_code(tmp_path):
    """The same check in a process whose oneDNN and MKL are held to AVX2 (on an AMX Xeon: the code
    an AVX2-only CPU runs; read when the libraries load, so a fresh process)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}
    test = f"{__file__}::test_rollouts_in_processes_are_the_same_training_run"
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test, "--basetemp", str(tmp_path / "t")],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "1 passed" in done.stdout
