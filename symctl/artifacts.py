"""Safe artifact files: atomic writes, the checksum manifest of a run directory, typed errors.

Atomic writes
    :func:`atomic_write_bytes`, :func:`atomic_write_text`, :func:`atomic_write_json` and
    :func:`atomic_write` (for writers that take a file object, ``torch.save`` or
    ``np.savez``) write to a hidden temporary file in the target's directory, flush and
    ``fsync`` it, ``os.replace`` it onto the target and ``fsync`` the directory where the OS
    allows. :func:`atomic_path` does the same for writers that need a path (matplotlib's
    ``savefig``). A crash at any moment leaves either the old file or the new one under the
    final name, never a part of one; what it can leave is a hidden ``.NAME.tmp-*`` file,
    which nothing reads.

The manifest
    ``MANIFEST.json`` (schema ``symctl-run``, version 1) lists every artifact of a run
    directory with its size and SHA-256, the stage that wrote it, the preset and the symctl
    version. ``save_run`` writes it last, so it is what marks a finished run; every later
    stage updates it with :func:`recording_stage`, which unlists the stage's files before
    the stage writes and lists them again once it has finished, so a stage interrupted
    halfway leaves files that loaders refuse as not recorded. :func:`check_files` compares
    the directory with the manifest.

All errors subclass :class:`RunFileError`, itself a ``ValueError``, and name the file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import secrets
import stat
import zipfile
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field, replace
from importlib.metadata import version
from pathlib import Path, PurePosixPath
from typing import IO, Any

import numpy as np

__all__ = [
    "MANIFEST",
    "SCHEMA",
    "SCHEMA_VERSION",
    "STAGES",
    "CorruptArtifactError",
    "FileRecord",
    "IncompatibleVersionError",
    "Manifest",
    "MissingArtifactError",
    "MissingStageError",
    "PresetMismatchError",
    "RunFileError",
    "UnfinishedRunError",
    "atomic_path",
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "check_files",
    "check_format",
    "check_npz",
    "read_json",
    "read_manifest",
    "record_files",
    "recording_stage",
    "write_manifest",
]

MANIFEST = "MANIFEST.json"
SCHEMA, SCHEMA_VERSION = "symctl-run", 1
#: The stages that write into a run directory, named as their ``symctl`` commands.
STAGES = ("train", "equations", "analyze", "benchmark")


# -- errors ----------------------------------------------------------------------------------


class RunFileError(ValueError):
    """A run directory is missing a file or does not match its config.

    Attributes
    ----------
    path : Path or None
        The file (or directory) the error is about.
    """

    def __init__(self, message: str, path: str | os.PathLike[str] | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else Path(path)


class UnfinishedRunError(RunFileError):
    """A run directory has no ``MANIFEST.json``: unfinished, or written before manifests."""


class MissingArtifactError(RunFileError):
    """A file the manifest lists is missing."""


class CorruptArtifactError(RunFileError):
    """A file is truncated, differs from its checksum, or does not parse."""


class IncompatibleVersionError(RunFileError):
    """A file is of another format, or of a format version this symctl cannot read."""


class PresetMismatchError(RunFileError):
    """A file belongs to another preset than the run."""


class MissingStageError(RunFileError):
    """A stage's input is missing: the message names the command that writes it."""


# -- atomic writes ---------------------------------------------------------------------------


def _temporary(path: Path) -> tuple[Path, int]:
    """Create a fresh hidden file next to ``path`` and open it for writing.

    The name keeps ``path``'s suffix (``np.savez`` and ``savefig`` look at it); the mode
    follows the umask like any new file's.
    """
    while True:
        tmp = path.with_name(f".{path.stem}.tmp-{secrets.token_hex(4)}{path.suffix}")
        try:
            return tmp, os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:  # pragma: no cover - 32 random bits collided
            continue


def _fsync_directory(directory: Path) -> None:
    """Make a rename in ``directory`` durable (POSIX; a no-op where directories can't open)."""
    try:
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # pragma: no cover - Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse fsync on a directory
        pass
    finally:
        os.close(fd)


def _commit(tmp: Path, path: Path) -> None:
    os.replace(tmp, path)
    _fsync_directory(path.parent)


