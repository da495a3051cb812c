"""Progress bars on stderr for long work (ingest, replay, smoothing, tuning)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from rich.console import Console
from rich.progress import (
    BarColumn,
    DownloadColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)

Advance = Callable[[int], None]


class Bar:
    """A running bar: ``bar(n)`` advances it by n units, ``bar.set_total(n)`` sizes it once
    the amount of work is known (a bar opened with ``total=None`` has no end yet)."""

    def __init__(self, progress: Progress | None, task: TaskID | None) -> None:
        self._progress, self._task = progress, task

    def __call__(self, n: int) -> None:
        if self._progress is not None and self._task is not None:
            self._progress.advance(self._task, n)

    def set_total(self, total: int) -> None:
        if self._progress is not None and self._task is not None:
            self._progress.update(self._task, total=total)


@contextlib.contextmanager
def progress_bar(description: str, total: int | None, enabled: bool = True) -> Iterator[Bar]:
    """Yield a :class:`Bar` (``bar(n)`` advances it); draws a bar of ``total`` units on
    stderr when ``enabled``.

    On a terminal the bar animates; elsewhere (CI logs, pipes) rich prints
    nothing until the end, so logs stay readable.
    """
    if not enabled:
        yield Bar(None, None)
        return
    console = Console(stderr=True)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        DownloadColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console, transient=True) as progress:
        yield Bar(progress, progress.add_task(description, total=total))
