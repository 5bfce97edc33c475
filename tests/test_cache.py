"""The disk caches' storage (cinelens.cache): folders, memory-mapped entries, sidecars, kernel arrays."""

from __future__ import annotations

import numpy as np
import torch

from cinelens.cache import EntryFolder, default_cache_dir, env_cache_dir, read_array, write_array
from cinelens.filters.kernel_cache import KernelCache


def test_both_caches_take_their_folder_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("CINELENS_CACHE_DIR", str(tmp_path / "c"))
    assert env_cache_dir() == default_cache_dir() == tmp_path / "c"
    assert KernelCache().directory == tmp_path / "c"
    assert EntryFolder().entry("abc") == tmp_path / "c" / "psf-abc.pt"
    monkeypatch.delenv("CINELENS_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert env_cache_dir() is None and KernelCache().directory is None  # kernels: memory only
    assert default_cache_dir() == tmp_path / "x" / "cinelens" / "psf"


def test_an_entry_round_trips_mapped_and_its_sidecars_are_listed(tmp_path):
    store = EntryFolder(tmp_path / "psf")
    assert store.sidecars("fam") == [] and not store.has("k1")
    tables = [torch.arange(6.0).reshape(2, 3), torch.ones(1, 1)]
    assert store.write("k1", {"tables": tables, "depths_mm": torch.tensor([1.0, 2.0])})
    assert store.has("k1") and (tmp_path / "psf" / "psf-k1.pt").is_file()
    back = store.read("k1")
    assert all(torch.equal(a, b) for a, b in zip(tables, back["tables"], strict=True))
    assert store.write_sidecar("k1", "fam", {"cache_key": "k1"})
    (tmp_path / "psf" / "psf-k0.fam.json").write_text("{not json")  # damaged: left out
    assert store.sidecars("fam") == [{"cache_key": "k1"}]
    assert store.sidecars("other") == []


def test_a_kernel_array_round_trips_and_a_damaged_one_reads_as_missing(tmp_path):
    arr = np.linspace(0.0, 1.0, 12).reshape(3, 4)
    write_array(tmp_path / "k.npy", arr)
    assert np.array_equal(read_array(tmp_path / "k.npy"), arr)
    (tmp_path / "bad.npy").write_bytes(b"nope")
    assert read_array(tmp_path / "bad.npy") is None and read_array(tmp_path / "none.npy") is None
