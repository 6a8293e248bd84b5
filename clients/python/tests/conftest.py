"""Fixtures: a real ``wysiwyd serve`` for the session, the reference frame, the shared KITTI frames.

The binary is ``$WYSIWYD_BIN``, else ``<repo>/target/debug/wysiwyd``, else
``<repo>/target/release/wysiwyd``; ONNX Runtime is ``$ORT_DYLIB_PATH`` or
``<repo>/.ort/libonnxruntime.so.1.32.0``; models ``<repo>/models``. When the
binary or the library is missing, server tests **fail** under CI (``CI``
set) and are skipped elsewhere.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Iterator

import pytest

from _server import REPO, Server, find_binary, find_ort_lib, start_server

KITTI_DIR = Path(os.environ.get("WYSIWYD_KITTI", REPO.parent / "shared" / "data" / "kitti" / "training"))


def _missing(what: str) -> None:
    msg = (
        f"{what}; build it (cargo build) or set WYSIWYD_BIN / ORT_DYLIB_PATH "
        f"(repo: {REPO})"
    )
    if os.environ.get("CI"):
        pytest.fail(f"CI is set and {msg}", pytrace=False)
    pytest.skip(msg)


@pytest.fixture(scope="session")
def binary() -> Path:
    b = find_binary()
    if b is None:
        _missing("no wysiwyd binary (WYSIWYD_BIN, target/debug/wysiwyd, target/release/wysiwyd)")
    return b  # type: ignore[return-value]


@pytest.fixture(scope="session")
def ort_lib() -> Path:
    lib = find_ort_lib()
    if lib is None:
        _missing("no ONNX Runtime library (ORT_DYLIB_PATH or .ort/libonnxruntime.so.1.32.0)")
    return lib  # type: ignore[return-value]


@pytest.fixture(scope="session")
def server(binary: Path, ort_lib: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The session's server: default settings but a fixed density, free loopback ports.

    ``serve`` fits each frame's lattice to the time it has (``--density-budget-ms 58`` by
    default), so on a busy machine the same request can get fewer vertices than the one
    before; the tests compare answers across calls, so the lattice stays at the server's
    cap (1024) whatever the load."""
    s = start_server(binary, ort_lib, tmp_path_factory.mktemp("server"), extra=["--density-budget-ms", "0"])
    yield s
    s.stop()


@pytest.fixture(scope="session")
def reference_dir(binary: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``wysiwyd synth --reference``: one KITTI-layout frame with COCO masks (masks/<id>.json)."""
    out = tmp_path_factory.mktemp("reference")
    subprocess.run([str(binary), "synth", "--reference", "--out", str(out)], check=True, capture_output=True)
    return out


@pytest.fixture(scope="session")
def kitti_dir() -> Path:
    if not (KITTI_DIR / "velodyne").is_dir():
        pytest.skip(f"shared KITTI frames not found at {KITTI_DIR} (../shared/data/kitti/training)")
    return KITTI_DIR
