"""Console and workspace-file logging, and progress bars for long steps."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from rich.console import Console
from rich.logging import RichHandler
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

log = logging.getLogger("a2s")
# Piped or logged output (CI, `| tee`) gets 140 columns instead of rich's 80, so tables stay readable.
console = Console(stderr=True, width=None if sys.stderr.isatty() else 140)  # logs, progress and errors
out = Console(width=None if sys.stdout.isatty() else 140)  # a command's results (tables), on stdout


def setup_logging(verbose: bool = False) -> None:
    if not any(isinstance(h, RichHandler) for h in log.handlers):
        handler = RichHandler(console=console, show_path=False, show_time=False, markup=False)
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
    log.setLevel(logging.DEBUG if verbose else logging.INFO)
    log.propagate = False


def log_to_file(path: Path) -> logging.Handler:
    """Also write the log to ``path`` (appending); returns the handler so it can be removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    return handler


def progress() -> Progress:
    """A progress bar for a long step, on the console (redrawn live only on a terminal)."""
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=console)
