"""The one progress-bar helper: tqdm on stderr, shown only on a TTY and not when quiet."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

T = TypeVar("T")


def progress(
    iterable: Iterable[T],
    *,
    desc: str,
    total: int | None = None,
    unit: str = "it",
    enabled: bool = True,
) -> Iterator[T]:
    """Wrap ``iterable`` in a progress bar.

    Args:
        iterable: What to iterate.
        desc: Label shown left of the bar.
        total: Number of items, when ``iterable`` has no ``len``.
        unit: Name of one item.
        enabled: False silences the bar (``--quiet``); it is also silent when
            stderr is not a terminal (pipes, CI, tests).
    """
    if not enabled or not sys.stderr.isatty():
        yield from iterable
        return
    from tqdm import tqdm

    yield from tqdm(iterable, desc=desc, total=total, unit=unit, leave=False, file=sys.stderr)


class _NoBar:
    """What :func:`progress_bar` returns when silenced: accepts the calls, shows nothing."""

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, s: str) -> None:
        pass

    def set_description_str(self, s: str) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(*, total: int, desc: str, unit: str = "it", enabled: bool = True) -> Any:
    """A bar to drive by hand (``update``, ``set_postfix_str``, ``close``); same rules
    as :func:`progress`."""
    if not enabled or not sys.stderr.isatty():
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, file=sys.stderr)


def note(message: str) -> None:
    """A line on stderr that does not break a bar being drawn there (tqdm redraws it below)."""
    if sys.stderr.isatty():
        from tqdm import tqdm

        tqdm.write(message, file=sys.stderr)
    else:
        print(message, file=sys.stderr, flush=True)
