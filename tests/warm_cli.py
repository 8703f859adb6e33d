"""``python -m pico_lab ARGS`` for the tests, forked from a process that has already imported torch and Lightning.

A fresh interpreter spends 5-7 s of a 2-core machine importing torch, Lightning, torchvision and timm before
the command does anything, and the tests start about a hundred of them. Each xdist worker therefore keeps one
server process that imports those libraries once (nothing of ``pico_lab``) and
forks a child per command: the child takes the test's working directory, environment, argument list and output
pipes, and runs ``pico_lab/__main__.py`` as ``python -m`` does (``runpy``), ending as that
interpreter would (exit code, a ``SystemExit`` message on stderr, a traceback for an uncaught exception, atexit
handlers and threads joined). What the command computes, writes and prints is the same; only the imports are
shared.

``PYTHONPATH`` (the tests' fault-injection modules and offline plugin installs) goes before the server's own
path entries, after the working directory, as the interpreter puts it. A real subprocess is started instead where
the environment changes something read when the interpreter or those libraries start (:data:`READ_AT_START`:
thread counts, the allocator, the GL back end), or where a ``PYTHONPATH`` folder holds a module the server has
already imported (it would shadow it in a fresh interpreter).
The server runs under tcmalloc where ``python -m pico_lab`` would (``pico_lab.memory.exec_under_tcmalloc``),
so its children are what such a run is after its exec.
"""

from __future__ import annotations

import json
import os
import selectors
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Environment variables read when the interpreter or the preloaded libraries start: a command that sets one
#: to another value than the server's runs in a fresh interpreter.
READ_AT_START = (
    "PYTHONHASHSEED", "PYTHONWARNINGS", "LD_PRELOAD", "PICO_LAB_ALLOCATOR", "OMP_NUM_THREADS",
    "MKL_NUM_THREADS", "MUJOCO_GL", "PYOPENGL_PLATFORM", "CUDA_VISIBLE_DEVICES",
)
#: What the server imports before it forks (the bulk of a run's import time); ``pico_lab``'s own modules are
#: imported by each command, as in a fresh process.
PRELOADED = ("torch", "torchvision", "lightning.pytorch", "torchmetrics", "timm", "pandas", "hydra", "omegaconf")


def _serve(address: str) -> None:
    """Import :data:`PRELOADED` and list the top-level modules then loaded (``address`` + ``.modules``), then fork
    a child for each request on the socket ``address`` and answer its pid, then its exit code (negative: the signal
    that ended it, as ``subprocess``)."""
    import importlib

    for name in PRELOADED:
        importlib.import_module(name)
    loaded = sorted({name.split(".")[0] for name in sys.modules})
    Path(address + ".modules").write_text(json.dumps(loaded))
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(address)
    listener.listen(1)
    while True:
        connection, _ = listener.accept()
        _, outputs, _, _ = socket.recv_fds(connection, 1, 2)  # the write ends of the client's stdout / stderr pipes
        with connection, connection.makefile("rw") as stream:
            line = stream.readline()
            if len(outputs) != 2 or not line:  # a client that only waited for the server to listen
                for fd in outputs:
                    os.close(fd)
                continue
            request = json.loads(line)
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                listener.close()
                connection.close()
                _become_the_command(request, *outputs)  # never returns: the interpreter exits as the command's
            for fd in outputs:
                os.close(fd)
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


