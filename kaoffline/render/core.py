"""The pure part of a rendered episode: what is marked where, the P / dP strip, and the frame.

Nothing here touches the simulator or a file: arrays in, arrays out.

Steps and frames: frame t shows the state s_t, before action a_t (frame T: after the last
action). A mark at step t (the key action a_t, the decisive step, the last contact during step
t) is flagged on frame t, the state its action is taken in, as `kaoffline.evaluate.figures`
draws them on the table.

The strip follows one reward index i*: the last reward under the variant's goal that is a
success, or the episode's last reward when none is. P(t) = P_{t, i*}, the prediction input t
makes of it, and dP(t) = P_{t, i*} - P_{t-1, i*} (eq. 1's differential for that reward);
NaN where input t does not predict i* (t > i*, or i* - t >= the prediction length p).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kaoffline.credit import differential_table
from kaoffline.envs import compute_reward

# the marks, in drawing order (the first is drawn outermost): label, RGB
MARKS = {"key action": (220, 30, 30), "decisive step": (20, 160, 60), "last contact": (150, 60, 200)}
BORDER = 6  # px of each mark's border on a frame (at 480 px; scaled with the size)
EDGE = 2  # px of black inside each border
CURSOR = (20, 20, 20)


@dataclass
class EpisodeMarks:
    """What a rendered episode shows besides the picture (one episode, one goal variant)."""

    episode: int
    variant: str
    goal: np.ndarray  # (3,) the variant's goal
    success: np.ndarray  # (T,) bool: reward t is a success under that goal
    steps: dict[str, int] = field(default_factory=dict)  # mark label -> step (absent: no such step)
    p: np.ndarray | None = None  # (T,) P(t) along `reward_index`; None: not annotated
    dp: np.ndarray | None = None  # (T,) dP(t)
    reward_index: int | None = None  # i*
    note: str = "not annotated"  # why there is no P, when there is none

    @property
    def length(self) -> int:
        return len(self.success)

    def at(self, t: int) -> list[str]:
        """The marks flagged on frame t."""
        return [name for name in MARKS if self.steps.get(name) == t]


def tracked_reward(table: np.ndarray, success: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(P (T,), dP (T,), i*) of one episode's predicted-reward table (T, p) (the module docstring)."""
    t_len, p = table.shape
    hits = np.flatnonzero(success)
    i = int(hits[-1]) if len(hits) else t_len - 1
    t = np.arange(t_len)
    j = i - t
    ok = (j >= 0) & (j < p)
    jj = np.clip(j, 0, p - 1)
    P = np.where(ok, table[t, jj], np.nan)
    d = differential_table(table)
    ok_d = ok & (t >= 1) & (j + 1 < p)
    dP = np.where(ok_d, d[t, jj], np.nan)
    return P, dP, i


def _first(flags: np.ndarray) -> int | None:
    hits = np.flatnonzero(flags)
    return int(hits[0]) if len(hits) else None


def episode_marks(
    ep: dict[str, np.ndarray], episode: int, variant: str = "orig", threshold: float = 0.05, r_s: float = 0.0
) -> EpisodeMarks:
    """The marks of one episode from its (T, ...) arrays in the dataset contract, with the
    annotation columns where `ka annotate` wrote them (annotation.<variant>.predicted_reward,
    .key_action, .decisive); `threshold`: the success radius of the `final` variant's rewards."""
    if variant == "orig":
        goal = ep["observation.desired_goal"][0].astype(np.float64)
        success = ep["next.reward"][:, 0] == r_s
    else:
        goal = ep["next.observation.achieved_goal"][-1].astype(np.float64)
        success = compute_reward(ep["next.observation.achieved_goal"], goal, threshold) == r_s
    marks = EpisodeMarks(episode, variant, goal, np.asarray(success, bool))
    prefix = f"annotation.{variant}."
    for name, column in (("key action", "key_action"), ("decisive step", "decisive")):
        if prefix + column in ep and (t := _first(ep[prefix + column][:, 0])) is not None:
            marks.steps[name] = t
    if "complementary_info.contact" in ep:
        hits = np.flatnonzero(ep["complementary_info.contact"][:, 0])
        if len(hits):
            marks.steps["last contact"] = int(hits[-1])
    if prefix + "predicted_reward" in ep:
        marks.p, marks.dp, marks.reward_index = tracked_reward(
            ep[prefix + "predicted_reward"].astype(np.float64), marks.success
        )
    return marks


