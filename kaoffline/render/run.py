"""`ka render`: recorded episodes of a dataset as videos, the key action marked.

    from kaoffline.render import RenderConfig, render_dataset
    r = render_dataset("datasets/sample-slide-ca1", "renders/slide", RenderConfig(episodes="0,5", gif=True))

Each episode is restored from its simulator state at reset (complementary_info.initial_sim_state)
and its recorded actions are replayed, so the pictures are the recorded episode; every replayed
observation is checked against the recorded one before anything is written. Out: one MP4 per
episode (episode-<index>.mp4; -final for the final goal variant), and a GIF with `gif`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kaoffline.data.schema import SIM_STATE_KEY
from kaoffline.render.core import EpisodeMarks, Painter, episode_marks
from kaoffline.render.scene import RenderError, close_render_env, open_render_env, replay_pictures
from kaoffline.render.video import GifWriter, Mp4Writer
from kaoffline.settings import check_fields, setting

VARIANTS = ("orig", "final")


@dataclass
class RenderConfig:
    """What `ka render` draws."""

    episodes: str = setting("0", "episode indices to render, comma-separated (e.g. 0,5,7)")
    variant: str = setting(
        "orig",
        "the goal whose P / dP, key action and decisive step are shown: orig (the "
        "episode's goal) or final (the hindsight goal)",
        choices=VARIANTS,
    )
    size: int = setting(
        480, "picture width and height in pixels, even (the P / dP strip goes under it)", min=64, max=2048
    )
    gif: bool = setting(False, "also write a GIF of each episode")
    hold: int = setting(12, "video frames a marked state is shown for (12: about half a second)", min=1, max=250)

    def validate(self) -> None:
        check_fields(self, RenderError)
        if self.size % 2:
            raise RenderError(f"--size {self.size}: expected an even number of pixels (H.264 video)")
        self.episode_list()

    def episode_list(self) -> list[int]:
        parts = [p.strip() for p in str(self.episodes).split(",")]
        if not all(p.isdigit() for p in parts):
            raise RenderError(f"--episodes {self.episodes}: expected episode indices separated by commas, e.g. 0,5,7")
        return list(dict.fromkeys(int(p) for p in parts))


def video_name(episode: int, variant: str = "orig") -> str:
    return f"episode-{episode}" + ("" if variant == "orig" else f"-{variant}")


def render_episode(
    env,
    painter: Painter,
    initial_state: np.ndarray,
    actions: np.ndarray,
    writers: list,
    hold: int = 1,
    recorded: np.ndarray | None = None,
    progress=None,
) -> int:
    """Replay one episode in the render env `env`, composing each state's frame with `painter`
    into every writer; a frame of a marked state is shown for `hold` frame intervals. `recorded` (T, obs_dim):
    the recorded observations the replay must reproduce (RenderError at the first difference).
    Returns the states rendered."""
    n = 0
    for t, picture, obs in replay_pictures(env, initial_state, actions):
        if recorded is not None and t < len(recorded) and (obs["observation"].astype(np.float32) != recorded[t]).any():
            raise RenderError(
                f"episode {painter.marks.episode}: the replay differs from the recording at step {t} "
                "(another MuJoCo or gymnasium-robotics than recorded it? see meta/kaoffline.json 'packages')"
            )
        frame = painter.frame(picture, t)
        for w in writers:
            w.add(frame, hold if painter.marks.at(t) else 1)
        n += 1
        if progress:
            progress(t)
    return n


def _columns(features: dict, variant: str) -> list[str]:
    wanted = [
        SIM_STATE_KEY,
        "action",
        "observation.state",
        "next.success",
        "next.reward",
        "observation.desired_goal",
        "next.observation.achieved_goal",
        "complementary_info.contact",
        "frame_index",
        "episode_index",
        *(f"annotation.{variant}.{c}" for c in ("predicted_reward", "key_action", "decisive")),
    ]
    return [c for c in wanted if c in features]


@dataclass
class _Loaded:
    """Episodes of a dataset checked for rendering: replay data, marks, the open render env."""

    data: object  # kaoffline.data.replayable.ReplayData
    rows: list[int]
    marks: list[EpisodeMarks]
    env: object
    fps: int


def _load(dataset: str | Path, wanted: list[int], variant: str, size: int, out: Path | None = None) -> _Loaded:
    """Every check before any work: the dataset, its simulator state, the episodes asked for, the
    GL backend (the render env is opened), and each episode's replay against its recording."""
    from kaoffline.data.episodes import episodes_array
    from kaoffline.data.reader import read_frames, read_info, read_provenance
    from kaoffline.data.replayable import check_replay, check_replayable, replay_data, replayable_env
    from kaoffline.envs.replay import replay_episode

    root = Path(dataset)
    info, meta = read_info(root), read_provenance(root)
    features = info["features"]
    if SIM_STATE_KEY not in features:
        check_replayable(root, features, meta, [], info.get("total_episodes"))  # the one-line error naming the collect
    ep = episodes_array(read_frames(root, columns=_columns(features, variant)), str(root))
    index = ep["episode_index"][:, 0]
    row_of = {int(e): r for r, e in enumerate(index)}
    unknown = [e for e in wanted if e not in row_of]
    if unknown:
        raise RenderError(
            f"--episodes {','.join(map(str, unknown))}: not in {root} (its episodes: {_ranges(sorted(row_of))})"
        )
    if out is not None and out.exists() and not out.is_dir():
        raise RenderError(f"--out {out}: exists and is not a folder")
    if not isinstance(meta.get("env_id"), str):
        raise RenderError(f"{root / 'meta/kaoffline.json'}: no 'env_id' (expected the Fetch env that recorded it)")
    env = open_render_env(meta["env_id"], meta.get("zone", "all"), size)  # no GL: refused here, one line
    try:
        replayable_env(root, features, meta, len(index), env)
        data = replay_data(root, meta, ep)
        rows = [row_of[e] for e in wanted]
        for r in rows:  # the replays must reproduce the recording: refused before anything is written
            check_replay(data, r, replay_episode(data.env_id, data.zone, data.initial_states[r], data.actions[r], env))
    except BaseException:
        close_render_env(env)
        raise
    threshold = float(meta.get("distance_threshold", 0.05))
    r_s = float((meta.get("annotation") or {}).get("r_s", 0.0))
    marks = [episode_marks({k: v[r] for k, v in ep.items()}, int(index[r]), variant, threshold, r_s) for r in rows]
    return _Loaded(data, rows, marks, env, int(round(info.get("fps", 25))))


