"""The blocking client."""

from __future__ import annotations

import collections
import random
import threading
import time
from typing import Iterable, Iterator, Optional, Sequence, Tuple, Union

import grpc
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


class Client:
    """Blocking client of ``wysiwyd.v1.Densifier``.

    Args:
        target: ``host:port`` of the gRPC server.
        credentials: ``grpc.ssl_channel_credentials(...)`` for TLS; plaintext when ``None``.
        root_certificates: PEM bytes of the CA that signed the server's certificate: TLS without
            building ``credentials`` yourself (``None`` with ``private_key`` = the system roots).
        private_key, certificate_chain: PEM bytes of a client certificate, for a server that
            requires one (``--tls-client-ca``).
        token: bearer token sent as ``authorization: Bearer <token>`` on every call
            (``--auth-token-file`` on the server).
        retry: the :class:`RetryPolicy` of unary calls (``NO_RETRY`` to disable).
        timeout: default whole-call budget in seconds (retries included), ``None`` = none.
        max_message_bytes: send and receive limit, by default the server's (256 MiB).
        options: extra grpc channel options.
        on_retry: called as ``on_retry(attempt, error, delay_s)`` before each retry.
        channel: use this channel instead of making one (``target`` etc. are then ignored).

    Use as a context manager, or call :meth:`close`.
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
        channel: Optional[grpc.Channel] = None,
        root_certificates: Optional[bytes] = None,
        private_key: Optional[bytes] = None,
        certificate_chain: Optional[bytes] = None,
        token: Optional[str] = None,
    ) -> None:
        self._auth = _common.token_metadata(token)
        if channel is None:
            credentials = _common.tls_credentials(credentials, root_certificates, private_key, certificate_chain)
            opts = _common.channel_options(max_message_bytes, options)
            if credentials is None:
                channel = grpc.insecure_channel(target, options=opts)
            else:
                channel = grpc.secure_channel(target, credentials, options=opts)
        self._channel = channel
        self._stub = pb_grpc.DensifierStub(channel)
        self._health = channel.unary_unary(
            _common.HEALTH_CHECK, request_serializer=None, response_deserializer=None
        )
        self.retry = retry
        self.timeout = timeout
        self.on_retry = on_retry
        self._rng = random.Random()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def ready(self, timeout: float = 5.0) -> bool:
        """True when the server's gRPC health reports SERVING (models loaded and warmed)."""
        try:
            answer = self._health(
                _common.health_request(""), timeout=timeout, metadata=_common.with_metadata(self._auth, None)
            )
            return _common.health_status(answer) == _common.SERVING
        except grpc.RpcError:
            return False

    def wait_ready(self, timeout: float = 60.0, poll_s: float = 0.2) -> None:
        """Blocks until :meth:`ready`; raises ``TimeoutError`` after ``timeout`` seconds."""
        end = time.monotonic() + timeout
        while not self.ready(timeout=max(0.1, min(5.0, end - time.monotonic()))):
            if time.monotonic() >= end:
                raise TimeoutError(f"server not SERVING after {timeout} s")
            time.sleep(poll_s)

    def densify(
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
        """Densifies one frame (``Densify``), retrying per :attr:`retry`.

        ``points`` (N, 4) float32 lidar x, y, z, intensity; ``calibration`` a
        KITTI calib path, matrices or dataclass (see
        :func:`~wysiwyd_client.calibration.to_calibration`); ``instances``
        :class:`~wysiwyd_client.Instance` objects, dicts, or bare masks (id =
        position); ``image_size`` **(height, width)**, inferred from an RLE or
        full-image bitmap mask when omitted. ``method`` ``"wysiwyd"``
        (default), ``"nearest"`` or ``"ipbasic"``; ``pixel_stride`` 0 = one
        virtual point per lattice vertex, k = every k-th mask pixel;
        ``deadline_ms`` the server-side deadline from receipt (0 = none);
        ``min_confidence`` in [0, 1]: instances with less lidar evidence come
        back empty with ``abstained`` set (``None`` = the server's default,
        0 = never); ``edge_trim_px`` 0..16: no virtual points within that many
        pixels of their mask's edge (``None`` = the server's default, 1;
        0 = keep them all).

        Raises :class:`WysiwydError` (``.code``, ``.field``, ...) on failure.
        """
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
        return self.densify_request(request, timeout=timeout, metadata=metadata)

    def densify_frame(self, frame: Frame, *, timeout: Optional[float] = None) -> DensifyResult:
        """:meth:`densify` of a :class:`Frame`."""
        return self.densify_request(frame.to_proto(), timeout=timeout)

    def densify_request(
        self,
        request: pb.DensifyRequest,
        *,
        timeout: Optional[float] = None,
        metadata: Optional[Metadata] = None,
    ) -> DensifyResult:
        """Sends a ready ``DensifyRequest`` proto, with retries."""
        budget = timeout if timeout is not None else self.timeout
        deadline = None if budget is None else time.monotonic() + budget
        attempt = 0
        while True:
            attempt += 1
            try:
                response = self._stub.Densify(
                    request,
                    timeout=_common.remaining(deadline, time.monotonic()),
                    metadata=_common.with_metadata(self._auth, metadata),
                )
                return _common.from_response(request, response, attempt)
            except grpc.RpcError as rpc_err:
                err = WysiwydError.from_rpc_error(rpc_err, attempts=attempt, frame_id=request.frame_id or None)
            wait = self.retry.delay(attempt, err, self._rng)
            if wait is None or (deadline is not None and time.monotonic() + wait >= deadline):
                raise err
            if self.on_retry is not None:
                self.on_retry(attempt, err, wait)
            time.sleep(wait)

    def densify_stream(
        self,
        frames: Iterable[Union[Frame, pb.DensifyRequest]],
        *,
        in_flight: int = 4,
        timeout: Optional[float] = None,
        metadata: Optional[Metadata] = None,
    ) -> Iterator[Union[DensifyResult, WysiwydError]]:
        """Streams frames over one ``DensifyStream`` call, at most ``in_flight`` unanswered at once.

        Yields one item per frame, in order: a :class:`DensifyResult`, or for
        a frame the server refused in-band a :class:`WysiwydError` (yielded,
        not raised: the stream goes on). Frames are converted lazily, so a
        long iterable is never held in memory. A failure of the whole stream
        (connection lost, server draining) raises :class:`WysiwydError`
        after the results received before it; a frame the client cannot
        even build (a ``ValueError``/``TypeError``) is raised in its place
        after the frames before it. Streams are not retried.
        """
        if in_flight < 1:
            raise ValueError("in_flight must be >= 1")
        slots = threading.Semaphore(in_flight)
        sent: "collections.deque[pb.DensifyRequest]" = collections.deque()
        stop = threading.Event()
        build_error: list = []

        def requests() -> Iterator[pb.DensifyRequest]:
            # Runs on grpc's sending thread; the slot is returned by the
            # reading side for each answer, which bounds frames in flight.
            for frame in frames:
                while not slots.acquire(timeout=0.1):
                    if stop.is_set():
                        return
                if stop.is_set():
                    return
                try:
                    request = _common.to_request(frame)
                except Exception as e:  # noqa: BLE001 - re-raised on the caller's side, in order
                    build_error.append(e)
                    return
                sent.append(request)
                yield request

        call = self._stub.DensifyStream(
            requests(), timeout=timeout, metadata=_common.with_metadata(self._auth, metadata)
        )
        try:
            try:
                for item in call:
                    request = sent.popleft()
                    slots.release()
                    if item.frame_id != request.frame_id:
                        raise WysiwydError(
                            grpc.StatusCode.INTERNAL,
                            f"stream out of order: got frame {item.frame_id!r}, expected {request.frame_id!r}",
                        )
                    yield _common.from_stream_item(request, item)
            except grpc.RpcError as rpc_err:
                raise WysiwydError.from_rpc_error(rpc_err) from None
            if build_error:
                raise build_error[0]
        finally:
            stop.set()
            call.cancel()
