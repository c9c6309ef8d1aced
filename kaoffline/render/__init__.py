"""Rendered episodes: recorded episodes replayed offscreen, with the P / dP strip under each
picture and the key action, the decisive step and the last contact flagged (`ka render`,
`ka eval --video`).

    core    the marks of an episode, the strip and the frame (arrays in, arrays out)
    scene   the render env (camera, GL backend) and the replay, a picture per state
    video   MP4 (PyAV, H.264) and GIF writers, atomic
    run     render_dataset: a dataset's episodes -> files; filmstrip: one episode's flagged pictures
"""

from kaoffline.render.core import MARKS, EpisodeMarks, Painter, draw_strip, episode_marks, tracked_reward
from kaoffline.render.run import RenderConfig, filmstrip, render_dataset, render_episode, render_recorded, video_name
from kaoffline.render.scene import CAMERAS, RenderError, close_render_env, open_render_env, replay_pictures
from kaoffline.render.video import GifWriter, Mp4Writer, read_mp4

__all__ = [
    "CAMERAS",
    "MARKS",
    "EpisodeMarks",
    "GifWriter",
    "Mp4Writer",
    "Painter",
    "RenderConfig",
    "RenderError",
    "close_render_env",
    "draw_strip",
    "episode_marks",
    "filmstrip",
    "open_render_env",
    "read_mp4",
    "render_dataset",
    "render_episode",
    "render_recorded",
    "replay_pictures",
    "tracked_reward",
    "video_name",
]
