"""The OS processes of a swarm run: spawned with a log file each, stopped together, and what they inherit.

Every child gets PR_SET_PDEATHSIG (it dies with the launcher) and its own process group, so that
`ProcessSet.stop_all` can signal forked grandchildren (the agent processes) too.
"""
from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

from dhn.bus.session import SINGLE_THREAD_RUNTIME, endpoint_host_port

STOP_ORDER = {"agents": 0, "aggregator": 1, "plant": 2, "router": 3}
"""The order in which stop_all signals the processes, by name (names not listed: with the agents)."""


def _pdeathsig() -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def _wait(p: subprocess.Popen, timeout: float) -> None:
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        pass


def _killpg(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


class ProcessSet:
    """The OS processes of one swarm run: spawned with a log file each, stopped together."""

    def __init__(self, run_id: str, workdir: Path, env: dict):
        self.run_id = run_id
        self.workdir = workdir
        self.env = env
        self.procs: list[tuple[str, subprocess.Popen, object]] = []

    def spawn(self, name: str, argv: list[str], append: bool = False, env: dict | None = None) -> subprocess.Popen:
        """Start `argv` logging to <workdir>/<name>.log; `env`: variables added to the common environment."""
        logf = open(self.workdir / f"{name}.log", "ab" if append else "wb")
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=logf, stderr=subprocess.STDOUT,
                             env={**self.env, **env} if env else self.env,
                             cwd=str(self.workdir), start_new_session=True, preexec_fn=_pdeathsig)
        self.procs.append((name, p, logf))
        return p

    def log_tail(self, name: str, lines: int = 15) -> str:
        try:
            text = (self.workdir / f"{name}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM (agents first, router last), wait up to grace_s, then SIGKILL whatever is left."""
        order = sorted(self.procs, key=lambda x: STOP_ORDER.get(x[0], 0))
        for name, p, _ in order:
            if p.poll() is None:
                _killpg(p, signal.SIGTERM)
            if name == "aggregator":
                _wait(p, 1.0)
        deadline = time.monotonic() + grace_s
        for _, p, _ in order:
            _wait(p, max(0.0, deadline - time.monotonic()))
        for _, p, _ in order:
            if p.poll() is None:
                _killpg(p, signal.SIGKILL)
                _wait(p, 10.0)
            else:
                _killpg(p, signal.SIGKILL)     # forked grandchildren (agent processes) share the group
        for _, _, f in self.procs:
            f.close()


def port_in_use(endpoint: str) -> bool:
    """True if something holds the TCP port of `endpoint` on its host."""
    host, port = endpoint_host_port(endpoint)
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def proc_cmdline(pid: int) -> bytes:
    """The NUL-separated command line of process `pid` (b"" once it is gone)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read()
    except OSError:
        return b""


def proc_alive(pid: int) -> bool:
    """True while process `pid` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def processes_with(marker: bytes) -> list[int]:
    """Pids of the live processes (this one excluded) whose command line contains `marker` (a run id, a prefix)."""
    me = os.getpid()
    return [int(pid) for pid in os.listdir("/proc")
            if pid.isdigit() and int(pid) != me and marker in proc_cmdline(int(pid)) and proc_alive(int(pid))]


def rss_kb(pid: int) -> int | None:
    """The resident set size of process `pid` (VmRSS of /proc/PID/status), kB; None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def terminate_all(procs, timeout_s: float) -> None:
    """SIGTERM every process still running (in the order given), wait up to timeout_s for each, then SIGKILL
    the ones left."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def child_env() -> dict:
    env = os.environ.copy()
    env.setdefault("ZENOH_RUNTIME", SINGLE_THREAD_RUNTIME)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env["PYTHONUNBUFFERED"] = "1"
    # no PYTHONPATH of our own and no repository cwd: a child imports the installed `dhn` package only, so a
    # top-level folder of the checkout (agents/, launch/) can never shadow another package of the same name
    return env


class StopRequest:
    """A signal handler that records SIGINT/SIGTERM; check() raises KeyboardInterrupt where that is safe."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def set(self, signum, frame) -> None:
        self.signum = signum

    def check(self) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
