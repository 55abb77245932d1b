"""The zarr replay buffer: round trips, the commit protocol after interrupted appends, DP's layout."""

from __future__ import annotations

import json
from pathlib import Path

import numcodecs
import numpy as np
import pytest
import zarr

from fodmp_cli.data import episode_codec
from fodmp_cli.data.replay_buffer import (
    STORE_FORMAT,
    ReplayBuffer,
    ReplayBufferError,
    ReplayBufferWriter,
    committed_episodes,
)
from fodmp_cli.data.seeds import SEED_MODULUS, episode_seed


def make_episode(length: int, offset: float = 0.0) -> dict[str, np.ndarray]:
    steps = np.arange(length, dtype=np.float64)[:, None] + offset
    return {
        "action": (steps * np.array([1.0, -1.0])).astype(np.float32),
        "state": steps * np.ones(5),
        "keypoint": np.broadcast_to(steps[:, :, None], (length, 9, 2)).astype(np.float32),
    }


def write_store(path: Path, lengths: list[int]) -> list[dict[str, np.ndarray]]:
    writer = ReplayBufferWriter.create(path, {"env": {"name": "toy", "config": {"a": 1}}})
    episodes = []
    for index, length in enumerate(lengths):
        episode = make_episode(length, offset=100.0 * index)
        writer.append(episode, seed=10 + index, success=index % 2 == 0, success_step=length - 1, attempt=index)
        episodes.append(episode)
    return episodes


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "store.zarr"
    episodes = write_store(path, [3, 5, 4])
    buffer = ReplayBuffer.open(path)
    assert buffer.layout == "fodmp"
    assert buffer.n_episodes == 3 and buffer.n_steps == 12
    assert buffer.episode_ends.tolist() == [3, 8, 12]
    assert buffer.episode_lengths.tolist() == [3, 5, 4]
    assert buffer.keys == ["action", "keypoint", "state"]
    assert buffer.shapes == {"action": (2,), "keypoint": (9, 2), "state": (5,)}
    assert buffer.dtypes["action"] == np.float32 and buffer.dtypes["state"] == np.float64
    for index, expected in enumerate(episodes):
        got = buffer.episode(index)
        assert sorted(got) == buffer.keys
        for key in expected:
            np.testing.assert_array_equal(got[key], expected[key])
            assert got[key].dtype == expected[key].dtype
    np.testing.assert_array_equal(buffer.episode(-1)["state"], episodes[2]["state"])
    np.testing.assert_array_equal(buffer.array("action"), np.concatenate([e["action"] for e in episodes]))
    assert buffer.episode_seeds.tolist() == [10, 11, 12]
    assert buffer.episode_success.tolist() == [True, False, True]
    assert buffer.meta("episode_success_step").tolist() == [2, 4, 3]
    assert buffer.meta("episode_attempt").tolist() == [0, 1, 2]
    assert buffer.meta("no_such_meta") is None
    attrs = buffer.attrs
    assert attrs["format"] == STORE_FORMAT and attrs["env"] == {"name": "toy", "config": {"a": 1}}


def test_store_is_zarr_format_2_with_dp_compatible_codecs(tmp_path: Path) -> None:
    """Diffusion Policy's tools use zarr 2: they need .zgroup/.zarray metadata and numcodecs codecs."""
    path = tmp_path / "store.zarr"
    write_store(path, [4])
    assert (path / ".zgroup").is_file() and (path / "data" / ".zgroup").is_file()
    for array in ("data/action", "data/keypoint", "meta/episode_ends", "meta/episode_seed"):
        meta = json.loads((path / array / ".zarray").read_text())
        assert meta["zarr_format"] == 2
        assert meta["compressor"]["id"] == "blosc"
    assert not (path / "zarr.json").exists()
    np.testing.assert_array_equal(zarr.open_array(str(path / "meta/episode_ends"), zarr_format=2)[:], [4])


