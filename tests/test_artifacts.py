"""Safe artifacts: atomic writes, the run manifest, versioned files, and fuzzed loaders."""

from __future__ import annotations

import ast
import collections
import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import copy_run
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from symctl import artifacts, runs
from symctl.artifacts import (
    MANIFEST,
    CorruptArtifactError,
    IncompatibleVersionError,
    MissingArtifactError,
    MissingStageError,
    PresetMismatchError,
    UnfinishedRunError,
    atomic_path,
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
)
from symctl.data import TransitionBuffer
from symctl.runs import load_run, read_run, save_run, verify_run
from symctl.surrogate import load_model
from symctl.symbolic import LatentModel

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = Path(os.environ.get("SYMCTL_TEST_ARTIFACTS", ROOT / "test-artifacts"))
# a longer fuzz run: SYMCTL_FUZZ_EXAMPLES=2000, and SYMCTL_FUZZ_RANDOM=1 for fresh inputs
FUZZ_EXAMPLES = int(os.environ.get("SYMCTL_FUZZ_EXAMPLES", "200"))
FUZZ_RANDOM = bool(os.environ.get("SYMCTL_FUZZ_RANDOM"))
TRAIN_FILES = {
    "config.json",
    "versions.json",
    "metrics.json",
    "policy.json",
    "policy.pt",
    "buffer.npz",
    "surrogate/surrogate.json",
    "surrogate/surrogate.pt",
    "surrogate-dense/surrogate.json",
    "surrogate-dense/surrogate.pt",
}


@pytest.fixture
def run_copy(po_run, tmp_path):
    return copy_run(po_run, tmp_path)


def _reseal(directory: Path, *names: str) -> None:
    """Update the manifest for edited files, as if symctl had written them."""
    manifest = artifacts.read_manifest(directory)
    files = dict(manifest.files)
    for name in names:
        files[name] = artifacts.record_files(directory, [name], files[name].stage)[name]
    artifacts.write_manifest(directory, artifacts.Manifest(manifest.preset, files))


def _hidden(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.startswith("."))


# -- atomic writes ---------------------------------------------------------------------------


def test_an_atomic_write_that_fails_midway_leaves_the_old_file(tmp_path):
    path = tmp_path / "state.bin"
    path.write_bytes(b"old content")

    def half_then_crash(handle):
        handle.write(b"new, half of it")
        handle.flush()
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        atomic_write(path, half_then_crash)
    assert path.read_bytes() == b"old content" and _hidden(tmp_path) == []
    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "new.bin", half_then_crash)
    assert not (tmp_path / "new.bin").exists() and _hidden(tmp_path) == []
    with pytest.raises(ValueError), atomic_path(tmp_path / "figure.png") as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".png"  # savefig infers the type
        tmp.write_bytes(b"half a figure")
        raise ValueError("plotting failed")
    assert not (tmp_path / "figure.png").exists() and _hidden(tmp_path) == []
    atomic_write_text(path, "new ✓")
    assert path.read_text("utf-8") == "new ✓"
    atomic_write_bytes(path, b"")
    assert path.read_bytes() == b"" and _hidden(tmp_path) == []
    assert (path.stat().st_mode & 0o777) == (0o666 & ~_umask())  # like any new file


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_a_process_killed_in_the_middle_of_a_save_leaves_the_old_file(tmp_path):
    path = tmp_path / "policy.pt"
    path.write_bytes(b"the old policy")
    script = textwrap.dedent(
        f"""
        import os, signal
        from symctl.artifacts import atomic_write
        def writer(handle):
            handle.write(b"half of the new policy")
            handle.flush()
            os.fsync(handle.fileno())
            os.kill(os.getpid(), signal.SIGKILL)
        atomic_write({str(path)!r}, writer)
        """
    )
    done = subprocess.run([sys.executable, "-c", script], check=False, capture_output=True)
    assert done.returncode == -signal.SIGKILL
    assert path.read_bytes() == b"the old policy"
    assert len(_hidden(tmp_path)) == 1  # the temporary, which nothing reads


