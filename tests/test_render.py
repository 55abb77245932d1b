"""Videos play at the episode's real speed (GIF delays are whole centiseconds, browsers slow delays under 2 cs), and
``dataset render``'s progress ends with every frame counted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fodmp_cli.cli import main
from fodmp_cli.data.render import gif_frame_timing, played_fps, write_video


@pytest.mark.parametrize(
    ("fps", "timing"),
    [(10.0, (1, 10)), (80.0, (4, 5)), (50.0, (1, 2)), (60.0, (3, 5)), (30.0, (3, 10)), (5.0, (1, 20)), (200.0, (4, 2))],
)
def test_gif_timing_keeps_real_speed_with_delays_browsers_honour(fps: float, timing: tuple[int, int]) -> None:
    step, delay_cs = gif_frame_timing(fps)
    assert (step, delay_cs) == timing
    assert delay_cs >= 2
    assert delay_cs / 100 == pytest.approx(step / fps, rel=0.04)


def test_an_80_hz_episode_becomes_a_gif_of_every_fourth_frame_at_50_ms(tmp_path: Path) -> None:
    frames = [np.full((8, 8, 3), 3 * i, dtype=np.uint8) for i in range(80)]  # one second of MetaWorld
    out = tmp_path / "episode.gif"
    assert write_video(frames, out, fps=80.0) == 20
    with Image.open(out) as gif:
        assert gif.n_frames == 20
        durations = []
        for index in range(gif.n_frames):
            gif.seek(index)
            durations.append(gif.info["duration"])
    assert durations == [50] * 20  # 20 x 50 ms: the second it took
    assert played_fps(out, 80.0) == 20.0
    assert played_fps(tmp_path / "episode.mp4", 80.0) == 80.0


def test_render_progress_counts_a_replays_extra_frame(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    class Buffer:
        n_episodes = 1
        episode_lengths = np.array([47])

    def render_episode(buffer: object, index: int, out: Path, **kwargs: object) -> dict[str, object]:
        for _ in range(48):  # a MetaWorld replay: the reset's frame and one per step
            kwargs["on_frame"]()
        return {"path": str(out), "frames": 12, "fps": 20.0}

    monkeypatch.setattr("fodmp_cli.commands.dataset._open", lambda path: Buffer())
    monkeypatch.setattr("fodmp_cli.data.render.render_episode", render_episode)
    assert main(["dataset", "render", str(tmp_path / "d.zarr"), "-o", str(tmp_path / "e.gif")]) == 0
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines()[-1].startswith("render episode 0: 48/48 frames (100%)")
    assert captured.out.strip() == f"wrote {tmp_path / 'e.gif'} (12 frames at 20 fps)"
