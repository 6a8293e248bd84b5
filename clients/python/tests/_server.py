"""Starting and stopping a real ``wysiwyd serve`` for the tests."""

from __future__ import annotations

import os
import signal
import socket
import ssl
import subprocess
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

#: clients/python/tests -> the repository root.
REPO = Path(__file__).resolve().parents[3]
ORT_NAME = "libonnxruntime.so.1.32.0"


def find_binary() -> Optional[Path]:
    """``WYSIWYD_BIN``, else ``<repo>/target/debug/wysiwyd``, else ``<repo>/target/release/wysiwyd``."""
    env = os.environ.get("WYSIWYD_BIN")
    if env:
        return Path(env) if Path(env).is_file() else None
    for profile in ("debug", "release"):
        p = REPO / "target" / profile / "wysiwyd"
        if p.is_file():
            return p
    return None


def find_ort_lib() -> Optional[Path]:
    env = os.environ.get("ORT_DYLIB_PATH")
    if env:
        return Path(env) if Path(env).is_file() else None
    p = REPO / ".ort" / ORT_NAME
    return p if p.is_file() else None


def models_dir() -> Path:
    return Path(os.environ.get("WYSIWYD_MODELS", REPO / "models"))


def free_port() -> int:
    # The port is free when asked; the server binds it a moment later. The
    # start is retried on "address in use" to cover the rare race.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    proc: subprocess.Popen
    grpc_port: int
    http_port: int
    log: Path
    tls: bool = False

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.grpc_port}"

    @property
    def http(self) -> str:
        return f"{'https' if self.tls else 'http'}://127.0.0.1:{self.http_port}"

    def log_tail(self, lines: int = 40) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # drains, then exits
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


def _ready(http: str, token: Optional[str], client_cert: Optional[Tuple[Path, Path]]) -> bool:
    # Readiness only: the certificate is not checked here (a test may serve
    # an expired one on purpose); the tests check what clients accept.
    context = ssl._create_unverified_context() if http.startswith("https") else None
    if context is not None and client_cert is not None:
        context.load_cert_chain(str(client_cert[0]), str(client_cert[1]))
    request = urllib.request.Request(f"{http}/health/ready")
    if token:
        request.add_header("authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(request, timeout=2, context=context) as r:
            return r.status == 200
    except (urllib.error.URLError, OSError):
        return False


def start_server(binary: Path, ort: Path, log_dir: Path, extra: Sequence[str] = (), name: str = "server",
                 ready_timeout_s: float = 180.0, grpc_port: Optional[int] = None, tls: bool = False,
                 token: Optional[str] = None, client_cert: Optional[Tuple[Path, Path]] = None) -> Server:
    """Spawns ``wysiwyd serve`` on free loopback ports (or the given gRPC one) and waits for ``/health/ready``.

    ``tls``: ``extra`` makes the server serve TLS (``--tls-cert`` ...); ``token``: the bearer token
    readiness is asked with, when ``extra`` gives the server a token file; ``client_cert``: the
    (certificate, key) files readiness shows a server that requires one.
    """
    last_error = ""
    fixed_grpc = grpc_port
    for attempt in range(3):
        grpc_port, http_port = fixed_grpc or free_port(), free_port()
        log = log_dir / f"{name}-{attempt}.log"
        args: List[str] = [
            str(binary), "serve",
            "--grpc-addr", f"127.0.0.1:{grpc_port}",
            "--http-addr", f"127.0.0.1:{http_port}",
            "--models", str(models_dir()),
            "--ort-lib", str(ort),
            *extra,
        ]
        env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "wysiwyd=info"))
        with open(log, "wb") as out:
            proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, env=env)
        server = Server(proc, grpc_port, http_port, log, tls)
        end = time.monotonic() + ready_timeout_s
        while time.monotonic() < end:
            if proc.poll() is not None:
                break
            if _ready(server.http, token, client_cert):
                return server
            time.sleep(0.2)
        server.stop()
        last_error = server.log_tail()
        if "in use" not in last_error.lower():
            break
    raise RuntimeError(f"wysiwyd serve did not become ready ({' '.join(args)}):\n{last_error}")
