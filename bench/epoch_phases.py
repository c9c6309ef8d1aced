"""Where one in-process training epoch's time goes: rollouts, storing, minibatch sampling, updates,
polyak steps (`Trainer.run_epoch`, after one warm-up epoch that fills the buffer). Run it with
nothing else on the cores (`bash scripts/grid.sh stop` first).

    .venv/bin/python bench/epoch_phases.py --env FetchSlide-v4 --workers 4 --cycles 10
    .venv/bin/python bench/epoch_phases.py --env FetchPush-v4 --workers 1 --cycles 20 --set learner_threads=2

`--set KEY=VALUE` sets any other `PolicyTrainConfig` field (a JSON value). HER `final`, no CA.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PHASES = {
    "collect": ("trainer", "collect_episodes"),
    "store": ("trainer", "store"),
    "sample": ("trainer", "sample"),
    "update": ("agent", "update"),
    "targets": ("agent", "update_targets"),
}


def main() -> None:
    from kaoffline.rl import PolicyTrainConfig
    from kaoffline.rl.train import Trainer

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="FetchSlide-v4")
    p.add_argument("--workers", type=int, default=4)
    p.add_argument("--cycles", type=int, default=10)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    extra = {k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = PolicyTrainConfig(
            env_id=args.env,
            workers=args.workers,
            cycles=args.cycles,
            her="final",
            epochs=2,
            out=str(Path(tmp) / "run"),
            **extra,
        )
        trainer = Trainer(cfg)
        spent = dict.fromkeys(PHASES, 0.0)

        def timed(key, f):
            def g(*a, **k):
                t = time.perf_counter()
                try:
                    return f(*a, **k)
                finally:
                    spent[key] += time.perf_counter() - t

            return g

        owners = {"trainer": trainer, "agent": trainer.agent}
        for key, (owner, name) in PHASES.items():
            setattr(owners[owner], name, timed(key, getattr(owners[owner], name)))
        try:
            trainer.run_epoch()  # warm-up: fills the buffer, starts the pool, first kernels
            spent.update(dict.fromkeys(PHASES, 0.0))
            t = time.perf_counter()
            trainer.run_epoch()
            total = time.perf_counter() - t
        finally:
            trainer.close()
    print(
        f"{args.env}, {args.workers} workers, {args.cycles} cycles, {cfg.rollout_processes()} rollout processes, "
        f"{cfg.learner_threads} learner threads, {cfg.precision}: epoch {total:.2f} s"
    )
    for key, s in spent.items():
        print(f"  {key:8s} {s:6.2f} s")
    print(f"  per update {1e3 * spent['update'] / (args.cycles * cfg.batches):.2f} ms")


if __name__ == "__main__":
    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    main()