def render_dataset(dataset: str | Path, out: str | Path, cfg: RenderConfig | None = None, progress=None) -> dict:
    """Render `cfg.episodes` of `dataset` into the folder `out` (the module docstring).
    `progress(done, total)` counts states rendered. Every input is checked, and every episode
    replayed once without pictures, before the first file is written."""
    from kaoffline.locks import writer_lock

    cfg = cfg or RenderConfig()
    cfg.validate()
    out = Path(out)
    lo = _load(dataset, cfg.episode_list(), cfg.variant, cfg.size, out)
    data, env = lo.data, lo.env
    try:
        total = sum(m.length + 1 for m in lo.marks)
        files, done, start = [], 0, time.perf_counter()
        with writer_lock(out, "--out"):
            out.mkdir(parents=True, exist_ok=True)
            for r, m in zip(lo.rows, lo.marks):
                name = video_name(m.episode, cfg.variant)
                writers = [Mp4Writer(out / f"{name}.mp4", lo.fps)]
                if cfg.gif:
                    writers.append(GifWriter(out / f"{name}.gif", lo.fps))
                painter = Painter(m, cfg.size, header=f"{data.env_id} episode {m.episode}  ")
                try:
                    base = done
                    done += render_episode(
                        env,
                        painter,
                        data.initial_states[r],
                        data.actions[r],
                        writers,
                        cfg.hold,
                        data.observation[r],
                        progress=(lambda t: progress(base + t + 1, total)) if progress else None,
                    )
                    for w in writers:
                        w.close()
                except BaseException:
                    for w in writers:
                        w.abort()
                    raise
                files += [str(w.path) for w in writers]
        seconds = time.perf_counter() - start
    finally:
        close_render_env(env)
    return {
        "out": str(out),
        "files": files,
        "episodes": [m.episode for m in lo.marks],
        "states": done,
        "seconds": seconds,
        "fps": done / seconds if seconds else 0.0,
        "marks": {m.episode: dict(m.steps) for m in lo.marks},
    }


def filmstrip(
    dataset: str | Path,
    episode: int,
    variant: str = "orig",
    size: int = 240,
    around: int = 1,
    steps: list[int] | None = None,
) -> tuple[EpisodeMarks, list[tuple[int, np.ndarray]]]:
    """The pictures of one episode at `steps` (default: each mark's step and `around` steps either
    side), flagged by their borders as in `ka render` (no strip, no text): (its marks, [(t, RGB
    (size, size, 3) uint8)])."""
    cfg = RenderConfig(episodes=str(episode), variant=variant, size=size)
    cfg.validate()
    lo = _load(dataset, [episode], variant, size)
    m, r = lo.marks[0], lo.rows[0]
    if steps is None:
        steps = sorted({min(max(t + d, 0), m.length) for t in m.steps.values() for d in range(-around, around + 1)})
    painter = Painter(m, size, text=False)
    out = []
    try:
        for t, picture, _ in replay_pictures(lo.env, lo.data.initial_states[r], lo.data.actions[r]):
            if t in steps:
                out.append((t, painter.frame(picture, t)[:size]))
    finally:
        close_render_env(lo.env)
    return m, out


def _ranges(values: list[int]) -> str:
    """0..4, 7 for [0, 1, 2, 3, 4, 7]."""
    parts, start = [], None
    for i, v in enumerate(values):
        if start is None:
            start = v
        if i + 1 == len(values) or values[i + 1] != v + 1:
            parts.append(str(start) if start == v else f"{start}..{v}")
            start = None
    return ", ".join(parts) if parts else "none"


def render_recorded(
    env,
    episodes: list[dict[str, np.ndarray]],
    out: Path,
    fps: int,
    header: str,
    hold: int = 12,
    first_index: int = 0,
    progress=None,
) -> list[str]:
    """MP4s of episodes in the dataset contract (with SIM_STATE_KEY), e.g. `ka eval --video`'s,
    replayed in the render env `env` (from `open_render_env`); their goal, success and last
    contact marked; `progress(done, total)` after each. Returns the files written."""
    files = []
    if progress:
        progress(0, len(episodes))
    for k, e in enumerate(episodes):
        m: EpisodeMarks = episode_marks(e, first_index + k)
        m.note = "no predictor"
        path = Path(out) / f"{video_name(m.episode)}.mp4"
        w = Mp4Writer(path, fps)
        try:
            render_episode(
                env,
                Painter(m, env.sim.mujoco_renderer.width, header=f"{header} {m.episode}  "),
                e[SIM_STATE_KEY][0],
                e["action"],
                [w],
                hold,
                e["observation.state"],
            )
            w.close()
        except BaseException:
            w.abort()
            raise
        files.append(str(path))
        if progress:
            progress(k + 1, len(episodes))
    return files