def _become_the_command(request: dict, stdout: int, stderr: int) -> None:
    """In the forked child: the request's directory, environment and argument list, ``stdout`` and ``stderr`` (the
    client's pipes) as fds 1 and 2, then ``pico_lab.__main__`` run as the main module; its ``SystemExit`` or
    exception ends the interpreter."""
    import importlib
    import runpy

    own = [entry for entry in os.environ.get("PYTHONPATH", "").split(os.pathsep) if entry]  # the server's, if any
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    for fd, target in ((0, os.open(os.devnull, os.O_RDONLY)), (1, stdout), (2, stderr)):
        os.dup2(target, fd)
        os.close(target)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    added = [entry for entry in request["env"].get("PYTHONPATH", "").split(os.pathsep) if entry]
    sys.path[:] = [os.getcwd(), *added, *(entry for entry in sys.path[1:] if entry not in own)]  # as `python -m`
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
        from pico_lab.memory import tcmalloc_environment

        self._base_env = dict(os.environ)
        self._added_env = tcmalloc_environment()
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
        shutil.rmtree(self._folder, ignore_errors=True)  # the socket and the module list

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
                time.sleep(0.05)
        raise RuntimeError("the warm CLI server did not start listening within 60 s")

    def needs_fresh_interpreter(self, env: dict[str, str]) -> bool:
        """Whether ``env`` changes what a fresh interpreter would start with (see the module's docstring)."""
        base = self._base_env or dict(os.environ)
        if any(env.get(name) != base.get(name) for name in READ_AT_START if name not in self._added_env) or \
                any(env.get(name, value) != value for name, value in self._added_env.items()):
            return True
        folders = [Path(entry) for entry in env.get("PYTHONPATH", "").split(os.pathsep) if entry]
        if not folders:
            return False
        self._connect().close()  # the server is up, so its module list is written
        loaded = set(json.loads(Path(self._address + ".modules").read_text()))
        return any(path.name.removesuffix(".py") in loaded for folder in folders if folder.is_dir()
                   for path in folder.iterdir())

    def run(self, args: list[str], cwd: Path, env: dict[str, str], timeout: float) -> subprocess.CompletedProcess:
        """The command's exit code and output once it has ended and every process it started has closed its
        output (as ``subprocess.run``: a killed run's loader workers still hold its lock until then)."""
        command = [sys.executable, "-m", "pico_lab", *args]
        if self.needs_fresh_interpreter(env):
            return subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
        deadline = time.monotonic() + timeout
        (out_read, out_write), (err_read, err_write) = os.pipe(), os.pipe()
        with self._connect() as connection, connection.makefile("rw") as stream:
            socket.send_fds(connection, [b"."], [out_write, err_write])
            os.close(out_write)
            os.close(err_write)
            request = {"args": list(args), "cwd": str(cwd), "env": {**env, **self._added_env}}
            stream.write(json.dumps(request) + "\n")
            stream.flush()
            pid = json.loads(stream.readline())["pid"]
            try:
                stdout, stderr = _read_until_closed(out_read, err_read, deadline)
                connection.settimeout(max(0.0, deadline - time.monotonic()))
                returncode = json.loads(stream.readline())["returncode"]
            except TimeoutError:
                os.kill(pid, signal.SIGKILL)
                raise subprocess.TimeoutExpired(command, timeout) from None
        return subprocess.CompletedProcess(command, returncode, stdout, stderr)


def _read_until_closed(out: int, err: int, deadline: float) -> tuple[str, str]:
    """Everything written to the pipes ``out`` and ``err`` until no process holds their write ends, decoded as
    ``text=True`` would (universal newlines); both read ends are closed. ``TimeoutError`` after ``deadline``
    (``time.monotonic``)."""
    chunks: dict[int, list[bytes]] = {out: [], err: []}
    with selectors.DefaultSelector() as selector:
        for fd in chunks:
            selector.register(fd, selectors.EVENT_READ)
        try:
            while selector.get_map():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                for key, _ in selector.select(left):
                    data = os.read(key.fd, 1 << 16)
                    if data:
                        chunks[key.fd].append(data)
                    else:
                        selector.unregister(key.fd)
        finally:
            os.close(out)
            os.close(err)
    text = [b"".join(chunks[fd]).decode(errors="replace") for fd in (out, err)]
    return tuple(part.replace("\r\n", "\n").replace("\r", "\n") for part in text)


if __name__ == "__main__":
    _serve(sys.argv[1])
