"""`ka render`: recorded episodes as videos, the key action marked.

    ka render datasets/sample-slide-ca1 --episodes 7,12 --out renders/slide --gif

Each episode is restored from its simulator state at reset (complementary_info.initial_sim_state,
recorded by `ka collect`) and its actions replayed offscreen (MUJOCO_GL=egl, or osmesa), so the
pictures are the recorded episode. Under each picture a strip: P(t) and dP(t) of the annotated
dataset's predicted-reward table for the episode's goal, with the key action (red), the decisive
step (green, `ka annotate --decisive`) and the last gripper-object contact (purple) marked there
and flagged on the frame (a border and a label; a flagged state is held for --hold frames).
Writes episode-<index>.mp4 per episode into --out, and episode-<index>.gif with --gif.
"""

from __future__ import annotations


def add_parser(sub) -> None:
    sub.add_parser(
        "render", help="render recorded episodes to video, the key action marked", description=__doc__, fill=_options
    )


def _options(p) -> None:
    from kaoffline.render.run import RenderConfig
    from kaoffline.settings import add_dataclass_arguments

    p.add_argument("dataset", help="a LeRobot dataset from `ka collect` or `ka annotate` (only read)")
    add_dataclass_arguments(p, RenderConfig)
    p.add_argument("--out", required=True, help="folder of the videos (made if missing; same names are replaced)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from kaoffline.render.run import RenderConfig
    from kaoffline.settings import config_from_args

    cfg = config_from_args(RenderConfig, args)
    cfg.validate()  # before the dataset is read or GL is opened
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

    from kaoffline.cli.progress import LazyBar
    from kaoffline.render import render_dataset

    with LazyBar(
        TextColumn("render"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        total=0,
        disable=args.no_progress,
    ) as bar:
        r = render_dataset(
            args.dataset, args.out, cfg, progress=lambda done, total: bar.update(completed=done, total=total)
        )
    print(f"rendered {len(r['episodes'])} episodes ({r['states']} states, {r['fps']:.1f} states/s) into {r['out']}")
    for e, steps in r["marks"].items():
        shown = ", ".join(f"{k} t={v}" for k, v in steps.items()) or "no key action, decisive step or contact"
        print(f"  episode {e}: {shown}")
    for f in r["files"]:
        print(f"  {f}")
    return 0