# -- the manifest ----------------------------------------------------------------------------


def test_a_fast_run_verifies_and_its_manifest_lists_every_artifact(po_run):
    manifest = verify_run(po_run)
    assert set(manifest.files) == TRAIN_FILES
    assert manifest.preset == "burgers-po-k5-paper" and manifest.symctl_version
    stored = json.loads((po_run / MANIFEST).read_text())
    assert (stored["schema"], stored["schema_version"]) == ("symctl-run", 1)
    for name, record in manifest.files.items():
        assert record.size == (po_run / name).stat().st_size and record.stage == "train"
    for name in ("config.json", "versions.json", "metrics.json", "policy.json"):
        data = json.loads((po_run / name).read_text())
        assert (data["format"], data["format_version"]) == runs.JSON_SCHEMAS[name]
    info = read_run(po_run)
    assert "format" not in info.metrics and info.metrics["preset"] == "burgers-po-k5-paper"
    assert load_run(po_run).surrogate is not None


def test_the_schema_table_documents_every_file():
    doc = runs.__doc__ or ""
    for pattern, (fmt, version) in runs.JSON_SCHEMAS.items():
        assert f"{fmt} {version}" in doc, pattern
    for name in {n.split("/")[0] for n in TRAIN_FILES} | {"latent_model.json", "analysis.json"}:
        assert name in doc, name
    for name in ("benchmark.json", "benchmark.csv", "report/", "checkpoint-", "MANIFEST.json"):
        assert name in doc, name


@pytest.mark.parametrize("damage", ["truncate", "flip", "delete"])
@pytest.mark.parametrize("name", sorted(TRAIN_FILES))
def test_a_damaged_artifact_is_refused_naming_the_file(run_copy, name, damage):
    path = run_copy / name
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        i = len(data) // 2
        path.write_bytes(data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1 :])
    else:
        path.unlink()
    expected = {
        "truncate": CorruptArtifactError,
        "flip": (CorruptArtifactError, IncompatibleVersionError, PresetMismatchError),
        "delete": MissingArtifactError,
    }[damage]
    for load in (load_run, read_run, verify_run):
        with pytest.raises(expected) as caught:
            load(run_copy)
        assert caught.value.path == path and name in str(caught.value)
        if damage == "truncate":
            assert "truncated" in str(caught.value)
    assert "train the run again" in str(caught.value)


def test_a_save_that_fails_midway_leaves_an_unfinished_run(po_trained, tmp_path, monkeypatch):
    def fail(model, directory):
        raise OSError("disk full")

    monkeypatch.setattr(runs, "save_model", fail)
    with pytest.raises(OSError, match="disk full"):
        save_run(po_trained, tmp_path / "run")
    assert (tmp_path / "run" / "config.json").is_file()  # some files were written ...
    with pytest.raises(UnfinishedRunError, match="did not finish"):  # ... the manifest not
        read_run(tmp_path / "run")


def test_a_run_without_a_manifest_is_unfinished_or_older(run_copy, tmp_path):
    (run_copy / MANIFEST).unlink()
    with pytest.raises(UnfinishedRunError, match="did not finish.*older than the manifest"):
        load_run(run_copy)
    with pytest.raises(UnfinishedRunError, match="no such directory"):
        read_run(tmp_path / "nothing")
    # without verification the files are still read, each checked for its format version
    assert read_run(run_copy, verify=False).config.name == "burgers-po-k5-paper"


def test_another_schema_version_is_refused(run_copy):
    stored = json.loads((run_copy / MANIFEST).read_text())
    (run_copy / MANIFEST).write_text(json.dumps({**stored, "schema_version": 2}))
    with pytest.raises(IncompatibleVersionError, match=r"MANIFEST.json is schema 'symctl-run'"):
        load_run(run_copy)


