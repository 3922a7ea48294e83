"""The progress convention: bar on a TTY, plain periodic lines otherwise, nothing when quiet."""
import io

from tools.progress import Progress


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_non_tty_writes_plain_lines_at_the_interval_and_the_last_one():
    out, clk = io.StringIO(), _Clock()
    with Progress("sweep", total=10, stream=out, interval=5.0, clock=clk) as bar:
        for _ in range(10):
            clk.t += 1.0
            bar.advance()
    text = out.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    # t=1 (first), t=6, and the final 10/10
    assert len(lines) == 3, lines
    assert lines[-1].startswith("sweep: 10/10 cases (100 %)")
    assert "ETA" in lines[0] and "ETA" not in lines[-1]


def test_tty_redraws_in_place_and_ends_with_a_newline():
    out, clk = _Tty(), _Clock()
    with Progress("faults", total=4, stream=out, clock=clk) as bar:
        for _ in range(4):
            clk.t += 1.0
            bar.advance()
    text = out.getvalue()
    assert text.count("\r") == 4 and text.endswith("\n")
    assert "[" + "#" * Progress.BAR_WIDTH + "]" in text


def test_quiet_writes_nothing():
    out, clk = io.StringIO(), _Clock()
    with Progress("x", total=3, stream=out, quiet=True, clock=clk) as bar:
        bar.advance(3)
        bar.message("hello")
    assert out.getvalue() == ""


def test_a_count_only_progress_ends_with_its_final_count():
    """analyze of a large log: the frame count is unknown in advance; the last line the user
    sees is the total, not the count at the last interval."""
    for out in (io.StringIO(), _Tty()):
        clk = _Clock()
        with Progress("analyze big.log", total=None, unit="frames", stream=out, interval=5.0, clock=clk) as bar:
            for _ in range(12):
                clk.t += 0.1
                bar.advance(100_000)
        last = out.getvalue().replace("\r", "\n").strip().splitlines()[-1]
        assert "1200000 frames" in last and out.getvalue().endswith("\n"), last
