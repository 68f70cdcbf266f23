"""Result files are written whole or not at all."""

from __future__ import annotations

import pathlib
import tarfile

import pytest

from asap_robotics.files import atomic_output, read_json, write_json, write_tar_gz


def member_bytes(archive: tarfile.TarFile, name: str) -> bytes:
    member = archive.extractfile(name)
    assert member is not None, f"{name} is not a file in the archive"
    return member.read()


def test_a_tar_written_holds_its_members_under_their_names_and_the_filter_drops_some(tmp_path) -> None:
    folder = tmp_path / "cache"
    (folder / "module").mkdir(parents=True)
    (folder / "module" / "kernel.cubin").write_bytes(b"binary")
    (folder / "module" / "kernel.cu").write_text("source")
    (tmp_path / "status.json").write_text("{}")
    path = tmp_path / "out" / "archive.tar.gz"

    def without_sources(member: tarfile.TarInfo) -> tarfile.TarInfo | None:
        return None if member.name.endswith(".cu") else member

    members = [(str(folder), "warp"), (str(tmp_path / "status.json"), "status.json")]
    write_tar_gz(str(path), members, keep=without_sources)

    with tarfile.open(path) as archive:
        files = {member.name for member in archive.getmembers() if member.isfile()}
        assert files == {"warp/module/kernel.cubin", "status.json"}
        assert member_bytes(archive, "warp/module/kernel.cubin") == b"binary"
    assert not (tmp_path / "out" / "archive.tar.gz.tmp").exists()


def test_a_write_that_fails_midway_leaves_the_old_archive_whole(tmp_path) -> None:
    first = tmp_path / "first.txt"
    first.write_text("kept")
    path = tmp_path / "archive.tar.gz"
    write_tar_gz(str(path), [(str(first), "first.txt")])

    with pytest.raises(FileNotFoundError):
        write_tar_gz(str(path), [(str(first), "first.txt"), (str(tmp_path / "missing.txt"), "missing.txt")])

    with tarfile.open(path) as archive:
        assert archive.getnames() == ["first.txt"]
        assert member_bytes(archive, "first.txt") == b"kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["archive.tar.gz", "first.txt"]


def test_a_json_that_cannot_be_encoded_keeps_the_old_file_and_leaves_no_temporary(tmp_path) -> None:
    path = tmp_path / "report.json"
    write_json(str(path), {"return": 1.0})

    with pytest.raises(TypeError):
        write_json(str(path), {"return": object()})

    assert read_json(str(path)) == {"return": 1.0}
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_an_atomic_output_is_renamed_into_place_only_when_its_block_ends(tmp_path) -> None:
    path = tmp_path / "policy.onnx"
    with atomic_output(str(path), suffix=".onnx") as tmp:
        assert tmp.endswith(".onnx") and tmp != str(path)
        pathlib.Path(tmp).write_bytes(b"new")
        assert not path.exists()
    assert path.read_bytes() == b"new"
    assert [p.name for p in tmp_path.iterdir()] == ["policy.onnx"]
