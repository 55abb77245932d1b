"""The dataset store: a zarr replay buffer in Diffusion Policy's layout, written crash-safely.

Layout (zarr format 2, so Diffusion Policy's own zarr-2 tools open fodmp datasets unchanged)::

    data/<key>                 per-step arrays concatenated over episodes, e.g. action, state, keypoint
    meta/episode_ends          cumulative end index of each episode (int64), as in Diffusion Policy
    meta/episode_seed          env reset seed of each episode (int64)            \
    meta/episode_success       whether the expert succeeded (bool)                | fodmp additions,
    meta/episode_success_step  first step at which success was seen, -1 if never  | ignored by DP
    meta/episode_attempt       index of the attempt in the collection's seed sequence /
    .zattrs                    "format", env name/config/digest, versions, ... (see collect)

**Commit protocol.** An episode is appended by writing its ``data/*`` rows first, then the per-episode
``meta/*`` entries, and ``meta/episode_ends`` last: a grown ``episode_ends`` whose new entry was not yet
written reads as the fill value 0, so a process killed at any point leaves a store whose committed
episodes are exactly the strictly increasing prefix of ``episode_ends``. zarr's local store writes every
file through a temporary file and a rename, so no single file is ever torn. Readers ignore rows past the
last committed end; :meth:`ReplayBufferWriter.open_append` truncates them before appending again.

A store in Diffusion Policy's original Push-T layout (``data/{state,keypoint,action}``,
``meta/episode_ends``, no attributes) reads through :class:`ReplayBuffer` as well.
"""

from __future__ import annotations

import copy
import itertools
import math
import os
import shutil
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import zarr

#: value of the ``format`` attribute of stores written by fodmp
STORE_FORMAT = "fodmp.replay_buffer/v1"
EPISODE_ENDS = "episode_ends"
#: per-episode arrays written before ``episode_ends`` (name -> dtype)
EPISODE_META: dict[str, str] = {
    "episode_seed": "int64",
    "episode_success": "bool",
    "episode_success_step": "int64",
    "episode_attempt": "int64",
}
#: attribute holding ``[attempt, seed]`` pairs of attempts that were tried and dropped (expert failed)
DROPPED_ATTR = "dropped_attempts"
#: attribute of stores that write every chunk, also one holding only the fill value (zarr skips those by default):
#: in them a missing chunk is corruption, never zeros
EVERY_CHUNK_ATTR = "every_chunk_written"
_EVERY_CHUNK = {"array.write_empty_chunks": True}

# Diffusion Policy's own replay buffer default: Blosc lz4, level 5, no shuffle. Any zarr 2 with numcodecs
# decodes it.
_COMPRESSOR = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)
_CHUNK_BYTES = 1 << 20  # ~1 MiB per data chunk: appending an episode rewrites at most the last chunk
_MIN_CHUNK_ROWS, _MAX_CHUNK_ROWS = 64, 16384
_META_CHUNK = 16384


class ReplayBufferError(ValueError):
    """A store is missing, malformed, or does not accept the data given to it."""


