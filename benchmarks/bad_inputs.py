"""Bad inputs tried as an outside tester would: through the ``fodmp`` command line (one subprocess per case) and,
for the policy node, over loopback zenoh with frames written from docs/wire-format.md alone (``struct`` and ``json``,
no fodmp code on the client side). Each case names the promise it checks:

- bad input exits 2 with a message naming the file, field or flag, never a traceback, and never hangs;
- a run-time failure exits 1 (or 2 for a path that can never work) with a one-line message naming the path;
- a malformed request gets exactly one error reply and the node goes on planning good ones.

    python benchmarks/bad_inputs.py --out benchmarks/results/bad-inputs.json [--only yaml,frames] [--work DIR]

The fixtures (a tiny MetaWorld reach dataset, teacher and student, ~30 s) are built in ``--work`` (a temporary
directory by default). ``cases`` is the number tried, ``behaving`` the number that kept their promise; every failed
case is listed with what it did. Cases that need something this machine lacks (a tmpfs mount for a full disk) are
``skipped`` and counted apart.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file, save_file

sys.path.insert(0, str(Path(__file__).parent))  # siblings: serve.py, wire_client.py
from serve import free_port, tiny_student
from wire_client import client_config, frame, parse

REPO = Path(__file__).resolve().parents[1]
RECIPE = REPO / "recipes" / "metaworld-reach-tiny.yaml"
NAME = "metaworld-reach-tiny"
ENV = {**os.environ, "MUJOCO_GL": "egl", "SDL_VIDEODRIVER": "dummy"}
TRACEBACK = "Traceback (most recent call last)"


@dataclass
class Case:
    group: str
    name: str
    argv: list[str]
    codes: tuple[int, ...] = (2,)
    #: every one of these (case-insensitive) must appear in stderr
    mention: tuple[str, ...] = ()
    timeout: float = 60.0
    #: extra promise checked after the command: returns a reason it failed, or None
    after: Callable[[], str | None] | None = None
    #: for ``fodmp serve``: the command must exit by itself, never reach "listening on"
    refuses_to_serve: bool = False


@dataclass
class Outcome:
    group: str
    name: str
    ok: bool
    rc: int | None
    seconds: float
    why: str = ""
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1][:300] if lines else ""


def run_case(case: Case, cwd: Path) -> Outcome:
    cmd = [sys.executable, "-m", "fodmp_cli", *case.argv]
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=cwd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    served = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if "listening on" in line:
                served.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    timed_out = False
    deadline = start + case.timeout
    while proc.poll() is None:
        if time.monotonic() > deadline or (case.refuses_to_serve and served.is_set()):
            timed_out = not served.is_set()
            proc.kill()
            break
        time.sleep(0.05)
    proc.wait()
    reader.join(timeout=5)
    seconds = time.monotonic() - start
    err = "".join(lines)
    outcome = Outcome(case.group, case.name, False, proc.returncode, round(seconds, 2), message=last_line(err))
    if timed_out:
        outcome.why = f"no exit within {case.timeout:.0f} s"
    elif served.is_set():
        outcome.why = "served the file"
    elif TRACEBACK in err:
        outcome.why = "traceback"
    elif proc.returncode not in case.codes:
        outcome.why = f"exit {proc.returncode}, expected {'/'.join(map(str, case.codes))}"
    else:
        missing = [m for m in case.mention if m.lower() not in err.lower()]
        problem = case.after() if case.after is not None else None
        if missing:
            outcome.why = f"message does not mention {missing}"
        elif problem:
            outcome.why = problem
        else:
            outcome.ok = True
    return outcome


# ---------------------------------------------------------------------------------------------- fixtures


def cli(cwd: Path, *args: str, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "fodmp_cli", *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout
    )
    if check and proc.returncode:
        raise RuntimeError(f"fodmp {' '.join(args)} failed: {proc.stderr[-2000:]}")
    return proc


def build_fixtures(work: Path) -> dict[str, Path]:
    runs = work / "runs" / NAME
    if not (runs / "student" / "policy.safetensors").exists():
        tiny_student(work)
    model = work / "model.safetensors"
    if not model.exists():
        cli(work, "export", "safetensors", str(runs / "student"), "-o", str(model))
    (work / "a-file").write_text("a regular file, not a directory\n")
    return {"data": runs / "data.zarr", "teacher": runs / "teacher", "student": runs / "student", "model": model}


# ---------------------------------------------------------------------------------------------- recipes


def yaml_cases(work: Path) -> list[Case]:
    d = work / "yaml"
    d.mkdir(exist_ok=True)
    files: dict[str, str] = {}
    levels = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    for i, name in enumerate("bcdefghi"):
        prev = "a" if i == 0 else "bcdefghi"[i - 1]
        levels.append(f"{name}: &{name} [{', '.join(['*' + prev] * 9)}]")
    files["alias_bomb_9x9"] = "\n".join(levels) + "\nname: bomb\nenv: {name: metaworld}\n"
    files["alias_bomb_9x6"] = "\n".join(levels[:6]) + "\nname: bomb\nenv: {name: metaworld}\n"
    # the bomb inside a field, so validation and the error message meet its expansion (the issue's 495 bytes)
    files["alias_bomb_in_a_field"] = "\n".join(levels) + "\nname: bomb\nenv: {name: metaworld}\nteacher: *i\n"
    files["self_alias"] = "name: &n [*n]\nenv: {name: metaworld}\n"
    files["self_alias_map"] = "env: &e {name: metaworld, inner: *e}\nname: x\n"
    files["deep_flow_list_20000"] = "name: x\nenv: {name: metaworld}\nteacher: " + "[" * 20000 + "]" * 20000 + "\n"
    files["deep_flow_map_20000"] = "name: x\nenv: {name: metaworld}\nteacher: " + "{a: " * 20000 + "1" + "}" * 20000
    files["deep_block_map_600"] = "name: x\nenv: {name: metaworld}\n" + "".join(
        "  " * i + f"k{i}:\n" for i in range(600)
    )
    files["not_utf8"] = "name: \udcff\n"
    files["huge_5mb"] = "name: x\nenv: {name: metaworld}\n" + ("# padding padding padding padding\n" * 160_000)
    files["python_tag"] = "name: !!python/object/apply:os.system ['true']\nenv: {name: metaworld}\n"
    cases = []
    for name, text in files.items():
        path = d / f"{name}.yaml"
        path.write_bytes(text.encode("utf-8", "surrogateescape"))
        cases.append(Case("yaml", name, ["validate", str(path)], mention=(path.name,), timeout=30))
    fifo = d / "fifo.yaml"
    with contextlib.suppress(FileNotFoundError):
        fifo.unlink()
    os.mkfifo(fifo)
    cases.append(Case("yaml", "fifo_recipe", ["validate", str(fifo)], mention=("fifo.yaml",), timeout=15))
    cases.append(Case("yaml", "dev_zero_recipe", ["validate", "/dev/zero"], mention=("/dev/zero",), timeout=15))
    cases.append(Case("yaml", "directory_recipe", ["validate", str(d)], mention=(d.name,), timeout=15))
    (d / "extends_fifo.yaml").write_text(f"extends: {fifo}\nname: x\nenv: {{name: metaworld}}\n")
    cases.append(
        Case("yaml", "extends_fifo", ["validate", str(d / "extends_fifo.yaml")], mention=("fifo.yaml",), timeout=15)
    )
    cases.append(
        Case("yaml", "overlay_fifo", ["validate", str(RECIPE), "--overlay", str(fifo)], mention=("fifo",), timeout=15)
    )
    cases.append(
        Case("yaml", "set_self_alias", ["validate", str(RECIPE), "--set", "teacher.steps=&a [*a]"], mention=("--set",))
    )
    cases.append(
        Case("yaml", "set_deep", ["validate", str(RECIPE), "--set", "teacher.steps=" + "[" * 20000], mention=("--set",))
    )
    return cases


def value_cases(work: Path, fx: dict[str, Path]) -> list[Case]:
    data = str(fx["data"])
    out = work / "values"

    def teacher(name: str, setting: str, field_name: str, *mention: str) -> Case:
        argv = ["train-teacher", str(RECIPE), "--data", data, "--out", str(out / name), "--quiet"]
        argv += ["--set", "teacher.steps=2", "--set", setting]
        return Case("values", name, argv, mention=(field_name, *mention), timeout=90)

    def distill(name: str, setting: str, field_name: str) -> Case:
        argv = ["distill", str(RECIPE), "--teacher", str(fx["teacher"]), "--data", data, "--out", str(out / name)]
        argv += ["--quiet", "--set", "distill.steps=2", "--set", setting]
        return Case("values", name, argv, mention=(field_name,), timeout=90)

    return [
        teacher("betas_2_3", "teacher.optim.betas=[2,3]", "teacher.optim.betas"),
        teacher("lr_inf", "teacher.optim.lr=.inf", "teacher.optim.lr"),
        teacher("lr_nan", "teacher.optim.lr=.nan", "teacher.optim.lr"),
        teacher("sigma_max_inf", "teacher.sigma_max=.inf", "teacher.sigma_max"),
        teacher("ema_nan", "teacher.ema_decay=.nan", "teacher.ema_decay"),
        teacher("seed_2e64", f"seed={2**64 + 1}", "seed"),
        teacher("width_1e9", "teacher.network.width=1000000000", "teacher.network", "GiB"),
        teacher("depth_1e5", "teacher.network.depth=100000", "teacher.network", "GiB"),
        teacher("batch_1e9", "teacher.batch_size=1000000000", "teacher.batch_size", "GiB"),
        teacher("pred_1e6", "horizon.pred=1000000", "horizon.pred"),
        distill("distill_betas", "distill.optim.betas=[0.9,1.5]", "distill.optim.betas"),
        distill("distill_batch_1e9", "distill.batch_size=1000000000", "distill.batch_size"),
        distill("distill_seed_2e64", f"seed={2**64}", "seed"),
        Case(
            "values", "eval_seed_2e70", ["validate", str(RECIPE), "--set", f"eval.seed={2**70}"], mention=("eval.seed",)
        ),
        Case(
            "values", "val_fraction_nan", ["validate", str(RECIPE), "--set", "data.val_fraction=.nan"], mention=("val",)
        ),
        Case(
            "values",
            "serve_seed_2e70",
            ["serve", str(fx["model"]), "--zenoh", "--seed", str(2**70)],
            mention=("--seed",),
        ),
    ]


# ---------------------------------------------------------------------------------------------- outputs


def tree_digest(path: Path) -> str:
    digest = hashlib.sha256()
    for p in sorted(path.rglob("*")) if path.is_dir() else [path]:
        if p.is_file():
            digest.update(str(p.relative_to(path.parent)).encode() + p.read_bytes())
    return digest.hexdigest()


def output_cases(work: Path, fx: dict[str, Path]) -> list[Case]:
    a_file = work / "a-file"
    model, student, data = fx["model"], fx["student"], str(fx["data"])
    recipe = str(RECIPE)
    cases = []
    for where, base in (("proc", Path("/proc")), ("under_file", a_file)):
        target = base / "fodmp-out"
        cases += [
            Case(
                "outputs",
                f"collect_{where}",
                ["collect", recipe, "--episodes", "1", "--out", f"{target}.zarr", "-q"],
                codes=(1, 2),
                mention=(str(base),),
            ),
            Case(
                "outputs",
                f"train_teacher_{where}",
                ["train-teacher", recipe, "--data", data, "--out", str(target), "--set", "teacher.steps=2", "-q"],
                codes=(1, 2),
                mention=(str(base),),
            ),
            Case(
                "outputs",
                f"distill_{where}",
                [
                    "distill",
                    recipe,
                    "--teacher",
                    str(fx["teacher"]),
                    "--data",
                    data,
                    "--out",
                    str(target),
                    "--set",
                    "distill.steps=2",
                    "-q",
                ],
                codes=(1, 2),
                mention=(str(base),),
            ),
            Case(
                "outputs",
                f"export_{where}",
                ["export", "safetensors", str(student), "-o", f"{target}.safetensors"],
                codes=(1, 2),
                mention=(str(base),),
            ),
            Case(
                "outputs",
                f"eval_{where}",
                ["eval", str(model), "--episodes", "1", "--out", f"{target}.json", "-q"],
                codes=(1, 2),
                mention=(str(base),),
            ),
            Case(
                "outputs",
                f"render_{where}",
                ["dataset", "render", data, "-o", f"{target}.gif", "-q"],
                codes=(1, 2),
                mention=(str(base),),
            ),
        ]
    return cases


def full_disk_cases(work: Path, fx: dict[str, Path]) -> tuple[list[Case], list[str]]:
    """Cases on a tmpfs too small for the output, beside an earlier output that must stay intact."""
    size = fx["model"].stat().st_size
    mount = work / "full-disk"
    mount.mkdir(exist_ok=True)
    quota = f"{int(size * 1.5) // 1024 + 1}k"
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={quota}", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        return [], [f"full disk: cannot mount a tmpfs here ({done.stderr.decode().strip()[:120]})"]
    earlier = mount / "model.safetensors"
    shutil.copy(fx["model"], earlier)
    before = tree_digest(earlier)

    def intact() -> str | None:
        return None if tree_digest(earlier) == before else "the earlier model file changed"

    cases = [
        Case(
            "outputs",
            "export_full_disk",
            ["export", "safetensors", str(fx["student"]), "-o", str(earlier)],
            codes=(1,),
            mention=(str(earlier), "space"),
            after=intact,
        ),
        Case(
            "outputs",
            "collect_full_disk",
            ["collect", str(RECIPE), "--episodes", "4", "--out", str(mount / "data.zarr"), "-q"],
            codes=(1,),
            mention=(str(mount), "space"),
            after=intact,
        ),
        Case(
            "outputs",
            "train_teacher_full_disk",
            [
                "train-teacher",
                str(RECIPE),
                "--data",
                str(fx["data"]),
                "--out",
                str(mount / "teacher"),
                "--set",
                "teacher.steps=2",
                "-q",
            ],
            codes=(1,),
            mention=(str(mount), "space"),
            after=intact,
        ),
    ]
    return cases, []


# ---------------------------------------------------------------------------------------------- datasets


def dataset_variants(work: Path, source: Path) -> dict[str, tuple[Path, str]]:
    """Corrupted copies of the dataset: name -> (store, the array the message must name)."""
    out: dict[str, tuple[Path, str]] = {}

    def copy(name: str) -> Path:
        target = work / "datasets" / f"{name}.zarr"
        if target.exists():
            shutil.rmtree(target)
        shutil.copytree(source, target)
        return target

    def first_chunk(store: Path, array: str) -> Path:
        return sorted(p for p in (store / array).rglob("*") if p.is_file() and not p.name.startswith("."))[0]

    store = copy("truncated_chunk")
    chunk = first_chunk(store, "data/action")
    chunk.write_bytes(chunk.read_bytes()[: len(chunk.read_bytes()) // 2])
    out["truncated_chunk"] = (store, "data/action")
    store = copy("random_chunk")
    chunk = first_chunk(store, "data/obs")
    chunk.write_bytes(np.random.default_rng(0).bytes(len(chunk.read_bytes())))
    out["random_chunk"] = (store, "data/obs")
    store = copy("wrong_dtype")
    zarray = store / "data" / "action" / ".zarray"
    meta = json.loads(zarray.read_text())
    meta["dtype"] = "<f8" if meta["dtype"] != "<f8" else "<f4"
    zarray.write_text(json.dumps(meta))
    out["wrong_dtype"] = (store, "data/action")
    store = copy("invalid_zarray")
    (store / "data" / "obs" / ".zarray").write_text("{not json")
    out["invalid_zarray"] = (store, "data/obs")
    store = copy("deleted_obs_chunk")
    first_chunk(store, "data/obs").unlink()
    out["deleted_obs_chunk"] = (store, "data/obs")
    store = copy("deleted_ends_chunk")
    first_chunk(store, "meta/episode_ends").unlink()
    out["deleted_ends_chunk"] = (store, "meta/episode_ends")
    store = copy("invalid_zattrs")
    (store / ".zattrs").write_text("[1, 2")
    out["invalid_zattrs"] = (store, ".zattrs")
    store = copy("string_dtype")
    zarray = store / "data" / "ee_pos" / ".zarray"
    meta = json.loads(zarray.read_text())
    meta["dtype"] = "|S3"
    zarray.write_text(json.dumps(meta))
    out["string_dtype"] = (store, "data/ee_pos")
    return out


def dataset_cases(work: Path, fx: dict[str, Path]) -> list[Case]:
    cases = []
    for name, (store, array) in dataset_variants(work, fx["data"]).items():
        cases.append(Case("datasets", f"info_{name}", ["dataset", "info", str(store)], mention=(array,)))
        cases.append(Case("datasets", f"check_{name}", ["dataset", "info", "--check", str(store)], mention=(array,)))
        argv = ["train-teacher", str(RECIPE), "--data", str(store), "--out", str(work / "values" / f"ds-{name}")]
        cases.append(Case("datasets", f"train_{name}", [*argv, "--set", "teacher.steps=2", "-q"], mention=(array,)))
    return cases


# ---------------------------------------------------------------------------------------------- policy files

F32_NAMES = {np.dtype("float64"): "F64", np.dtype("float32"): "F32", np.dtype("int64"): "I64", np.dtype("bool"): "BOOL"}


def tensors_sha256(tensors: dict[str, np.ndarray]) -> str:
    """The digest as docs/wire-format.md specifies it."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        array = np.ascontiguousarray(tensors[name])
        digest.update(f"{name}\n{F32_NAMES[array.dtype]}\n{','.join(str(d) for d in array.shape)}\n".encode())
        digest.update(array.astype(array.dtype.newbyteorder("<")).tobytes())
    return digest.hexdigest()


