"""franky-sim as a child process: a simulated Franka Research 3 (MuJoCo, 1 ms steps) that speaks
libfranka's network protocol, for trying ``franka://`` without an arm, for the tests and the
benchmark scripts.

The server runs in a process of its own (pylibfranka deadlocks with the server in its process)
that dies with its parent, even when the parent is SIGKILLed (Linux ``PR_SET_PDEATHSIG``), and
that :meth:`FrankySim.stop` ends with SIGINT, then SIGKILL. Nothing here imports franky or
pylibfranka.

    with FrankySim.start() as sim:          # or: python -m torch_nnosc.hardware.franky_sim
        nnosc run ... --connect franka://{sim.host}
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType

from torch_nnosc.errors import RobotError

__all__ = ["FrankySim", "free_loopback_host", "available"]

COMMAND_PORT, GRIPPER_PORT = 1337, 1338  # libfranka's TCP ports
START_TIMEOUT = 30.0  # [s] measured here: the server accepts connections 0.3-2 s after it starts
STOP_TIMEOUT = 3.0  # [s] measured: SIGINT stops it in < 0.7 s
_READY = "Press Ctrl+C"  # franky-sim prints it once the simulation is built, just before it serves
_PR_SET_PDEATHSIG = 1


def available() -> tuple[bool, str]:
    """Whether a server can be started here, and why not."""
    if not sys.platform.startswith("linux"):
        return False, "franky-sim is started with prctl(PR_SET_PDEATHSIG): Linux only"
    if importlib.util.find_spec("franky_sim") is None:
        return False, "franky-sim is not installed (pip install franky-sim)"
    return True, ""


def _die_with_parent() -> None:
    """In the child, before exec: SIGKILL when the parent dies, and SIGINT back to its default (a shell
    that runs the parent in the background leaves it ignored, and the server then never stops on it)."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def free_loopback_host() -> str:
    """A loopback address (127.0.0.x) where nothing listens on libfranka's ports, so servers of
    several runs on one machine do not collide."""
    for last in range(1, 255):
        host = f"127.0.0.{last}"
        if _port_free(host, COMMAND_PORT) and _port_free(host, GRIPPER_PORT):
            return host
    raise RobotError("no loopback address 127.0.0.x has libfranka's ports 1337/1338 free")


def _accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no output)"


class FrankySim:
    """A running franky-sim server: ``host`` to connect to, ``log`` its output, ``proc`` the process."""

    def __init__(self, proc: subprocess.Popen, host: str, log: Path):
        self.proc, self.host, self.log = proc, host, log

    @classmethod
    def start(cls, host: str | None = None, log: str | os.PathLike | None = None) -> FrankySim:
        """Start ``franky-sim -s mujoco --hostname HOST`` (HOST: a free loopback address) and wait
        until it serves. Raises :class:`RobotError` where it cannot start, with its last output."""
        ok, why = available()
        if not ok:
            raise RobotError(why)
        host = host or free_loopback_host()
        if log is None:
            fd, name = tempfile.mkstemp(prefix="franky-sim-", suffix=".log")
            os.close(fd)
            log = name
        log_path = Path(log)
        # ``python -m franky_sim.run_server`` is the ``franky-sim`` console script, without relying on
        # PATH; without ``-s mujoco`` it tries Genesis first and aborts
        cmd = [sys.executable, "-m", "franky_sim.run_server", "-s", "mujoco", "--hostname", host]
        with open(log_path, "wb") as out:
            proc = subprocess.Popen(
                cmd,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
                preexec_fn=_die_with_parent,
            )
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RobotError(f"franky-sim exited with status {proc.returncode} before serving:\n{_tail(log_path)}")
            if _READY in _tail(log_path) and _accepts(host, COMMAND_PORT):
                time.sleep(0.05)  # the server notices the probe connection closing before a client connects
                return cls(proc, host, log_path)
            time.sleep(0.02)
        server = cls(proc, host, log_path)
        server.stop()
        raise RobotError(f"franky-sim did not accept connections on {host}:{COMMAND_PORT} in {START_TIMEOUT} s")

    def stop(self) -> None:
        """SIGINT (a clean shutdown), then SIGKILL after ``STOP_TIMEOUT``; idempotent."""
        if self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def kill(self) -> None:
        """SIGKILL the server at once (a robot lost mid-run, in tests)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def __enter__(self) -> FrankySim:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


def main() -> int:
    """Serve a simulated FR3 in the foreground until Ctrl-C."""
    with FrankySim.start() as sim:
        print(f"franky-sim serves a simulated FR3: --connect franka://{sim.host} (log {sim.log}); Ctrl-C stops it")
        with contextlib.suppress(KeyboardInterrupt):
            sim.proc.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
