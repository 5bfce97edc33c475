"""Run one ``cinelens`` command in a child process with a memory and a time limit; judge the result.

A :class:`Case` is plain data: the files to write into a fresh folder and the command line (after
``cinelens``). :func:`run_case` writes the files, runs the command and returns a :class:`Result`;
:func:`problems` lists what broke the invariant every case must hold:

* the process ends within its time limit, with exit code 0 or 2 (never 1, never a signal);
* stderr is empty or holds ``cinelens: warning:`` lines (and, for ``shot render``, one
  ``cinelens: failed:`` line per failed frame) and, when the command failed, ends with exactly one
  ``cinelens: error:`` line; no ``Traceback`` and no ``nanobind`` line anywhere;
* every image the command left under a final name (not a dot-named temporary) opens and reads
  with OpenImageIO.

Two ways to start the child: a *fork server* (``python -m tests.fuzz._server``, started once, with
the heavy packages already imported) forks a child per case, which runs the CLI in process (and,
with ``finalize=True``, then finalises the interpreter as ``python -m cinelens`` would); or a
*fresh* ``python -m cinelens`` per case (``fresh=True``), slower but exactly what a user runs.
Either way the child is in its own session (a timeout kills its whole process group) and has
``RLIMIT_AS`` set to the address space it starts with plus :data:`MEMORY_BUDGET`, so a case can
never take the machine's memory.
"""

from __future__ import annotations

import atexit
import json
import os
import resource
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

#: Bytes a case may allocate beyond the address space its interpreter holds when the case starts.
MEMORY_BUDGET = 2 << 30
#: Address space of a fresh ``python -m cinelens`` once torch, pxr and OpenImageIO are imported
#: (the limit of a fresh case is this plus the budget).
FRESH_BASE = 3 << 29
#: Seconds a case may run in ``make test`` (``make fuzz`` passes its own limit).
TIME_LIMIT = 20.0

IMAGE_SUFFIXES = (".exr", ".png", ".gif", ".jpg", ".jpeg", ".tif", ".tiff")
STDOUT, STDERR = ".fuzz-stdout", ".fuzz-stderr"


@dataclass
class Case:
    """One command on one set of files.

    ``argv`` may hold ``{dir}`` (the case folder) and ``{root}`` (the repository); ``files`` maps
    a relative name to its bytes (or text); ``links`` maps a relative name to a symlink target
    (also with ``{dir}`` / ``{root}``). ``forbid`` lists text that must not appear in the output.
    """

    command: str
    argv: list[str]
    files: dict[str, bytes | str] = field(default_factory=dict)
    links: dict[str, str] = field(default_factory=dict)
    forbid: tuple[str, ...] = ()
    note: str = ""
    timeout: float | None = None
    #: RLIMIT_FSIZE for the child, bytes: a write past it fails as on a full disk (None: no limit).
    fsize: int | None = None
    #: name -> an earlier file of ``files``: a hard link to it (the same file under another name).
    hardlinks: dict[str, str] = field(default_factory=dict)

    def __repr__(self) -> str:  # the files can be megabytes: show what reproduces the case
        files = sorted(self.files)
        return f"Case({self.command_line()!r}, files={files}, links={self.links}, note={self.note!r})"

    def _repr_pretty_(self, p, cycle) -> None:  # what Hypothesis prints for a failing example
        p.text(repr(self))

    def args(self, folder: Path) -> list[str]:
        return [_fill(a, folder) for a in self.argv]

    def command_line(self, folder: Path | str = "CASE") -> str:
        return "cinelens " + shlex.join(_fill(a, Path(folder)) for a in self.argv)

    def write(self, folder: Path) -> None:
        for name, content in self.files.items():
            p = folder / name
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(content.encode() if isinstance(content, str) else content)
        for name, target in self.links.items():
            p = folder / name
            p.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(_fill(target, folder), p)
        for name, target in self.hardlinks.items():
            os.link(folder / target, folder / name)


def _fill(text: str, folder: Path) -> str:
    return text.replace("{dir}", str(folder)).replace("{root}", str(ROOT))


