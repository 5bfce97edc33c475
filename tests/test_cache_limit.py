"""The disk cache's bound (cinelens.cache_limit): the size limit and LRU eviction, no write on a nearly full
disk, older versions and killed writers' files swept, sharing between real processes, and the
``cinelens cache`` commands through the real entry point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
import warnings

import pytest
import torch

from cinelens import cache_limit
from cinelens.cache import EntryFolder
from cinelens.cache_limit import PSF_VERSION_TAG, CacheWarning, clear, inventory, parse_size
from cinelens.camera import Filmback, Lens
from cinelens.errors import OptionError
from cinelens.focus import build_psf_bank
from cinelens.focus.tables import PSF_FLOOR, floored, prepare_tables

LENS, FILM = Lens(55.0, 5.6, 290.0), Filmback(10.0, 10.0, 48, 48)
MB = 1024**2


def _key(i: int) -> str:
    return f"{i:032x}"


def _write(store: EntryFolder, i: int, mb: float = 1.0) -> bool:
    return store.write(_key(i), {"tables": [torch.zeros(int(mb * MB) // 4)]})


def test_sizes_parse_as_users_write_them():
    assert parse_size("2G") == parse_size("2GiB") == parse_size("2gb") == 2 * 1024**3
    assert parse_size("500M") == 500 * MB and parse_size("1.5G") == int(1.5 * 1024**3)
    assert parse_size("0") == 0 and parse_size("4096") == 4096
    for bad in ("lots", "-1G", "2X", "", "1e308G", "nan", "inf"):
        with pytest.raises(OptionError, match="--cache-max"):
            parse_size(bad, "--cache-max")


def test_the_least_recently_used_entries_go_first_and_a_read_counts_as_a_use(tmp_path):
    store = EntryFolder(tmp_path, version=PSF_VERSION_TAG, limit=int(3.5 * MB))
    for i in range(3):
        assert _write(store, i)
        os.utime(store.entry(_key(i)), (1000.0 + i, 1000.0 + i))  # 0 oldest, then 1, 2
    store.read(_key(0))  # 0 is used again: now the newest
    assert _write(store, 3)  # 4 MB over 3.5: the least recently used, 1, goes
    assert [store.has(_key(i)) for i in range(4)] == [True, False, True, True]
    assert sum(e.size for e in inventory(tmp_path, PSF_VERSION_TAG)) <= 3.5 * MB
    assert not _write(store, 9, mb=4.0)  # alone over the limit: not written, nothing evicted for it
    assert [store.has(_key(i)) for i in (0, 2, 3, 9)] == [True, True, True, False]


def test_a_bank_and_its_sidecars_are_evicted_together(tmp_path):
    store = EntryFolder(tmp_path, version=PSF_VERSION_TAG, limit=int(1.5 * MB))
    assert _write(store, 0) and store.write_sidecar(_key(0), "0123456789abcdef", {"cache_key": _key(0)})
    os.utime(store.entry(_key(0)), (1000.0, 1000.0))
    assert _write(store, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == [store.entry(_key(1)).name]


def test_a_limit_of_0_turns_the_cache_off(tmp_path, monkeypatch):
    monkeypatch.setenv("CINELENS_CACHE_MAX", "0")
    build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_nearly_full_disk_skips_the_write_with_one_warning(tmp_path, monkeypatch):
    monkeypatch.setattr(cache_limit, "_free_bytes", lambda folder: 100 * MB)  # under MIN_FREE_BYTES
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        bank = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path)
    assert len(bank.tables) > 1 and not any(tmp_path.glob("psf-*.pt"))  # the render goes on, uncached
    lines = [str(w.message) for w in caught if issubclass(w.category, CacheWarning)]
    assert len(lines) == 1 and "nearly full" in lines[0] and str(tmp_path) in lines[0]


def test_older_versions_and_killed_writers_files_are_swept_and_nothing_else(tmp_path):
    old = [
        tmp_path / f"psf-{_key(7)}.pt",
        tmp_path / f"psf-v3-{_key(8)}.pt",
        tmp_path / f"psf-v3-{_key(8)}.f.json",
    ]
    stale = tmp_path / f".psf-{PSF_VERSION_TAG}-{_key(5)}.tmp123-0123abcd.pt"
    fresh = tmp_path / f".psf-{PSF_VERSION_TAG}-{_key(6)}.tmp124-0123abcd.pt"  # a write in progress
    foreign = tmp_path / "notes.txt"
    for p in (*old, stale, fresh, foreign):
        p.write_bytes(b"x" * 10)
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    kinds = {e.kind for e in inventory(tmp_path, PSF_VERSION_TAG)}
    assert kinds == {"old", "partial"}
    cache_limit._swept.clear()
    assert not EntryFolder(tmp_path, version=PSF_VERSION_TAG).has(_key(1))  # the first look sweeps
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([fresh.name, foreign.name])


def test_an_entry_removed_while_mapped_stays_readable_and_is_rebuilt_when_missing(tmp_path):
    bank = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path, floor=PSF_FLOOR)
    again = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path, floor=PSF_FLOOR)  # mapped
    assert [len(clear(tmp_path)) for _ in range(2)] == [1, 0]  # removed under it
    assert all(torch.equal(a, b) for a, b in zip(bank.tables, again.tables, strict=True))
    third = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path, floor=PSF_FLOOR)  # rebuilt
    assert all(torch.equal(a, b) for a, b in zip(bank.tables, third.tables, strict=True))


def test_a_bank_kept_floored_is_what_the_splat_makes_of_the_raw_one(tmp_path):
    raw = build_psf_bank(LENS, FILM, 500.0, 600.0, cache=False)
    kept = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path, floor=PSF_FLOOR)
    assert kept.params["cache_key"] != raw.params["cache_key"]
    assert sum(t.numel() for t in kept.tables) < sum(t.numel() for t in raw.tables) / 2
    for a, b in zip(prepare_tables(raw), prepare_tables(kept), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=0)
    assert prepare_tables(kept)[0] is kept.tables[0]  # used as it is: no second floor
    torch.testing.assert_close(floored(kept.tables[1], PSF_FLOOR), kept.tables[1], rtol=1e-6, atol=0)


_WORKER = textwrap.dedent(
    """
    import sys, torch
    from cinelens.camera import Filmback, Lens
    from cinelens.focus import build_psf_bank
    folder, seed = sys.argv[1], int(sys.argv[2])
    film = Filmback(10.0, 10.0, 48, 48)
    for n in range(12):
        focus = 290.0 + 10.0 * ((seed + n) % 4)
        lens = Lens(55.0, 5.6, focus)
        got = build_psf_bank(lens, film, 500.0, 600.0, cache_dir=folder, floor=1e-4)
        want = build_psf_bank(lens, film, 500.0, 600.0, cache=False, floor=1e-4)
        assert all(torch.equal(a, b) for a, b in zip(got.tables, want.tables)), (seed, n)
    """
)


def test_processes_sharing_a_folder_under_a_tight_limit_always_read_whole_entries(tmp_path):
    """Three real processes build, read and evict the same four banks in one folder whose limit holds
    about two: every bank any of them gets equals a fresh build, and the folder stays within its limit."""
    one = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path / "probe", floor=PSF_FLOOR)
    size = sum(t.numel() * 4 for t in one.tables)
    limit = int(2.5 * size)
    folder = tmp_path / "shared"
    env = dict(os.environ, CINELENS_CACHE_MAX=str(limit))
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WORKER, str(folder), str(s)], env=env, stderr=subprocess.PIPE
        )
        for s in range(3)
    ]
    for p in procs:
        _, err = p.communicate(timeout=240)
        assert p.returncode == 0, err.decode()[-2000:]
    held = sum(e.size for e in inventory(folder, PSF_VERSION_TAG) if e.kind == "psf")
    assert held <= limit + 64 * 1024  # (the sidecars are not counted before they are written)


def test_cache_info_and_clear_through_the_real_entry_point(tmp_path, cinelens_exe):
    env = dict(os.environ, CINELENS_CACHE_DIR=str(tmp_path), CINELENS_CACHE_MAX="1G")
    store = EntryFolder(tmp_path, version=PSF_VERSION_TAG)
    for i in range(3):
        assert _write(store, i)
    os.utime(store.entry(_key(0)), (time.time() - 10 * 86400,) * 2)
    (tmp_path / f"psf-{_key(9)}.pt").write_bytes(b"old")

    def run(*args):
        p = subprocess.run([*cinelens_exe, "cache", *args], env=env, capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        return p.stdout

    info = json.loads(run("info", "--json"))
    assert info["folder"] == str(tmp_path) and info["limit_bytes"] == 1024**3 and info["entries"] == 4
    assert info["kinds"]["psf"]["entries"] == 3 and info["kinds"]["old"]["entries"] == 1
    assert info["kinds"]["psf"]["oldest_use_s"] > 9 * 86400
    text = run("info")
    assert str(tmp_path) in text and "limit 1.0 GiB" in text and "PSF banks: 3" in text
    gone = json.loads(run("clear", "--older-than", "5", "--json"))
    assert gone["removed"] == 1 and not store.has(_key(0)) and store.has(_key(1))
    assert "removed 3 entries" in run("clear")
    assert list(tmp_path.iterdir()) == []
    bad = subprocess.run(
        [*cinelens_exe, "cache", "clear", "--older-than", "soon"], env=env, capture_output=True, text=True
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--older-than" in bad.stderr


def test_focus_cache_max_0_leaves_no_entry_and_a_bad_size_is_one_error_line(tmp_path, cinelens_exe):
    import numpy as np

    from cinelens.image import write_exr

    src = tmp_path / "in.exr"
    z = np.full((16, 24), 900.0, np.float32)
    z[:, 12:] = 400.0
    write_exr(src, {"R,G,B": np.full((16, 24, 3), 0.25, np.float32), "Z": z})
    env = dict(os.environ, CINELENS_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("CINELENS_CACHE_MAX", None)
    cmd = [
        *cinelens_exe,
        "focus",
        str(src),
        "-F",
        "55",
        "-n",
        "2.8",
        "-U",
        "600",
        "--depth-units",
        "mm",
        "-q",
    ]
    ok = subprocess.run(
        [*cmd, "-o", str(tmp_path / "a.exr"), "--cache-max", "0"], env=env, capture_output=True
    )
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "a.exr").is_file() and not list((tmp_path / "cache").glob("psf-*"))
    ok = subprocess.run([*cmd, "-o", str(tmp_path / "b.exr")], env=env, capture_output=True)
    assert ok.returncode == 0 and list((tmp_path / "cache").glob(f"psf-{PSF_VERSION_TAG}-*.pt"))
    bad = subprocess.run(
        [*cmd, "-o", str(tmp_path / "c.exr"), "--cache-max", "lots"], env=env, capture_output=True, text=True
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--cache-max" in bad.stderr
    assert not (tmp_path / "c.exr").exists()
