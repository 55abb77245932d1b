"""Files and machines that fail: damaged datasets are refused naming the array (at open, at every read, and by
``fodmp dataset info --check``), outputs that cannot be written are refused before any work or fail with a one-line
message naming the path (earlier outputs intact), sizes that cannot fit in memory are refused before allocating,
one collect at a time writes a store, distill follows its teacher's dataset, and a taken port is named as such."""

from __future__ import annotations

import errno
import json
import shutil
import socket
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from fodmp_cli.artifacts import try_lock
from fodmp_cli.cli import main
from fodmp_cli.data.replay_buffer import EVERY_CHUNK_ATTR, ReplayBuffer, ReplayBufferWriter

REPO = Path(__file__).resolve().parents[1]
RECIPE = str(REPO / "recipes" / "metaworld-reach-tiny.yaml")


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(list(args))
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("hardening") / "data.zarr"
    assert main(["collect", RECIPE, "--out", str(path), "--quiet"]) == 0
    return path


@pytest.fixture(scope="module")
def teacher(store: Path) -> Path:
    run_dir = store.parent / "teacher"
    assert main(["train-teacher", RECIPE, "--data", str(store), "--out", str(run_dir), "--quiet",
                 "--set", "teacher.steps=2"]) == 0  # fmt: skip
    return run_dir


def first_chunk(store: Path, array: str) -> Path:
    return sorted(p for p in (store / array).iterdir() if not p.name.startswith("."))[0]


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def randomize(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).bytes(path.stat().st_size))


def edit_zarray(store: Path, array: str, **changes: object) -> None:
    meta_file = store / array / ".zarray"
    meta_file.write_text(json.dumps({**json.loads(meta_file.read_text()), **changes}))