@dataclass
class Result:
    rc: int | None
    signal: int | None
    timed_out: bool
    seconds: float
    max_rss_mb: float
    stdout: str
    stderr: str
    folder: Path
    limit_s: float
    unreadable: list[str] = field(default_factory=list)
    #: inputs whose bytes changed (a command wrote over what it read)
    modified: list[str] = field(default_factory=list)

    @property
    def kind(self) -> str:
        """ok, hang, memory, signal, traceback, exit-code, stderr, nanobind, corrupt-output or
        input-modified."""
        p = problems_of(self)
        return p[0][0] if p else "ok"


# ------------------------------------------------------------------------------------------- judging
_MEMORY_WORDS = ("MemoryError", "can't allocate memory", "std::bad_alloc", "Cannot allocate memory")


def problems_of(r: Result, case: Case | None = None) -> list[tuple[str, str]]:
    """(kind, detail) for each way the result breaks the invariant; empty when it holds."""
    out: list[tuple[str, str]] = []
    text = r.stdout + r.stderr
    if r.timed_out:
        out.append(("hang", f"still running after {r.limit_s:g} s (killed)"))
    elif any(w in text for w in _MEMORY_WORDS):
        out.append(("memory", f"ran out of its {MEMORY_BUDGET >> 20} MiB budget ({r.max_rss_mb:.0f} MB RSS)"))
    elif r.signal is not None:
        out.append(("signal", f"killed by {signal.Signals(r.signal).name}"))
    if "Traceback" in text:
        out.append(("traceback", _traceback_tail(text)))
    if not r.timed_out and r.signal is None and r.rc not in (0, 2):
        out.append(("exit-code", f"exit code {r.rc}, expected 0 or 2"))
    if "nanobind" in text:
        out.append(("nanobind", next(ln for ln in text.splitlines() if "nanobind" in ln)))
    if not r.timed_out and r.signal is None:
        bad = _stderr_problem(r, case)
        if bad:
            out.append(("stderr", bad))
    for needle in case.forbid if case else ():
        if needle in text:
            out.append(("forbidden", f"{needle!r} in the output"))
    for name in r.unreadable:
        out.append(("corrupt-output", name))
    for name in r.modified:
        out.append(("input-modified", name))
    return out


def problems(r: Result, case: Case | None = None) -> list[str]:
    return [f"{k}: {d}" for k, d in problems_of(r, case)]


def _traceback_tail(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    i = max(i for i, ln in enumerate(lines) if "Traceback" in ln)
    tail = [ln for ln in lines[i:] if not ln.startswith(" ")]
    return tail[-1] if tail else lines[-1]


def _stderr_problem(r: Result, case: Case | None) -> str:
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    command = case.command if case else ""
    body = lines[:]
    if command == "shot validate" and body and body[-1].split(" ", 1)[0].isdigit():
        body = body[:-1]  # "N problems in SHOT": the problems themselves are on stdout
    errors = [ln for ln in body if ln.startswith("cinelens: error: ")]
    for ln in body:
        if ln.startswith(("cinelens: warning: ", "cinelens: error: ")):
            continue
        if command == "shot render" and ln.startswith(("cinelens: frame ", "cinelens: failed: ")):
            continue  # a frame's own failure; the render's one error line comes last
        return f"stray stderr line {ln[:200]!r}"
    if r.rc == 0 and errors:
        return f"exit code 0 with an error line {errors[0][:200]!r}"
    if r.rc == 2 and command != "shot validate":
        if len(errors) != 1:
            return f"{len(errors)} 'cinelens: error:' lines, expected exactly one"
        if body[-1] != errors[0]:
            return "the 'cinelens: error:' line is not the last line"
    return ""


def unreadable_outputs(folder: Path, inputs: dict[str, bytes]) -> list[str]:
    """Images under final names in ``folder`` that OpenImageIO cannot open and read."""
    import OpenImageIO as oiio

    bad = []
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if any(part.startswith(".") for part in p.relative_to(folder).parts):
            continue  # temporaries (.name.tmpPID-XXXX.exr) and our stdout / stderr files
        if p.is_symlink() or not p.is_file() or p.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        if rel in inputs and p.read_bytes() == inputs[rel]:
            continue  # an input, as written
        inp = oiio.ImageInput.open(str(p))
        ok = inp is not None
        if ok:
            try:  # a deep image (a samples file) reads only as deep data
                ok = (inp.read_native_deep_image() if inp.spec().deep else inp.read_image()) is not None
            finally:
                inp.close()
        oiio.geterror()  # clear the message so it does not leak into a later call
        if not ok:
            bad.append(f"{rel} ({p.stat().st_size} bytes) does not read back")
    return bad


# ------------------------------------------------------------------------------------------- running
def limit_memory(budget: int, base: int | None = None, fsize: int | None = None) -> None:
    """Set RLIMIT_AS to ``base`` (default: this process's address space now) plus ``budget``.

    With ``fsize``, also RLIMIT_FSIZE (and SIGXFSZ ignored): a write past it fails with EFBIG,
    as a write to a full disk fails with ENOSPC.
    """
    if base is None:
        base = _vm_size()
    limit = base + budget
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    if fsize is not None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))