def test_a_file_of_another_format_version_is_refused_even_when_resealed(run_copy):
    data = json.loads((run_copy / "metrics.json").read_text())
    (run_copy / "metrics.json").write_text(json.dumps({**data, "format_version": 7}))
    with pytest.raises(IncompatibleVersionError, match="metrics.json is 'symctl-metrics' ver"):
        read_run(run_copy)  # the checksum differs, and the message says why
    _reseal(run_copy, "metrics.json")
    with pytest.raises(IncompatibleVersionError, match="metrics.json"):
        read_run(run_copy)
    del data["format"], data["format_version"]  # as written before files were versioned
    (run_copy / "metrics.json").write_text(json.dumps(data))
    _reseal(run_copy, "metrics.json")
    with pytest.raises(IncompatibleVersionError, match="no format field"):
        read_run(run_copy, verify=False)


def test_a_config_edited_to_another_preset_is_refused(run_copy):
    path = run_copy / "config.json"
    config = json.loads(path.read_text())
    path.write_text(json.dumps({**config, "name": "burgers-fo-k5-paper"}))
    with pytest.raises(
        PresetMismatchError, match="config.json belongs to preset 'burgers-fo-k5-paper'"
    ):
        load_run(run_copy)
    _reseal(run_copy, "config.json")  # a consistent checksum does not help
    with pytest.raises(PresetMismatchError, match="config.json"):
        read_run(run_copy)
    path.write_text(json.dumps(config))
    _reseal(run_copy, "config.json")
    verify_run(run_copy, preset="burgers-po-k5-paper")
    with pytest.raises(PresetMismatchError, match="not 'burgers-fo-k5-paper'"):
        verify_run(run_copy, preset="burgers-fo-k5-paper")
    policy = json.loads((run_copy / "policy.json").read_text())
    (run_copy / "policy.json").write_text(json.dumps({**policy, "preset": "ns-k5-lat4-paper"}))
    _reseal(run_copy, "policy.json")
    with pytest.raises(PresetMismatchError, match="policy.json"):
        load_run(run_copy)


def test_a_manifest_never_points_outside_its_directory(run_copy):
    stored = json.loads((run_copy / MANIFEST).read_text())
    for name in ("../outside", "/etc/passwd", "a/../../b", "c\\d", ""):
        files = {**stored["files"], name: stored["files"]["config.json"]}
        (run_copy / MANIFEST).write_text(json.dumps({**stored, "files": files}))
        with pytest.raises(CorruptArtifactError, match="invalid entry"):
            verify_run(run_copy)


def test_stages_update_the_manifest_and_an_unfinished_stage_is_refused(run_copy, monkeypatch):
    from symctl.pipeline import control, equations

    equations.export_equations(run_copy)
    manifest = verify_run(run_copy)
    written = {n for n, r in manifest.files.items() if r.stage == "equations"}
    assert written == {"latent_model.json", "equations.tex", "equations.md"}
    control.run_plant(run_copy)
    (run_copy / "equations.md").write_text("edited by hand")
    with pytest.raises(CorruptArtifactError, match=r"run `symctl equations .*` to write it"):
        read_run(run_copy)
    equations.export_equations(run_copy)  # the stage rewrites its own damaged outputs
    verify_run(run_copy)

    def crash(self, fmt="latex"):
        raise RuntimeError("killed while rendering")

    monkeypatch.setattr(equations.EquationsResult, "render", crash)
    with pytest.raises(RuntimeError):
        equations.export_equations(run_copy, threshold_value=0.01)
    assert (run_copy / "latent_model.json").is_file()  # written before the crash ...
    assert "latent_model.json" not in verify_run(run_copy).files  # ... but not recorded
    with pytest.raises(MissingStageError, match=r"equations did not finish.*symctl equations"):
        control.run_plant(run_copy)
    monkeypatch.undo()
    equations.export_equations(run_copy, threshold_value=0.01)
    files = verify_run(run_copy).files
    assert "surrogate-threshold-0.01/surrogate.pt" in files
    assert files["surrogate-threshold-0.01/surrogate.json"].stage == "equations"