def test_index_out_of_range(tmp_path: Path) -> None:
    write_store(tmp_path / "s.zarr", [2, 2])
    buffer = ReplayBuffer.open(tmp_path / "s.zarr")
    with pytest.raises(IndexError, match=r"episode 2 out of range.*has 2 episodes"):
        buffer.episode(2)
    with pytest.raises(KeyError, match="no data/nope"):
        buffer.array("nope")


def test_rows_past_the_last_episode_end_are_ignored_then_truncated(tmp_path: Path) -> None:
    """A process killed after writing some data rows but before committing episode_ends."""
    path = tmp_path / "s.zarr"
    episodes = write_store(path, [3, 4])
    root = zarr.open_group(str(path), mode="r+")
    for key in ("action", "state"):  # keypoint never got its rows: the kill came in between
        array = root["data"][key]
        array.resize((array.shape[0] + 6, *array.shape[1:]))
        array[7:] = 999
    seeds = root["meta"]["episode_seed"]
    seeds.resize((3,))
    seeds[2] = 777

    buffer = ReplayBuffer.open(path)
    assert buffer.n_episodes == 2 and buffer.n_steps == 7
    assert buffer.array("state").shape == (7, 5) and not np.any(buffer.array("state") == 999)
    assert buffer.episode_seeds.tolist() == [10, 11]

    writer = ReplayBufferWriter.open_append(path)
    assert writer.repair.discarded_rows == 6 and not writer.repair.torn_episode
    assert writer.n_episodes == 2 and writer.next_attempt == 2
    root = zarr.open_group(str(path), mode="r")
    assert root["data"]["state"].shape[0] == 7 and root["meta"]["episode_seed"].shape == (2,)
    new = make_episode(2, offset=-50.0)
    writer.append(new, seed=99, success=True, success_step=1, attempt=2)
    buffer = ReplayBuffer.open(path)
    assert buffer.n_episodes == 3 and buffer.episode_ends.tolist() == [3, 7, 9]
    for key in new:
        np.testing.assert_array_equal(buffer.episode(2)[key], new[key])
        np.testing.assert_array_equal(buffer.episode(1)[key], episodes[1][key])
    assert buffer.episode_seeds.tolist() == [10, 11, 99]


def test_grown_but_unwritten_episode_end_is_a_torn_append(tmp_path: Path) -> None:
    """Killed between growing meta/episode_ends and writing its value: the entry reads as 0."""
    path = tmp_path / "s.zarr"
    write_store(path, [3, 4])
    root = zarr.open_group(str(path), mode="r+")
    for _key, array in root["data"].arrays():
        array.resize((array.shape[0] + 2, *array.shape[1:]))
        array[7:] = 5
    for name, array in root["meta"].arrays():
        array.resize((3,))
        if name != "episode_ends":
            array[2] = 1
    assert root["meta"]["episode_ends"][:].tolist() == [3, 7, 0]

    assert ReplayBuffer.open(path).n_episodes == 2
    writer = ReplayBufferWriter.open_append(path)
    assert writer.repair.torn_episode and writer.repair.discarded_rows == 2
    writer.append(make_episode(5), seed=1, success=True, success_step=0, attempt=2)
    assert ReplayBuffer.open(path).episode_ends.tolist() == [3, 7, 12]


