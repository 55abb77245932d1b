"""``fodmp dataset info`` and ``fodmp dataset render`` on toy-env stores and Diffusion Policy's layout."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import imageio.v2 as iio2
import imageio.v3 as iio
import numcodecs
import numpy as np
import pytest
import yaml
import zarr

from fodmp_cli.cli import main
from fodmp_cli.data.replay_buffer import ReplayBuffer
from fodmp_cli.recipe import load_recipe
from fodmp_cli.stages.collect import collect

TOY_PLUGIN = Path(__file__).resolve().parent / "fixtures" / "toy_env_plugin"
FODMP = str(Path(sys.executable).with_name("fodmp"))


@pytest.fixture
def toy_store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A 3-episode store collected with the toy env plugin (on sys.path for this test)."""
    monkeypatch.syspath_prepend(str(TOY_PLUGIN))
    recipe = {
        "name": "toy",
        "env": {"name": "toyreach"},
        "decoder": {"name": "chunk"},
        "data": {"path": str(tmp_path / "toy.zarr"), "episodes": 3},
    }
    (tmp_path / "toy.yaml").write_text(yaml.safe_dump(recipe))
    collect(load_recipe(tmp_path / "toy.yaml"), quiet=True)
    return tmp_path / "toy.zarr"


def write_dp_store(path: Path, keys: dict[str, tuple[int, ...]], lengths: list[int]) -> None:
    """Diffusion Policy's layout: zarr v2, Blosc, data/<key>, meta/episode_ends, no attributes."""
    rng = np.random.default_rng(1)
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    codec = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)
    n = sum(lengths)
    for key, shape in keys.items():
        value = rng.uniform(100, 400, (n, *shape)).astype(np.float32)
        array = root.require_group("data").create_array(key, shape=value.shape, dtype=value.dtype, compressors=codec)
        array[:] = value
    ends = root.require_group("meta").create_array("episode_ends", shape=(len(lengths),), dtype="int64")
    ends[:] = np.cumsum(lengths)


