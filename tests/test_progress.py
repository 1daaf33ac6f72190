"""The training progress off a terminal: plain lines (no carriage-return redraws), one per interval plus the first and
the last, with the frame counts and rate; nothing when disabled."""

from __future__ import annotations

from dugmr.stages.common import Progress


def test_off_a_terminal_progress_logs_lines_not_a_redrawn_bar(capsys):
    p = Progress(100, initial=20, interval_s=1e9)  # pytest's captured stderr is not a TTY
    assert p.bar is None
    for _ in range(4):
        p.update(20, SR=0.5, fps=123)
    p.write("a message")
    p.close()
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    # first update (40 of 100) and the last (100 of 100); the middle ones fall inside the interval
    assert [ln.split(" frames")[0] for ln in lines[:2]] == ["progress: 40/100", "progress: 100/100"]
    assert "(100%)" in lines[1] and "SR=0.50" in lines[1] and "fps=123" in lines[1]
    assert lines[2] == "a message"


def test_every_update_logs_with_a_zero_interval_and_nothing_when_disabled(capsys):
    p = Progress(10, interval_s=0.0)
    for _ in range(5):
        p.update(2)
    assert [ln.split(" frames")[0] for ln in capsys.readouterr().err.splitlines()] == [
        f"progress: {k}/10" for k in (2, 4, 6, 8, 10)
    ]
    q = Progress(10, enabled=False)
    q.update(10)
    assert capsys.readouterr().err == ""