# -- drawing ------------------------------------------------------------------------------------
def strip_height(size: int) -> int:
    """The strip's height under a `size` x `size` picture (even, for yuv420p video)."""
    return max(2, (size // 4) // 2 * 2)


def _font(px: int):
    from matplotlib import font_manager
    from PIL import ImageFont

    return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), max(8, px))


def _write(image: np.ndarray, xy: tuple[int, int], text: str, font, colour=(0, 0, 0)) -> None:
    """Text into an RGB array in place (Pillow: matplotlib's text layout costs ~20 ms a string)."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(image)
    ImageDraw.Draw(im).text(xy, text, fill=colour, font=font)
    image[:] = np.asarray(im)


def _fitting(font, width: int, *texts: str) -> str:
    """The first of `texts` that fits `width` pixels (else the last, cut)."""
    for text in texts:
        if font.getlength(text) <= width:
            return text
    while text and font.getlength(text) > width:
        text = text[:-1]
    return text


def draw_strip(marks: EpisodeMarks, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The strip under the picture, drawn once per episode: (RGB (height, width, 3) uint8, the
    pixel column of each frame t = 0..T (T + 1,) int). P(t) a line on [0, 1], dP(t) bars around
    the middle, success rewards a band along the bottom, each mark a vertical line of its colour."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.27, 0.96, 0.55))
    t_len = marks.length
    t = np.arange(t_len)
    ax.set_xlim(-0.5, t_len + 0.5)
    ax.set_ylim(-1.05, 1.05)
    ax.axhline(0, color="0.6", lw=0.5)
    ax.fill_between(t, -1.05, -0.85, where=marks.success, step="mid", color="tab:green", alpha=0.35, lw=0)
    if marks.p is not None:
        dp = np.nan_to_num(marks.dp)
        scale = 1 / max(float(np.abs(dp).max()), 1e-6)  # dP is small beside P: drawn to its own scale
        bar_pt = 0.8 * 0.96 * width / (t_len + 1) * 72 / dpi
        ax.vlines(t, 0, dp * scale, lw=bar_pt, color="tab:orange", alpha=0.85)  # one collection: bar() is 50 patches
        ax.plot(t, 2 * marks.p - 1, color="tab:blue", lw=1.2)  # P on [0, 1] drawn over the axis' [-1, 1]
        title = f"P(t) blue, ΔP(t) x{scale:.2g} orange, of reward {marks.reward_index}"
    else:
        title = f"no P / ΔP ({marks.note})"
    for name, colour in MARKS.items():
        if name in marks.steps:
            ax.axvline(
                marks.steps[name], color=np.array(colour) / 255, lw=1.5, ls="--" if name == "decisive step" else "-"
            )
    ax.set_xticks([]), ax.set_yticks([])
    for s in ax.spines.values():
        s.set_linewidth(0.5)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    font = _font(round(height / 9))
    x0 = round(0.02 * width)
    _write(image, (x0, 1), _fitting(font, width - 2 * x0, title + "; green band: success", title), font)
    legend = "  ".join(f"{name} t={marks.steps[name]}" for name in MARKS if name in marks.steps)
    _write(
        image,
        (x0, round(0.83 * height)),
        _fitting(
            font,
            width - 2 * x0,
            legend or "no key action, decisive step or contact",
            "  ".join(f"{name.split()[0]} {marks.steps[name]}" for name in MARKS if name in marks.steps),
        ),
        font,
    )
    xs = ax.transData.transform(np.column_stack([np.arange(t_len + 1), np.zeros(t_len + 1)]))[:, 0]
    return image, np.clip(np.round(xs).astype(int), 0, width - 1)


@dataclass
class Painter:
    """Composes the frames of one episode: picture + strip, the cursor at t, the marks of t."""

    marks: EpisodeMarks
    size: int
    header: str = ""
    text: bool = True  # False: the flags' borders alone (a filmstrip titles its pictures itself)
    strip: np.ndarray = field(init=False)
    columns: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.strip, self.columns = draw_strip(self.marks, self.size, strip_height(self.size))
        self.font = _font(round(self.size / 30))
        self.line_h = round(self.font.size * 1.3)
        self._masks: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self.border = max(4, 2 * round(BORDER * self.size / 960))  # even: whole chroma blocks in yuv420p video

    def frame(self, picture: np.ndarray, t: int) -> np.ndarray:
        """The video frame of state t: `picture` (size, size, 3) uint8 above the strip."""
        h, w = picture.shape[:2]
        out = np.empty((h + self.strip.shape[0], w, 3), np.uint8)
        out[:h] = picture
        out[h:] = self.strip
        x = self.columns[t]
        out[h:, max(0, x - 1) : x + 1] = CURSOR
        names = self.marks.at(t)
        b = self.border
        for k, name in enumerate(names):  # nested borders, one per mark of this step, each edged in black
            o = k * (b + EDGE)
            for width, c in ((b + EDGE, (0, 0, 0)), (b, MARKS[name])):  # the edge keeps green off the green floor
                out[o : o + width, o : w - o] = c
                out[h - o - width : h - o, o : w - o] = c
                out[o : h - o, o : o + width] = c
                out[o : h - o, w - o - width : w - o] = c
        if self.text:
            self._text(out, t, names)
        return out

    def _mask(self, text: str, colour: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """The text as (255 - alpha (line height, width, 1), colour x alpha (.., 3)) uint16, for
        integer blending; cached (the lines repeat, and float blending cost ~0.5 ms a frame)."""
        key = (text, colour)
        mask = self._masks.get(key)
        if mask is None:
            from PIL import Image, ImageDraw

            im = Image.new("L", (int(self.font.getlength(text)) + 2, self.line_h))
            ImageDraw.Draw(im).text((1, 0), text, fill=255, font=self.font)
            a = np.asarray(im, np.uint16)[..., None]
            mask = self._masks[key] = (255 - a, a * np.asarray(colour, np.uint16))
        return mask

    def _text(self, out: np.ndarray, t: int, names: list[str]) -> None:
        """The lines at the top left, on a darkened box: episode and t, goal and outcome, the marks of t."""
        m, g = self.marks, self.marks.goal
        outcome = "success" if m.success[-1] else "failure"
        if m.success.any() and not m.success[-1]:
            outcome += f" (success at t={int(np.argmax(m.success))})"
        lines = [
            (f"{self.header}t={t}/{m.length}", (255, 255, 255)),
            (f"goal ({m.variant}) x={g[0]:.2f} y={g[1]:.2f}: {outcome}", (255, 255, 255)),
        ]
        lines += [(f"{name.upper()} t={t}", tuple(min(255, c + 60) for c in MARKS[name])) for name in names]
        masks = [self._mask(text, colour) for text, colour in lines]
        x0 = y0 = (self.border + EDGE) * len(names) + self.border
        w = min(max(inv.shape[1] for inv, _ in masks) + 8, out.shape[1] - 2 * x0)
        box = out[y0 : y0 + self.line_h * len(lines) + 4, x0 : x0 + w]
        box //= 2
        for k, (inv, ink) in enumerate(masks):
            region = box[2 + k * self.line_h : 2 + (k + 1) * self.line_h, 4 : 4 + inv.shape[1]]
            h, w = region.shape[:2]
            # region (1 - a) + colour a, rounded, in integers: (x (255 - A) + colour A + 127) // 255
            region[:] = (region * inv[:h, :w] + ink[:h, :w] + 127) // 255