def test_interrupted_first_append_of_other_keys_is_replaced(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    ReplayBufferWriter.create(path, {})
    root = zarr.open_group(str(path), mode="r+")
    root["data"].create_array("stale", shape=(4, 3), dtype="float32")  # rows, but never committed
    writer = ReplayBufferWriter.open_append(path)
    assert writer.repair.discarded_rows == 4
    writer.append(make_episode(2), seed=0, success=True, success_step=1, attempt=0)
    buffer = ReplayBuffer.open(path)
    assert buffer.keys == ["action", "keypoint", "state"] and buffer.n_episodes == 1


def test_leftover_temporary_files_are_removed(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    write_store(path, [3])
    leftover = path / "data" / "state" / "0.0a1b2c3d.partial"
    leftover.write_bytes(b"half a chunk")
    writer = ReplayBufferWriter.open_append(path)
    assert writer.repair.temp_files == 1 and not leftover.exists()
    assert not writer.repair.torn_episode and writer.repair.discarded_rows == 0


def test_committed_episodes_rule() -> None:
    assert committed_episodes(np.array([], dtype=np.int64)) == 0
    assert committed_episodes(np.array([3, 7, 9])) == 3
    assert committed_episodes(np.array([3, 7, 0])) == 2
    assert committed_episodes(np.array([0])) == 0
    assert committed_episodes(np.array([3, 7, 9]), data_rows=8) == 2
    with pytest.raises(ReplayBufferError, match="not strictly increasing"):
        committed_episodes(np.array([3, 2, 9]))
    with pytest.raises(ReplayBufferError, match="hold only 5 steps"):
        committed_episodes(np.array([3, 7, 9]), data_rows=5)


def write_dp_pusht_store(path: Path, lengths: list[int]) -> np.ndarray:
    """A store as Diffusion Policy's Push-T data ships: zarr v2, Blosc, no attributes, no fodmp meta."""
    n = sum(lengths)
    rng = np.random.default_rng(0)
    state = rng.uniform(0, 512, (n, 5)).astype(np.float32)
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    codec = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)
    data = root.require_group("data")
    for key, value in {
        "state": state,
        "keypoint": rng.uniform(0, 512, (n, 9, 2)).astype(np.float32),
        "action": state[:, :2].copy(),
        "n_contacts": rng.integers(0, 3, (n, 1)).astype(np.float32),
    }.items():
        array = data.create_array(
            key, shape=value.shape, chunks=(100, *value.shape[1:]), dtype=value.dtype, compressors=codec
        )
        array[:] = value
    ends = root.require_group("meta").create_array(
        "episode_ends", shape=(len(lengths),), dtype="int64", compressors=codec
    )
    ends[:] = np.cumsum(lengths)
    return state


def test_reads_diffusion_policy_pusht_layout(tmp_path: Path) -> None:
    path = tmp_path / "pusht_cchi_v7_replay.zarr"
    state = write_dp_pusht_store(path, [4, 6, 5])
    buffer = ReplayBuffer.open(path)
    assert buffer.layout == "diffusion_policy"
    assert buffer.keys == ["action", "keypoint", "n_contacts", "state"]
    assert buffer.shapes["keypoint"] == (9, 2)
    assert buffer.n_episodes == 3 and buffer.n_steps == 15
    np.testing.assert_array_equal(buffer.episode(1)["state"], state[4:10])
    assert buffer.episode_seeds is None and buffer.episode_success is None
    assert buffer.dropped_attempts() == [] and buffer.attrs == {}
    with pytest.raises(ReplayBufferError, match="not a store written by fodmp"):
        ReplayBufferWriter.open_append(path)


def test_open_errors(tmp_path: Path) -> None:
    with pytest.raises(ReplayBufferError, match="no such dataset"):
        ReplayBuffer.open(tmp_path / "missing.zarr")
    (tmp_path / "file.zarr").write_text("x")
    with pytest.raises(ReplayBufferError, match="is a file"):
        ReplayBuffer.open(tmp_path / "file.zarr")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReplayBufferError, match="not a zarr group"):
        ReplayBuffer.open(tmp_path / "empty")
    root = zarr.open_group(str(tmp_path / "nometa.zarr"), mode="w", zarr_format=2)
    root.require_group("data")
    root.require_group("meta")
    with pytest.raises(ReplayBufferError, match="missing meta/episode_ends"):
        ReplayBuffer.open(tmp_path / "nometa.zarr")


