"""A render farm as a studio runs one: a real ``dask scheduler`` and ``dask worker`` processes started in a
folder of their own, the client (the real CLI) in another, with relative paths.

Every process listens on the loopback only and is killed (its whole process group) when its test ends;
every wait is bounded. Dask's scratch files go to the test's temporary folder (tests/conftest.py).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from cinelens.image import read_exr
from tests._farm_util import START_S, Farm
from tests.test_focus_sequence import FRAMES, blender_frame, focus_pull_camera

distributed = pytest.importorskip("dask.distributed")

ROOT = Path(__file__).resolve().parent.parent
RES = "40x40"


@pytest.fixture
def farm(tmp_path) -> Iterator[Farm]:
    folder = tmp_path / "farm"
    folder.mkdir()
    f = Farm(folder).scheduler()
    try:
        yield f
    finally:
        f.close()


@pytest.fixture
def client_dir(tmp_path) -> Path:
    """The client's folder: a copy of the shots (the shot, its sublayer and textures), named relatively."""
    d = tmp_path / "client"
    shutil.copytree(ROOT / "shots", d / "shots")
    return d


def cli(cwd: Path, *args: str, timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cinelens", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def start_render(client_dir: Path, farm: Farm, *extra: str, env: dict | None = None) -> subprocess.Popen:
    """``shot render`` of the focus pull's frames 1 and 24 on ``farm``, started (not waited for)."""
    args = ["shot", "render", "shots/focus_pull.usda", "--frames", "1,24", "-r", RES, "-o", "out"]
    return subprocess.Popen(
        [sys.executable, "-m", "cinelens", *args, "--scheduler", farm.address, *extra],
        cwd=client_dir,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, **(env or {})},
    )


def last_json(p: subprocess.CompletedProcess) -> dict:
    return json.loads(p.stdout.strip().splitlines()[-1])


def pixels(path: Path) -> np.ndarray:
    return read_exr(path).pixels


@pytest.fixture(scope="module")
def serial(tmp_path_factory) -> Path:
    """The focus pull's frames 1 and 24, rendered in one process: what the farm's must equal."""
    d = tmp_path_factory.mktemp("serial")
    shutil.copytree(ROOT / "shots", d / "shots")
    p = cli(d, "shot", "render", "shots/focus_pull.usda", "--frames", "1,24", "-r", RES, "-o", "out", "-q")
    assert p.returncode == 0, p.stderr
    return d / "out"


def test_shot_render_lands_every_frame_in_the_clients_folder(farm, client_dir, serial):
    farm.worker()
    farm.worker()
    farm.wait_for_workers(2)
    p = cli(client_dir, "shot", "render", "shots/focus_pull.usda", "--frames", "1,24", "-r", RES, "-o", "out",
            "--scheduler", farm.address, "--json")  # fmt: skip
    assert p.returncode == 0, p.stderr
    data = last_json(p)
    assert data["rendered"] == 2
    assert sum(len(f) for f in data["farm"]["frames_by_worker"].values()) == 2
    assert data["farm"]["could_not_see_shared_storage"] == {}
    for f in ("0001", "0024"):
        got = client_dir / "out" / f"focus_pull.{f}.exr"
        np.testing.assert_array_equal(pixels(got), pixels(serial / f"focus_pull.{f}.exr"))
    assert not list(farm.folder.rglob("*.exr")), "a worker wrote into its own folder"


def test_focus_sequence_lands_every_frame_in_the_clients_folder(farm, tmp_path):
    src = tmp_path / "client" / "plates"
    src.mkdir(parents=True)
    for f in FRAMES:
        blender_frame(src / f"beauty.{f:04d}.exr", f)
    focus_pull_camera(tmp_path / "client" / "camera.usda")
    args = (
        "focus",
        "plates/beauty.####.exr",
        "-o",
        "out/beauty.####.exr",
        "--camera",
        "camera.usda",
        "--json",
    )
    here = cli(tmp_path / "client", *args[:3], "serial/beauty.####.exr", *args[4:])
    assert here.returncode == 0, here.stderr
    farm.worker()
    farm.worker()
    farm.wait_for_workers(2)
    p = cli(tmp_path / "client", *args, "--scheduler", farm.address)
    assert p.returncode == 0, p.stderr
    assert last_json(p)["done"] == list(FRAMES)
    for f in FRAMES:
        np.testing.assert_array_equal(
            pixels(tmp_path / "client" / "out" / f"beauty.{f:04d}.exr"),
            pixels(tmp_path / "client" / "serial" / f"beauty.{f:04d}.exr"),
        )
    assert not list(farm.folder.rglob("*.exr"))


def _wait_for_tasks(farm: Farm, n: int) -> None:
    """Until the scheduler holds ``n`` tasks (the client has submitted its frames)."""
    deadline = time.monotonic() + START_S
    with farm.client() as c:
        while c.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) < n:
            assert time.monotonic() < deadline, "the client did not submit its frames"
            time.sleep(0.2)


