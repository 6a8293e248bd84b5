"""Frames and instances on the Python side, and the ``DensifyRequest`` they become."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union, cast

import numpy as np

from ._proto import densify_pb2 as pb
from .calibration import CalibrationLike, calibration_proto
from .masks import BitmapCrop, MaskLike, image_size_of, mask_to_proto

#: Method names as the server spells them in JSON and in ``wysiwyd --method``.
METHODS = {"wysiwyd": pb.METHOD_WYSIWYD, "nearest": pb.METHOD_NEAREST, "ipbasic": pb.METHOD_IPBASIC}
_METHOD_NAMES: Dict[int, str] = {int(v): k for k, v in METHODS.items()}


def method_value(method: Union[str, int, None]) -> int:
    """``None`` (the server's default, wysiwyd), a name, or a ``pb.Method`` value."""
    if method is None:
        return pb.METHOD_UNSPECIFIED
    if isinstance(method, str):
        try:
            return METHODS[method.lower()]
        except KeyError:
            raise ValueError(f"unknown method {method!r}; expected one of {sorted(METHODS)}") from None
    return int(method)


def method_name(value: int) -> str:
    return _METHOD_NAMES.get(value, "unspecified")


@dataclass
class Instance:
    """One segmented object: a mask (any :data:`~wysiwyd_client.masks.MaskLike`) with its id, class and score.

    ``id`` must be unique within the frame; results carry it back.
    """

    id: int
    mask: MaskLike
    class_name: str = ""
    score: float = 1.0


InstanceLike = Union[Instance, Mapping[str, object], MaskLike]


def to_instance(obj: InstanceLike, index: int) -> Instance:
    """An :class:`Instance`; a dict with ``mask`` (or COCO ``segmentation``), ``id``, ``class_name``, ``score``;
    or a bare mask (an RLE dict, a bitmap array, polygons), whose id is then its position.
    """
    if isinstance(obj, Instance):
        return obj
    if isinstance(obj, (np.ndarray, list, tuple, BitmapCrop, pb.Mask)) or (isinstance(obj, Mapping) and "counts" in obj):
        return Instance(id=index, mask=obj)  # type: ignore[arg-type]
    if isinstance(obj, Mapping):
        mask = obj.get("mask", obj.get("segmentation"))
        if mask is None:
            raise ValueError(f"instances[{index}]: a dict instance needs 'mask' or 'segmentation'")
        return Instance(
            id=int(cast(Any, obj.get("id", index))),
            mask=mask,  # type: ignore[arg-type]
            class_name=str(obj.get("class_name", obj.get("category", ""))),
            score=float(cast(Any, obj.get("score", 1.0))),
        )
    raise TypeError(f"instances[{index}]: expected an Instance or a dict, got {type(obj).__name__}")


@dataclass
class Frame:
    """Everything one request carries; what :meth:`Client.densify_stream` consumes.

    ``points``: (N, 4) float32 x, y, z, intensity in the lidar frame (other
    float dtypes are converted). ``image_size`` is **(height, width)**, as
    numpy shapes and COCO ``size``; when omitted it is taken from the first
    RLE or full-image bitmap mask.
    """

    points: np.ndarray
    calibration: CalibrationLike
    instances: Sequence[InstanceLike]
    image_size: Optional[Tuple[int, int]] = None
    frame_id: str = ""
    method: Union[str, int, None] = None
    pixel_stride: int = 0
    deadline_ms: int = 0
    return_merged: bool = False
    return_kept: bool = False
    min_confidence: Optional[float] = None
    edge_trim_px: Optional[int] = None

    def to_proto(self) -> pb.DensifyRequest:
        return build_request(
            self.points,
            self.calibration,
            self.instances,
            image_size=self.image_size,
            frame_id=self.frame_id,
            method=self.method,
            pixel_stride=self.pixel_stride,
            deadline_ms=self.deadline_ms,
            return_merged=self.return_merged,
            return_kept=self.return_kept,
            min_confidence=self.min_confidence,
            edge_trim_px=self.edge_trim_px,
        )


def points_bytes(points: np.ndarray) -> bytes:
    """(N, 4) points as the packed little-endian float32 bytes the API wants."""
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"points must be (N, 4) x, y, z, intensity, got shape {p.shape}")
    return np.ascontiguousarray(p, dtype="<f4").tobytes()


def build_request(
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
) -> pb.DensifyRequest:
    """Builds the ``DensifyRequest`` (see :class:`Frame` for the arguments).

    ``min_confidence`` in [0, 1]: instances the server is less sure of come
    back empty with ``abstained`` set; ``None`` = the server's default
    (``--min-confidence``), 0 = never abstain.

    ``edge_trim_px`` 0..16: virtual points within that many pixels of their
    mask's edge are not returned; ``None`` = the server's default
    (``--edge-trim-px``, 1), 0 = keep them all.
    """
    insts = [to_instance(o, i) for i, o in enumerate(instances)]
    if image_size is None:
        for inst in insts:
            image_size = image_size_of(inst.mask)
            if image_size is not None:
                break
        else:
            raise ValueError("image_size=(height, width) is needed when no mask is an RLE or a full-image bitmap")
    height, width = (int(v) for v in image_size)
    for i, inst in enumerate(insts):
        if isinstance(inst.mask, np.ndarray) and inst.mask.shape != (height, width):
            raise ValueError(
                f"instances[{i}].mask: bitmap of shape {inst.mask.shape} but the image is ({height}, {width}) (height, width)"
            )
    return pb.DensifyRequest(
        frame_id=frame_id,
        points=points_bytes(points),
        calibration=calibration_proto(calibration),
        image_width=width,
        image_height=height,
        instances=[
            pb.Instance(id=int(inst.id), class_name=inst.class_name, score=float(inst.score), mask=mask_to_proto(inst.mask))
            for inst in insts
        ],
        options=pb.Options(
            method=cast(Any, method_value(method)),
            deadline_ms=int(deadline_ms),
            return_merged=bool(return_merged),
            return_kept=bool(return_kept),
            pixel_stride=int(pixel_stride),
            **({} if min_confidence is None else {"min_confidence": float(min_confidence)}),
            **({} if edge_trim_px is None else {"edge_trim_px": int(edge_trim_px)}),
        ),
    )
