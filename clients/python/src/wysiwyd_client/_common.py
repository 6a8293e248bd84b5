"""What the sync and asyncio clients share: channel options, request and response plumbing."""

from __future__ import annotations

from typing import List, Optional, Sequence, Tuple, Union

import grpc

from ._proto import densify_pb2 as pb
from .errors import WysiwydError
from .request import Frame
from .result import DensifyResult

#: The server's largest response (tonic max_encoding_message_size in
#: wysiwyd_proto::MAX_MESSAGE_BYTES in crates/wysiwyd-proto, 256 MiB). grpc's default receive limit, 4 MiB,
#: is below a merged cloud or a pixel_stride=1 answer of a real frame.
MAX_MESSAGE_BYTES = 256 << 20

HEALTH_CHECK = "/grpc.health.v1.Health/Check"
SERVING = 1  # grpc.health.v1.HealthCheckResponse.ServingStatus.SERVING


def channel_options(max_message_bytes: int, extra: Sequence[Tuple[str, object]]) -> List[Tuple[str, object]]:
    return [
        ("grpc.max_receive_message_length", max_message_bytes),
        # The server checks requests against its own, configurable limit
        # (about 34 MB by default) and answers with the field at fault.
        ("grpc.max_send_message_length", max_message_bytes),
        # Retries are ours (RetryPolicy): grpc's built-in ones would stack on top.
        ("grpc.enable_retries", 0),
        *extra,
    ]


def tls_credentials(
    credentials: Optional[grpc.ChannelCredentials],
    root_certificates: Optional[bytes],
    private_key: Optional[bytes],
    certificate_chain: Optional[bytes],
) -> Optional[grpc.ChannelCredentials]:
    """The channel's TLS credentials: ``credentials`` as given, or made from the PEM bytes; ``None`` = plaintext."""
    pem = (root_certificates, private_key, certificate_chain)
    if credentials is not None and any(p is not None for p in pem):
        raise ValueError("give either credentials or root_certificates/private_key/certificate_chain, not both")
    if (private_key is None) != (certificate_chain is None):
        raise ValueError("a client certificate needs both private_key and certificate_chain")
    if credentials is None and any(p is not None for p in pem):
        return grpc.ssl_channel_credentials(root_certificates, private_key, certificate_chain)
    return credentials


def token_metadata(token: Optional[str]) -> Tuple[Tuple[str, str], ...]:
    """The ``authorization: Bearer`` header of every call (none without a token); works over plaintext too."""
    if token is None:
        return ()
    token = token.strip()
    if not token or any(c.isspace() or not c.isprintable() for c in token):
        raise ValueError("the token must be visible ASCII without spaces")
    return (("authorization", f"Bearer {token}"),)


def with_metadata(own: Tuple[Tuple[str, str], ...], metadata: Optional[Sequence[Tuple[str, str]]]) -> Optional[list]:
    """A call's metadata: the caller's, then the client's own (the token)."""
    if not own:
        return None if metadata is None else list(metadata)
    return [*(metadata or ()), *own]


def health_request(service: str) -> bytes:
    """grpc.health.v1.HealthCheckRequest{service} encoded by hand (one string field, tag 1)."""
    raw = service.encode()
    if len(raw) > 127:
        raise ValueError("service name too long")
    return (b"\x0a" + bytes([len(raw)]) + raw) if raw else b""


def health_status(response: bytes) -> int:
    """The ``status`` (field 1, varint) of a HealthCheckResponse; 0 when absent."""
    if len(response) >= 2 and response[0] == 0x08:
        return response[1] & 0x7F
    return 0


def to_request(frame: Union[Frame, pb.DensifyRequest]) -> pb.DensifyRequest:
    return frame if isinstance(frame, pb.DensifyRequest) else frame.to_proto()


def from_response(request: pb.DensifyRequest, response: pb.DensifyResponse, attempts: int) -> DensifyResult:
    return DensifyResult.from_proto(
        response,
        with_merged=request.options.return_merged,
        with_kept=request.options.return_kept,
        attempts=attempts,
    )


def from_stream_item(
    request: pb.DensifyRequest, item: pb.DensifyStreamResponse
) -> Union[DensifyResult, WysiwydError]:
    if item.WhichOneof("outcome") == "error":
        e = item.error
        return WysiwydError.from_frame_error(item.frame_id, e.code, e.field, e.message, e.status_details)
    return from_response(request, item.result, 1)


def remaining(deadline: Optional[float], now: float) -> Optional[float]:
    return None if deadline is None else max(0.0, deadline - now)