def _chunk_rows(row_shape: tuple[int, ...], dtype: np.dtype) -> int:
    row_bytes = max(int(np.prod(row_shape, dtype=np.int64)) * dtype.itemsize, 1)
    return int(np.clip(_CHUNK_BYTES // row_bytes, _MIN_CHUNK_ROWS, _MAX_CHUNK_ROWS))


def committed_episodes(episode_ends: np.ndarray, data_rows: int | None = None) -> int:
    """How many entries of ``episode_ends`` are committed episodes.

    The last entry is a torn append (dropped) when it is not above the one before it (a grown array
    whose value was never written reads as 0) or when it points past the data rows. Anything else that
    is not strictly increasing is corruption and raises.
    """
    ends = np.asarray(episode_ends, dtype=np.int64)
    n = len(ends)
    if n and (ends[-1] <= (ends[-2] if n > 1 else 0) or (data_rows is not None and ends[-1] > data_rows)):
        n -= 1
    ends = ends[:n]
    if n and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
        raise ReplayBufferError("meta/episode_ends is not strictly increasing and positive: the store is corrupt")
    if n and data_rows is not None and ends[-1] > data_rows:
        raise ReplayBufferError(
            f"meta/episode_ends ends at step {ends[-1]} but the data arrays hold only {data_rows} steps"
        )
    return n


def _open_group(path: Path, mode: str) -> zarr.Group:
    if not path.exists():
        raise ReplayBufferError(f"{path}: no such dataset")
    if not path.is_dir():
        raise ReplayBufferError(f"{path}: is a file, expected a zarr directory store")
    try:
        return zarr.open_group(store=str(path), mode=mode)
    except (FileNotFoundError, ValueError, KeyError, TypeError) as exc:  # invalid .zattrs / .zgroup JSON included
        raise ReplayBufferError(f"{path}: not a zarr group, or its .zattrs / .zgroup is unreadable ({exc})") from None


def _arrays(group: zarr.Group, where: str, path: Path) -> dict[str, zarr.Array]:
    """Every array of ``group`` (``data`` or ``meta``) by name; ReplayBufferError naming one whose metadata
    (``.zarray``) is unreadable."""
    try:
        return dict(sorted(group.arrays()))
    except Exception:  # zarr raises JSON, type and value errors of its own for a member it cannot read: find which
        pass
    arrays = {}
    for member in sorted(p.name for p in (path / where).iterdir() if p.is_dir()):
        try:
            found = group[member]
        except Exception as exc:  # as above
            raise ReplayBufferError(f"{path}: {where}/{member}: unreadable array metadata ({exc})") from None
        if isinstance(found, zarr.Array):
            arrays[member] = found
    return arrays


def _chunk_grid(array: zarr.Array, rows: int) -> list[int]:
    """Chunks along each dimension that hold the first ``rows`` rows of ``array``."""
    rest = (math.ceil(n / c) for n, c in zip(array.shape[1:], array.chunks[1:], strict=True))
    return [math.ceil(min(rows, array.shape[0]) / array.chunks[0]), *rest]


def _chunks_present(path: Path, name: str, array: zarr.Array, rows: int) -> None:
    """ReplayBufferError naming ``name`` when a chunk holding any of its first ``rows`` rows is missing from disk
    (zarr would read it as the fill value: zeros where data was)."""
    if array.ndim == 0:
        return
    for coords in itertools.product(*(range(n) for n in _chunk_grid(array, rows))):
        key = array.metadata.encode_chunk_key(coords)
        if not (path / array.path / key).is_file():
            first = coords[0] * array.chunks[0]
            last = min(first + array.chunks[0], array.shape[0]) - 1
            raise ReplayBufferError(
                f"{path}: {name}: chunk {key} (rows {first}..{last}) is missing; the store is damaged"
            )


def _read(path: Path, name: str, array: zarr.Array, rows: slice) -> np.ndarray:
    """``array[rows]``; ReplayBufferError naming the array for a chunk that does not decode."""
    try:
        return np.asarray(array[rows])
    except Exception as exc:  # numcodecs and zarr raise RuntimeError, ValueError, TypeError ... for damaged chunks
        raise ReplayBufferError(
            f"{path}: {name}: rows {rows.start}..{rows.stop - 1} do not decode ({type(exc).__name__}: {exc}); the "
            "store is damaged"
        ) from None


def _grow(array: zarr.Array, start: int, values: np.ndarray) -> None:
    """Grow ``array`` to ``start + len(values)`` rows and write ``values`` there."""
    array.resize((start + len(values), *array.shape[1:]))
    array[start : start + len(values)] = values


def _check_layout(root: zarr.Group, path: Path) -> tuple[zarr.Group, zarr.Group]:
    missing = [name for name in ("data", "meta") if name not in root]
    if missing:
        raise ReplayBufferError(f"{path}: not a replay buffer, missing group(s) {', '.join(missing)}")
    data, meta = root["data"], root["meta"]
    if not isinstance(data, zarr.Group) or not isinstance(meta, zarr.Group):
        raise ReplayBufferError(f"{path}: 'data' and 'meta' must be zarr groups")
    if EPISODE_ENDS not in meta:
        raise ReplayBufferError(f"{path}: not a replay buffer, missing meta/{EPISODE_ENDS}")
    return data, meta


def _data_rows(arrays: Mapping[str, zarr.Array]) -> int | None:
    lengths = [array.shape[0] for array in arrays.values()]
    return min(lengths) if lengths else None


class ReplayBuffer:
    """Read-only view of a dataset: the committed episodes only.

    ``keys`` are the ``data/`` arrays; ``episode(i)`` returns one episode's rows of each; ``array(key)``
    the rows of all committed episodes. Works on fodmp stores and on Diffusion Policy's layout.
    """

    def __init__(self, root: zarr.Group, path: Path) -> None:
        self.path = path
        self._root = root
        self._data, self._meta = _check_layout(root, path)
        # episode_ends before the data shapes: data only grows, so rows read afterwards cover every end
        # read here, even while a collect process is appending
        ends = _arrays(self._meta, "meta", path).get(EPISODE_ENDS)
        if ends is None or ends.ndim != 1 or ends.dtype.kind not in "iu":
            raise ReplayBufferError(f"{path}: meta/{EPISODE_ENDS} must be a 1-D integer array")
        # Every entry but a torn last one is a committed end, never 0: a chunk holding one must be there.
        _chunks_present(path, f"meta/{EPISODE_ENDS}", ends, ends.shape[0] - 1)
        all_ends = _read(path, f"meta/{EPISODE_ENDS}", ends, slice(0, ends.shape[0])).astype(np.int64)
        # array handles are opened once (each lookup reads metadata from disk); the view is a snapshot
        self._arrays = _arrays(self._data, "data", path)
        self._meta_arrays = _arrays(self._meta, "meta", path)
        for key, array in self._arrays.items():
            if array.dtype.kind not in "biuf" or array.ndim < 1:
                raise ReplayBufferError(
                    f"{path}: data/{key}: dtype {array.dtype} of rank {array.ndim} is not numeric data"
                )
        self._n = committed_episodes(all_ends, _data_rows(self._arrays))
        self._ends = all_ends[: self._n]
        if root.attrs.get(EVERY_CHUNK_ATTR):
            for key, array in self._arrays.items():
                _chunks_present(path, f"data/{key}", array, self.n_steps)
            for name, array in self._meta_arrays.items():
                _chunks_present(path, f"meta/{name}", array, self._n)

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> ReplayBuffer:
        path = Path(path)
        return cls(_open_group(path, "r"), path)

    # ------------------------------------------------------------------ structure
    @property
    def attrs(self) -> dict[str, Any]:
        return copy.deepcopy(self._root.attrs.asdict())

    @property
    def layout(self) -> str:
        """``fodmp`` for stores written by fodmp, ``diffusion_policy`` for anything else."""
        return "fodmp" if self._root.attrs.get("format") == STORE_FORMAT else "diffusion_policy"

    @property
    def keys(self) -> list[str]:
        return list(self._arrays)

    @property
    def meta_keys(self) -> list[str]:
        return list(self._meta_arrays)

    @property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-step shape of each data key (without the time axis)."""
        return {key: tuple(array.shape[1:]) for key, array in self._arrays.items()}

    @property
    def dtypes(self) -> dict[str, np.dtype]:
        return {key: np.dtype(array.dtype) for key, array in self._arrays.items()}

    @property
    def n_episodes(self) -> int:
        return self._n

    @property
    def n_steps(self) -> int:
        return int(self._ends[-1]) if self._n else 0

    @property
    def episode_ends(self) -> np.ndarray:
        return self._ends.copy()

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(np.concatenate([[0], self._ends]))

    # ------------------------------------------------------------------ contents
    def episode_slice(self, index: int) -> slice:
        if not -self._n <= index < self._n:
            raise IndexError(f"episode {index} out of range: {self.path} has {self._n} episodes")
        index %= self._n
        start = int(self._ends[index - 1]) if index > 0 else 0
        return slice(start, int(self._ends[index]))

    def episode(self, index: int) -> dict[str, np.ndarray]:
        """Every data key's rows of episode ``index`` (negative counts from the end)."""
        rows = self.episode_slice(index)
        return {key: _read(self.path, f"data/{key}", array, rows) for key, array in self._arrays.items()}

    def rows(self, key: str, start: int, stop: int) -> np.ndarray:
        """Rows ``start:stop`` of ``data/<key>``, clipped to the committed steps."""
        if key not in self._arrays:
            raise KeyError(f"{self.path} has no data/{key}; keys: {', '.join(self.keys)}")
        stop = min(stop, self.n_steps)
        return _read(self.path, f"data/{key}", self._arrays[key], slice(start, stop))

    def array(self, key: str) -> np.ndarray:
        """All committed rows of ``data/<key>``."""
        return self.rows(key, 0, self.n_steps)

    def meta(self, name: str) -> np.ndarray | None:
        """A per-episode ``meta/<name>`` array over the committed episodes, or None if absent."""
        if name not in self._meta_arrays:
            return None
        if name == EPISODE_ENDS:
            return self.episode_ends
        values = _read(self.path, f"meta/{name}", self._meta_arrays[name], slice(0, self._n))
        if len(values) < self._n:
            raise ReplayBufferError(f"{self.path}: meta/{name} has {len(values)} entries for {self._n} episodes")
        return values

    @property
    def episode_seeds(self) -> np.ndarray | None:
        return self.meta("episode_seed")

    @property
    def episode_success(self) -> np.ndarray | None:
        return self.meta("episode_success")

    def dropped_attempts(self) -> list[tuple[int, int]]:
        """``(attempt, seed)`` of attempts that ran and were not stored (fodmp stores only)."""
        return [(int(a), int(s)) for a, s in self._root.attrs.get(DROPPED_ATTR, [])]

    def verify(self) -> dict[str, Any]:
        """Decode every chunk of every array over the committed episodes (ReplayBufferError naming the first that
        does not); what was checked. A missing chunk is found at open in stores that write every chunk; in older
        ones (``every_chunk_written`` absent) a missing chunk of data reads as zeros, which no check can tell."""
        chunks = 0
        for group, arrays, rows in (("data", self._arrays, self.n_steps), ("meta", self._meta_arrays, self._n)):
            for name, array in arrays.items():
                extent = min(rows, array.shape[0])
                step = array.chunks[0]
                for start in range(0, extent, step):
                    _read(self.path, f"{group}/{name}", array, slice(start, min(start + step, extent)))
                chunks += math.prod(_chunk_grid(array, extent))
        return {
            "arrays": len(self._arrays) + len(self._meta_arrays),
            "chunks_decoded": chunks,
            "missing_chunks_detectable": bool(self._root.attrs.get(EVERY_CHUNK_ATTR)),
        }


@dataclass(frozen=True)
class Repair:
    """What :meth:`ReplayBufferWriter.open_append` discarded from an interrupted write."""

    torn_episode: bool  # a grown episode_ends whose last entry was never written
    discarded_rows: int  # data rows past the last committed episode end
    temp_files: int  # leftover temporary files of interrupted file writes

    @property
    def anything(self) -> bool:
        return self.torn_episode or self.discarded_rows > 0 or self.temp_files > 0


class ReplayBufferWriter:
    """Appends episodes to a fodmp store, one commit per episode (see the module docstring)."""

    def __init__(self, root: zarr.Group, path: Path, repair: Repair) -> None:
        self.path = path
        self.repair = repair
        self._root = root
        self._data, meta = _check_layout(root, path)
        # handles opened once: every group lookup would read the array's metadata from disk again
        self._arrays: dict[str, zarr.Array] = dict(self._data.arrays())
        self._meta_arrays: dict[str, zarr.Array] = dict(meta.arrays())
        self._ends = np.asarray(self._meta_arrays[EPISODE_ENDS][:], dtype=np.int64)
        self._success = np.asarray(self._meta_arrays["episode_success"][: len(self._ends)], dtype=bool)
        attempts = np.asarray(self._meta_arrays["episode_attempt"][: len(self._ends)], dtype=np.int64)
        dropped = [int(a) for a, _ in root.attrs.get(DROPPED_ATTR, [])]
        self._next_attempt = max([int(attempts.max()) + 1 if len(attempts) else 0, *(a + 1 for a in dropped)])

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(cls, path: str | os.PathLike[str], attrs: Mapping[str, Any]) -> ReplayBufferWriter:
        """A new, empty store at ``path`` with ``attrs``; it appears atomically (built aside, renamed)."""
        path = Path(path)
        if path.exists():
            raise ReplayBufferError(f"{path}: already exists")
        path.parent.mkdir(parents=True, exist_ok=True)
        staging = path.with_name(f".{path.name}.creating-{uuid.uuid4().hex[:12]}")
        try:
            with zarr.config.set(_EVERY_CHUNK):
                root = zarr.open_group(store=str(staging), mode="w-", zarr_format=2)
                root.attrs.put({**dict(attrs), "format": STORE_FORMAT, DROPPED_ATTR: [], EVERY_CHUNK_ATTR: True})
                root.require_group("data")
                meta = root.require_group("meta")
                for name, dtype in {EPISODE_ENDS: "int64", **EPISODE_META}.items():
                    meta.create_array(name, shape=(0,), chunks=(_META_CHUNK,), dtype=dtype, compressors=_COMPRESSOR)
            os.rename(staging, path)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        with zarr.config.set(_EVERY_CHUNK):  # the handles take the setting when they are opened
            return cls(zarr.open_group(store=str(path), mode="r+"), path, Repair(False, 0, 0))

    @classmethod
    def open_append(cls, path: str | os.PathLike[str]) -> ReplayBufferWriter:
        """Open an existing fodmp store for appending, discarding the remains of an interrupted append."""
        path = Path(path)
        temp_files = 0
        if path.is_dir():
            for leftover in path.rglob("*.partial"):  # zarr's temporary files of a write cut short
                leftover.unlink()
                temp_files += 1
        root = _open_group(path, "r+")
        if root.attrs.get("format") != STORE_FORMAT:
            raise ReplayBufferError(f"{path}: not a store written by fodmp collect; cannot append to it")
        data, meta = _check_layout(root, path)
        missing = [name for name in EPISODE_META if name not in meta]
        if missing:
            raise ReplayBufferError(f"{path}: missing meta array(s) {', '.join(missing)}")
        ends_array = meta[EPISODE_ENDS]
        all_ends = np.asarray(ends_array[:], dtype=np.int64)
        n = committed_episodes(all_ends, _data_rows(dict(data.arrays())))
        rows = int(all_ends[n - 1]) if n else 0
        for name in EPISODE_META:
            if meta[name].shape[0] < n:
                raise ReplayBufferError(f"{path}: meta/{name} has {meta[name].shape[0]} entries for {n} episodes")
        discarded = 0
        for _, array in data.arrays():
            if array.shape[0] > rows:
                discarded = max(discarded, array.shape[0] - rows)
                array.resize((rows, *array.shape[1:]))
        for name in EPISODE_META:
            if meta[name].shape[0] > n:
                meta[name].resize((n,))
        torn = ends_array.shape[0] > n
        if torn:
            ends_array.resize((n,))
        with zarr.config.set(_EVERY_CHUNK):  # the handles take the setting when they are opened
            return cls(zarr.open_group(store=str(path), mode="r+"), path, Repair(torn, discarded, temp_files))

    # ------------------------------------------------------------------ state
    @property
    def attrs(self) -> dict[str, Any]:
        return copy.deepcopy(self._root.attrs.asdict())

    def update_attrs(self, values: Mapping[str, Any]) -> None:
        """Replace the named top-level attributes (one atomic write of ``.zattrs``)."""
        self._root.attrs.put({**self._root.attrs.asdict(), **dict(values)})

    @property
    def n_episodes(self) -> int:
        return len(self._ends)

    @property
    def n_steps(self) -> int:
        return int(self._ends[-1]) if len(self._ends) else 0

    @property
    def n_successes(self) -> int:
        return int(self._success.sum())

    @property
    def next_attempt(self) -> int:
        """The first attempt index not yet decided (stored or dropped)."""
        return self._next_attempt

    @property
    def n_dropped(self) -> int:
        return len(self._root.attrs.get(DROPPED_ATTR, []))

    # ------------------------------------------------------------------ writing
    def _validate(self, episode: Mapping[str, np.ndarray]) -> tuple[int, dict[str, np.ndarray]]:
        if not episode:
            raise ReplayBufferError("an episode needs at least one data array")
        arrays = {key: np.asarray(value) for key, value in episode.items()}
        lengths = {key: (a.shape[0] if a.ndim else 0) for key, a in arrays.items()}
        length = next(iter(lengths.values()))
        if length < 1 or any(n != length for n in lengths.values()):
            raise ReplayBufferError(f"episode arrays need one common, non-zero length, got {lengths}")
        stored = sorted(self._arrays)
        if self.n_episodes and stored != sorted(arrays):
            raise ReplayBufferError(f"episode keys {sorted(arrays)} differ from the store's data keys {stored}")
        out = {}
        for key, array in arrays.items():
            if array.dtype.kind not in "biuf":
                raise ReplayBufferError(f"data/{key}: dtype {array.dtype} is not numeric")
            if key in self._arrays:
                target = self._arrays[key]
                if tuple(target.shape[1:]) != array.shape[1:]:
                    raise ReplayBufferError(
                        f"data/{key}: per-step shape {array.shape[1:]} differs from the store's "
                        f"{tuple(target.shape[1:])}"
                    )
                if not np.can_cast(array.dtype, target.dtype, casting="same_kind"):
                    raise ReplayBufferError(f"data/{key}: dtype {array.dtype} cannot be stored as {target.dtype}")
                array = array.astype(target.dtype, copy=False)
            out[key] = array
        return length, out

    def append(
        self,
        episode: Mapping[str, np.ndarray],
        *,
        seed: int,
        success: bool,
        success_step: int,
        attempt: int,
    ) -> None:
        """Commit one episode; ``episode`` maps data keys to ``[T, ...]`` arrays of one length T."""
        if attempt < self._next_attempt:
            raise ReplayBufferError(f"attempt {attempt} was already decided (next is {self._next_attempt})")
        length, arrays = self._validate(episode)
        start, n = self.n_steps, self.n_episodes
        if n == 0:  # arrays left by an interrupted first append of other keys would never fill up
            for key in [key for key in self._arrays if key not in arrays]:
                del self._data[key]
                del self._arrays[key]
        for key, values in arrays.items():
            if key not in self._arrays:
                chunks = (_chunk_rows(values.shape[1:], values.dtype), *values.shape[1:])
                self._arrays[key] = self._data.create_array(
                    key,
                    shape=(0, *values.shape[1:]),
                    chunks=chunks,
                    dtype=values.dtype,
                    compressors=_COMPRESSOR,
                    config={"write_empty_chunks": True},
                )
            target = self._arrays[key]
            if target.shape[0] != start:  # leftovers of an uncommitted first append
                target.resize((start, *target.shape[1:]))
        # the commit protocol: data rows, then per-episode meta, then episode_ends
        for key, values in arrays.items():
            _grow(self._arrays[key], start, values)
        per_episode = {
            "episode_seed": seed,
            "episode_success": bool(success),
            "episode_success_step": success_step,
            "episode_attempt": attempt,
        }
        for name, value in per_episode.items():
            _grow(self._meta_arrays[name], n, np.asarray([value], dtype=EPISODE_META[name]))
        end = start + length
        _grow(self._meta_arrays[EPISODE_ENDS], n, np.asarray([end], dtype=np.int64))  # the commit point
        self._ends = np.append(self._ends, end)
        self._success = np.append(self._success, bool(success))
        self._next_attempt = attempt + 1

    def record_dropped(self, attempt: int, seed: int) -> None:
        """Note that ``attempt`` ran (with ``seed``) and was not stored, so a resume skips it."""
        if attempt < self._next_attempt:
            raise ReplayBufferError(f"attempt {attempt} was already decided (next is {self._next_attempt})")
        dropped = [*self._root.attrs.get(DROPPED_ATTR, []), [int(attempt), int(seed)]]
        self.update_attrs({DROPPED_ATTR: dropped})
        self._next_attempt = attempt + 1

    def reader(self) -> ReplayBuffer:
        return ReplayBuffer.open(self.path)
