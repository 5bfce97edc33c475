"""No file under its final name unless it is complete: every writer, on a disk that fills up.

The failing disk is real: a file-size limit (``RLIMIT_FSIZE``, with ``SIGXFSZ`` ignored) makes the
kernel refuse the write that crosses it, as a full disk does, under OpenImageIO's C++ writers
and Pillow's alike; with the privileges to mount one, a real 1 MiB ``tmpfs`` fills up under a
whole ``shot render``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import resource
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from typer.testing import CliRunner

from cinelens.cache import write_tensors
from cinelens.cli.app import app
from cinelens.errors import ImageIOError
from cinelens.filters.kernels import KernelCache
from cinelens.image import read_exr, write_exr, write_png, write_text_atomic
from cinelens.image.preview import animated_preview, contact_sheet
from cinelens.samples import SampleBuffer
from cinelens.samples.deepexr import read_deep_exr, write_deep_exr

ROOT = Path(__file__).resolve().parent.parent
FOCUS_PULL = ROOT / "shots" / "focus_pull.usda"
LIMIT = 4096
rng = np.random.default_rng(7)
NOISE = rng.uniform(0, 1, (96, 96, 3)).astype(np.float32)


@contextlib.contextmanager
def file_size_limit(nbytes: int):
    """Writes past ``nbytes`` in any one file fail with EFBIG, as on a full disk."""
    old = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old)


def _samples(n: int = 4000) -> SampleBuffer:
    xy = np.sort(rng.uniform(0, 40, size=(n, 2)).astype(np.float32), axis=0)
    return SampleBuffer(
        film_xy=torch.tensor(xy),
        rgb=torch.tensor(rng.uniform(size=(n, 3)).astype(np.float32)),
        depth=torch.tensor(rng.uniform(1, 1e4, n).astype(np.float32)),
        surface_id=torch.zeros(n, dtype=torch.int32),
        width_px=40,
        height_px=40,
    )


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> list[Path]:
    d = tmp_path_factory.mktemp("pngs")
    return [write_png(d / f"f{i}.png", np.roll(NOISE, i, axis=0)) for i in range(4)]


WRITERS = {
    "exr": lambda p, fr: write_exr(p, {"R,G,B": NOISE}, {"note": "x"}),
    "png": lambda p, fr: write_png(p, NOISE),
    "deep exr": lambda p, fr: write_deep_exr(p, _samples()),
    "contact sheet": lambda p, fr: contact_sheet(fr, ["a", "b", "c", "d"], p, thumb_width=96),
    "gif": lambda p, fr: animated_preview(fr, p),
    "json": lambda p, fr: write_text_atomic(p, json.dumps(NOISE.tolist())),
    "kernel cache": lambda p, fr: KernelCache(directory=p.parent).put(p.stem, NOISE),
}
SUFFIX = {"contact sheet": ".png", "gif": ".gif", "json": ".json", "kernel cache": ".npy", "png": ".png"}


def _no_temporaries(folder: Path) -> None:
    assert not [p.name for p in folder.iterdir() if ".tmp" in p.name], "a temporary file was left behind"


@pytest.mark.parametrize("kind", list(WRITERS))
def test_a_write_that_fails_leaves_nothing_under_the_final_name(tmp_path, frames, kind):
    path = tmp_path / f"out{SUFFIX.get(kind, '.exr')}"
    with file_size_limit(LIMIT), pytest.raises(ImageIOError) as info:
        WRITERS[kind](path, frames)
    message = str(info.value)
    assert message.startswith(f"{path}: cannot write: ") and "\n" not in message, message
    assert not path.exists()
    _no_temporaries(tmp_path)
    # the same write with room succeeds, and a later failing write keeps the complete file
    WRITERS[kind](path, frames)
    before = path.read_bytes()
    with file_size_limit(LIMIT), pytest.raises(ImageIOError):
        WRITERS[kind](path, frames)
    assert path.read_bytes() == before
    _no_temporaries(tmp_path)


def test_written_files_read_back_whole(tmp_path, frames):
    assert read_exr(WRITERS["exr"](tmp_path / "a.exr", frames)).pixels.shape == (96, 96, 3)
    assert len(read_deep_exr(WRITERS["deep exr"](tmp_path / "d.exr", frames))) == 4000
    with Image.open(WRITERS["gif"](tmp_path / "g.gif", frames)) as im:
        assert im.n_frames == 4


def test_a_psf_cache_that_cannot_be_written_costs_only_the_next_build(tmp_path):
    path = tmp_path / "bank.pt"
    with file_size_limit(LIMIT):
        assert not write_tensors(path, {"tables": [torch.rand(64, 64, dtype=torch.float64)]})
    assert not path.exists()
    _no_temporaries(tmp_path)


def test_a_folder_that_cannot_be_made_is_one_error_naming_the_path(tmp_path):
    target = tmp_path / "a_file"
    target.write_text("x")
    with pytest.raises(ImageIOError, match=r"a_file/sub/out\.png: cannot write: Not a directory"):
        write_png(target / "sub" / "out.png", NOISE)


def _assert_every_final_file_is_complete(folder: Path) -> list[Path]:
    """Every file under a final name reads back whole; return the EXRs."""
    _no_temporaries(folder)
    for p in folder.glob("*.png"):
        with Image.open(p) as im:
            im.load()
    for p in folder.glob("*.gif"):
        with Image.open(p) as im:
            im.seek(im.n_frames - 1)
    exrs = sorted(folder.glob("focus_pull.*.exr"))
    for p in exrs:
        assert read_exr(p).metadata["complete"] == 1
    return exrs


def _check_failed_render(stderr: str, out: Path, n_frames: int) -> None:
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr
    assert any(
        re.match(rf"cinelens: failed: {re.escape(str(out))}/focus_pull\.\d{{4}}\.exr \(frame \d+\): ", ln)
        for ln in lines
    ), stderr
    last = lines[-1]
    assert last.startswith("cinelens: error: ") and f"of {n_frames} frames failed: " in last
    assert "to render them again: cinelens shot render " in last and last.endswith(" --resume")
    assert "--resolution 24x24" in last and f"-o {out}" in last


def test_render_on_a_filling_disk_keeps_only_complete_files_and_says_how_to_resume(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    cmd = [sys.executable, "-m", "cinelens", "shot", "render", str(FOCUS_PULL), "-o", str(out)]
    cmd += ["--frames", "1-3", "--resolution", "24x24"]

    def limit() -> None:  # in the child: every file past 8 KB (a frame EXR) fails, as on a full disk
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (8_000, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    env = {**os.environ, "CINELENS_CACHE_DIR": str(tmp_path / "cache")}
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=limit, env=env)
    assert p.returncode == 2, p.stderr
    _check_failed_render(p.stderr, out, 3)
    assert _assert_every_final_file_is_complete(out) == []
    again = p.stderr.strip().splitlines()[-1].split("to render them again: ", 1)[1]
    assert again.startswith(f"cinelens shot render {FOCUS_PULL} -o {out} --frames 1-3 ")
    # the command it gives renders the frames once there is room
    args = shlex.split(again)[1:]
    r = CliRunner().invoke(app, [*args, "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout.strip().splitlines()[-1])["rendered"] == 3


def test_render_into_a_full_tmpfs(tmp_path):
    """A real full filesystem (needs the privilege to mount a tmpfs; skipped without it)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
        (disk / "filler").write_bytes(b"\0" * max(0, free - 60_000))  # room for about two frames
        out = disk / "out"
        r = CliRunner().invoke(
            app,
            ["shot", "render", str(FOCUS_PULL), "-o", str(out), "--frames", "1-6", "--resolution", "24x24"],
        )
        assert r.exit_code == 2, r.output
        _check_failed_render(r.stderr, out, 6)
        assert "No space left on device" in r.stderr
        done = _assert_every_final_file_is_complete(out)
        assert len(done) < 6
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_the_suite_keeps_its_caches_and_crash_logs_in_its_own_temp_folder(tmp_path_factory):
    """Nothing a test writes lands in the user's own folders: the PSF and kernel caches and the
    internal-error logs all resolve under the session's temporary folder."""
    from cinelens.cache import default_cache_dir
    from cinelens.crashlog import crash_log_dir

    base = tmp_path_factory.getbasetemp().resolve()
    for folder in (default_cache_dir(), crash_log_dir()):
        assert Path(folder).resolve().is_relative_to(base), folder
