"""``python -m pico_lab ARGS`` for the tests, forked from a process that has already imported torch and Lightning.

A fresh interpreter spends 5-7 s of a 2-core machine importing torch, Lightning, torchvision and timm before
the command does anything, and the tests start about a hundred of them. Each xdist worker therefore keeps one
server process that imports those libraries once (and nothing of ``pico_lab`` beyond its package root) and
forks a child per command: the child takes the test's working directory, environment and argument list, sends
its output to files, and runs ``pico_lab/__main__.py`` as ``python -m`` does (``runpy``), ending as that
interpreter would (exit code, a ``SystemExit`` message on stderr, a traceback for an uncaught exception, atexit
handlers and threads joined). What the command computes, writes and prints is the same; only the imports are
shared.

A real subprocess is started instead where the environment changes something read when the interpreter or
those libraries start (:data:`READ_AT_START`: the import path, thread counts, the allocator, the GL back end).
The server runs under tcmalloc where ``python -m pico_lab`` would (``pico_lab.memory.exec_under_tcmalloc``),
so its children are what such a run is after its exec.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

#: Environment variables read when the interpreter or the preloaded libraries start: a command that sets one
#: to another value than the server's runs in a fresh interpreter.
READ_AT_START = (
    "PYTHONPATH", "PYTHONHASHSEED", "PYTHONWARNINGS", "LD_PRELOAD", "PICO_LAB_ALLOCATOR", "OMP_NUM_THREADS",
    "MKL_NUM_THREADS", "MUJOCO_GL", "PYOPENGL_PLATFORM", "CUDA_VISIBLE_DEVICES",
)
#: What the server imports before it forks (the bulk of a run's import time); ``pico_lab``'s own modules are
#: imported by each command, as in a fresh process.
PRELOADED = ("torch", "torchvision", "lightning.pytorch", "torchmetrics", "timm", "pandas", "hydra", "omegaconf")


def _serve(address: str) -> None:
    """Import :data:`PRELOADED`, then fork a child for each request on the socket ``address`` and answer its pid,
    then its exit code (negative: the signal that ended it, as ``subprocess``)."""
    import importlib

    for name in PRELOADED:
        importlib.import_module(name)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(address)
    listener.listen(1)
    while True:
        connection, _ = listener.accept()
        with connection, connection.makefile("rw") as stream:
            request = json.loads(stream.readline())
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                listener.close()
                connection.close()
                _become_the_command(request)  # never returns: the interpreter exits as the command's would
            try:
                stream.write(json.dumps({"pid": pid}) + "\n")
                stream.flush()
            finally:
                _, status = os.waitpid(pid, 0)
            try:
                stream.write(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}) + "\n")
                stream.flush()
            except OSError:  # the test stopped waiting (its timeout) and killed the child
                pass


def _become_the_command(request: dict) -> None:
    """In the forked child: the request's directory, environment, argument list and output files, then
    ``pico_lab.__main__`` run as the main module; its ``SystemExit`` or exception ends the interpreter."""
    import importlib
    import runpy

    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    for fd, name in ((0, os.devnull), (1, request["stdout"]), (2, request["stderr"])):
        target = os.open(name, os.O_RDONLY if fd == 0 else os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(target, fd)
        os.close(target)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.path[0] = os.getcwd()  # as `python -m` puts the working directory first
    importlib.invalidate_caches()  # files the test wrote since the server started (plugins, configs)
    sys.argv = ["-m", *request["args"]]
    sys.orig_argv = [sys.executable, "-m", "pico_lab", *request["args"]]
    runpy.run_module("pico_lab", run_name="__main__", alter_sys=True)
    raise SystemExit(0)


class WarmCli:
    """One server per test process, started at the first command; :meth:`run` returns what
    ``subprocess.run(capture_output=True, text=True)`` would."""

    def __init__(self) -> None:
        self._server: subprocess.Popen | None = None
        self._folder = Path(tempfile.mkdtemp(prefix="pico_lab_warm_cli_"))
        self._address = str(self._folder / "socket")
        self._base_env: dict[str, str] = {}
        self._added_env: dict[str, str] = {}

    def _start(self) -> None:
        from pico_lab.memory import TCMALLOC_LIBRARY, find_library

        self._base_env = dict(os.environ)
        self._added_env = {}
        tcmalloc = find_library("tcmalloc_minimal") == TCMALLOC_LIBRARY and sys.platform.startswith("linux")
        if tcmalloc and os.environ.get("PICO_LAB_ALLOCATOR", "tcmalloc") == "tcmalloc" and "malloc" not in \
                os.environ.get("LD_PRELOAD", ""):
            preload = f"{TCMALLOC_LIBRARY} {os.environ.get('LD_PRELOAD', '')}".strip()
            self._added_env = {"LD_PRELOAD": preload, "TCMALLOC_LARGE_ALLOC_REPORT_THRESHOLD": str(1 << 40)}
        Path(self._address).unlink(missing_ok=True)
        self._server = subprocess.Popen(
            [sys.executable, __file__, self._address],
            env={**self._base_env, **self._added_env},
            stdin=subprocess.DEVNULL,
        )

    def close(self) -> None:
        if self._server is not None and self._server.poll() is None:
            self._server.kill()
            self._server.wait()
        Path(self._address).unlink(missing_ok=True)

    def _connect(self) -> socket.socket:
        if self._server is None or self._server.poll() is not None:
            self._start()
        connection = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        for _ in range(1200):  # the server imports for 5-15 s before it listens
            if self._server.poll() is not None:
                raise RuntimeError(f"the warm CLI server exited with code {self._server.returncode}")
            try:
                connection.connect(self._address)
                return connection
            except (FileNotFoundError, ConnectionRefusedError):
                import time

                time.sleep(0.05)
        raise RuntimeError("the warm CLI server did not start listening within 60 s")

    def needs_fresh_interpreter(self, env: dict[str, str]) -> bool:
        base = self._base_env or dict(os.environ)
        return any(env.get(name) != base.get(name) for name in READ_AT_START if name not in self._added_env) or \
            any(env.get(name, value) != value for name, value in self._added_env.items())

    def run(self, args: list[str], cwd: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess:
        command = [sys.executable, "-m", "pico_lab", *args]
        if self.needs_fresh_interpreter(env):
            return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
        output = tempfile.mkdtemp(dir=self._folder)
        stdout, stderr = Path(output, "stdout"), Path(output, "stderr")
        with self._connect() as connection, connection.makefile("rw") as stream:
            request = {"args": list(args), "cwd": str(cwd), "env": {**env, **self._added_env},
                       "stdout": str(stdout), "stderr": str(stderr)}
            stream.write(json.dumps(request) + "\n")
            stream.flush()
            pid = json.loads(stream.readline())["pid"]
            connection.settimeout(timeout)
            try:
                returncode = json.loads(stream.readline())["returncode"]
            except TimeoutError:
                os.kill(pid, signal.SIGKILL)
                raise subprocess.TimeoutExpired(command, timeout) from None
        result = subprocess.CompletedProcess(command, returncode, stdout.read_text(errors="replace"),
                                             stderr.read_text(errors="replace"))
        stdout.unlink()
        stderr.unlink()
        os.rmdir(output)
        return result


if __name__ == "__main__":
    _serve(sys.argv[1])