def test_no_loader_unpickles_arbitrary_objects():
    """Every np.load passes allow_pickle=False and every torch.load weights_only=True.

    The package's files are parsed, not searched as text (a text search misreads a call over
    several lines or with nested parentheses). Every call of numpy's or torch's ``load``,
    however it was imported, passes the keyword as the constant itself (not a variable, not
    through ``**kwargs``) and neither is referenced uncalled; nothing imports pickle,
    cloudpickle or dill or calls their loaders, and nothing calls ``PPO.load`` (SB3's zip holds
    cloudpickled objects). The scanner is first shown to reject what it should.
    """
    needed = {"numpy.load": ("allow_pickle", False), "torch.load": ("weights_only", True)}
    unpicklers = {"pickle", "cloudpickle", "dill"}

    def scan(source):
        """The loads of numpy and torch in ``source``, counted, and what is wrong."""
        nodes = list(ast.walk(ast.parse(source)))
        names = {"np": "numpy"}  # what a name stands for, from the imports
        problems = []
        for node in nodes:
            if isinstance(node, ast.Import):
                for alias in node.names:
                    top = alias.name.split(".")[0]
                    names[alias.asname or top] = alias.name if alias.asname else top
                    if top in unpicklers:
                        problems.append(f"line {node.lineno}: import {alias.name}")
            elif isinstance(node, ast.ImportFrom):
                module = "." * node.level + (node.module or "")
                for alias in node.names:
                    names[alias.asname or alias.name] = f"{module}.{alias.name}"
                star = any(alias.name == "*" for alias in node.names)  # hides what it binds
                top = module.split(".")[0]
                if top in unpicklers or (star and top in ("numpy", "torch")):
                    problems.append(f"line {node.lineno}: from {module} import ...")

        def dotted(node):
            if isinstance(node, ast.Name):
                return names.get(node.id, node.id)
            if isinstance(node, ast.Attribute):
                base = dotted(node.value)
                return None if base is None else f"{base}.{node.attr}"
            return None

        counts = dict.fromkeys(needed, 0)
        calls = [node for node in nodes if isinstance(node, ast.Call)]
        for call in calls:
            name, text = dotted(call.func) or "", f"line {call.lineno}: {ast.unparse(call)}"
            parts = name.split(".")
            if name in needed:
                counts[name] += 1
                keyword, value = needed[name]
                given = [k.value for k in call.keywords if k.arg == keyword]
                if not (given and isinstance(given[0], ast.Constant) and given[0].value is value):
                    problems.append(f"{text} (needs {keyword}={value})")
            elif parts[-1] in ("load", "loads", "Unpickler") and unpicklers & set(parts):
                problems.append(f"{text} (unpickles)")
            elif parts[-1] == "load" and ("PPO" in parts or parts[0] == "stable_baselines3"):
                problems.append(f"{text} (SB3's zip unpickles)")
        called = {id(call.func) for call in calls}
        for node in nodes:
            if isinstance(node, ast.Name | ast.Attribute) and id(node) not in called:
                if dotted(node) in needed:
                    problems.append(f"line {node.lineno}: {ast.unparse(node)} is not called")
        return counts, problems

    # the scanner: a call over several lines with nested parentheses passes, ...
    accepted = """
        import numpy as np
        from torch import load as read
        with np.load(
            open_file(name(path)),
            mmap_mode=None,
            allow_pickle=False,
        ) as data:
            state = read(io.BytesIO(data["x"].tobytes()), map_location="cpu", weights_only=True)
        TransitionBuffer.load(path), json.loads(text), tomllib.load(handle)
    """
    assert scan(textwrap.dedent(accepted)) == ({"numpy.load": 1, "torch.load": 1}, [])
    # ... and each of these fails
    rejected = [
        "np.load(path)",
        "np.load(\n    path,\n    allow_pickle=True,\n)",
        "np.load(path, None, False)",
        "np.load(path, allow_pickle=0)",
        "np.load(path, **options)",
        "torch.load(path, weights_only=flag)",
        "torch.load(path)  # weights_only=True",
        "keep(np.load(path), allow_pickle=False)",
        "import numpy as onp\nonp.load(path)",
        "from numpy import load\nload(path)",
        "from torch import *",
        "import torch.serialization\ntorch.load(path)",
        "read = np.load",
        "import pickle",
        "import dill as d",
        "from cloudpickle import loads",
        "pickle.loads(data)",
        "PPO.load(path)",
        "from stable_baselines3 import SAC as Agent\nAgent.load(path)",
    ]
    for source in rejected:
        assert len(scan(source)[1]) == 1, f"the scanner misjudges {source!r}"

    counts, problems = collections.Counter(), []
    for path in sorted((ROOT / "symctl").rglob("*.py")):
        found, wrong = scan(path.read_text())
        counts.update(found)
        problems += [f"{path.relative_to(ROOT)}, {problem}" for problem in wrong]
    assert not problems, "\n".join(problems)
    assert counts["numpy.load"] >= 1 and counts["torch.load"] >= 1 and counts.total() >= 3


