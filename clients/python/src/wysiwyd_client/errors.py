"""One exception type for every failure the service reports, unary or in-band."""

from __future__ import annotations

from typing import Any, List, Optional, Tuple

import grpc
from google.protobuf.message import DecodeError
from google.rpc import error_details_pb2, status_pb2
from grpc_status import rpc_status

#: The metadata entry the server puts the offending field's dotted path in
#: (kept for older clients; google.rpc.BadRequest carries it too).
FIELD_METADATA = "wysiwyd-field"

# What grpc-core itself says when a message exceeds this side's limit (e.g.
# "Stream removed (CLIENT: Received message larger than max (4715032 vs.
# 4194304))"): also RESOURCE_EXHAUSTED, but resending cannot help.
_LOCAL_SIZE_ERRORS = ("Received message larger than max", "Sent message larger than max")


class WysiwydError(Exception):
    """A failed frame: from a unary call, a stream, or a stream's in-band ``FrameError``.

    Attributes:
        code: the ``grpc.StatusCode`` (in-band errors map their code name to it).
        message: the server's message as sent (it starts with the field path).
        field: dotted path of the offending request field
            (``instances[2].mask.rle.counts``), or ``None``. From
            ``google.rpc.BadRequest`` when the server sends it, else from the
            ``wysiwyd-field`` metadata, else from the in-band ``FrameError``.
        reason: ``google.rpc.ErrorInfo.reason`` when sent, else ``None``.
        domain: ``google.rpc.ErrorInfo.domain`` when sent, else ``None``.
        retry_delay: seconds from ``google.rpc.RetryInfo`` when sent, else ``None``.
        violations: every ``(field, description)`` of a ``BadRequest``.
        frame_id: the frame this error belongs to (streams), else ``None``.
        attempts: calls made before giving up (retries included).
    """

    def __init__(
        self,
        code: grpc.StatusCode,
        message: str,
        *,
        field: Optional[str] = None,
        reason: Optional[str] = None,
        domain: Optional[str] = None,
        retry_delay: Optional[float] = None,
        violations: Optional[List[Tuple[str, str]]] = None,
        frame_id: Optional[str] = None,
        attempts: int = 1,
    ) -> None:
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message
        self.field = field
        self.reason = reason
        self.domain = domain
        self.retry_delay = retry_delay
        self.violations = violations or []
        self.frame_id = frame_id
        self.attempts = attempts

    @property
    def retryable(self) -> bool:
        """Overload or unavailability that a later identical call may get past."""
        if self.code == grpc.StatusCode.UNAVAILABLE:
            return True
        if self.code == grpc.StatusCode.RESOURCE_EXHAUSTED:
            return not any(m in self.message for m in _LOCAL_SIZE_ERRORS)
        return False

    @classmethod
    def from_rpc_error(cls, err: grpc.RpcError, *, attempts: int = 1, frame_id: Optional[str] = None) -> "WysiwydError":
        """From a ``grpc.RpcError`` (sync) or ``grpc.aio.AioRpcError``: code, details, rich status, metadata."""
        call: Any = err
        code = call.code() if hasattr(call, "code") else grpc.StatusCode.UNKNOWN
        message = (call.details() if hasattr(call, "details") else str(err)) or ""
        out = cls(code, message, attempts=attempts, frame_id=frame_id)
        try:
            status = rpc_status.from_call(call)
        except ValueError:
            # grpc-status-details-bin disagreeing with the status line: ignore the details.
            status = None
        if status is not None:
            out._read_details(status)
        if out.field is None:
            for key, value in call.trailing_metadata() or ():
                if key == FIELD_METADATA:
                    out.field = value.decode() if isinstance(value, bytes) else value
                    break
        return out

    def _read_details(self, status: Any) -> None:
        """Fills field, violations, reason, domain and retry_delay from a ``google.rpc.Status``."""
        for any_detail in status.details:
            if any_detail.Is(error_details_pb2.BadRequest.DESCRIPTOR):
                br = error_details_pb2.BadRequest()
                any_detail.Unpack(br)
                self.violations = [(v.field, v.description) for v in br.field_violations]
                if br.field_violations and self.field is None:
                    self.field = br.field_violations[0].field
            elif any_detail.Is(error_details_pb2.ErrorInfo.DESCRIPTOR):
                info = error_details_pb2.ErrorInfo()
                any_detail.Unpack(info)
                self.reason = info.reason or None
                self.domain = info.domain or None
            elif any_detail.Is(error_details_pb2.RetryInfo.DESCRIPTOR):
                ri = error_details_pb2.RetryInfo()
                any_detail.Unpack(ri)
                self.retry_delay = ri.retry_delay.seconds + ri.retry_delay.nanos / 1e9

    @classmethod
    def from_frame_error(
        cls, frame_id: str, code: str, field: str, message: str, status_details: bytes = b""
    ) -> "WysiwydError":
        """From a stream's in-band ``FrameError`` (its code is a status code name).

        ``status_details`` is the encoded ``google.rpc.Status`` the server puts
        in ``FrameError.status_details``: the same details as a unary call's.
        """
        status = getattr(grpc.StatusCode, code, grpc.StatusCode.UNKNOWN)
        out = cls(status, message, field=field or None, frame_id=frame_id)
        if status_details:
            try:
                out._read_details(status_pb2.Status.FromString(status_details))
            except DecodeError:
                pass  # undecodable details: the code, field and message still stand
        return out
