"""The asyncio client (grpc.aio)."""

from __future__ import annotations

import asyncio
import collections
import random
import time
from typing import AsyncIterable, AsyncIterator, Iterable, Optional, Sequence, Tuple, Union

import grpc
import grpc.aio
import numpy as np

from . import _common
from ._proto import densify_pb2 as pb
from ._proto import densify_pb2_grpc as pb_grpc
from .calibration import CalibrationLike
from .errors import WysiwydError
from .request import Frame, InstanceLike, build_request
from .result import DensifyResult
from .retry import OnRetry, RetryPolicy

Metadata = Sequence[Tuple[str, str]]
FrameSource = Union[Iterable[Union[Frame, pb.DensifyRequest]], AsyncIterable[Union[Frame, pb.DensifyRequest]]]


class AsyncClient:
    """asyncio client of ``wysiwyd.v1.Densifier``; the same arguments and behaviour as :class:`~wysiwyd_client.Client`.

    The channel is opened on first use, inside the running event loop. Use
    ``async with AsyncClient(...) as c:`` or ``await c.close()``.
    """

    def __init__(
        self,
        target: str = "127.0.0.1:50051",
        *,
        credentials: Optional[grpc.ChannelCredentials] = None,
        retry: RetryPolicy = RetryPolicy(),
        timeout: Optional[float] = None,
        max_message_bytes: int = _common.MAX_MESSAGE_BYTES,
        options: Sequence[Tuple[str, object]] = (),
        on_retry: Optional[OnRetry] = None,
        root_certificates: Optional[bytes] = None,
        private_key: Optional[bytes] = None,
        certificate_chain: Optional[bytes] = None,
        token: Optional[str] = None,
    ) -> None:
        self._target = target
        self._credentials = _common.tls_credentials(credentials, root_certificates, private_key, certificate_chain)
        self._auth = _common.token_metadata(token)
        self._options = _common.channel_options(max_message_bytes, options)
        self._channel: Optional[grpc.aio.Channel] = None
        self._stub: Optional[pb_grpc.DensifierStub] = None
        self.retry = retry
        self.timeout = timeout
        self.on_retry = on_retry
        self._rng = random.Random()

    def _open(self) -> pb_grpc.DensifierStub:
        if self._stub is None:
            if self._credentials is None:
                self._channel = grpc.aio.insecure_channel(self._target, options=self._options)
            else:
                self._channel = grpc.aio.secure_channel(self._target, self._credentials, options=self._options)
            self._stub = pb_grpc.DensifierStub(self._channel)
        return self._stub

    async def __aenter__(self) -> "AsyncClient":
        self._open()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        if self._channel is not None:
            await self._channel.close()
            self._channel = None
            self._stub = None

    async def ready(self, timeout: float = 5.0) -> bool:
        """True when the server's gRPC health reports SERVING."""
        self._open()
        assert self._channel is not None
        check = self._channel.unary_unary(_common.HEALTH_CHECK, request_serializer=None, response_deserializer=None)
        try:
            answer = await check(
                _common.health_request(""), timeout=timeout, metadata=_common.with_metadata(self._auth, None)
            )
            return _common.health_status(answer) == _common.SERVING
        except grpc.RpcError:
            return False

    async def densify(
        self,
        points: np.ndarray,
        calibration: CalibrationLike,
        instances: Sequence[InstanceLike],
        *,
        image_size: Optional[Tuple[int, int]] = None,
        frame_id: str = "",
        method: Union[str, int, None] = None,
        pixel_stride: int = 0,
        deadline_ms: int = 0,
        return_merged: bool = False,
        return_kept: bool = False,
        min_confidence: Optional[float] = None,
        edge_trim_px: Optional[int] = None,
        timeout: Optional[float] = None,
        metadata: Optional[Metadata] = None,
    ) -> DensifyResult:
        """See :meth:`wysiwyd_client.Client.densify`."""
        request = build_request(
            points,
            calibration,
            instances,
            image_size=image_size,
            frame_id=frame_id,
            method=method,
            pixel_stride=pixel_stride,
            deadline_ms=deadline_ms,
            return_merged=return_merged,
            return_kept=return_kept,
            min_confidence=min_confidence,
            edge_trim_px=edge_trim_px,
        )
        return await self.densify_request(request, timeout=timeout, metadata=metadata)

    async def densify_request(
        self,
        request: pb.DensifyRequest,
        *,
        timeout: Optional[float] = None,
        metadata: Optional[Metadata] = None,
    ) -> DensifyResult:
        """Sends a ready ``DensifyRequest`` proto, with retries."""
        stub = self._open()
        budget = timeout if timeout is not None else self.timeout
        deadline = None if budget is None else time.monotonic() + budget
        attempt = 0
        while True:
            attempt += 1
            try:
                response = await stub.Densify(
                    request,
                    timeout=_common.remaining(deadline, time.monotonic()),
                    metadata=_common.with_metadata(self._auth, metadata),
                )
                return _common.from_response(request, response, attempt)
            except grpc.aio.AioRpcError as rpc_err:
                err = WysiwydError.from_rpc_error(rpc_err, attempts=attempt, frame_id=request.frame_id or None)
            wait = self.retry.delay(attempt, err, self._rng)
            if wait is None or (deadline is not None and time.monotonic() + wait >= deadline):
                raise err
            if self.on_retry is not None:
                self.on_retry(attempt, err, wait)
            await asyncio.sleep(wait)

    async def densify_stream(
        self,
        frames: FrameSource,
        *,
        in_flight: int = 4,
        timeout: Optional[float] = None,
        metadata: Optional[Metadata] = None,
    ) -> AsyncIterator[Union[DensifyResult, WysiwydError]]:
        """See :meth:`wysiwyd_client.Client.densify_stream`; ``frames`` may also be an async iterable."""
        if in_flight < 1:
            raise ValueError("in_flight must be >= 1")
        stub = self._open()
        slots = asyncio.Semaphore(in_flight)
        sent: "collections.deque[pb.DensifyRequest]" = collections.deque()
        build_error: list = []

        async def source() -> AsyncIterator[Union[Frame, pb.DensifyRequest]]:
            if isinstance(frames, AsyncIterable):
                async for f in frames:
                    yield f
            else:
                for f in frames:
                    yield f

        async def requests() -> AsyncIterator[pb.DensifyRequest]:
            async for frame in source():
                await slots.acquire()
                try:
                    request = _common.to_request(frame)
                except Exception as e:  # noqa: BLE001 - re-raised in order on the reading side
                    build_error.append(e)
                    return
                sent.append(request)
                yield request

        call = stub.DensifyStream(requests(), timeout=timeout, metadata=_common.with_metadata(self._auth, metadata))
        try:
            try:
                async for item in call:
                    request = sent.popleft()
                    slots.release()
                    if item.frame_id != request.frame_id:
                        raise WysiwydError(
                            grpc.StatusCode.INTERNAL,
                            f"stream out of order: got frame {item.frame_id!r}, expected {request.frame_id!r}",
                        )
                    yield _common.from_stream_item(request, item)
            except grpc.aio.AioRpcError as rpc_err:
                raise WysiwydError.from_rpc_error(rpc_err) from None
            if build_error:
                raise build_error[0]
        finally:
            call.cancel()