# -- fuzzing ---------------------------------------------------------------------------------

FUZZ_COUNTS: dict[str, dict[str, object]] = {}


class _Hang(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: float):
    def alarm(signum, frame):
        raise _Hang(f"no answer within {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _fuzz(name: str, cases: st.SearchStrategy, load) -> None:
    """Feed ``load`` every case; anything but a ValueError (or a hang) is a failure."""
    tried, failures = 0, []

    @settings(
        max_examples=FUZZ_EXAMPLES,
        deadline=None,
        derandomize=not FUZZ_RANDOM,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(cases)
    def attempt(case):
        nonlocal tried
        tried += 1
        try:
            with _time_limit(60):  # a hang, named with its input; a load takes milliseconds
                load(case)
        except ValueError:
            pass
        except Exception as err:
            failures.append(f"{type(err).__name__}: {str(err)[:300]}")

    attempt()
    kinds = collections.Counter(f.split(":")[0] for f in failures)
    FUZZ_COUNTS[name] = {
        "inputs": tried,
        "failures": len(failures),
        "kinds": dict(kinds),
        "examples": failures[:10],
    }
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "fuzz-counts.json").write_text(json.dumps(FUZZ_COUNTS, indent=1) + "\n")
    print(f"fuzz {name}: {tried} inputs, {len(failures)} failures")
    assert tried >= min(FUZZ_EXAMPLES, 50) and not failures, failures[:5]


def _apply(data: bytes, ops: list[tuple]) -> bytes:
    out = bytearray(data)
    for op, position, arg in ops:
        i = position % (len(out) + 1)
        if op == "flip" and out:
            out[min(i, len(out) - 1)] ^= arg
        elif op == "truncate":
            del out[i:]
        elif op == "insert":
            out[i:i] = arg
        elif op == "delete":
            del out[i : i + arg]
        elif op == "overwrite":
            out[i : i + len(arg)] = arg
    return bytes(out)


def byte_mutations(valid: bytes) -> st.SearchStrategy[bytes]:
    """Random bytes, and valid bytes with bytes flipped, cut, inserted, deleted, overwritten."""
    position = st.integers(0, max(len(valid), 1) * 2)
    op = st.one_of(
        st.tuples(st.just("flip"), position, st.integers(1, 255)),
        st.tuples(st.just("truncate"), position, st.none()),
        st.tuples(st.just("insert"), position, st.binary(min_size=1, max_size=16)),
        st.tuples(st.just("delete"), position, st.integers(1, 64)),
        st.tuples(st.just("overwrite"), position, st.binary(min_size=1, max_size=8)),
    )
    mutated = st.lists(op, min_size=1, max_size=4).map(lambda ops: _apply(valid, ops))
    return st.one_of(st.binary(max_size=4096), mutated, mutated)


JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**20), 10**20)
    | st.sampled_from([-1, 0, 1, 3, 40, 10**5, 10**7, 10**9, 2**63])  # sizes at the edges
    | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=12,
)


