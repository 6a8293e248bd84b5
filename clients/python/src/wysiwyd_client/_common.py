"""What the sync and asyncio clients share: channel options, request and response plumbing."""

from __future__ import annotations

from typing import List, Optional, Sequence, Tuple, Union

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
