"""Progress bars on stderr for work that counts its items (run files read, frames drawn)."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

__all__ = ["counting"]


@contextmanager
def counting(label: str, total: int, enabled: bool = True) -> Iterator[Callable[[], None]]:
    """A bar ``label ━━━ k/total time-left`` on stderr over ``total`` items, not drawn where
    ``enabled`` is false; yields the function to call once per item done."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    bar = Progress(TextColumn(f"[bold]{label}[/]"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   disable=not enabled, console=Console(stderr=True))
    with bar:
        task = bar.add_task(label, total=total)
        yield lambda: bar.advance(task)
