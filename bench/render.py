"""`ka render` against the env's own render() loop: frames (states) per second, in one run.

    .venv/bin/python bench/render.py [--dataset datasets/sample-slide-ca1] [--episodes 6] [--rounds 3] [--size 480]

Both replay the same recorded episodes in the same render env (`kaoffline.render.open_render_env`:
the camera and size of `ka render`), a picture per state:
- env loop: restore the state at reset, then `env.step` + `env.render()` per action, pictures
  dropped: what any rgb_array rendering of the episode costs;
- ka render: `render_episode` as `ka render` runs it per episode: the P / dP strip drawn, each
  frame composed (strip, cursor, flags, text) and encoded to MP4 (H.264), the file written.
The two alternate episode by episode, in both orders, so a busy neighbour slows both alike. Then
one whole `render_dataset` call (dataset read, GL start, the check replays) gives the end-to-end
rate. Targets (issue 29): ka render >= 0.9x the env loop, and >= 25 states/s (real time).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TARGET_RATIO, REAL_TIME = 0.9, 25.0


def env_loop(env, state, actions) -> int:
    env.sim.mujoco_renderer.viewer.make_context_current()
    env.set_sim_state(state)
    env.render()
    for a in actions:
        env.step(a)
        env.render()
    return len(actions) + 1


def ka_render(env, marks, state, actions, recorded, size: int, hold: int, folder: Path) -> int:
    from kaoffline.render import Mp4Writer, Painter, render_episode

    w = Mp4Writer(folder / f"episode-{marks.episode}.mp4", 25)
    n = render_episode(
        env, Painter(marks, size, header=f"episode {marks.episode}  "), state, actions, [w], hold, recorded
    )
    w.close()
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default=str(Path(__file__).resolve().parents[1] / "datasets/sample-slide-ca1"))
    ap.add_argument("--episodes", type=int, default=6, help="episodes per round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--size", type=int, default=480)
    ap.add_argument("--hold", type=int, default=12, help="ka render's --hold (held frames are encoded, not rendered)")
    args = ap.parse_args()

    from kaoffline.cpu import describe

    print(f"CPU: {describe()}", flush=True)  # a figure without its CPU is not comparable
    print(f"load average (1 min) at start: {os.getloadavg()[0]:.2f}", flush=True)

    from kaoffline.data import read_frames, read_provenance
    from kaoffline.data.episodes import episodes_array
    from kaoffline.data.schema import SIM_STATE_KEY
    from kaoffline.render import RenderConfig, close_render_env, episode_marks, open_render_env, render_dataset

    root = Path(args.dataset)
    meta = read_provenance(root)
    ep = episodes_array(read_frames(root), str(root))
    rows = list(range(min(args.episodes, len(ep["action"]))))
    marks = [episode_marks({k: v[r] for k, v in ep.items()}, int(ep["episode_index"][r, 0])) for r in rows]
    env = open_render_env(meta["env_id"], meta.get("zone", "all"), args.size)
    times = {"env loop": [0.0, 0], "ka render": [0.0, 0]}
    with tempfile.TemporaryDirectory() as tmp:
        try:
            ka_render(
                env, marks[0], ep[SIM_STATE_KEY][0, 0], ep["action"][0], None, args.size, args.hold, Path(tmp)
            )  # warm
            for k in range(args.rounds):
                for r, m in zip(rows, marks):
                    state, actions = ep[SIM_STATE_KEY][r, 0], ep["action"][r]
                    runs = [
                        ("env loop", lambda: env_loop(env, state, actions)),
                        (
                            "ka render",
                            lambda: ka_render(
                                env, m, state, actions, ep["observation.state"][r], args.size, args.hold, Path(tmp)
                            ),
                        ),
                    ]
                    for name, fn in runs if (k + r) % 2 == 0 else runs[::-1]:
                        t = time.perf_counter()
                        n = fn()
                        times[name][0] += time.perf_counter() - t
                        times[name][1] += n
        finally:
            close_render_env(env)
        t = time.perf_counter()
        r = render_dataset(
            root,
            Path(tmp) / "whole",
            RenderConfig(episodes=",".join(str(m.episode) for m in marks), size=args.size, hold=args.hold),
        )
        whole = time.perf_counter() - t
    rate = {name: n / s for name, (s, n) in times.items()}
    ratio = rate["ka render"] / rate["env loop"]
    print(
        f"{meta['env_id']} at {args.size}x{args.size} (+ the strip), {args.rounds} rounds x {len(rows)} episodes, "
        f"{times['env loop'][1]} states each:"
    )
    print(f"  env loop  (step + render)         : {rate['env loop']:6.1f} states/s")
    print(
        f"  ka render (+ strip, flags, MP4)   : {rate['ka render']:6.1f} states/s  = {ratio:.2f}x the env loop "
        f"(target >= {TARGET_RATIO}x: {'met' if ratio >= TARGET_RATIO else 'NOT met'}; real time {REAL_TIME:.0f}/s: "
        f"{'met' if rate['ka render'] >= REAL_TIME else 'NOT met'})"
    )
    print(
        f"  render_dataset end to end         : {r['states'] / whole:6.1f} states/s ({len(rows)} episodes in {whole:.1f} s, "
        "with the dataset read, GL start and check replays)"
    )
    print(f"load average (1 min) at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
