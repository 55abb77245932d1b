"""``fodmp dataset info`` and ``fodmp dataset render``: look inside a collected dataset."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from fodmp_cli.commands.options import JsonFlag, QuietFlag
from fodmp_cli.commands.output import emit
from fodmp_cli.errors import UserError
from fodmp_cli.text import plural

if TYPE_CHECKING:
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.data.replay_buffer import ReplayBuffer

dataset_app = typer.Typer(
    name="dataset", help="Inspect and render datasets (zarr replay buffers).", no_args_is_help=True
)

PathArg = Annotated[Path, typer.Argument(help="dataset (zarr directory store)", show_default=False)]


def _open(path: Path) -> ReplayBuffer:
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.data.replay_buffer import ReplayBuffer, ReplayBufferError

    try:
        return ReplayBuffer.open(path)
    except ReplayBufferError as exc:
        raise UserError(str(exc)) from None


@dataset_app.command("info")
def info_command(
    path: PathArg,
    check: Annotated[
        bool, typer.Option("--check", help="also decode every chunk of every array: the store's integrity")
    ] = False,
    as_json: JsonFlag = False,
) -> None:
    """Episodes, steps, success, per-key shape/dtype/range and the env that recorded the dataset."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.data.replay_buffer import ReplayBufferError
    from fodmp_cli.data.summary import describe, describe_text

    buffer = _open(path)
    try:
        integrity = buffer.verify() if check else None
        info = describe(buffer)
    except ReplayBufferError as exc:
        raise UserError(str(exc)) from None
    text = describe_text(info)
    if integrity is not None:
        info["integrity"] = integrity
        caveat = (
            ""
            if integrity["missing_chunks_detectable"]
            else " (written before fodmp wrote every chunk: a deleted chunk of data would read as zeros)"
        )
        text += f"\nintegrity: {integrity['chunks_decoded']} chunks of {integrity['arrays']} arrays decode{caveat}"
    emit(info, as_json, text=text)


@dataset_app.command("render")
def render_command(
    path: PathArg,
    episode: Annotated[int, typer.Option("--episode", "-e", help="episode index (0-based)")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="output video: .gif or .mp4", show_default=False)
    ] = None,
    size: Annotated[int, typer.Option("--size", min=16, max=4096, help="frame size in pixels")] = 256,
    fps: Annotated[
        float | None,
        typer.Option(
            "--fps",
            min=0.1,
            help="frames per second to play at (default: the env's control rate, the episode's real speed; a GIF "
            "keeps every few frames where GIF delays cannot show the rate)",
        ),
    ] = None,
    quiet: QuietFlag = False,
    as_json: JsonFlag = False,
) -> None:
    """Replay one recorded episode through its env plugin into a GIF or MP4."""
    # Imported when the command runs, so starting another command never loads this one's dependencies.
    from fodmp_cli.artifacts import check_output_path, writing
    from fodmp_cli.data.render import VIDEO_SUFFIXES, render_episode
    from fodmp_cli.progress import ProgressBar

    if out is None:
        raise UserError("--out/-o: required, the video file to write (.gif or .mp4)")
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise UserError(f"--out {out}: unknown video type {out.suffix or '(none)'!r}; use .gif or .mp4")
    if out.suffix.lower() == ".mp4" and size % 2:
        raise UserError(f"--size {size}: mp4 needs an even frame size")
    check_output_path(out, "--out", "file")
    buffer = _open(path)
    if not 0 <= episode < buffer.n_episodes:
        raise UserError(
            f"--episode {episode}: out of range, {path} has {buffer.n_episodes} episodes (0..{buffer.n_episodes - 1})"
            if buffer.n_episodes
            else f"{path} has no episodes to render"
        )
    steps = int(buffer.episode_lengths[episode])
    rendered = 0

    def frame_done() -> None:
        # A replay may render one frame more than the episode has steps (the reset's): the total follows the count.
        nonlocal rendered
        rendered += 1
        bar.update(completed=rendered, total=max(steps, rendered))

    with (
        ProgressBar(f"render episode {episode}", total=steps, quiet=quiet, unit="frames") as bar,
        writing(out, "the video"),
    ):
        try:
            result = render_episode(buffer, episode, out, size=size, fps=fps, on_frame=frame_done)
        except ValueError as exc:
            raise UserError(str(exc)) from None
    text = f"wrote {result['path']} ({plural(result['frames'], 'frame')} at {result['fps']:g} fps)"
    emit(result, as_json, text=text)


def register(app: typer.Typer) -> None:
    app.add_typer(dataset_app, name="dataset")