def atomic_write(path: str | os.PathLike[str], writer: Callable[[IO[bytes]], object]) -> Path:
    """Call ``writer(file)`` on a temporary binary file and move it onto ``path`` when done.

    Parameters
    ----------
    path : path
        The final file; its directory must exist.
    writer : callable
        Writes the content to the open binary file it receives, say
        ``lambda f: torch.save(state, f)``. If it raises, ``path`` is left as it was.

    Returns
    -------
    Path
    """
    target = Path(path)
    tmp, fd = _temporary(target)
    try:
        with os.fdopen(fd, "wb") as handle:
            writer(handle)
            handle.flush()
            os.fsync(handle.fileno())
        _commit(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see the module docstring)."""
    return atomic_write(path, lambda handle: handle.write(data))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], data: Any, indent: int | None = 1) -> Path:
    """Write ``data`` as JSON (no NaN or infinity: ``allow_nan=False``) with a final newline."""
    return atomic_write_text(path, json.dumps(data, indent=indent, allow_nan=False) + "\n")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path to write to, moved onto ``path`` when the block ends without error.

    For writers that need a file name: ``with atomic_path(p) as tmp: fig.savefig(tmp)``. The
    temporary name keeps ``path``'s suffix. If the block raises, ``path`` is left as it was.
    """
    target = Path(path)
    tmp, fd = _temporary(target)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        _commit(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


# -- reading JSON ----------------------------------------------------------------------------


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON (symctl never writes NaN or infinity)")


def read_json(
    path: str | os.PathLike[str], fmt: str | None = None, format_version: int | None = None
) -> dict[str, Any]:
    """Read a JSON object from ``path``, checking its ``format`` and ``format_version``.

    Raises
    ------
    MissingArtifactError
        If the file does not exist.
    CorruptArtifactError
        If it is not UTF-8 JSON holding an object.
    IncompatibleVersionError
        If ``fmt`` is given and the file's format or version differ.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_bytes().decode("utf-8"), parse_constant=_no_constant)
    except FileNotFoundError:
        raise MissingArtifactError(f"{path} is missing", path) from None
    except (OSError, ValueError, RecursionError) as err:  # JSON and UTF-8 errors are ValueErrors
        raise CorruptArtifactError(f"{path} is not readable JSON: {err}", path) from None
    if not isinstance(data, dict):
        raise CorruptArtifactError(f"{path} must hold a JSON object", path)
    if fmt is not None:
        check_format(path, data, fmt, format_version)
    return data


def check_format(path: Path, data: dict[str, Any], fmt: str, format_version: int | None) -> None:
    """Raise :class:`IncompatibleVersionError` unless ``data`` is ``fmt`` of that version."""
    found = (data.get("format"), data.get("format_version"))
    if found != (fmt, format_version):
        what = "no format field" if found == (None, None) else f"{found[0]!r} version {found[1]!r}"
        raise IncompatibleVersionError(
            f"{path} is {what}; this symctl reads {fmt!r} version {format_version} (was it "
            "written by another version of symctl?)",
            path,
        )


# -- the manifest ----------------------------------------------------------------------------

_HEX64 = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class FileRecord:
    """One artifact in the manifest: its size in bytes, SHA-256 and the stage that wrote it."""

    size: int
    sha256: str
    stage: str = "train"


@dataclass(frozen=True)
class Manifest:
    """The content of ``MANIFEST.json``.

    Attributes
    ----------
    preset : str
        The run's preset (config) name.
    files : dict of str to FileRecord
        Relative POSIX paths of the artifacts.
    symctl_version : str
        The symctl that wrote the manifest last (for people; not checked).
    """

    preset: str
    files: dict[str, FileRecord] = field(default_factory=dict)
    symctl_version: str = field(default_factory=lambda: version("symctl"))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (files sorted by path)."""
        return {
            "schema": SCHEMA,
            "schema_version": SCHEMA_VERSION,
            "symctl_version": self.symctl_version,
            "preset": self.preset,
            "files": {
                name: {"size": r.size, "sha256": r.sha256, "stage": r.stage}
                for name, r in sorted(self.files.items())
            },
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], path: Path = Path(MANIFEST)) -> Manifest:
        """Rebuild from :meth:`to_dict`, refusing other schemas and malformed entries."""
        found = (data.get("schema"), data.get("schema_version"))
        if found != (SCHEMA, SCHEMA_VERSION):
            raise IncompatibleVersionError(
                f"{path} is schema {found[0]!r} version {found[1]!r}; this symctl reads "
                f"{SCHEMA!r} version {SCHEMA_VERSION}",
                path,
            )
        unknown = set(data) - {"schema", "schema_version", "symctl_version", "preset", "files"}
        preset, files = data.get("preset"), data.get("files")
        written_by = data.get("symctl_version")
        if unknown or not isinstance(preset, str) or not isinstance(written_by, str):
            raise CorruptArtifactError(f"{path} is malformed (keys or preset)", path)
        if not isinstance(files, dict):
            raise CorruptArtifactError(f"{path} must list its files in an object", path)
        records = {}
        for name, entry in files.items():
            if not _safe_name(name) or not isinstance(entry, dict):
                raise CorruptArtifactError(f"{path} lists an invalid entry {name!r}", path)
            size, digest, stage = entry.get("size"), entry.get("sha256"), entry.get("stage")
            if (
                set(entry) != {"size", "sha256", "stage"}
                or type(size) is not int
                or size < 0
                or not isinstance(digest, str)
                or not _HEX64.fullmatch(digest)
                or stage not in STAGES
            ):
                raise CorruptArtifactError(f"{path} has a malformed entry for {name!r}", path)
            records[name] = FileRecord(size, digest, stage)
        return cls(preset, records, written_by)


