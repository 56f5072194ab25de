"""What ties the processes ``dualarm serve`` starts to it: they end when it ends, however it ends.

``dualarm serve`` starts its workers and its replay server in their own sessions (so a terminal's Ctrl-C reaches
only serve, which stops them in order) and names itself in ``DUALARM_SUPERVISOR_PID``. A process started so
watches its parent: once the parent is no longer that process (serve was killed, even with SIGKILL, and the
child was re-parented), it stops itself at once: a worker with a cold stop (its job is killed and given back
to the queue, to resume from its last checkpoint), the replay server by closing. A worker or replay server
started by hand has no such variable and is never touched.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path
from typing import Callable

SUPERVISOR_ENV = "DUALARM_SUPERVISOR_PID"
POLL_S = 0.25


def supervised_env(env: dict[str, str]) -> dict[str, str]:
    """``env`` for a child of this process that must end when this process ends."""
    return {**env, SUPERVISOR_ENV: str(os.getpid())}


def watch_supervisor(on_gone: Callable[[], None], poll_s: float = POLL_S) -> threading.Thread | None:
    """If this process was started by ``dualarm serve``, call ``on_gone()`` (once, from a daemon thread) as soon
    as serve is gone. Returns the thread, or None for a process started by hand."""
    raw = os.environ.get(SUPERVISOR_ENV)
    if not raw:
        return None
    supervisor = int(raw)

    def watch() -> None:
        while os.getppid() == supervisor:
            time.sleep(poll_s)
        on_gone()

    thread = threading.Thread(target=watch, daemon=True, name="supervisor-watch")
    thread.start()
    return thread


class PortInUse(RuntimeError):
    pass


def check_port_free(host: str, port: int, setting: str) -> None:
    """Raise ``PortInUse`` naming the port and the setting if ``host:port`` cannot be bound now."""
    if port == 0:
        return
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise PortInUse(
                f"port {port} on {host} is taken ({exc.strerror}); free it or choose another with {setting}"
            ) from None


# --- the process tree (Linux /proc): what the tests and the fault campaign check after a kill ----------------


def children_of(pid: int) -> list[int]:
    """The ids of ``pid``'s child processes."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def descendants(pid: int) -> list[int]:
    """Every process below ``pid``: its children, theirs, and so on."""
    out, todo = [], [pid]
    while todo:
        kids = children_of(todo.pop())
        out += kids
        todo += kids
    return out


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False