def test_a_worker_that_cannot_see_the_shot_fails_its_frames_naming_itself_and_the_path(farm, client_dir):
    """The frames are submitted with no worker connected; then the shot's sublayer changes under the client
    (as a worker whose storage holds another copy sees it) and a worker joins late: it gets the frames,
    checks them, and fails each with one line naming itself and the file; the summary names it."""
    run = start_render(client_dir, farm, "--json")
    try:
        _wait_for_tasks(farm, 2)
        layer = client_dir / "shots" / "scene" / "potmesil_scene.usda"
        layer.write_text(layer.read_text() + "\n")
        farm.worker()
        out, err = run.communicate(timeout=300)
    finally:
        run.kill()
    assert run.returncode == 2, err
    data = json.loads(out.strip().splitlines()[-1])
    assert [f["frame"] for f in data["failed"]] == [1, 24]
    (worker,) = data["farm"]["could_not_see_shared_storage"]
    assert data["farm"]["could_not_see_shared_storage"][worker] == str(layer)
    lines = [ln for ln in err.splitlines() if str(layer) in ln]
    assert len(lines) == 2 and all(f"worker {worker}" in ln and "on the client" in ln for ln in lines), err
    assert "to render them again: cinelens shot render" in err
    assert not list((client_dir / "out").glob("*.exr"))


def test_a_worker_with_other_software_is_one_line_before_any_frame(farm, client_dir):
    preload = farm.folder / "other_version.py"
    preload.write_text("import cinelens\ncinelens.__version__ = '0.0.0+other'\n")
    farm.worker("--preload", str(preload))
    farm.wait_for_workers(1)
    p = cli(client_dir, "shot", "render", "shots/focus_pull.usda", "--frames", "1", "-r", RES, "-o", "out",
            "--scheduler", farm.address)  # fmt: skip
    assert p.returncode == 2
    (line,) = p.stderr.strip().splitlines()
    assert "worker tcp://127.0.0.1:" in line and "cinelens 0.0.0+other there" in line, line
    assert not (client_dir / "out").exists() or not list((client_dir / "out").iterdir())


def _kill_a_worker_mid_frame(farm: Farm) -> None:
    """SIGKILL the process of a worker that is rendering a frame (found through the scheduler)."""
    deadline = time.monotonic() + START_S
    with farm.client() as c:
        while True:
            busy = [w for w, keys in c.processing().items() if keys]
            if busy:
                break
            assert time.monotonic() < deadline, "no worker started a frame"
            time.sleep(0.05)
        pid = c.run(os.getpid, workers=busy[:1])[busy[0]]
    os.kill(pid, signal.SIGKILL)


def test_a_worker_killed_mid_frame_leaves_no_file_and_its_frame_runs_again(farm, client_dir, serial):
    farm.worker()
    farm.worker()
    farm.wait_for_workers(2)
    run = start_render(client_dir, farm, "--json")
    try:
        _kill_a_worker_mid_frame(farm)
        out, err = run.communicate(timeout=300)
    finally:
        run.kill()
    assert run.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1])["rendered"] == 2
    for f in ("0001", "0024"):
        np.testing.assert_array_equal(
            pixels(client_dir / "out" / f"focus_pull.{f}.exr"), pixels(serial / f"focus_pull.{f}.exr")
        )
    assert not [p for p in (client_dir / "out").iterdir() if p.name.startswith(".")], "a partial file is left"


def test_when_no_worker_is_left_the_frames_fail_with_the_resume_command(farm, client_dir):
    farm.worker("--no-nanny")  # killed, it does not come back
    farm.wait_for_workers(1)
    run = start_render(client_dir, farm, env={"CINELENS_FARM_WAIT": "3"})
    try:
        _kill_a_worker_mid_frame(farm)
        _out, err = run.communicate(timeout=300)
    finally:
        run.kill()
    assert run.returncode == 2, err
    assert "no dask worker was connected to the scheduler for 3 s" in err
    assert "to render them again: cinelens shot render shots/focus_pull.usda -o out --frames" in err
    assert not [p for p in (client_dir / "out").iterdir() if p.suffix == ".exr" or p.name.startswith(".")]


def test_an_unreachable_scheduler_is_one_line_within_seconds(tmp_path):
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    p = cli(tmp_path, "shot", "render", str(ROOT / "shots" / "focus_pull.usda"), "--frames", "1", "-r", RES,
            "-o", "out", "--scheduler", f"tcp://127.0.0.1:{port}")  # fmt: skip
    took = time.monotonic() - t0
    assert p.returncode == 2
    (line,) = p.stderr.strip().splitlines()
    assert f"--scheduler tcp://127.0.0.1:{port}: cannot connect" in line
    assert took < 30, took  # 5 s to give up, and the command's own start


def test_a_worker_that_joins_late_gets_the_frames(farm, client_dir, serial):
    run = start_render(client_dir, farm, "--json")
    try:
        _wait_for_tasks(farm, 2)  # submitted while no worker is connected
        farm.worker()
        out, err = run.communicate(timeout=300)
    finally:
        run.kill()
    assert run.returncode == 0, err
    data = json.loads(out.strip().splitlines()[-1])
    assert data["rendered"] == 2 and len(data["farm"]["frames_by_worker"]) == 1
    np.testing.assert_array_equal(
        pixels(client_dir / "out" / "focus_pull.0024.exr"), pixels(serial / "focus_pull.0024.exr")
    )


