"""Reading and writing result files: writes are atomic, so a reader (or a resumed run) never sees half a
file; reads fail in one line."""

from __future__ import annotations

import contextlib
import json
import os
import tarfile
from collections.abc import Callable, Iterable, Iterator
from datetime import datetime
from typing import Any

PROJECT_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
"""The folder holding the ``asap_robotics`` package: the repository, in a source checkout."""


def portable_path(path: str) -> str:
    """``path`` as a result file records it: relative to the repository when inside it (so that committed
    results name their files the same on every machine), else relative to the working directory when
    inside that, else absolute."""
    absolute = os.path.abspath(path)
    checkout = PROJECT_ROOT if os.path.isfile(os.path.join(PROJECT_ROOT, "pyproject.toml")) else None
    for base in (checkout, os.getcwd()):
        if base is not None and os.path.commonpath([absolute, base]) == base:
            return os.path.relpath(absolute, base)
    return absolute


def resolve_path(path: str) -> str:
    """A path read from a result file: relative ones are the repository's (see :func:`portable_path`)."""
    if os.path.isabs(path):
        return path
    in_project = os.path.join(PROJECT_ROOT, path)
    return in_project if os.path.exists(in_project) else os.path.abspath(path)


def checkpoint_iteration(name: str) -> int | None:
    """N of a file named ``model_N.pt`` (rsl-rl's checkpoint after N + 1 iterations); None for any other
    name."""
    number = name[len("model_") : -len(".pt")]
    return int(number) if name.startswith("model_") and name.endswith(".pt") and number.isdigit() else None


def checkpoint_names(folder: str) -> dict[int, str]:
    """The ``model_N.pt`` file names of a run folder by N (empty when there is no such folder)."""
    if not os.path.isdir(folder):
        return {}
    return {n: name for name in os.listdir(folder) if (n := checkpoint_iteration(name)) is not None}


def move_into_superseded(paths: list[str], parent: str) -> str:
    """Move ``paths`` into a new ``superseded_<date>`` folder of ``parent`` (a resume's old branch, an
    earlier report): kept, out of the way of what replaces them. Returns the folder."""
    folder = os.path.join(parent, f"superseded_{datetime.now().strftime('%Y-%m-%d_%H-%M-%S')}")
    os.makedirs(folder, exist_ok=True)
    for path in paths:
        os.replace(path, os.path.join(folder, os.path.basename(path)))
    return folder


@contextlib.contextmanager
def atomic_output(path: str, suffix: str = "") -> Iterator[str]:
    """A temporary path beside ``path`` for a writer to fill, renamed onto ``path`` when the block ends and
    deleted if it raises: a reader finds the old file or the new one, never half of one, and a failed write
    leaves no stray temporary behind. ``suffix`` ends the temporary name, for writers that pick their format
    from it (``.onnx``, ``.npz``)."""
    tmp = f"{path}.tmp{suffix}"
    try:
        yield tmp
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    os.replace(tmp, path)


def write_json(path: str, data: Any) -> None:
    """Write ``data`` as indented JSON to ``path``, atomically, ending in a newline as text files do."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_output(path) as tmp, open(tmp, "w") as f:
        json.dump(data, f, indent=2)
        f.write("\n")


def write_tar_gz(
    path: str,
    members: Iterable[tuple[str, str]],
    keep: Callable[[tarfile.TarInfo], tarfile.TarInfo | None] | None = None,
) -> None:
    """Write a gzipped tar to ``path``, atomically, so that an interrupted write leaves the old archive
    whole. ``members`` are (file or folder, its name in the archive) pairs, folders
    added with all they hold; ``keep`` is tarfile's filter (None for a member drops it)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_output(path) as tmp, tarfile.open(tmp, "w:gz") as archive:
        for source, name in members:
            archive.add(source, arcname=name, filter=keep)


def read_json(path: str) -> Any:
    """The JSON in ``path``; a one-line ``ValueError`` if it does not parse."""
    with open(path) as f:
        try:
            return json.load(f)
        except json.JSONDecodeError as error:
            raise ValueError(f"{path} is not valid JSON: {error}") from None
