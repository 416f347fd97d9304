"""A tedi-serve process on a free loopback port, for benchmarks and tests that need a real one."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from types import TracebackType
from typing import IO

import httpx


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class ServerProcess:
    """A tedi-serve process on a free loopback port while the `with` block runs."""

    def __init__(
        self,
        checkpoint: str | None = None,
        threads: int = 1,
        env: dict[str, str] | None = None,
        args: tuple[str, ...] = ("--log-level", "warning"),
    ) -> None:
        self.port = free_port()
        self.args = args  # more tedi-serve options
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "TEDI_THREADS": str(threads),  # 0: the server's auto (settings.py)
            "OMP_NUM_THREADS": str(threads or 1),
            **({"TEDI_MODEL": checkpoint} if checkpoint else {}),
            **(env or {}),
        }
        self._log: IO[bytes] = tempfile.TemporaryFile()  # noqa: SIM115 (closed in __exit__)
        self._process: subprocess.Popen[bytes] | None = None

    @property
    def pid(self) -> int:
        assert self._process is not None
        return self._process.pid

    def __enter__(self) -> ServerProcess:
        cmd = [sys.executable, "-m", "tedi_server.cli", "--port", str(self.port), *self.args]
        self._process = subprocess.Popen(
            cmd, env=self.env, stdout=subprocess.DEVNULL, stderr=self._log
        )
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                why = f"the server exited with {self._process.returncode}: {self.log()}"
                self.__exit__(None, None, None)
                raise RuntimeError(why)
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.__exit__(None, None, None)
        raise RuntimeError("the server did not answer /healthz within 120 s")

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._process is not None and self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        self._log.close()

    def alive(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def log(self) -> str:
        """The server's stderr so far (its last 4,000 characters)."""
        self._log.seek(0)
        return self._log.read().decode(errors="replace")[-4000:]
