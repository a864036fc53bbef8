"""Progress off a terminal: plain lines every so often, never carriage-return frames."""

from __future__ import annotations

import io

from pixarmesh.progress import LineProgress, progress_bar


def test_off_a_terminal_progress_is_a_line_every_n_steps(capsys):
    bar = progress_bar(100, "train", "step")  # pytest's stderr is not a terminal
    assert isinstance(bar, LineProgress)
    for _ in range(100):
        bar.update(1)
        bar.set_postfix(loss="0.5")
    bar.close()
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    assert len(lines) == 20 and lines[0] == "train: 5/100 step (loss=0.5)" and lines[-1] == "train: 100/100 step (loss=0.5)"


def test_line_progress_resumes_and_ends_with_the_last_count():
    out = io.StringIO()
    with LineProgress(10, "eval x", "image", initial=4, every=4, file=out) as bar:
        for _ in range(5):
            bar.update(1)
    assert out.getvalue().splitlines() == ["eval x: 8/10 image", "eval x: 9/10 image"]
