"""Progress on a stream that is not a terminal: a plain line every LINE_INTERVAL_S seconds and one at the end."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest

from fixtures.toy_training import ToyTask, make_model, toy_settings
from fodmp_cli.progress import LINE_INTERVAL_S, ProgressBar, format_duration
from fodmp_cli.train.loop import train


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_log_gets_a_line_per_interval_with_count_rate_eta_and_status() -> None:
    stream, clock = io.StringIO(), FakeClock()
    with ProgressBar("train-teacher", total=1000, stream=stream, unit="steps", clock=clock) as bar:
        for step in range(1, 101):
            clock.now += 0.25  # 4 steps per second
            bar.advance(1, status=f"loss {1 / step:.3g}")
    # 25 s of work: a line at 10 and 20 s, and one at the end
    assert stream.getvalue().splitlines() == [
        "train-teacher: 40/1000 steps (4%), 4 steps/s, eta 4m00s, elapsed 10s, loss 0.025",
        "train-teacher: 80/1000 steps (8%), 4 steps/s, eta 3m50s, elapsed 20s, loss 0.0125",
        "train-teacher: 100/1000 steps (10%), 4 steps/s, eta 3m45s, elapsed 25s, loss 0.01",
    ]


def test_the_end_gets_a_line_with_what_changed_since_the_last() -> None:
    stream, clock = io.StringIO(), FakeClock()
    with ProgressBar("eval", total=20, stream=stream, clock=clock) as bar:
        for done in range(1, 5):
            clock.now += 1.5
            bar.advance(1, status=f"success {done}/{done}")
    assert stream.getvalue().splitlines() == ["eval: 4/20 (20%), 0.667/s, eta 24s, elapsed 6s, success 4/4"]


def test_a_resumed_count_is_not_part_of_the_rate() -> None:
    stream, clock = io.StringIO(), FakeClock()
    with ProgressBar("distill", total=3000, stream=stream, unit="steps", clock=clock) as bar:
        bar.update(completed=2000)  # resumed from a checkpoint: none of these steps ran now
        for _ in range(100):
            clock.now += 0.1
            bar.advance(1)
    assert stream.getvalue().splitlines() == ["distill: 2100/3000 steps (70%), 10 steps/s, eta 1m30s, elapsed 10s"]


def test_collect_style_absolute_updates_give_a_rate_too() -> None:
    stream, clock = io.StringIO(), FakeClock()
    with ProgressBar("collect pusht", total=50, stream=stream, clock=clock) as bar:
        bar.update(completed=10, status="attempts 10, success 10/10")  # a store being completed
        for done in range(11, 21):
            clock.now += 2.0
            bar.update(completed=done, status=f"attempts {done}, success {done}/{done}")
    lines = stream.getvalue().splitlines()
    assert lines[0] == "collect pusht: 15/50 (30%), 0.5/s, eta 1m10s, elapsed 10s, attempts 15, success 15/15"
    assert lines[-1].startswith("collect pusht: 20/50 (40%), 0.5/s, eta 1m00s, elapsed 20s")


def test_without_a_total_the_line_counts_and_shows_no_eta() -> None:
    stream, clock = io.StringIO(), FakeClock()
    with ProgressBar("render", total=None, stream=stream, clock=clock) as bar:
        clock.now += LINE_INTERVAL_S
        bar.advance(5)
    assert stream.getvalue().splitlines() == ["render: 5, 0.5/s, elapsed 10s"]


def test_quiet_writes_nothing_and_log_lines_stay_plain() -> None:
    stream, clock = io.StringIO(), FakeClock()
    with ProgressBar("eval", total=3, quiet=True, stream=stream, clock=clock) as bar:
        clock.now += 60
        bar.advance(3)
        bar.log("dropped")
    assert stream.getvalue() == ""
    stream = io.StringIO()
    with ProgressBar("eval", total=3, stream=stream, clock=clock) as bar:
        bar.log("resuming from step 5")
    assert stream.getvalue().splitlines()[0] == "resuming from step 5"


def test_a_terminal_gets_the_live_bar_not_lines() -> None:
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream, clock = Terminal(), FakeClock()
    with ProgressBar("eval", total=2, stream=stream, clock=clock) as bar:
        assert bar.enabled
        clock.now += 60
        bar.advance(2, status="success 2/2")
    assert "eval: 2/2" not in stream.getvalue()  # no plain line
    assert "success 2/2" in stream.getvalue()


@pytest.mark.parametrize(("seconds", "text"), [(0.4, "0s"), (42, "42s"), (184, "3m04s"), (7500, "2h05m"), (-3, "0s")])
def test_format_duration(seconds: float, text: str) -> None:
    assert format_duration(seconds) == text


def test_training_reports_its_steps_and_loss_in_a_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("fodmp_cli.progress.LINE_INTERVAL_S", 0.0)  # a line at every change
    train(make_model(), ToyTask(), toy_settings(steps=20, log_every=5), tmp_path / "run", device="cpu")
    lines = capsys.readouterr().err.splitlines()
    first = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[0])
    assert first["step"] == 5
    logged = [line for line in lines if line.startswith("train: 5/20 steps (25%), ")]
    assert logged and logged[-1].endswith(f"loss {first['loss']:.4g}"), lines
    assert "steps/s" in logged[-1] and "eta " in logged[-1]
    assert lines[-1].startswith("train: 20/20 steps (100%), ")


def test_training_shows_a_validation_loss_logged_before_any_loss(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("fodmp_cli.progress.LINE_INTERVAL_S", 0.0)
    train(make_model(), ToyTask(), toy_settings(steps=20, log_every=15, val_every=10), tmp_path / "run", device="cpu")
    lines = capsys.readouterr().err.splitlines()
    at_ten = [line for line in lines if line.startswith("train: 10/20 steps")]
    assert at_ten[-1].split(", ")[-1].startswith("val loss ") and at_ten[-1].endswith(" at step 10"), at_ten
    assert not any(", ," in line for line in lines)
