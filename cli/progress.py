"""A progress bar drawn from its first update on: everything that can refuse a run (settings,
datasets, a predictor that does not load) fails before it, so its one-line error lands on a clean
terminal instead of under a started bar."""

from __future__ import annotations


class LazyBar:
    """`rich.progress.Progress` with one task, started by the first `update`; `disable` (or
    `--no-progress`) draws nothing and prints `line`s plainly."""

    def __init__(self, *columns, total: int, description: str = "", disable: bool = False, **fields):
        self.columns, self.total, self.description, self.fields = columns, total, description, fields
        self.disable, self.progress, self.task = disable, None, None

    def _start(self) -> None:
        from rich.progress import Progress

        self.progress = Progress(*self.columns)
        self.progress.start()
        self.task = self.progress.add_task(self.description, total=self.total, **self.fields)

    def update(self, **kw) -> None:
        if self.disable:
            return
        if self.progress is None:
            self._start()
        self.progress.update(self.task, **kw)

    def reset(self, **kw) -> None:
        if self.progress is not None:
            self.progress.reset(self.task, **kw)

    def line(self, text: str) -> None:
        """A line above the bar (or plainly, with no bar)."""
        if self.progress is not None:
            self.progress.console.print(text)
        else:
            print(text, flush=True)

    def __enter__(self) -> LazyBar:
        return self

    def __exit__(self, *exc) -> None:
        if self.progress is not None:
            self.progress.stop()
