"""A real Mosquitto broker for tests: loopback only, a free port, stop/kill/restart on that port.

    with MosquittoBroker(tmp_path) as broker:   # or the ``mosquitto`` fixture
        connect(broker.host, broker.port)
        broker.kill()                           # SIGKILL: clients see the connection drop
        broker.pause(); broker.resume()         # SIGSTOP/SIGCONT: a hung broker
        broker.start()                          # same port again

Skips the calling test when the ``mosquitto`` binary is absent (``apt-get install mosquitto``).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from types import TracebackType
from typing import Self

import pytest

__all__ = ["MosquittoBroker", "find_mosquitto", "free_port"]

_START_TIMEOUT_S = 5.0
_STOP_TIMEOUT_S = 3.0


def find_mosquitto() -> str:
    """Path of the broker binary, or skip the test."""
    found = shutil.which("mosquitto")
    if found is None and Path("/usr/sbin/mosquitto").is_file():
        found = "/usr/sbin/mosquitto"
    if found is None:
        pytest.skip("mosquitto not installed (apt-get install mosquitto)")
    return found


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


class MosquittoBroker:
    """One broker process at a time on a fixed loopback port; restartable."""

    def __init__(self, workdir: Path, port: int | None = None, host: str = "127.0.0.1", *,
                 users: dict[str, str] | None = None, tls: tuple[Path, Path, Path] | None = None) -> None:
        """``users``: name → password; the broker then refuses anonymous and wrong logins.
        ``tls``: (CA, certificate, key) files: the listener speaks only TLS (``mqtts://``)."""
        self.binary = find_mosquitto()
        self.host = host
        self.port = port if port is not None else free_port(host)
        self.workdir = workdir
        self.config_path = workdir / "mosquitto.conf"
        self.log_path = workdir / "mosquitto.log"
        self._proc: subprocess.Popen[bytes] | None = None
        auth = "allow_anonymous true\n"
        if users:
            passwd = workdir / "passwd"
            tool = str(Path(self.binary).with_name("mosquitto_passwd"))
            if not Path(tool).exists():
                tool = shutil.which("mosquitto_passwd") or tool
            for k, (user, password) in enumerate(users.items()):
                subprocess.run([tool, *(["-c"] if k == 0 else []), "-b", str(passwd), user, password],
                               check=True, capture_output=True, timeout=30)
            # as root, mosquitto drops to its own user, which cannot read a private temp dir: stay
            auth = (f"allow_anonymous false\npassword_file {passwd}\n"
                    + ("user root\n" if os.geteuid() == 0 else ""))
        if tls is not None:
            ca, cert, key = tls
            auth += f"cafile {ca}\ncertfile {cert}\nkeyfile {key}\nrequire_certificate false\n"
            if os.geteuid() == 0 and "user root" not in auth:
                auth += "user root\n"
        self.tls = tls is not None
        self.config_path.write_text(
            f"listener {self.port} {self.host}\n"
            + auth +
            "persistence false\n"
            "log_dest stderr\n"
            "log_type error\n"
            "log_type warning\n"
            "log_type notice\n"
        )

    @property
    def url(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> None:
        """Start the broker and wait (bounded) until its port accepts connections."""
        if self.running:
            raise RuntimeError("broker already running")
        with self.log_path.open("ab") as log_file:
            self._proc = subprocess.Popen(
                [self.binary, "-c", str(self.config_path)],
                stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
            )
        deadline = time.monotonic() + _START_TIMEOUT_S
        while not _accepts(self.host, self.port):
            if self._proc.poll() is not None:
                raise RuntimeError(f"mosquitto exited with {self._proc.returncode} on port {self.port}: "
                                   f"{self.log_tail()}")
            if time.monotonic() > deadline:
                self.kill()
                raise RuntimeError(f"mosquitto did not listen on {self.port} within "
                                   f"{_START_TIMEOUT_S} s: {self.log_tail()}")
            time.sleep(0.02)

    def stop(self) -> None:
        """SIGTERM (clients get a clean close), SIGKILL if it does not exit in time."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)  # a paused broker cannot act on SIGTERM
            proc.terminate()
            try:
                proc.wait(timeout=_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=_STOP_TIMEOUT_S)
        self._proc = None

    def kill(self) -> None:
        """SIGKILL: the broker vanishes mid-conversation."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=_STOP_TIMEOUT_S)
        self._proc = None

    def pause(self) -> None:
        """SIGSTOP: the broker hangs with its sockets open (a stalled network, not a closed one)."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.send_signal(signal.SIGCONT)

    def restart(self) -> None:
        self.stop()
        self.start()

    def log_tail(self, n: int = 2000) -> str:
        with contextlib.suppress(OSError):
            return self.log_path.read_text(errors="replace")[-n:]
        return ""

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()


def make_test_certificates(directory: Path, host: str = "127.0.0.1") -> tuple[Path, Path, Path]:
    """A throw-away CA and a server certificate for ``host`` (openssl CLI): (ca, cert, key).
    Skips the test when openssl is not installed."""
    tool = shutil.which("openssl")
    if tool is None:
        pytest.skip("openssl not installed (needed to make test certificates)")
    directory.mkdir(parents=True, exist_ok=True)
    ca_key, ca, key, csr, cert = (directory / n for n in ("ca.key", "ca.pem", "server.key",
                                                          "server.csr", "server.pem"))
    ext = directory / "san.cnf"
    ext.write_text(f"subjectAltName = IP:{host}\n")

    def run(*args: str) -> None:
        subprocess.run([tool, *args], check=True, capture_output=True, timeout=60)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(ca_key), "-out", str(ca),
        "-days", "2", "-subj", "/CN=flightsvc test CA")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(csr),
        "-subj", f"/CN={host}")
    run("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key), "-CAcreateserial",
        "-out", str(cert), "-days", "2", "-extfile", str(ext))
    return ca, cert, key