def _vm_size() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def spawn_and_wait(child, folder: Path, timeout: float, *, finalize: bool = False) -> dict:
    """Fork; in the child set up the folder, files and session and call ``child()``; wait.

    Returns rc / signal / timed_out / seconds / max_rss_mb. On timeout the child's whole
    process group is killed. A ``SystemExit`` in the child ends it at once with its code, or
    with ``finalize`` propagates (only the fork server, whose frames hold nothing else, wants that).
    """
    out_fd = os.open(folder / STDOUT, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    err_fd = os.open(folder / STDERR, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    null_fd = os.open(os.devnull, os.O_RDONLY)
    sys.stdout.flush()
    sys.stderr.flush()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        try:
            os.setsid()
            os.dup2(null_fd, 0)
            os.dup2(out_fd, 1)
            os.dup2(err_fd, 2)
            for fd in (out_fd, err_fd, null_fd):
                os.close(fd)
            os.chdir(folder)
            child()
        except SystemExit as e:
            if finalize:
                raise  # up through the caller's frames to a normal interpreter exit (the fork server)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(e.code if isinstance(e.code, int) else 0 if e.code is None else 1)
        except BaseException:  # noqa: BLE001 - anything before the command ran
            import traceback

            traceback.print_exc()
            os._exit(1)
        os._exit(0)
    for fd in (out_fd, err_fd, null_fd):
        os.close(fd)
    deadline = t0 + timeout
    timed_out = False
    while True:
        wpid, status, ru = os.wait4(pid, os.WNOHANG)
        if wpid == pid:
            break
        if time.monotonic() > deadline:
            timed_out = True
            with _suppress():
                os.killpg(pid, signal.SIGKILL)
            _, status, ru = os.wait4(pid, 0)
            break
        time.sleep(0.01)
    seconds = time.monotonic() - t0
    with _suppress():  # grandchildren (a dask worker, ...) go with the case
        os.killpg(pid, signal.SIGKILL)
    return {
        "rc": os.WEXITSTATUS(status) if os.WIFEXITED(status) else None,
        "signal": os.WTERMSIG(status) if os.WIFSIGNALED(status) and not timed_out else None,
        "timed_out": timed_out,
        "seconds": seconds,
        "max_rss_mb": ru.ru_maxrss / 1024.0,
    }


class _suppress:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return exc[0] is not None and issubclass(exc[0], OSError)


def child_env() -> dict[str, str]:
    """The environment every case runs in: this repository importable, caches in a temp folder."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault(
        "CINELENS_CACHE_DIR", str(Path(tempfile.gettempdir()) / f"cinelens-fuzz-cache-{os.getuid()}")
    )
    env["MPLBACKEND"] = "Agg"
    env["MALLOC_ARENA_MAX"] = "2"  # glibc's per-thread arenas would count 64 MiB each against RLIMIT_AS
    env.pop("PYTEST_CURRENT_TEST", None)
    return env


def _exec_fresh(argv: list[str], budget: int, fsize: int | None):
    def child():
        limit_memory(budget, FRESH_BASE, fsize)
        os.execve(sys.executable, [sys.executable, "-m", "cinelens", *argv], child_env())

    return child


class ForkServer:
    """A ``python -m tests.fuzz._server`` process that forks one limited child per case."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.fuzz._server"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            cwd=ROOT,
            env=child_env(),
            text=True,
            bufsize=1,
        )
        self.lock = threading.Lock()
        ready = self.proc.stdout.readline()
        if ready.strip() != "ready":
            raise RuntimeError(f"the fuzz fork server did not start: {ready!r}")

    def run(self, argv: list[str], folder: Path, timeout: float, budget: int, fsize, finalize: bool) -> dict:
        req = {"argv": argv, "folder": str(folder), "timeout": timeout, "budget": budget, "fsize": fsize}
        req["finalize"] = finalize
        with self.lock:
            self.proc.stdin.write(json.dumps(req) + "\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("the fuzz fork server died")
        st = json.loads(line)
        if st.get("folder") != str(folder):
            raise RuntimeError(f"the fuzz fork server answered for {st.get('folder')}, not {folder}")
        return st

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


_SERVERS: dict[int, ForkServer] = {}
_SERVERS_LOCK = threading.Lock()


def fork_server(slot: int = 0) -> ForkServer:
    """The fork server of ``slot`` (one per worker), started on first use."""
    with _SERVERS_LOCK:
        s = _SERVERS.get(slot)
        if s is None or s.proc.poll() is not None:
            s = _SERVERS[slot] = ForkServer()
        return s


@atexit.register
def _close_servers() -> None:
    for s in _SERVERS.values():
        s.close()


def run_case(
    case: Case,
    folder: Path | None = None,
    *,
    timeout: float | None = None,
    budget: int = MEMORY_BUDGET,
    fresh: bool = False,
    finalize: bool = False,
    slot: int = 0,
) -> Result:
    """Write ``case``'s files into ``folder`` (a new temp folder if None), run it, read it back.

    ``fresh``: a new ``python -m cinelens`` (else a fork of the server); ``finalize``: a forked
    child finalises its interpreter (exit-time messages such as nanobind's show; a second slower).
    """
    if folder is None:
        folder = Path(tempfile.mkdtemp(prefix="cinelens-fuzz-"))
    folder.mkdir(parents=True, exist_ok=True)
    case.write(folder)
    limit = timeout or case.timeout or TIME_LIMIT
    argv = case.args(folder)
    if fresh:
        st = spawn_and_wait(_exec_fresh(argv, budget, case.fsize), folder, limit)
    else:
        st = fork_server(slot).run(argv, folder, limit, budget, case.fsize, finalize)
    inputs = {n: (c.encode() if isinstance(c, str) else c) for n, c in case.files.items()}
    r = Result(
        rc=st["rc"],
        signal=st["signal"],
        timed_out=st["timed_out"],
        seconds=st["seconds"],
        max_rss_mb=st["max_rss_mb"],
        stdout=(folder / STDOUT).read_text(errors="replace"),
        stderr=(folder / STDERR).read_text(errors="replace"),
        folder=folder,
        limit_s=limit,
    )
    if not r.timed_out:
        r.unreadable = unreadable_outputs(folder, inputs)
    r.modified = [
        n for n, c in inputs.items() if not (folder / n).is_file() or (folder / n).read_bytes() != c
    ]
    return r


def explain(case: Case, r: Result) -> str:
    """A reproducer and what happened, for an assertion message or the report."""
    return (
        f"{case.command_line(r.folder)}\n  ({case.note or 'no note'}; case folder {r.folder})\n"
        f"  exit {r.rc} signal {r.signal} timed out {r.timed_out} in {r.seconds:.1f} s, "
        f"{r.max_rss_mb:.0f} MB RSS\n  problems: {problems(r, case)}\n"
        f"  stderr tail: {r.stderr[-1500:]!r}"
    )


def check(case: Case, **kw) -> Result:
    """Run ``case`` and assert the invariant (the assertion message is the reproducer)."""
    r = run_case(case, **kw)
    assert not problems(r, case), explain(case, r)
    return r
