"""A socat pseudo-terminal pair: a cross-process "cable" for python-can's ``serial`` interface.

``socat -d -d pty,raw,echo=0 pty,raw,echo=0`` creates two ptys and copies bytes between
them; socat reports their names on stderr (``N PTY is /dev/pts/N``). Used where the kernel
has no CAN (no vcan): each process opens one end with ``can.interface: serial``.

With ``links`` the ends also get fixed symlink names, so a restarted pair (new /dev/pts
numbers) is reachable under the same configuration — which is what bus reconnection needs.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_PTY_RE = re.compile(r"PTY is (\S+)")


class SocatError(RuntimeError):
    """socat is missing, did not start, or did not report two ptys in time."""


def socat_available() -> bool:
    return shutil.which("socat") is not None


class SocatPtyPair:
    """Start/stop a socat pty pair; ``a`` and ``b`` are the paths to open (links if given).

    Use as a context manager (``with SocatPtyPair() as pair: ... pair.a, pair.b``) or with
    :meth:`start` / :meth:`stop`; :meth:`restart` makes a fresh pair (same links).
    """

    def __init__(
        self,
        links: tuple[str | os.PathLike[str], str | os.PathLike[str]] | None = None,
        *,
        socat: str = "socat",
        start_timeout_s: float = 5.0,
    ) -> None:
        self.links = (Path(links[0]), Path(links[1])) if links is not None else None
        self.socat = socat
        self.start_timeout_s = start_timeout_s
        self.proc: subprocess.Popen[bytes] | None = None
        self.ptys: tuple[str, str] | None = None
        self._log: tempfile._TemporaryFileWrapper[bytes] | None = None

    @property
    def a(self) -> str:
        return self._paths()[0]

    @property
    def b(self) -> str:
        return self._paths()[1]

    def _paths(self) -> tuple[str, str]:
        if self.ptys is None:
            raise SocatError("pty pair not started")
        if self.links is not None:
            return str(self.links[0]), str(self.links[1])
        return self.ptys

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def start(self) -> tuple[str, str]:
        """Start socat and wait until both ptys exist; returns ``(a, b)``."""
        if self.alive:
            return self._paths()
        exe = shutil.which(self.socat)
        if exe is None:
            raise SocatError(f"{self.socat!r} not found on PATH (install socat)")
        ends = []
        for i in range(2):
            spec = "pty,raw,echo=0"
            if self.links is not None:
                link = self.links[i]
                if link.is_symlink() or link.exists():
                    link.unlink()  # stale link of a killed socat
                spec += f",link={link}"
            ends.append(spec)
        # stderr to a file, not a pipe: nobody has to keep reading it while socat runs
        self._log = tempfile.NamedTemporaryFile(prefix="socat-", suffix=".log")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [exe, "-d", "-d", *ends],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=self._log,
        )
        deadline = time.monotonic() + self.start_timeout_s
        while True:
            text = Path(self._log.name).read_text(errors="replace")
            found = _PTY_RE.findall(text)
            ready = len(found) >= 2 and "starting data transfer loop" in text
            if ready and (self.links is None or all(p.exists() for p in self.links)):
                self.ptys = (found[0], found[1])
                return self._paths()
            if self.proc.poll() is not None:
                self._cleanup()
                raise SocatError(f"socat exited with {self.proc.returncode}: {text.strip()}")
            if time.monotonic() > deadline:
                self.stop()
                raise SocatError(f"socat did not report two ptys in {self.start_timeout_s} s")
            time.sleep(0.005)

    def stop(self, timeout_s: float = 2.0) -> None:
        """Terminate socat (then kill if it lingers); the ptys and links vanish with it."""
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout_s)
        self._cleanup()
        for link in self.links or ():
            if link.is_symlink():  # socat leaves them behind when it dies on a signal
                link.unlink(missing_ok=True)

    def kill(self) -> None:
        """SIGKILL socat (an abrupt "cable cut"); links may be left behind until restart."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._cleanup()

    def restart(self) -> tuple[str, str]:
        self.stop()
        return self.start()

    def _cleanup(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> SocatPtyPair:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    """``python -m fincontroller.can.ptypair [--links A B]``: run a pair until interrupted."""
    import argparse
    import signal

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--links", nargs=2, metavar=("A", "B"), help="fixed symlink names")
    args = parser.parse_args(argv)
    pair = SocatPtyPair(links=tuple(args.links) if args.links else None)  # type: ignore[arg-type]
    try:
        a, b = pair.start()
    except SocatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"a={a}\nb={b}", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        while pair.alive:
            time.sleep(0.2)
        print("socat exited", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        pair.stop()


if __name__ == "__main__":
    sys.exit(main())
