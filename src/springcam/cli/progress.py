"""A rich progress display for the pipeline's stages (stderr, so ``--json`` stays clean)."""

from __future__ import annotations

from contextlib import contextmanager

from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

from springcam.cli.common import err_console


@contextmanager
def stage_progress(enabled: bool = True):
    """Yield a ``Reporter`` for ``pipeline.Stages``: one spinner line per running stage."""
    if not enabled:
        yield None
        return
    progress = Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        TimeElapsedColumn(),
        console=err_console,
        transient=True,
    )
    tasks: dict[str, int] = {}

    def report(event: str, name: str) -> None:
        if event == "start":
            tasks[name] = progress.add_task(name, total=None)
        elif name in tasks:
            progress.remove_task(tasks.pop(name))

    with progress:
        yield report
