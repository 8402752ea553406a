"""Progress on long work: a bar on a terminal, plain lines in a log.

A tqdm bar that writes to a file or a pipe leaves tens of thousands of carriage-return
updates in a log. Where standard error is not a terminal, ``bar`` prints whole lines
instead: one when a stage starts, one every ``LINE_SECONDS``, and one when it ends.
``HAIROCL_PROGRESS=lines`` or ``=bar`` forces either.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Iterable

LINE_SECONDS = 10.0   # a log line at most this often per stage


class LineProgress:
    """tqdm's interface as far as hairocl uses it (update, set_postfix, close, iterate),
    written as whole lines."""

    def __init__(self, iterable: Iterable | None = None, total: int | None = None,
                 initial: int = 0, desc: str = "", unit: str = "it", every: float = LINE_SECONDS,
                 file=None, **_: Any):
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.total, self.n, self.desc, self.unit, self.every = total, initial, desc, unit, every
        self.file = file or sys.stderr
        self.postfix: dict[str, Any] = {}
        self.t0 = self.last = time.perf_counter()
        self.closed = False
        self._line("started")

    def _line(self, tail: str = "") -> None:
        done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
        pct = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
        post = "".join(f", {k}={v}" for k, v in self.postfix.items())
        secs = time.perf_counter() - self.t0
        print(f"{self.desc}: {done} {self.unit}{pct}, {secs:.1f} s{post}"
              + (f", {tail}" if tail else ""), file=self.file, flush=True)

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.perf_counter()
        if now - self.last >= self.every:
            self.last = now
            self._line()

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kw: Any) -> None:
        self.postfix = dict(ordered_dict or {}, **kw)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._line("done")

    def __iter__(self):
        for item in self.iterable:
            yield item
            self.update()
        self.close()

    def __enter__(self) -> "LineProgress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def use_lines() -> bool:
    """Lines rather than a bar: standard error is not a terminal, or the user said so."""
    mode = os.environ.get("HAIROCL_PROGRESS", "").strip().lower()
    if mode in ("lines", "bar"):
        return mode == "lines"
    try:
        return not sys.stderr.isatty()
    except (AttributeError, ValueError):
        return True


def bar(iterable: Iterable | None = None, **kw: Any):
    """A progress bar (tqdm's arguments: total, initial, desc, unit) fit for where standard
    error goes."""
    if use_lines():
        return LineProgress(iterable, **kw)
    from tqdm import tqdm
    return tqdm(iterable, **kw)