def info_json(path: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    assert main(["dataset", "info", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_info_json(toy_store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    info = info_json(toy_store, capsys)
    buffer = ReplayBuffer.open(toy_store)
    assert info["layout"] == "fodmp"
    assert info["episodes"] == 3 and info["steps"] == buffer.n_steps
    lengths = buffer.episode_lengths
    assert info["episode_length"] == {
        "min": int(lengths.min()),
        "mean": float(lengths.mean()),
        "max": int(lengths.max()),
    }
    assert info["success"] == {"count": 3, "rate": 1.0}
    assert info["dropped_attempts"] == 0
    assert sorted(info["keys"]) == ["action", "pos", "state", "target"]
    state = buffer.array("state")
    stats = info["keys"]["state"]
    assert stats["shape"] == [4] and stats["dtype"] == "float32" and stats["nonfinite"] == 0
    assert stats["min"] == pytest.approx(float(state.min())) and stats["max"] == pytest.approx(float(state.max()))
    np.testing.assert_allclose(stats["column_min"], state.min(axis=0), rtol=1e-6)
    np.testing.assert_allclose(stats["column_max"], state.max(axis=0), rtol=1e-6)
    assert info["env"]["name"] == "toyreach" and info["env"]["config"]["speed"] == 0.25
    assert info["attrs"]["collect"]["episodes"] == 3 and "dropped_attempts" not in info["attrs"]
    assert "episode_seed" in info["meta_keys"]


def test_info_text(toy_store: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", "info", str(toy_store)]) == 0
    text = capsys.readouterr().out
    assert "episodes  3" in text and "success   3/3 (100.0%)" in text
    assert "data/state" in text and "toyreach" in text


def test_info_on_diffusion_policy_layout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "dp.zarr"
    write_dp_store(path, {"state": (5,), "keypoint": (9, 2), "action": (2,), "img": (8, 8, 3)}, [3, 4])
    info = info_json(path, capsys)
    assert info["layout"] == "diffusion_policy" and info["episodes"] == 2 and info["steps"] == 7
    assert info["success"] is None and info["env"] is None and info["dropped_attempts"] is None
    assert info["keys"]["keypoint"]["shape"] == [9, 2] and "column_min" not in info["keys"]["keypoint"]
    assert 100 <= info["keys"]["img"]["min"] <= info["keys"]["img"]["max"] <= 400


def test_info_bad_paths_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", "info", str(tmp_path / "missing.zarr")]) == 2
    assert "no such dataset" in capsys.readouterr().err
    (tmp_path / "plain").mkdir()
    assert main(["dataset", "info", str(tmp_path / "plain")]) == 2
    assert "not a zarr group" in capsys.readouterr().err


def test_render_gif(toy_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "videos" / "episode1.gif"
    assert main(["dataset", "render", str(toy_store), "--episode", "1", "-o", str(out), "--size", "64", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    frames = iio.imread(out, index=None)
    length = int(ReplayBuffer.open(toy_store).episode_lengths[1])
    assert frames.shape == (length, 64, 64, 3)
    assert result["frames"] == length and result["fps"] == pytest.approx(10.0)  # 1 / control_dt
    assert sorted(p.name for p in out.parent.iterdir()) == ["episode1.gif"]  # no partial file left
    # the toy plugin draws the agent in blue where state says it is: frames differ as it moves
    assert not np.array_equal(frames[0], frames[-1])


def test_render_mp4(toy_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "episode0.mp4"
    assert main(["dataset", "render", str(toy_store), "-o", str(out), "--size", "64", "--fps", "5", "--quiet"]) == 0
    reader = iio2.get_reader(out, format="FFMPEG")
    try:
        assert reader.count_frames() == int(ReplayBuffer.open(toy_store).episode_lengths[0])
        assert reader.get_meta_data()["fps"] == pytest.approx(5.0)
    finally:
        reader.close()


def test_render_bad_input_exit_2(toy_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gif = str(tmp_path / "x.gif")
    assert main(["dataset", "render", str(toy_store), "--episode", "3", "-o", gif]) == 2
    assert "--episode 3: out of range" in capsys.readouterr().err
    assert main(["dataset", "render", str(toy_store), "--episode", "-1", "-o", gif]) == 2
    assert main(["dataset", "render", str(toy_store), "-o", str(tmp_path / "x.avi")]) == 2
    assert "unknown video type '.avi'" in capsys.readouterr().err
    assert main(["dataset", "render", str(toy_store)]) == 2
    assert "--out/-o: required" in capsys.readouterr().err
    assert main(["dataset", "render", str(tmp_path / "missing.zarr"), "-o", gif]) == 2
    assert "no such dataset" in capsys.readouterr().err
    assert main(["dataset", "render", str(toy_store), "-o", str(tmp_path / "x.mp4"), "--size", "65"]) == 2
    assert not Path(gif).exists()


def test_render_store_of_unknown_env_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "dp.zarr"
    write_dp_store(path, {"obs": (3,), "action": (2,)}, [2])
    assert main(["dataset", "render", str(path), "-o", str(tmp_path / "x.gif")]) == 2
    assert "cannot tell which env recorded it" in capsys.readouterr().err


def test_render_diffusion_policy_pusht_store_as_pusht(tmp_path: Path) -> None:
    from fodmp_cli import registry

    if "pusht" not in registry.names("env"):
        pytest.skip("the pusht env plugin is not installed")
    path = tmp_path / "dp.zarr"
    write_dp_store(path, {"state": (5,), "keypoint": (9, 2), "action": (2,)}, [3, 4])
    out = tmp_path / "pusht.gif"
    assert main(["dataset", "render", str(path), "--episode", "1", "-o", str(out), "--size", "96", "--quiet"]) == 0
    assert iio.imread(out, index=None).shape == (4, 96, 96, 3)


def test_cli_bad_input_prints_no_traceback(tmp_path: Path) -> None:
    done = subprocess.run(
        [FODMP, "dataset", "info", str(tmp_path / "missing.zarr")],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ},
    )
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.startswith("error: ") and "Traceback" not in done.stderr
