"""Replaying a recorded episode into a GIF or MP4 through the env plugin that recorded it."""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np
from pydantic import ValidationError

from fodmp_cli import registry
from fodmp_cli.api import EnvPlugin
from fodmp_cli.data.replay_buffer import ReplayBuffer
from fodmp_cli.text import plural

VIDEO_SUFFIXES = (".gif", ".mp4")
#: GIF frame delays are whole centiseconds, and browsers play a delay under 2 cs as 10 cs (several times too slow)
GIF_MIN_DELAY_CS = 2
#: env used for stores without env attributes that have Diffusion Policy's Push-T keys
_DP_PUSHT_KEYS = {"state", "keypoint"}


def plugin_for_store(buffer: ReplayBuffer) -> EnvPlugin:
    """The env plugin (with its stored config) that recorded ``buffer``.

    Stores without env attributes (Diffusion Policy's original layout) are taken as Push-T when they
    have its ``state`` and ``keypoint`` keys. Raises ValueError otherwise; registry.PluginError when the
    plugin is not installed.
    """
    env = buffer.attrs.get("env")
    if isinstance(env, dict) and env.get("name"):
        cls = registry.load_env(str(env["name"]))
        try:
            config = cls.Config.model_validate(env.get("config") or {})
        except ValidationError as exc:
            raise ValueError(
                f"{buffer.path}: the stored config of env {env['name']!r} does not fit the installed plugin: "
                f"{exc.errors(include_url=False)[0]['msg']}"
            ) from None
        return cls(config)
    if set(buffer.keys) >= _DP_PUSHT_KEYS:
        cls = registry.load_env("pusht")
        return cls(cls.Config())
    raise ValueError(
        f"{buffer.path}: has no env attributes and no Push-T keys (state, keypoint); cannot tell which env "
        f"recorded it (keys: {', '.join(buffer.keys)})"
    )


def _checked(frames: Iterable[np.ndarray], plugin: EnvPlugin) -> Iterator[np.ndarray]:
    first_shape: tuple[int, ...] | None = None
    for frame in frames:
        array = np.asarray(frame)
        if array.dtype != np.uint8 or array.ndim != 3 or array.shape[2] != 3:
            raise ValueError(
                f"{type(plugin).__name__}.render_episode yielded a {array.dtype} frame of shape {array.shape}, "
                "expected [H, W, 3] uint8"
            )
        if first_shape is None:
            first_shape = array.shape
        elif array.shape != first_shape:
            raise ValueError(f"{type(plugin).__name__}.render_episode changed frame size mid-episode")
        yield array


def gif_frame_timing(fps: float) -> tuple[int, int]:
    """``(step, delay_cs)``: a GIF of frames ``1/fps`` s apart plays at their real speed when it keeps every
    ``step``-th frame, each shown ``delay_cs`` centiseconds: the smallest step whose time is at least
    :data:`GIF_MIN_DELAY_CS` and within 4% of a whole number of centiseconds (MetaWorld's 80 Hz: every 4th frame,
    5 cs; Push-T's 10 Hz: every frame, 10 cs)."""
    frame_cs = 100.0 / fps
    step = 1
    while True:
        span = step * frame_cs
        if span >= GIF_MIN_DELAY_CS - 1e-9 and abs(round(span) - span) <= 0.04 * span:
            return step, round(span)
        step += 1


def played_fps(out: Path, fps: float) -> float:
    """The frame rate a video of frames ``1/fps`` s apart plays at once written to ``out``."""
    if out.suffix.lower() == ".gif":
        _, delay_cs = gif_frame_timing(fps)
        return 100.0 / delay_cs
    return fps


def write_video(frames: Iterable[np.ndarray], out: Path, fps: float) -> int:
    """Write frames ``1/fps`` s apart to ``out`` (.gif via pillow, .mp4 via ffmpeg) atomically, to play at their real
    speed (a GIF keeps every few frames where ``fps`` is above what GIF delays can show: :func:`gif_frame_timing`);
    returns the number of frames written."""

    suffix = out.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"{out}: unknown video type {out.suffix!r}; expected one of {', '.join(VIDEO_SUFFIXES)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(f".{out.stem}.{uuid.uuid4().hex[:8]}.partial{suffix}")
    count = 0
    try:
        if suffix == ".gif":
            step, delay_cs = gif_frame_timing(fps)
            stack = list(frames)[::step]
            count = len(stack)
            if count:
                iio.imwrite(partial, np.stack(stack), extension=".gif", plugin="pillow", duration=10 * delay_cs, loop=0)
        else:
            writer = iio2.get_writer(
                partial,
                format="FFMPEG",
                mode="I",
                fps=fps,
                codec="libx264",
                macro_block_size=1,
                ffmpeg_log_level="error",
            )
            try:
                for frame in frames:
                    if frame.shape[0] % 2 or frame.shape[1] % 2:
                        raise ValueError(f"mp4 (yuv420p) needs even frame sizes, got {frame.shape[1]}x{frame.shape[0]}")
                    writer.append_data(frame)
                    count += 1
            finally:
                writer.close()
        if count == 0:
            raise ValueError("the episode rendered no frames")
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    return count


def render_episode(
    buffer: ReplayBuffer,
    index: int,
    out: Path,
    *,
    size: int = 256,
    fps: float | None = None,
    on_frame: Callable[[], None] | None = None,
) -> dict[str, object]:
    """Render episode ``index`` of ``buffer`` to ``out``, to play at ``fps`` (default: the env's control rate, so at
    the episode's real speed; the result's ``fps`` is what the file plays at, see :func:`write_video`).

    ``on_frame`` is called once per frame rendered (progress reporting).
    """
    if not 0 <= index < buffer.n_episodes:
        raise IndexError(f"episode {index} out of range: {buffer.path} has {plural(buffer.n_episodes, 'episode')}")
    plugin = plugin_for_store(buffer)
    spec = plugin.spec()
    fps = fps if fps is not None else 1.0 / spec.control_dt
    seeds = buffer.episode_seeds
    seed = int(seeds[index]) if seeds is not None else 0  # DP's stores keep no seeds; Push-T replays state
    episode = buffer.episode(index)
    try:
        frames = plugin.render_episode(episode, seed, size)
    except NotImplementedError as exc:
        raise ValueError(str(exc)) from None
    checked = _checked(frames, plugin)
    if on_frame is not None:
        checked = _tap(checked, on_frame)
    count = write_video(checked, out, fps)
    return {
        "path": str(out),
        "episode": index,
        "frames": count,
        "fps": played_fps(out, fps),
        "size": size,
        "env": type(plugin).__name__,
    }


class FrameRecorder:
    """Wraps a gymnasium env made with ``render_mode="rgb_array"``: every reset and step also keeps the rendered
    frame (``fodmp eval --video``), leaving the env's dynamics as they are."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.frames: list[np.ndarray] = []

    def reset(self, **kwargs: Any) -> tuple[Any, Any]:
        out = self.env.reset(**kwargs)
        self.frames = [np.asarray(self.env.render())]
        return out

    def step(self, action: Any) -> tuple[Any, ...]:
        out = self.env.step(action)
        self.frames.append(np.asarray(self.env.render()))
        return out

    def close(self) -> None:
        self.env.close()


def _tap(frames: Iterator[np.ndarray], callback: Callable[[], None]) -> Iterator[np.ndarray]:
    for frame in frames:
        yield frame
        callback()