def write_policy(path: Path, tensors: dict[str, np.ndarray], meta: Any, resign: bool, template: dict[str, str]) -> None:
    """Write ``meta`` (any JSON) and ``tensors``; ``resign`` recomputes every digest the template file carries, the
    way the document specifies them, so only the content is wrong."""
    if resign and isinstance(meta, dict) and "tensors_sha256" in meta:
        meta = {**meta, "tensors_sha256": tensors_sha256(tensors)}
    text = json.dumps(meta, sort_keys=True)
    extra = {}
    for key in template:
        if key != "fodmp" and key.startswith("fodmp"):
            # The metadata digest: docs/wire-format.md ("The model file's digests") says it hashes this exact text.
            extra[key] = hashlib.sha256(text.encode()).hexdigest() if resign else template[key]
    save_file(tensors, str(path), metadata={"fodmp": text, **extra})


def policy_variants(work: Path, model: Path) -> dict[str, tuple[Path, tuple[str, ...]]]:
    with safe_open(str(model), "np") as fh:
        template = dict(fh.metadata())
    base = json.loads(template["fodmp"])
    tensors = load_file(str(model))
    weight = next(k for k in sorted(tensors) if k.startswith("model.") and tensors[k].ndim == 2)
    d = work / "policies"
    d.mkdir(exist_ok=True)
    out: dict[str, tuple[Path, tuple[str, ...]]] = {}

    def variant(name: str, meta: Any, arrays: dict[str, np.ndarray], mention: tuple[str, ...], resign: bool = True):
        path = d / f"{name}.safetensors"
        write_policy(path, arrays, meta, resign, template)
        out[name] = (path, mention)

    nan = dict(tensors)
    nan[weight] = tensors[weight].copy()
    nan[weight].flat[0] = np.nan
    variant("nan_weight", base, nan, (weight,))
    inf = dict(tensors)
    inf["normalizer.obs.scale"] = np.full_like(tensors["normalizer.obs.scale"], np.inf)
    variant("inf_normalizer", base, inf, ("normalizer.obs.scale",))
    variant("horizon_pred_-3", {**base, "horizon": {**base["horizon"], "pred": -3}}, tensors, ("horizon.pred",))
    variant("horizon_act_gt_pred", {**base, "horizon": {**base["horizon"], "act": 99}}, tensors, ("horizon",))
    for key in ("kind", "model", "horizon", "sampler", "control_dt", "method", "env"):
        variant(f"missing_{key}", {k: v for k, v in base.items() if k != key}, tensors, (key,))
    variant("wrong_dof", {**base, "model": {**base["model"], "dof": base["model"]["dof"] + 1}}, tensors, ("dof",))
    variant("control_dt_text", {**base, "control_dt": "fast"}, tensors, ("control_dt",))
    variant("control_dt_zero", {**base, "control_dt": 0}, tensors, ("control_dt",))
    variant("metadata_list", [base], tensors, ("metadata",))
    variant("sampler_steps_0", {**base, "sampler": {**base["sampler"], "steps": 0}}, tensors, ("sampler.steps",))
    variant(
        "control_dt_x100_unsigned", {**base, "control_dt": base["control_dt"] * 100}, tensors, ("digest",), resign=False
    )
    altered = dict(tensors)
    altered[weight] = tensors[weight] + 1.0
    unsigned = {k: v for k, v in base.items() if k != "tensors_sha256"}
    path = d / "no_digest_altered.safetensors"
    save_file(altered, str(path), metadata={"fodmp": json.dumps(unsigned, sort_keys=True)})
    out["no_digest_altered"] = (path, ("digest",))
    return out


