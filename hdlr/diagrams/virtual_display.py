"""A virtual X display for Drake's RenderEngineGl, which renders through GLX and needs an X server.

`ensure_display()` does nothing where `DISPLAY` is set. Otherwise it starts

    Xvfb -displayfd FD -screen 0 1280x1024x24 -nolisten tcp

(Xvfb picks a free display number itself and writes it to FD, so two processes never race for
one), sets `DISPLAY` for this process (and so for the workers it starts afterwards), and hands
the server to a watchdog that stops it when this process has ended. The server is stopped after
the process, not in an atexit hook: Drake's GL contexts are torn down after atexit, and an X
server gone by then makes Xlib end the process with "XIO: fatal IO error" and exit status 1.

`virtual_display()` is the same as a context manager that stops the server on leaving; use it
only around code that keeps no GL render engine alive past the block (tests, scripts).
"""

import contextlib
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass

XVFB = "Xvfb"
SCREEN = "1280x1024x24"
START_TIMEOUT_S = 20.0


class DisplayUnavailable(RuntimeError):
    """No X display is set and none could be started (the message says why and what to install)."""


@dataclass
class VirtualDisplay:
    """A running Xvfb: its display (":N"), the server, its watchdog and the watchdog's pipe."""

    display: str
    server: subprocess.Popen
    watchdog: subprocess.Popen
    # The pipe's write end, a bare descriptor: Python's finalization never closes it (a file
    # object would be closed then, before Drake's GL contexts are gone); the kernel does, last.
    keepalive_fd: int

    def running(self) -> bool:
        return self.server.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stops the server now (closing the watchdog's pipe is what tells it to)."""
        if self.keepalive_fd >= 0:
            os.close(self.keepalive_fd)
            self.keepalive_fd = -1
        for process in (self.watchdog, self.server):
            try:
                process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout_s)


# The display this process started (at most one; its watchdog stops it after the process).
_started: list[VirtualDisplay] = []


def start_virtual_display(screen: str = SCREEN, timeout_s: float = START_TIMEOUT_S) -> VirtualDisplay:
    """Starts Xvfb on a free display number; raises DisplayUnavailable when it cannot."""
    executable = shutil.which(XVFB)
    if executable is None:
        raise DisplayUnavailable(
            "the GL renderer needs an X display: DISPLAY is not set and Xvfb is not installed "
            "(Debian/Ubuntu: apt-get install xvfb; `make install` does it)")
    read_fd, write_fd = os.pipe()
    log = tempfile.TemporaryFile()
    try:
        server = subprocess.Popen(
            [executable, "-displayfd", str(write_fd), "-screen", "0", screen, "-nolisten", "tcp"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log, pass_fds=(write_fd,),
            start_new_session=True)  # a Ctrl-C for hdlr does not kill the server under its workers
    finally:
        os.close(write_fd)
    try:
        number = _read_display_number(read_fd, server, timeout_s)
    except DisplayUnavailable:
        log.seek(0)
        detail = log.read().decode(errors="replace").strip().splitlines()[-3:]
        server.kill()
        server.wait()
        raise DisplayUnavailable(f"could not start {XVFB}: {' | '.join(detail) or 'no output'}") from None
    finally:
        os.close(read_fd)
        log.close()
    # The watchdog waits for end of file on its stdin, whose only writer is this process (and
    # children forked from it): when they have all ended, however they ended, it stops the server.
    watch_fd, keepalive_fd = os.pipe()
    os.set_inheritable(keepalive_fd, False)
    try:
        watchdog = subprocess.Popen(
            ["sh", "-c", 'read _unused; kill "$1" 2>/dev/null', "hdlr-xvfb-watchdog", str(server.pid)],
            stdin=watch_fd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    finally:
        os.close(watch_fd)
    return VirtualDisplay(f":{number}", server, watchdog, keepalive_fd)


def _read_display_number(read_fd: int, server: subprocess.Popen, timeout_s: float) -> int:
    deadline, text = time.monotonic() + timeout_s, b""
    while not text.endswith(b"\n"):
        remaining = deadline - time.monotonic()
        if remaining <= 0 or server.poll() is not None:
            raise DisplayUnavailable("no display number")
        ready, _, _ = select.select([read_fd], [], [], min(remaining, 0.2))
        if ready:
            chunk = os.read(read_fd, 64)
            if not chunk:
                raise DisplayUnavailable("no display number")
            text += chunk
    return int(text.strip())


def ensure_display() -> str:
    """The X display to render on: `DISPLAY` if set, else a virtual one started for this process
    (once; stopped after the process ends). Raises DisplayUnavailable when there is none."""
    if os.environ.get("DISPLAY"):
        return os.environ["DISPLAY"]
    display = start_virtual_display()
    _started.append(display)
    os.environ["DISPLAY"] = display.display
    return display.display


@contextlib.contextmanager
def virtual_display(screen: str = SCREEN):
    """A virtual display (`DISPLAY` set) for the block, stopped on leaving it; `DISPLAY` is restored.
    Where `DISPLAY` is already set, the block just uses it."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    display = start_virtual_display(screen)
    os.environ["DISPLAY"] = display.display
    try:
        yield display.display
    finally:
        os.environ.pop("DISPLAY", None)
        display.stop()
