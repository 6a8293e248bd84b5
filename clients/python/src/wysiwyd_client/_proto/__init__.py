"""Protobuf and gRPC stubs generated from proto/wysiwyd/v1/densify.proto at build time.

The generated modules are ``densify_pb2`` (messages) and ``densify_pb2_grpc``
(the ``Densifier`` stub); see setup.py. They are not in git.
"""

try:
    from . import densify_pb2, densify_pb2_grpc
except ImportError as err:  # pragma: no cover - only on a source tree that was never built
    raise ImportError(
        "wysiwyd_client's generated stubs are missing: install the package "
        "(pip install ./clients/python, or pip install -e ./clients/python for development) "
        "so that its build step runs grpc_tools.protoc on densify.proto"
    ) from err

__all__ = ["densify_pb2", "densify_pb2_grpc"]