def test_create_is_atomic_and_refuses_existing(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "s.zarr"
    ReplayBufferWriter.create(path, {})
    assert sorted(p.name for p in path.parent.iterdir()) == ["s.zarr"]  # no staging folder left behind
    with pytest.raises(ReplayBufferError, match="already exists"):
        ReplayBufferWriter.create(path, {})
    buffer = ReplayBuffer.open(path)
    assert buffer.n_episodes == 0 and buffer.n_steps == 0 and buffer.keys == []


def test_append_validation(tmp_path: Path) -> None:
    writer = ReplayBufferWriter.create(tmp_path / "s.zarr", {})
    episode = make_episode(3)
    with pytest.raises(ReplayBufferError, match="one common, non-zero length"):
        writer.append({"a": np.zeros((2, 1)), "b": np.zeros((3, 1))}, seed=0, success=True, success_step=0, attempt=0)
    writer.append(episode, seed=0, success=True, success_step=0, attempt=0)
    with pytest.raises(ReplayBufferError, match="differ from the store's data keys"):
        writer.append({"action": episode["action"]}, seed=1, success=True, success_step=0, attempt=1)
    with pytest.raises(ReplayBufferError, match="per-step shape"):
        writer.append({**episode, "state": np.zeros((3, 4))}, seed=1, success=True, success_step=0, attempt=1)
    with pytest.raises(ReplayBufferError, match="is not numeric"):
        writer.append(
            {**episode, "action": np.zeros((3, 2), dtype=complex)}, seed=1, success=True, success_step=0, attempt=1
        )
    with pytest.raises(ReplayBufferError, match="already decided"):
        writer.append(episode, seed=1, success=True, success_step=0, attempt=0)
    writer.record_dropped(1, 1234)
    assert writer.next_attempt == 2 and writer.n_dropped == 1
    with pytest.raises(ReplayBufferError, match="already decided"):
        writer.record_dropped(1, 1234)
    assert ReplayBuffer.open(tmp_path / "s.zarr").dropped_attempts() == [(1, 1234)]
    assert ReplayBufferWriter.open_append(tmp_path / "s.zarr").next_attempt == 2

    counts = ReplayBufferWriter.create(tmp_path / "counts.zarr", {})
    counts.append({"n": np.arange(3)}, seed=0, success=True, success_step=0, attempt=0)
    with pytest.raises(ReplayBufferError, match="float64 cannot be stored as int64"):
        counts.append({"n": np.zeros(2)}, seed=1, success=True, success_step=0, attempt=1)


def test_episode_seeds_are_deterministic_distinct_and_below_eval_seeds() -> None:
    seeds = [episode_seed(0, i) for i in range(5000)]
    assert seeds == [episode_seed(0, i) for i in range(5000)]
    assert len(set(seeds)) == len(seeds)
    assert all(0 <= s < 1_000_000 for s in seeds)
    other = [episode_seed(1, i) for i in range(5000)]
    assert len(set(seeds) & set(other)) < 100  # different recipe seeds: essentially different episodes
    with pytest.raises(ValueError, match="attempt index"):
        episode_seed(0, SEED_MODULUS)
    with pytest.raises(ValueError, match="recipe seed"):
        episode_seed(-1, 0)


def test_episode_codec_round_trip() -> None:
    arrays = {
        "f32": np.arange(6, dtype=np.float32).reshape(3, 2),
        "f64": np.linspace(0, 1, 7),
        "flag": np.array([True, False]),
        "i16": np.array(-3, dtype=np.int16),
        "empty": np.zeros((0, 4)),
    }
    message = episode_codec.encode({"attempt": 3, "seed": 42, "note": None}, arrays)
    fields, decoded = episode_codec.decode(message)
    assert fields == {"attempt": 3, "seed": 42, "note": None}
    assert list(decoded) == list(arrays)
    for key, value in arrays.items():
        assert decoded[key].dtype == value.dtype and decoded[key].shape == value.shape
        np.testing.assert_array_equal(decoded[key], value)
    with pytest.raises(ValueError, match="truncated"):
        episode_codec.decode(message[:-3])
    with pytest.raises(ValueError, match="dtype object"):
        episode_codec.encode({}, {"bad": np.array([{}], dtype=object)})