def policy_cases(work: Path, fx: dict[str, Path]) -> list[Case]:
    cases = []
    for name, (path, mention) in policy_variants(work, fx["model"]).items():
        file = str(path)
        cases += [
            Case("policy", f"eval_{name}", ["eval", file, "--episodes", "1", "-q"], mention=mention, timeout=90),
            Case(
                "policy",
                f"serve_{name}",
                ["serve", file, "--zenoh", "--listen", f"tcp/127.0.0.1:{free_port()}"],
                mention=mention,
                refuses_to_serve=True,
            ),
            Case(
                "policy",
                f"export_{name}",
                ["export", "safetensors", file, "-o", str(work / "re.safetensors")],
                mention=mention,
            ),
            Case("policy", f"inspect_{name}", ["inspect", file], mention=mention),
        ]
    return cases


# ---------------------------------------------------------------------------------------------- frames


def frame_cases(obs_shape: tuple[int, int], dof: int) -> list[tuple[str, bytes, str | None]]:
    """(name, payload, the error code the document promises, or None where a plan is the answer)."""
    t_obs, o = obs_shape
    good = {"type": "plan_request", "request_id": 1, "client_time": 1.0}
    arrays = [("obs", np.zeros((t_obs, o))), ("y0", np.zeros(dof)), ("dy0", np.zeros(dof))]
    specs = ",".join(f'{{"name":"{n}","shape":{list(a.shape)}}}' for n, a in arrays)
    data = b"".join(np.zeros(a.shape, "<f4").tobytes() for _, a in arrays)

    def raw(head: str) -> bytes:
        return struct.pack("<4sHHI", b"FDMP", 1, 0, len(head.encode())) + head.encode() + data

    rng = np.random.default_rng(1)
    return [
        # unclosed, so they fit the 64 KiB header limit, as in the issue
        ("deep_list_header_60000", raw('{"x":' + "[" * 60000), "bad_header"),
        ("deep_map_header_12000", raw('{"x":' + '{"a":' * 12000), "bad_header"),
        (
            "request_id_5000_digits",
            raw(f'{{"type":"plan_request","request_id":{"9" * 5000},"client_time":1,"arrays":[{specs}]}}'),
            "bad_header",
        ),
        (
            "seed_5000_digits",
            raw(f'{{"type":"plan_request","request_id":1,"client_time":1,"seed":{"7" * 5000},"arrays":[{specs}]}}'),
            "bad_header",
        ),
        (
            "client_time_5000_digits",
            raw(f'{{"type":"plan_request","request_id":1,"client_time":{"1" * 5000},"arrays":[{specs}]}}'),
            None,
        ),
        (
            "client_time_1e400",
            raw(f'{{"type":"plan_request","request_id":1,"client_time":1e400,"arrays":[{specs}]}}'),
            "non_finite",
        ),
        ("seed_7.0", frame({**good, "seed": 7.0}, arrays), "bad_header"),
        ("version_2", frame(good, arrays, version=2), "unsupported_version"),
        ("version_0", frame(good, arrays, version=0), "unsupported_version"),
        ("obs_3e38", frame(good, [("obs", np.full((t_obs, o), 3e38)), arrays[1], arrays[2]]), "non_finite_plan"),
        ("y0_3e38", frame(good, [arrays[0], ("y0", np.full(dof, 3e38)), arrays[2]]), "non_finite_plan"),
        ("header_65537_bytes", raw('{"pad":"' + "x" * 65600 + f'","arrays":[{specs}]}}'), "bad_frame"),
        ("nine_arrays", frame(good, [*arrays, *[(f"z{i}", np.zeros(1)) for i in range(6)]]), "bad_header"),
        ("rank_5", frame(good, [("obs", np.zeros((1, 1, 1, 1, 1))), arrays[1], arrays[2]]), "bad_header"),
        ("duplicate_names", frame(good, [arrays[0], arrays[1], ("y0", np.zeros(dof))]), "bad_header"),
        ("missing_type", frame({"request_id": 1, "client_time": 1.0}, arrays), "bad_type"),
        ("arrays_reordered", frame(good, [arrays[2], arrays[0], arrays[1]]), None),
        (
            "unknown_array_keys",
            raw(
                '{"type":"plan_request","request_id":1,"client_time":1,"arrays":['
                + specs.replace('"shape"', '"unit":"m","shape"')
                + "]}"
            ),
            None,
        ),
        ("unknown_header_fields", frame({**good, "robot": {"name": "r2", "tags": [1, 2]}}, arrays), None),
        ("brackets_in_a_string", frame({**good, "note": "[" * 30000}, arrays), None),
        ("random_1000_bytes", rng.bytes(1000), "bad_frame"),
        ("random_after_magic", b"FDMP" + rng.bytes(1000), None),
        ("header_length_4GiB", struct.pack("<4sHHI", b"FDMP", 1, 0, 2**32 - 1) + b"{}", "bad_frame"),
        (
            "float_5000_digits",
            raw('{"type":"plan_request","request_id":1,"client_time":0.' + "1" * 5000 + f',"arrays":[{specs}]}}'),
            None,
        ),
        ("too_large", frame(good, arrays) + b"\x00" * (1 << 20), "too_large"),
    ]


