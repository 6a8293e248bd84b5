"""Build hooks: generate the protobuf/gRPC stubs from densify.proto.

The stubs are generated, never committed, so the client always matches the
proto it was built from. Where the proto comes from:

* building from the repository (``pip install ./clients/python``, a wheel,
  an editable install): ``<repo>/proto/wysiwyd/v1/densify.proto``, two
  folders up from this file;
* building from an sdist: the copy under ``proto/`` that the ``sdist``
  command below put into the archive (an sdist has a ``PKG-INFO``, and its
  own copy wins so an unpacked sdist never picks up some other checkout's
  proto).

``WYSIWYD_PROTO_ROOT`` overrides both (a folder holding
``wysiwyd/v1/densify.proto``).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py as _build_py
from setuptools.command.sdist import sdist as _sdist

HERE = Path(__file__).parent.resolve()
PROTO_REL = Path("wysiwyd") / "v1" / "densify.proto"
REPO_PROTO_ROOT = HERE.parent.parent / "proto"
BUNDLED_PROTO_ROOT = HERE / "proto"
PACKAGE_PROTO_DIR = Path("wysiwyd_client") / "_proto"
STUB_NAMES = ("densify_pb2.py", "densify_pb2.pyi", "densify_pb2_grpc.py")


def proto_root() -> Path:
    """The folder that holds ``wysiwyd/v1/densify.proto`` (see the module docs)."""
    override = os.environ.get("WYSIWYD_PROTO_ROOT")
    if override:
        candidates = [Path(override)]
    elif (HERE / "PKG-INFO").is_file():
        candidates = [BUNDLED_PROTO_ROOT, REPO_PROTO_ROOT]
    else:
        candidates = [REPO_PROTO_ROOT, BUNDLED_PROTO_ROOT]
    for root in candidates:
        if (root / PROTO_REL).is_file():
            return root
    tried = ", ".join(str(c / PROTO_REL) for c in candidates)
    raise SystemExit(
        f"wysiwyd-client: densify.proto not found (tried {tried}). Build from the wysiwyd "
        "repository (pip install ./clients/python), from an sdist made by `python -m build`, "
        "or set WYSIWYD_PROTO_ROOT to the folder that holds wysiwyd/v1/densify.proto."
    )


def generate_stubs(out_dir: Path) -> None:
    """Runs grpc_tools.protoc into ``out_dir`` (the package's ``_proto/``).

    protoc is run with the proto's real include root so the descriptor is
    registered as ``wysiwyd/v1/densify.proto``, the name the server's
    reflection reports; the files are then moved up flat into ``_proto/`` and
    the gRPC module's absolute ``from wysiwyd.v1 import`` is made relative
    (grpc_tools has no option for package-relative imports).
    """
    import grpc_tools
    from grpc_tools import protoc

    root = proto_root()
    well_known = Path(grpc_tools.__file__).parent / "_proto"
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        args = [
            "grpc_tools.protoc",
            f"-I{root}",
            f"-I{well_known}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            str(root / PROTO_REL),
        ]
        if protoc.main(args) != 0:
            raise SystemExit(f"wysiwyd-client: grpc_tools.protoc failed on {root / PROTO_REL}")
        generated = Path(tmp) / PROTO_REL.parent
        for name in STUB_NAMES:
            text = (generated / name).read_text(encoding="utf-8")
            if name == "densify_pb2_grpc.py":
                text, n = re.subn(r"^from wysiwyd\.v1 import densify_pb2", "from . import densify_pb2", text, flags=re.M)
                if n != 1:
                    raise SystemExit("wysiwyd-client: unexpected import layout in the generated densify_pb2_grpc.py")
            (out_dir / name).write_text(text, encoding="utf-8")
    print(f"wysiwyd-client: generated stubs from {root / PROTO_REL} into {out_dir}")


class build_py(_build_py):
    """Copies the package, then generates the stubs next to it."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            # An editable install imports from src/: generate there (git-ignored).
            generate_stubs(HERE / "src" / PACKAGE_PROTO_DIR)
        else:
            generate_stubs(Path(self.build_lib) / PACKAGE_PROTO_DIR)


class sdist(_sdist):
    """Puts a copy of the proto into the archive so an sdist builds alone."""

    def run(self) -> None:
        root = proto_root()
        if root != BUNDLED_PROTO_ROOT:
            dest = BUNDLED_PROTO_ROOT / PROTO_REL
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(root / PROTO_REL, dest)
        super().run()


def runtime_requirements() -> list:
    """The dependencies, with grpcio and protobuf floors matching the stub generator.

    Stubs from grpcio-tools X refuse to import under grpcio < X, and its
    protoc's gencode refuses a protobuf runtime older than its own version
    (or of another major): grpcio-tools' own requirements on grpcio and
    protobuf state exactly those bounds, so they are copied.
    """
    from importlib.metadata import requires

    tools_reqs = [r.split(";")[0].strip() for r in requires("grpcio-tools") or []]
    pinned = [r for r in tools_reqs if re.match(r"^(grpcio|protobuf)\b", r)]
    if len(pinned) != 2:
        raise SystemExit(f"wysiwyd-client: unexpected grpcio-tools requirements {tools_reqs}")
    return pinned + ["grpcio-status>=1.62", "googleapis-common-protos>=1.62", "numpy>=1.22"]


setup(cmdclass={"build_py": build_py, "sdist": sdist}, install_requires=runtime_requirements())
