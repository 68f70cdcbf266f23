# Warp kernels unpack wp.tid() and take tiles in ways mypy cannot type (Warp compiles them, not Python):
# mypy: disable-error-code="misc,arg-type"
"""CUDA kernels compiled ahead of time on the CPU (``benchmarks/cuda_kernels.py``): each lands where Warp's
loader on a GPU looks for it, in the archive layout that the campaign's chunk calls unpack."""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import campaign
import cuda_kernels


@wp.kernel
def doubled(values: wp.array(dtype=float)):  # type: ignore[valid-type]
    i = wp.tid()
    values[i] = 2.0 * values[i]


TILE = 32


@wp.kernel
def row_sums(values: wp.array2d(dtype=float), sums: wp.array(dtype=float)):  # type: ignore[valid-type]
    row, _ = wp.tid()
    tile = wp.tile_load(values[row], shape=TILE)
    wp.tile_store(sums, wp.tile_sum(tile), offset=row)


def test_a_cpu_launch_records_the_block_size_the_same_launch_has_on_a_card() -> None:
    values = wp.ones(4, dtype=float, device="cpu")
    rows = wp.ones((3, TILE), dtype=float, device="cpu")
    sums = wp.zeros(3, dtype=float, device="cpu")
    with cuda_kernels.recording_cuda_variants() as variants:
        wp.launch(doubled, dim=4, inputs=[values], device="cpu")
        wp.launch_tiled(row_sums, dim=[3], inputs=[rows], outputs=[sums], block_dim=TILE, device="cpu")
    # The launches ran, on the CPU, at its one thread a block
    assert values.numpy().tolist() == [2.0] * 4 and sums.numpy().tolist() == [float(TILE)] * 3
    assert {b for (_, b) in doubled.module.execs} == {1}
    # What a card loads: Warp's default block size for the plain launch, the requested one for the tiled
    assert variants == {(doubled.module, cuda_kernels.CUDA_DEFAULT_BLOCK_DIM), (row_sums.module, TILE)}
    # and the CPU's own variant has another cache name, which no card would look up
    assert doubled.module.get_module_identifier(block_dim=1) != doubled.module.get_module_identifier(
        block_dim=cuda_kernels.CUDA_DEFAULT_BLOCK_DIM
    )
    # Launches after the block are not recorded, and Warp's own functions are back
    wp.launch(doubled, dim=4, inputs=[values], device="cpu")
    assert len(variants) == 2 and wp.launch.__module__ == "warp._src.context"


def test_a_tiled_module_compiles_for_sm90_at_its_card_block_size(tmp_path: Path) -> None:
    assert cuda_kernels.compile_for_cuda(row_sums.module, TILE, str(tmp_path)) == []
    identifier = row_sums.module.get_module_identifier(block_dim=TILE)
    assert (tmp_path / identifier / f"{identifier}.sm90.cubin").read_bytes().startswith(b"\x7fELF")


def test_a_launched_module_compiles_for_sm90_where_the_gpu_looks_and_travels_in_the_campaign_archive(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    values = wp.ones(4, dtype=float, device="cpu")
    with cuda_kernels.recording_cuda_variants() as variants:
        wp.launch(doubled, dim=4, inputs=[values], device="cpu")
    module = doubled.module
    (block_dim,) = [b for m, b in variants if m is module]

    cache = tmp_path / "compiled"
    assert cuda_kernels.compile_for_cuda(module, block_dim, str(cache)) == []
    identifier = module.get_module_identifier(block_dim=block_dim)
    # The names Warp's loader forms on an sm_90 card, in both of its output formats
    cubin_name = module._get_compile_output_name(None, 90, use_ptx=False, block_dim=block_dim)
    ptx_name = module._get_compile_output_name(None, 90, use_ptx=True, block_dim=block_dim)
    assert (cubin_name, ptx_name) == (f"{identifier}.sm90.cubin", f"{identifier}.sm90.ptx")
    assert (cache / identifier / cubin_name).read_bytes().startswith(b"\x7fELF")
    assert ".target sm_90" in (cache / identifier / ptx_name).read_text()

    archive = tmp_path / "kernels.tar.gz"
    cuda_kernels.pack(str(cache), str(archive), merge=False)
    with tarfile.open(archive) as packed:
        assert not [name for name in packed.getnames() if name.endswith((".cu", ".cpp"))]
    for variable in campaign.KERNEL_CACHE_DIRS:
        monkeypatch.setenv(variable, "unset by the test")
    root = tmp_path / "lease"
    campaign.use_kernel_cache(str(root), str(archive))
    # Where Warp itself looks under the WARP_CACHE_PATH that the campaign sets for its runs
    found = subprocess.run(
        [sys.executable, "-c", "import warp; warp.init(); print(warp.config.kernel_cache_dir)"],
        capture_output=True,
        text=True,
        check=True,
    )
    warp_cache = Path(found.stdout.strip().splitlines()[-1])
    assert warp_cache.parent == Path(os.environ["WARP_CACHE_PATH"]).resolve()
    for name in (cubin_name, ptx_name, f"{identifier}.meta"):
        assert (warp_cache / identifier / name).is_file(), name
    # What a chunk call reports of its cache: compiled here (source beside the binary) or carried in
    assert campaign.warp_module_census(str(cache)) == (0, 1)
    assert campaign.warp_module_census(str(root)) == (1, 0)

    # A later run adds its modules to what the archive already holds
    other = tmp_path / "other"
    (other / "wp_other_0000000").mkdir(parents=True)
    (other / "wp_other_0000000" / "wp_other_0000000.sm90.cubin").write_bytes(b"\x7fELF other")
    cuda_kernels.pack(str(other), str(archive), merge=True)
    with tarfile.open(archive) as packed:
        names = packed.getnames()
    version = wp.config.version
    assert f"warp/{version}/{identifier}/{cubin_name}" in names
    assert f"warp/{version}/wp_other_0000000/wp_other_0000000.sm90.cubin" in names