def _paths(data, prefix=()):
    """Paths to the values of a JSON document (the first items of lists only)."""
    yield prefix
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _paths(value, (*prefix, key))
    elif isinstance(data, list):
        for i, value in enumerate(data[:2]):
            yield from _paths(value, (*prefix, i))


def _replace(data, path, value, delete):
    if not path:
        return value
    data = json.loads(json.dumps(data))
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return data


def json_mutations(valid: dict) -> st.SearchStrategy[bytes]:
    """Valid JSON documents with one value replaced by a random one or deleted."""
    paths = list(_paths(valid))
    edit = st.tuples(st.sampled_from(paths), JSON_VALUES, st.booleans())
    return edit.map(lambda e: json.dumps(_replace(valid, e[0], e[1], e[2] and bool(e[0]))).encode())


def _npz(arrays: dict) -> bytes:
    out = io.BytesIO()
    np.savez(out, **arrays)
    return out.getvalue()


def npz_mutations(valid: bytes) -> st.SearchStrategy[bytes]:
    """Valid ``.npz`` files with one array retyped, reshaped, cut, set or removed."""
    with np.load(io.BytesIO(valid)) as npz:
        arrays = {k: npz[k] for k in npz.files}

    def change(args):
        key, op, value = args
        out = dict(arrays)
        a = out[key]
        if op == "drop":
            del out[key]
        elif op == "dtype":
            out[key] = a.astype(value)
        elif op == "cut":
            out[key] = a.reshape(-1)[: value % (a.size + 1)]
        elif op == "set" and a.size:
            b = a.astype(np.float64).copy().reshape(-1)
            b[value % a.size] = [np.nan, np.inf, -1, 1e300, 2**62][value % 5]
            with np.errstate(invalid="ignore"):  # NaN cast to an integer: any value will do
                out[key] = b.astype(a.dtype) if a.dtype != np.bool_ else b
        elif op == "extra":
            out[f"extra{value}"] = np.zeros(value % 4)
        return _npz(out)

    dtypes = st.sampled_from([np.int32, np.float32, np.float64, np.int64, np.bool_, np.uint8])
    ops = st.one_of(
        st.tuples(st.sampled_from(sorted(arrays)), st.just("drop"), st.none()),
        st.tuples(st.sampled_from(sorted(arrays)), st.just("dtype"), dtypes),
        st.tuples(
            st.sampled_from(sorted(arrays)),
            st.sampled_from(["cut", "set", "extra"]),
            st.integers(0, 10**6),
        ),
    )
    return ops.map(change)


def test_fuzz_latent_model_from_json(po_run):
    valid = LatentModel.from_model(load_model(po_run / "surrogate"), run="run").to_json()
    cases = st.one_of(
        byte_mutations(valid.encode()), json_mutations(json.loads(valid)), st.text(max_size=64)
    )

    def load(case):
        text = case.decode("utf-8", "surrogateescape") if isinstance(case, bytes) else case
        LatentModel.from_json(text)

    _fuzz("LatentModel.from_json", cases, load)


def test_fuzz_load_model(po_run, tmp_path):
    source = po_run / "surrogate"
    names = ("surrogate.json", "surrogate.pt")
    valid = {name: (source / name).read_bytes() for name in names}
    description = json.loads(valid["surrogate.json"])
    cases = st.one_of(
        st.tuples(st.just("surrogate.json"), byte_mutations(valid["surrogate.json"])),
        st.tuples(st.just("surrogate.json"), json_mutations(description)),
        st.tuples(st.just("surrogate.pt"), byte_mutations(valid["surrogate.pt"])),
    )
    directory = tmp_path / "surrogate"
    directory.mkdir()

    def load(case):
        name, data = case
        for n in names:
            (directory / n).write_bytes(data if n == name else valid[n])
        load_model(directory)

    _fuzz("load_model", cases, load)