def _safe_name(name: object) -> bool:
    """A relative POSIX path inside the directory: no ``..``, no absolute, no backslash."""
    if not isinstance(name, str) or not name or "\\" in name or "\0" in name:
        return False
    parts = PurePosixPath(name).parts
    return not PurePosixPath(name).is_absolute() and all(p not in ("", ".", "..") for p in parts)


def _hash(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def record_files(
    directory: str | os.PathLike[str], names: Collection[str], stage: str = "train"
) -> dict[str, FileRecord]:
    """Records of ``names`` (files, or directories taken with every file below them).

    Hidden files (the temporaries of atomic writes) are skipped.
    """
    root = Path(directory)
    records: dict[str, FileRecord] = {}
    for name in names:
        path = root / name
        paths = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for p in paths:
            relative = p.relative_to(root).as_posix()
            if any(part.startswith(".") for part in PurePosixPath(relative).parts):
                continue
            records[relative] = FileRecord(p.stat().st_size, _hash(p), stage)
    return records


def write_manifest(directory: str | os.PathLike[str], manifest: Manifest) -> Path:
    """Write ``directory/MANIFEST.json`` atomically."""
    return atomic_write_json(Path(directory) / MANIFEST, manifest.to_dict())


def read_manifest(directory: str | os.PathLike[str]) -> Manifest:
    """Read ``directory/MANIFEST.json``.

    Raises
    ------
    UnfinishedRunError
        If there is none: the run did not finish, or was written before symctl kept
        manifests.
    CorruptArtifactError, IncompatibleVersionError
        If it does not parse or is of another schema version.
    """
    root = Path(directory)
    path = root / MANIFEST
    if not root.is_dir():
        raise UnfinishedRunError(f"{root} is not a run directory (no such directory)", root)
    if not path.is_file():
        raise UnfinishedRunError(
            f"{root} has no {MANIFEST}: the run did not finish (train it again, or resume it "
            "with `symctl train --resume`), or it was written by a symctl older than the "
            "manifest, which this version does not read",
            path,
        )
    return Manifest.from_dict(read_json(path), path)


def _selected(name: str, names: Collection[str]) -> bool:
    return any(name == n or name.startswith(n.rstrip("/") + "/") for n in names)


def check_files(
    directory: str | os.PathLike[str],
    manifest: Manifest,
    only: Collection[str] | None = None,
    skip_stages: Collection[str] = (),
    hint: Callable[[str, FileRecord], str] | None = None,
) -> None:
    """Check that the listed files exist with their sizes and checksums.

    Parameters
    ----------
    directory : path
    manifest : Manifest
    only : collection of str, optional
        Check only these files or directories (all listed files by default).
    skip_stages : collection of str
        Stages whose files are not checked (a stage about to rewrite its own outputs).
    hint : callable, optional
        ``hint(name, record)`` returns what to tell the user to do, appended to messages.

    Raises
    ------
    MissingArtifactError, CorruptArtifactError
        For the first file (in path order) that is missing, truncated or corrupt.
    """
    root = Path(directory)
    for name, record in sorted(manifest.files.items()):
        if record.stage in skip_stages or (only is not None and not _selected(name, only)):
            continue
        path = root / name
        advice = f"; {hint(name, record)}" if hint else ""
        try:
            info = os.lstat(path)
        except FileNotFoundError:
            raise MissingArtifactError(
                f"{path} is listed in {MANIFEST} but missing{advice}", path
            ) from None
        except OSError as err:
            raise MissingArtifactError(f"{path} cannot be read: {err}{advice}", path) from None
        if not stat.S_ISREG(info.st_mode):
            raise CorruptArtifactError(f"{path} is not a regular file{advice}", path)
        if info.st_size != record.size:
            what = "truncated" if info.st_size < record.size else "corrupt"
            raise CorruptArtifactError(
                f"{path} is {what}: {info.st_size} bytes, {MANIFEST} says {record.size}{advice}",
                path,
            )
        if _hash(path) != record.sha256:
            raise CorruptArtifactError(
                f"{path} is corrupt: its SHA-256 differs from the one in {MANIFEST}{advice}", path
            )


@contextlib.contextmanager
def recording_stage(
    directory: str | os.PathLike[str], stage: str, names: Callable[[], Collection[str]]
) -> Iterator[None]:
    """Unlist ``stage``'s files in the manifest, run the block, then list what it wrote.

    Parameters
    ----------
    directory : path
        A run directory with a manifest.
    stage : str
        One of :data:`STAGES` other than ``"train"``.
    names : callable
        Called after the block: the files or directories the stage wrote.

    If the block raises, the stage's files stay unlisted: loaders then say the stage did
    not finish instead of reading a mix of old and new files.
    """
    if stage not in STAGES[1:]:
        raise ValueError(f"stage must be one of {STAGES[1:]}, got {stage!r}")
    manifest = read_manifest(directory)
    kept = {n: r for n, r in manifest.files.items() if r.stage != stage}
    if len(kept) != len(manifest.files):
        write_manifest(directory, replace(manifest, files=kept))
    yield
    written = record_files(directory, names(), stage)
    manifest = read_manifest(directory)
    kept = {n: r for n, r in manifest.files.items() if r.stage != stage}
    clash = [n for n in written if n in kept]
    if clash:
        raise ValueError(f"stage {stage} wrote {clash[0]}, which another stage owns")
    write_manifest(directory, Manifest(manifest.preset, {**kept, **written}, version("symctl")))


def check_npz(path: str | os.PathLike[str]) -> None:
    """Refuse an archive whose arrays could not be read safely, before numpy reads any.

    Each member must be stored uncompressed (as ``numpy.savez`` writes it),
    fit in the file, and declare an ``.npy`` header whose array is no larger than the
    member: so a damaged header cannot make numpy allocate more than the file holds.
    """
    size = os.path.getsize(path)
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            if info.compress_type != zipfile.ZIP_STORED:
                raise ValueError(f"member {info.filename!r} is compressed")
            if info.file_size > size:
                raise ValueError(f"member {info.filename!r} is larger than the file")
            with archive.open(info) as member:
                version = np.lib.format.read_magic(member)
                read = {
                    (1, 0): np.lib.format.read_array_header_1_0,
                    (2, 0): np.lib.format.read_array_header_2_0,
                }.get(version)
                if read is None:
                    raise ValueError(f"member {info.filename!r} has .npy version {version}")
                shape, _, dtype = read(member)
                if dtype.hasobject:
                    raise ValueError(f"member {info.filename!r} holds Python objects")
                if math.prod(shape) * dtype.itemsize > info.file_size:
                    raise ValueError(
                        f"member {info.filename!r} declares {shape} {dtype} but holds only "
                        f"{info.file_size} bytes"
                    )
