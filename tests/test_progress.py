"""Progress written to a log: whole lines, a few per stage, not carriage-return updates."""

from __future__ import annotations

import io

from hairocl.progress import LineProgress, bar, use_lines


def test_lines_not_carriage_returns(monkeypatch):
    buf = io.StringIO()
    p = LineProgress(total=1000, desc="growth", unit="segment", every=3600, file=buf)
    for _ in range(1000):
        p.update()
        p.set_postfix(active=7)
    p.close()
    p.close()
    text = buf.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 2, lines                   # started, done: nothing between in an hour
    assert lines[0].startswith("growth: 0/1000 segment (0%)")
    assert lines[1].startswith("growth: 1000/1000 segment (100%)") and "active=7" in lines[1]
    assert lines[1].endswith("done")


def test_a_line_every_interval_and_iteration():
    buf = io.StringIO()
    out = list(LineProgress(range(5), desc="maps", unit="img", every=0.0, file=buf))
    assert out == list(range(5))
    assert len(buf.getvalue().splitlines()) == 1 + 5 + 1


def test_choice_follows_the_terminal(monkeypatch):
    monkeypatch.setenv("HAIROCL_PROGRESS", "lines")
    assert use_lines() and isinstance(bar(total=3, desc="x"), LineProgress)
    monkeypatch.setenv("HAIROCL_PROGRESS", "bar")
    assert not use_lines()
    monkeypatch.delenv("HAIROCL_PROGRESS")
    monkeypatch.setattr("sys.stderr", io.StringIO())    # a pipe or a file: not a terminal
    assert use_lines()