# In this process: the checks each side makes, on the files themselves.


def test_a_worker_checks_each_file_as_the_client_described_it(tmp_path):
    from cinelens.farm.shared import SharedFile, SharedStorageError, check_shared

    f = tmp_path / "shot.usda"
    f.write_text("#usda 1.0\n")
    seen = SharedFile.of(f)
    check_shared((seen,), "tcp://w:1")  # the same file: no error
    f.write_text("#usda 1.1\n")  # same size, other content
    with pytest.raises(SharedStorageError, match=r"worker tcp://w:1: .*shot.usda differs from the client's"):
        check_shared((seen,), "tcp://w:1")
    f.write_text("#usda 1.0 longer\n")
    with pytest.raises(SharedStorageError, match=r"is 17 bytes there but 10 on the client"):
        check_shared((seen,), "tcp://w:1")
    f.unlink()
    with pytest.raises(SharedStorageError, match=r"cannot read .*shot.usda: No such file") as e:
        check_shared((seen,), "tcp://w:1")
    assert (e.value.worker, e.value.path) == ("tcp://w:1", str(f))
    import pickle

    back = pickle.loads(pickle.dumps(e.value))  # as dask sends it back to the client
    assert (str(back), back.worker, back.path) == (str(e.value), "tcp://w:1", str(f))


def test_the_client_counts_a_frame_done_only_when_it_reads_the_files_back(tmp_path):
    from cinelens.farm.shared import frame_files_missing
    from cinelens.image import write_exr

    exr = tmp_path / "f.0001.exr"
    write_exr(exr, {"R,G,B": np.ones((64, 64, 3), np.float32)}, compression="none")
    assert frame_files_missing({"exr": str(exr)}) is None
    assert "not here" in frame_files_missing({"exr": str(tmp_path / "elsewhere.exr")})
    data = exr.read_bytes()
    exr.write_bytes(data[: len(data) * 2 // 3])  # a file cut short
    assert "does not read back here" in frame_files_missing({"exr": str(exr)})


def test_every_path_a_task_carries_is_absolute(tmp_path, monkeypatch):
    from cinelens.cli._farm import focus_sequence_job, shot_render_job
    from cinelens.render import RenderOptions
    from cinelens.render.focus_job import FocusJob

    monkeypatch.chdir(tmp_path)
    shutil.copytree(ROOT / "shots", tmp_path / "shots")
    monkeypatch.setenv("CINELENS_CACHE_DIR", "cache")
    shot, options, job = shot_render_job("shots/focus_pull.usda", RenderOptions(output_dir="out"))
    assert shot == str(tmp_path / "shots" / "focus_pull.usda")
    assert options.output_dir == str(tmp_path / "out")
    assert job.env["CINELENS_CACHE_DIR"] == str(tmp_path / "cache")
    names = {Path(p).relative_to(tmp_path).as_posix() for p in job.files}
    assert names == {
        "shots/focus_pull.usda",
        "shots/scene/potmesil_scene.usda",
        "shots/textures/grace_hopper.jpg",
        "shots/textures/wrinkle.png",
    }
    patterns, fjob, job = focus_sequence_job(
        ("in/b.####.exr", "o/b.####.exr"), FocusJob(camera="shots/focus_pull.usda", cache_dir="c")
    )
    assert patterns == (str(tmp_path / "in/b.####.exr"), str(tmp_path / "o/b.####.exr"))
    assert (fjob.camera, fjob.cache_dir) == (str(tmp_path / "shots/focus_pull.usda"), str(tmp_path / "c"))
    assert job.frame_files(7) == [str(tmp_path / "in/b.0007.exr")]


@pytest.mark.parametrize("command", ["shot render", "focus"])
def test_more_local_workers_than_the_machine_holds_is_one_line_before_anything_starts(command, tmp_path):
    from cinelens.farm import local_worker_limit

    if command == "focus":
        blender_frame(tmp_path / "b.0001.exr", 1)
        args = ["focus", "b.####.exr", "-o", "o/b.####.exr", "--focal-length", "50", "--f-stop", "2",
                "--focus", "2000", "--gate", "36"]  # fmt: skip
    else:
        args = ["shot", "render", str(ROOT / "shots" / "focus_pull.usda"), "-r", RES, "-o", "out"]
    t0 = time.monotonic()
    p = cli(tmp_path, *args, "--workers", "1000")
    assert p.returncode == 2
    (line,) = p.stderr.strip().splitlines()
    assert f"--workers: invalid value 1000: expected 0 (in this process) to {local_worker_limit()}" in line
    assert time.monotonic() - t0 < 60
    assert not [f for f in tmp_path.rglob("*.exr") if f.parent != tmp_path]  # nothing rendered
