"""Atomic file writing: nothing half-written is ever left behind, and nothing the user owns is removed.

Every writer in the package goes through these helpers: data goes to a temporary file in the target's
folder, is flushed and fsynced, then renamed over the target in one step. Files and folders get the
permissions the process's umask gives new ones (as `open` and `mkdir` would), not the private 0600 /
0700 of temporary files, so datasets, checkpoints and results are as readable as anything else the
user writes.

Two folder helpers:
- `atomic_dir(path)`: a folder the package owns whole (a checkpoint step, one image's masks) is
  rebuilt under a temporary name and replaces `path` in one rename.
- `atomic_output_dir(path, owner, overwrite)`: the output folder a user names (`--out`). A command
  replaces only what it wrote itself: the folder's manifest (`OUTPUTS_MANIFEST`) lists the entries
  each command wrote there. A missing or empty folder appears in one rename; a folder holding an
  earlier run of the same command has those entries replaced one by one and everything else kept
  (a toy world's `processed/`, the user's files); any other non-empty folder is refused with
  `OutputExistsError` unless `overwrite`, and even then only the entries this run writes are replaced.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from pixarmesh.errors import OutputExistsError

__all__ = ["atomic_write_text", "atomic_write_bytes", "atomic_open", "atomic_dir", "atomic_output_dir", "check_output_apart",
           "check_output_dir", "OUTPUTS_MANIFEST"]

OUTPUTS_MANIFEST = ".pixarmesh-outputs.json"  # {command: [top-level entries it wrote]}


def _umask() -> int:
    mask = os.umask(0o022)  # reading the umask means setting it; put it straight back
    os.umask(mask)
    return mask


def _public(path: str | os.PathLike, is_dir: bool) -> None:
    """Give a temporary file (0600) or folder (0700) the mode a plain open/mkdir would under the umask."""
    os.chmod(path, (0o777 if is_dir else 0o666) & ~_umask())


def _make_parent(path: Path) -> None:
    """Create `path`'s folder; a file in the way is an error naming the target, not a bare 'File exists'."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise NotADirectoryError(errno.ENOTDIR, "cannot create its folder: a file is in the way", str(path)) from None


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator:
    """Open a temporary file beside `path`; on a clean exit it replaces `path`, on error it vanishes."""
    if "w" not in mode:
        raise ValueError(f"atomic_open writes only, got mode {mode!r}")
    path = Path(path)
    if path.is_dir():  # checked first: os.replace would name the temporary file
        raise IsADirectoryError(errno.EISDIR, "is a folder; pass a file path", str(path))
    _make_parent(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        _public(tmp, is_dir=False)
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_open(path, "w") as f:
        f.write(text)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def _temp_dir_beside(path: Path, tag: str = "") -> Path:
    _make_parent(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.{tag}", suffix=".tmp", dir=path.parent))
    _public(tmp, is_dir=True)
    return tmp


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Build a folder the package owns whole under a temporary name; on a clean exit it replaces `path` in one rename."""
    path = Path(path)
    tmp = _temp_dir_beside(path)
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _read_manifest(path: Path) -> dict[str, list[str]]:
    try:
        data = json.loads((path / OUTPUTS_MANIFEST).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _user_entries(path: Path) -> list[str]:
    """The entries of an existing folder, the manifest left out."""
    return sorted(p.name for p in path.iterdir() if p.name != OUTPUTS_MANIFEST)


def check_output_dir(path: str | os.PathLike, owner: str, overwrite: bool = False) -> None:
    """Raise `OutputExistsError` unless `atomic_output_dir(path, owner, overwrite)` may write there.

    Call it before slow work, so a refused run stops at once.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"output folder {path} is a file; pass a folder path")
    if not path.is_dir() or overwrite or owner in _read_manifest(path):
        return
    entries = _user_entries(path)
    if entries:
        shown = ", ".join(entries[:5]) + (f" and {len(entries) - 5} more" if len(entries) > 5 else "")
        raise OutputExistsError(
            f"output folder {path} is not empty ({shown}) and was not written by `pixarmesh {owner}`; "
            f"choose a new or empty folder, or pass --overwrite to replace only {owner}'s own outputs there")


def check_output_apart(out: str | os.PathLike, inputs: dict[str, str | os.PathLike | list | None]) -> None:
    """Raise `OutputExistsError` when the output folder `out` is a file or is one of the command's input
    folders (`inputs`: option name -> path or paths; a file stands for its folder), where the command's
    files (`summary.json`, `metrics.json` ...) would replace or mix with the inputs' own; raise
    `NotADirectoryError` when a file is in the way of creating `out`.

    A new folder inside an input is allowed. Call it before any work.
    """
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"output folder {path} is a file; pass a folder path")
    above = next((p for p in path.absolute().parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"cannot create this output folder: {above} is a file", str(path))
    target = path.resolve()
    for flag, value in inputs.items():
        for given in value if isinstance(value, (list, tuple)) else [value]:
            if given is None:
                continue
            folder = Path(given).resolve()
            folder = folder.parent if folder.is_file() else folder
            if folder == target:
                raise OutputExistsError(f"--out {out} is the {flag} folder {given}: the outputs would mix with its "
                                        f"files; choose another output folder (a new one inside it is fine)")


@contextlib.contextmanager
def atomic_output_dir(path: str | os.PathLike, owner: str, overwrite: bool = False) -> Iterator[Path]:
    """Build the output folder of command `owner` under a temporary name, then put it in place (module docstring)."""
    path = Path(path)
    check_output_dir(path, owner, overwrite)
    tmp = _temp_dir_beside(path)
    try:
        yield tmp
        written = sorted(p.name for p in tmp.iterdir() if p.name != OUTPUTS_MANIFEST)
        manifest = _read_manifest(path) if path.is_dir() else {}
        previous = manifest.get(owner, [])
        manifest[owner] = written
        if not path.is_dir() or not _user_entries(path):
            atomic_write_text(tmp / OUTPUTS_MANIFEST, json.dumps(manifest, indent=1) + "\n")
            (path / OUTPUTS_MANIFEST).unlink(missing_ok=True)
            os.replace(tmp, path)  # rename(2) replaces an empty folder whole
            return
        _swap_entries(tmp, path, written, [n for n in previous if n not in written])
        atomic_write_text(path / OUTPUTS_MANIFEST, json.dumps(manifest, indent=1) + "\n")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(tmp, ignore_errors=True)


def _swap_entries(tmp: Path, path: Path, written: list[str], dropped: list[str]) -> None:
    """Move each new entry of `tmp` over its namesake in `path`; remove `dropped` (earlier outputs not written again)."""
    trash = _temp_dir_beside(path, "old.")
    try:
        for name in [*written, *dropped]:
            if (path / name).exists() or (path / name).is_symlink():
                os.replace(path / name, trash / name)
            if name in written:
                os.replace(tmp / name, path / name)
    finally:
        shutil.rmtree(trash, ignore_errors=True)