DAMAGE: dict[str, tuple[str, Callable[[Path], None]]] = {
    "truncated chunk": ("data/action", lambda s: truncate(first_chunk(s, "data/action"))),
    "random chunk": ("data/obs", lambda s: randomize(first_chunk(s, "data/obs"))),
    "wrong dtype": ("data/action", lambda s: edit_zarray(s, "data/action", dtype="<f8")),
    "string dtype": ("data/ee_pos", lambda s: edit_zarray(s, "data/ee_pos", dtype="|S3")),
    "invalid .zarray": ("data/obs", lambda s: (s / "data" / "obs" / ".zarray").write_text("{not json")),
    "deleted obs chunk": ("data/obs", lambda s: first_chunk(s, "data/obs").unlink()),
    "deleted ends chunk": ("meta/episode_ends", lambda s: first_chunk(s, "meta/episode_ends").unlink()),
    "deleted attempt chunk": ("meta/episode_attempt", lambda s: first_chunk(s, "meta/episode_attempt").unlink()),
    "invalid .zattrs": (".zattrs", lambda s: (s / ".zattrs").write_text("[1, 2")),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_a_damaged_store_is_refused_naming_the_array(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    array, apply = DAMAGE[damage]
    copy = tmp_path / "damaged.zarr"
    shutil.copytree(store, copy)
    apply(copy)
    for command in (
        ["dataset", "info", "--check", str(copy)],
        ["dataset", "info", str(copy)],
        ["train-teacher", RECIPE, "--data", str(copy), "--out", str(tmp_path / "t"), "-q", "--set", "teacher.steps=2"],
    ):
        code, _, err = run(capsys, *command)
        assert code == 2 and array in err and str(copy) in err, (command[:2], err)
    assert not (tmp_path / "t").exists()


def test_a_sound_store_passes_the_check_and_writes_every_chunk(store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, "dataset", "info", "--check", "--json", str(store))
    assert code == 0, err
    integrity = json.loads(out)["integrity"]
    assert integrity["missing_chunks_detectable"] and integrity["chunks_decoded"] >= integrity["arrays"] == 12
    # A chunk holding only the fill value (the first attempt's index, 0) is on disk too: its absence is damage.
    assert ReplayBuffer.open(store).attrs[EVERY_CHUNK_ATTR] and first_chunk(store, "meta/episode_attempt").exists()


def test_a_store_resumed_by_the_writer_keeps_writing_every_chunk(tmp_path: Path) -> None:
    path = tmp_path / "s.zarr"
    ReplayBufferWriter.create(path, {}).append({"x": np.zeros((3, 2))}, seed=0, success=True, success_step=0, attempt=0)
    ReplayBufferWriter.open_append(path).append(
        {"x": np.zeros((2, 2))}, seed=1, success=False, success_step=-1, attempt=1
    )
    assert (path / "data" / "x" / "0.0").exists() and ReplayBuffer.open(path).verify()["chunks_decoded"] == 6


# ---------------------------------------------------------------------------------------------- outputs


@pytest.fixture
def a_file(tmp_path: Path) -> Path:
    path = tmp_path / "a-file"
    path.write_text("a regular file\n")
    return path


def output_commands(store: Path, teacher: Path, base: Path) -> list[list[str]]:
    out = base / "fodmp-out"
    return [
        ["collect", RECIPE, "--episodes", "1", "--out", f"{out}.zarr", "-q"],
        ["train-teacher", RECIPE, "--data", str(store), "--out", str(out), "-q"],
        ["distill", RECIPE, "--teacher", str(teacher), "--data", str(store), "--out", str(out), "-q"],
        ["export", "safetensors", str(teacher), "-o", f"{out}.safetensors"],
        ["dataset", "render", str(store), "-o", f"{out}.gif", "-q"],
        ["eval", str(teacher), "--episodes", "1", "--out", f"{out}.json"],
        ["eval", str(teacher), "--episodes", "1", "--record-inputs", f"{out}.safetensors"],
    ]


@pytest.mark.parametrize("where", ["/proc", "under a regular file"])
def test_outputs_that_can_never_be_written_are_refused_before_any_work(
    store: Path, teacher: Path, a_file: Path, capsys: pytest.CaptureFixture[str], where: str
) -> None:
    base = Path("/proc") if where == "/proc" else a_file
    for command in output_commands(store, teacher, base):
        code, _, err = run(capsys, *command)
        assert code == 2 and f"{base}/fodmp-out" in err and str(base) in err, (command[0], err)


def no_space(*_: object, **__: object) -> None:
    raise OSError(errno.ENOSPC, "No space left on device", "/full/.model.safetensors.tmp")


def test_a_full_disk_fails_with_one_line_and_leaves_the_earlier_file(
    teacher: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "model.safetensors"
    assert main(["export", "safetensors", str(teacher), "-o", str(out)]) == 0
    before = out.read_bytes()
    monkeypatch.setattr("fodmp_cli.runtime.policy_file.atomic_save_safetensors", no_space)
    code, _, err = run(capsys, "export", "safetensors", str(teacher), "-o", str(out))
    assert code == 1 and f"{out}: cannot write the model file: No space left on device" in err
    assert len(err.strip().splitlines()) == 1 and out.read_bytes() == before


def test_a_collect_that_runs_out_of_space_fails_with_the_store_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(ReplayBufferWriter, "append", no_space)
    path = tmp_path / "data.zarr"
    code, _, err = run(capsys, "collect", RECIPE, "--episodes", "1", "--out", str(path), "-q")
    assert code == 1 and f"{path}: cannot write the dataset: No space left on device" in err


# ---------------------------------------------------------------------------------------------- memory

MEMORY_CASES = [
    ("teacher.network.width=1000000000", "training teacher.network (mlp, width 1000000000"),
    ("teacher.network.depth=10000000", "depth 10000000) at teacher.batch_size"),
    ("teacher.batch_size=1000000000", "at teacher.batch_size 1000000000 would need about"),
    ("horizon.pred=1000000", "horizon.pred 1000000: longer than the longest episode"),
]


@pytest.mark.parametrize(("setting", "message"), MEMORY_CASES, ids=[c[0] for c in MEMORY_CASES])
def test_sizes_that_cannot_fit_are_refused_before_allocating(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], setting: str, message: str
) -> None:
    command = ["train-teacher", RECIPE, "--data", str(store), "--out", str(tmp_path / "t"), "-q", "--set", setting]
    code, _, err = run(capsys, *command)
    assert code == 2 and message in err, err
    assert "GiB" in err or "horizon.pred" in setting


def test_a_student_batch_that_cannot_fit_is_refused(
    store: Path, teacher: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run(capsys, "distill", RECIPE, "--teacher", str(teacher), "--data", str(store), "--out",
                       str(tmp_path / "s"), "-q", "--set", "distill.batch_size=1000000000")  # fmt: skip
    assert code == 2 and "at distill.batch_size 1000000000 would need about" in err


# ---------------------------------------------------------------------------------------------- one writer, one dataset


def test_a_store_being_written_is_refused_to_a_second_collect(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "data.zarr"
    shutil.copytree(store, copy)
    with try_lock(tmp_path / ".data.zarr.lock"):  # what a running collect holds
        for extra in (["--resume"], []):
            code, _, err = run(capsys, "collect", RECIPE, "--episodes", "5", "--out", str(copy), "-q", *extra)
            assert code == 1 and "another fodmp collect is writing this store" in err, err
    assert ReplayBuffer.open(copy).n_episodes == ReplayBuffer.open(store).n_episodes


def test_distill_with_a_teacher_uses_the_dataset_it_was_trained_on(
    teacher: Path, store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)  # the recipe's default data path does not exist here
    code, out, err = run(capsys, "distill", RECIPE, "--teacher", str(teacher), "--out", "s", "--json",
                         "--set", "distill.steps=2", "-q")  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["dataset"] == str(store.resolve())


def test_a_taken_port_is_named_without_zenohs_source_paths(teacher: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    holder = zenoh.open(config)
    try:
        code, _, err = run(capsys, "serve", str(teacher), "--zenoh", "--listen", endpoint, "--quiet")
    finally:
        holder.close()
    assert code == 1 and endpoint in err and "already in use" in err and ".rs:" not in err, err