def frame_outcomes(work: Path, model: Path) -> list[Outcome]:
    import zenoh

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fodmp_cli", "serve", str(model), "--zenoh", "--listen", endpoint, "--key", "bad/in"],
        cwd=work,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if "listening on" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    outcomes: list[Outcome] = []
    try:
        if not ready.wait(90):
            raise RuntimeError(f"fodmp serve did not start: {''.join(lines)[-1500:]}")
        with zenoh.open(client_config(endpoint)) as session:
            info = None
            for _ in range(50):
                got = [r for r in session.get("bad/in/info", timeout=2) if r.ok is not None]
                if got:
                    info = json.loads(got[0].ok.payload.to_bytes())
                    break
                time.sleep(0.1)
            assert info is not None, "no /info"
            (t_obs, o), dof = info["obs_shape"], info["dof"]
            good = frame(
                {"type": "plan_request", "request_id": "good", "client_time": 1.0},
                [("obs", np.zeros((t_obs, o))), ("y0", np.zeros(dof)), ("dy0", np.zeros(dof))],
            )

            def ask(payload: bytes) -> list[tuple[str, bytes]]:
                replies = []
                for reply in session.get("bad/in/plan", payload=payload, timeout=5):
                    replies.append(
                        ("ok", reply.ok.payload.to_bytes())
                        if reply.ok is not None
                        else ("err", reply.err.payload.to_bytes())
                    )
                return replies

            for name, payload, code in frame_cases((t_obs, o), dof):
                start = time.monotonic()
                replies = ask(payload)
                outcome = Outcome("frames", name, False, None, 0.0)
                if len(replies) != 1 or not replies[0][1].startswith(b"FDMP"):
                    outcome.why = f"{len(replies)} replies: {[r[1][:80] for r in replies]}"
                else:
                    body = replies[0][1]
                    header, arrays = parse(body)
                    outcome.message = (
                        str(header.get("code") or header.get("type")) + ": " + str(header.get("message", ""))[:200]
                    )
                    finite = all(np.isfinite(a).all() for a in arrays.values())
                    if header.get("type") == "plan" and not finite:
                        outcome.why = "an ok plan holding NaN or Inf"
                    elif code is not None and header.get("code") != code:
                        outcome.why = f"answered {header.get('code') or header.get('type')}, the document says {code}"
                    elif code is None and header.get("type") not in ("plan", "error"):
                        outcome.why = f"answered {header.get('type')}"
                    elif name.startswith("version") and not {"1", name[-1]} <= set(header.get("message", "")):
                        outcome.why = "the message does not name both versions"
                    else:
                        after = ask(good)
                        if len(after) != 1 or after[0][0] != "ok":
                            outcome.why = "the next good request got no plan: the node stopped serving"
                        else:
                            outcome.ok = True
                outcome.seconds = round(time.monotonic() - start, 3)
                outcomes.append(outcome)
                if proc.poll() is not None:
                    outcome.ok, outcome.why = False, f"fodmp serve exited ({proc.returncode})"
                    break
    finally:
        proc.kill()
        proc.wait()
    return outcomes