def test_fuzz_buffer_load(po_run, tmp_path):
    valid = (po_run / "buffer.npz").read_bytes()
    cases = st.one_of(byte_mutations(valid), npz_mutations(valid))
    path = tmp_path / "buffer.npz"

    def load(data):
        path.write_bytes(data)
        TransitionBuffer.load(path)

    _fuzz("TransitionBuffer.load", cases, load)


def _run_cases(run: Path) -> st.SearchStrategy:
    names = [*sorted(TRAIN_FILES), MANIFEST]
    raw = {name: (run / name).read_bytes() for name in names}
    per_file = []
    for name in names:
        per_file.append(st.tuples(st.just(name), byte_mutations(raw[name]), st.booleans()))
        if name.endswith(".json"):
            mutated = json_mutations(json.loads(raw[name]))
            per_file.append(st.tuples(st.just(name), mutated, st.booleans()))
    return st.one_of(per_file)


def _mutated_run(directory: Path, case) -> contextlib.AbstractContextManager:
    """Write one mutated file (and, if ``reseal``, a manifest that matches it); undo after."""
    name, data, reseal = case
    saved = {n: (directory / n).read_bytes() for n in (name, MANIFEST)}

    @contextlib.contextmanager
    def mutated():
        try:
            (directory / name).write_bytes(data)
            if reseal and name != MANIFEST:
                _reseal(directory, name)
            yield
        finally:
            for n, content in saved.items():
                (directory / n).write_bytes(content)

    return mutated()


def test_fuzz_read_run_and_verify_run(po_run, tmp_path):
    directory = copy_run(po_run, tmp_path)

    def load_verify(case):
        with _mutated_run(directory, case):
            verify_run(directory)

    def load_read(case):
        with _mutated_run(directory, case):
            read_run(directory)

    _fuzz("verify_run", _run_cases(po_run), load_verify)
    _fuzz("read_run", _run_cases(po_run), load_read)
    verify_run(directory)  # every mutation was undone


@pytest.mark.parametrize(
    "change",
    [
        {"n_obs": 30_000_000},  # gigabytes of autoencoder weights
        {"state_degree": 120, "cross_terms": True},  # ~10^7 monomials to enumerate
        {"n_latent_state": 10**9},
    ],
)
def test_an_edited_surrogate_description_is_refused_before_anything_is_built(
    po_run, tmp_path, change, monkeypatch
):
    from symctl.surrogate import io as surrogate_io

    directory = shutil.copytree(po_run / "surrogate", tmp_path / "surrogate")
    description = json.loads((directory / "surrogate.json").read_text())
    description["architecture"].update(change)
    (directory / "surrogate.json").write_text(json.dumps(description))
    build, devices = surrogate_io.AESINDyC, []

    def recording(architecture):  # on the meta device a model allocates nothing
        devices.append(torch.get_default_device().type)
        return build(architecture)

    monkeypatch.setattr(surrogate_io, "AESINDyC", recording)
    with pytest.raises(ValueError, match="malformed description|weights do not match"):
        load_model(directory)
    assert set(devices) <= {"meta"}, "a model was built from the edited description"


def test_fuzz_npz_reader_refuses_zip_tricks(tmp_path):
    """Hand-made archives: a huge declared array, a compressed member, a bare .npy."""
    path = tmp_path / "buffer.npz"
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)}
    )
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("observations.npy", header.getvalue() + b"\0" * 64)
    with pytest.raises(ValueError, match="declares"):
        TransitionBuffer.load(path)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("steps.npy", b"\0" * 10_000)
    with pytest.raises(ValueError, match="compressed"):
        TransitionBuffer.load(path)
    with open(path, "wb") as handle:  # a plain .npy under the name
        np.save(handle, np.zeros(3))
    with pytest.raises(ValueError, match="not a saved buffer"):
        TransitionBuffer.load(path)