# ---------------------------------------------------------------------------------------------- misc


def concurrent_resume(work: Path) -> Outcome:
    """Two ``collect --resume`` on one store at once: one may run, the other must refuse; no double appends."""
    store = work / "twice.zarr"
    if store.exists():
        shutil.rmtree(store)
    cli(work, "collect", str(RECIPE), "--episodes", "1", "--out", str(store), "-q")
    start = time.monotonic()
    argv = [
        sys.executable,
        "-m",
        "fodmp_cli",
        "collect",
        str(RECIPE),
        "--episodes",
        "4",
        "--resume",
        "--out",
        str(store),
        "-q",
    ]
    procs = [
        subprocess.Popen(argv, cwd=work, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    results = [p.communicate(timeout=300) for p in procs]
    codes = [p.returncode for p in procs]
    info = cli(work, "dataset", "info", str(store), "--json", check=False)
    episodes = json.loads(info.stdout)["episodes"] if info.returncode == 0 else None
    outcome = Outcome(
        "misc",
        "collect_resume_twice",
        False,
        max(codes),
        round(time.monotonic() - start, 2),
        message=" | ".join(last_line(err) for _, err in results),
        extra={"codes": codes},
    )
    if any(TRACEBACK in err for _, err in results):
        outcome.why = "traceback"
    elif episodes != 4:
        outcome.why = f"the store holds {episodes} episodes, 4 were asked for"
    elif sorted(codes) != [0, 1]:
        outcome.why = f"exit codes {codes}: both ran (expected one to refuse, the store being in use)"
    else:
        outcome.ok = True
    return outcome


def distill_uses_teachers_dataset(work: Path, fx: dict[str, Path]) -> Outcome:
    """A teacher trained on another dataset than the recipe's default: distill --teacher T must use T's."""
    alt = work / "alt" / "data.zarr"
    if not alt.exists():
        alt.parent.mkdir(exist_ok=True)
        shutil.copytree(fx["data"], alt)
    teacher = work / "alt" / "teacher"
    if not (teacher / "policy.safetensors").exists():
        cli(
            work,
            "train-teacher",
            str(RECIPE),
            "--data",
            str(alt),
            "--out",
            str(teacher),
            "--set",
            "teacher.steps=5",
            "-q",
        )
    elsewhere = work / "elsewhere"
    elsewhere.mkdir(exist_ok=True)
    start = time.monotonic()
    proc = cli(
        elsewhere,
        "distill",
        str(RECIPE),
        "--teacher",
        str(teacher),
        "--out",
        str(work / "alt" / "student"),
        "--set",
        "distill.steps=2",
        "-q",
        "--json",
        check=False,
    )
    outcome = Outcome(
        "misc",
        "distill_teacher_dataset",
        False,
        proc.returncode,
        round(time.monotonic() - start, 2),
        message=last_line(proc.stderr),
    )
    if proc.returncode != 0:
        outcome.why = f"exit {proc.returncode}"
    else:
        manifest = json.loads((work / "alt" / "student" / "manifest.json").read_text())
        used = json.dumps(manifest)
        outcome.ok = str(alt) in used
        outcome.why = "" if outcome.ok else "the student's manifest does not name the teacher's dataset"
    return outcome


def port_in_use(work: Path, model: Path) -> Outcome:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    first = subprocess.Popen(
        [sys.executable, "-m", "fodmp_cli", "serve", str(model), "--zenoh", "--listen", endpoint],
        cwd=work,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert first.stderr is not None
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "listening on" not in first.stderr.readline():
            pass
        start = time.monotonic()
        second = cli(work, "serve", str(model), "--zenoh", "--listen", endpoint, check=False, timeout=60)
    finally:
        first.kill()
        first.wait()
    outcome = Outcome(
        "misc",
        "serve_port_in_use",
        False,
        second.returncode,
        round(time.monotonic() - start, 2),
        message=last_line(second.stderr),
    )
    err = second.stderr
    if TRACEBACK in err:
        outcome.why = "traceback"
    elif second.returncode != 1:
        outcome.why = f"exit {second.returncode}"
    elif endpoint not in err or "in use" not in err.lower():
        outcome.why = "the message does not name the endpoint and that it is in use"
    elif ".rs:" in err or "/src/" in err:
        outcome.why = "the message carries zenoh's internal source paths"
    else:
        outcome.ok = True
    return outcome


def controls(fx: dict[str, Path], work: Path) -> list[Case]:
    """Good inputs that must keep working (exit 0)."""
    model = str(fx["model"])
    return [
        Case("controls", "validate_recipe", ["validate", str(RECIPE)], codes=(0,)),
        Case("controls", "inspect_model", ["inspect", model], codes=(0,)),
        Case(
            "controls",
            "export_model",
            ["export", "safetensors", model, "-o", str(work / "again.safetensors")],
            codes=(0,),
        ),
        Case("controls", "eval_model", ["eval", model, "--episodes", "1", "-q"], codes=(0,), timeout=120),
        Case("controls", "dataset_info", ["dataset", "info", str(fx["data"])], codes=(0,)),
    ]


# ---------------------------------------------------------------------------------------------- main


def summarize(outcomes: list[Outcome], skipped: list[str]) -> dict[str, Any]:
    groups: dict[str, dict[str, int]] = {}
    for o in outcomes:
        g = groups.setdefault(o.group, {"cases": 0, "behaving": 0})
        g["cases"] += 1
        g["behaving"] += int(o.ok)
    bad = [o for o in outcomes if o.group != "controls"]
    return {
        "cases": len(bad),
        "behaving": sum(o.ok for o in bad),
        "controls": groups.get("controls", {"cases": 0, "behaving": 0}),
        "by_group": groups,
        "skipped": skipped,
        "failed": [
            {"group": o.group, "name": o.name, "rc": o.rc, "why": o.why, "message": o.message}
            for o in outcomes
            if not o.ok
        ],
        "outcomes": [o.__dict__ for o in outcomes],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, help="JSON results file")
    parser.add_argument("--work", type=Path, help="fixture directory (default: a temporary one)")
    parser.add_argument("--only", help="comma-separated groups: yaml,values,outputs,datasets,policy,frames,misc")
    args = parser.parse_args()
    groups = set(args.only.split(",")) if args.only else None
    work = args.work or Path(tempfile.mkdtemp(prefix="fodmp-bad-inputs-"))
    work.mkdir(parents=True, exist_ok=True)
    work = work.resolve()
    fx = build_fixtures(work)
    cases: list[Case] = []
    skipped: list[str] = []

    def wanted(group: str) -> bool:
        return groups is None or group in groups

    if wanted("controls"):
        cases += controls(fx, work)
    if wanted("yaml"):
        cases += yaml_cases(work)
    if wanted("values"):
        cases += value_cases(work, fx)
    if wanted("outputs"):
        cases += output_cases(work, fx)
        disk_cases, why = full_disk_cases(work, fx)
        cases += disk_cases
        skipped += why
    if wanted("datasets"):
        cases += dataset_cases(work, fx)
    if wanted("policy"):
        cases += policy_cases(work, fx)
    outcomes: list[Outcome] = []
    try:
        for case in cases:
            outcome = run_case(case, work)
            outcomes.append(outcome)
            mark = "ok  " if outcome.ok else "FAIL"
            print(
                f"{mark} {case.group}/{case.name} ({outcome.seconds:.1f} s) {outcome.why}", file=sys.stderr, flush=True
            )
        if wanted("frames"):
            for outcome in frame_outcomes(work, fx["model"]):
                outcomes.append(outcome)
                print(f"{'ok  ' if outcome.ok else 'FAIL'} frames/{outcome.name} {outcome.why}", file=sys.stderr)
        if wanted("misc"):
            for check in (
                lambda: concurrent_resume(work),
                lambda: distill_uses_teachers_dataset(work, fx),
                lambda: port_in_use(work, fx["model"]),
            ):
                outcome = check()
                outcomes.append(outcome)
                print(f"{'ok  ' if outcome.ok else 'FAIL'} misc/{outcome.name} {outcome.why}", file=sys.stderr)
    finally:
        with contextlib.suppress(OSError):
            subprocess.run(["umount", str(work / "full-disk")], capture_output=True)
    result = summarize(outcomes, skipped)
    result["fodmp_source"] = str(Path(__import__("fodmp_cli").__file__).parent)
    text = json.dumps(result, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(json.dumps({k: result[k] for k in ("cases", "behaving", "controls", "by_group", "skipped")}, indent=2))


if __name__ == "__main__":
    main()
