"""Instance masks in the forms segmenters produce, to the proto ``Mask``.

Accepted forms (``MaskLike``):

* a COCO RLE dict ``{"size": [height, width], "counts": ...}`` as pycocotools
  writes it: ``counts`` compressed as ``bytes`` (what ``pycocotools.mask.encode``
  returns) or ``str`` (after a JSON round trip), or uncompressed as a list of
  run lengths (column-major, starting with background);
* a boolean (or integer, non-zero = inside) numpy array of the full image,
  shape ``(height, width)``: sent as a bitmap crop of its bounding box, so
  only the box travels;
* COCO polygons: a list of flat ``[x0, y0, x1, y1, ...]`` lists (image
  pixels), or one flat list;
* a :class:`BitmapCrop` (a crop you already have, with its box), or a
  ready ``Mask`` proto.

Validation (RLE sums, sizes, boxes inside the image, empty masks) is the
server's: its errors name the field (``instances[2].mask.rle.counts``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence, Tuple, Union, cast

import numpy as np

from ._proto import densify_pb2 as pb


@dataclass(frozen=True)
class BitmapCrop:
    """A mask crop: ``data`` is (height, width), non-zero = inside; ``(x, y)`` its top-left pixel."""

    x: int
    y: int
    data: np.ndarray


MaskLike = Union[Mapping[str, object], np.ndarray, Sequence[Sequence[float]], Sequence[float], BitmapCrop, pb.Mask]


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating))


def rle_to_proto(rle: Mapping[str, object]) -> pb.Mask:
    size = [int(v) for v in cast(Any, rle["size"])]
    counts = rle.get("counts")
    if isinstance(counts, (bytes, bytearray)):
        return pb.Mask(rle=pb.CocoRle(size=size, counts_compressed=bytes(counts).decode("ascii")))
    if isinstance(counts, str):
        return pb.Mask(rle=pb.CocoRle(size=size, counts_compressed=counts))
    if isinstance(counts, (list, tuple, np.ndarray)):
        return pb.Mask(rle=pb.CocoRle(size=size, counts=[int(c) for c in counts]))
    raise TypeError(f"RLE counts must be bytes, str or a list of run lengths, got {type(counts).__name__}")


def bitmap_to_proto(mask: np.ndarray) -> pb.Mask:
    """A full-image (height, width) mask as the crop of its bounding box."""
    if mask.ndim != 2:
        raise ValueError(f"a bitmap mask must be 2-D (height, width), got shape {mask.shape}")
    inside = mask != 0
    rows = np.flatnonzero(inside.any(axis=1))
    if rows.size == 0:
        # Sent as is (one background pixel) so the server refuses it with the
        # same "empty mask" error, and field path, as any other empty mask.
        return pb.Mask(bitmap=pb.BitmapCrop(x=0, y=0, width=1, height=1, data=b"\x00"))
    cols = np.flatnonzero(inside.any(axis=0))
    y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    crop = np.ascontiguousarray(inside[y0:y1, x0:x1], dtype=np.uint8)
    return pb.Mask(bitmap=pb.BitmapCrop(x=x0, y=y0, width=x1 - x0, height=y1 - y0, data=crop.tobytes()))


def polygons_to_proto(polygons: Sequence[object]) -> pb.Mask:
    if len(polygons) > 0 and all(_is_number(v) for v in polygons):
        polygons = [polygons]  # one flat polygon
    out = []
    for i, poly in enumerate(polygons):
        xy = np.asarray(poly, dtype=np.float32).ravel()
        if xy.size % 2:
            raise ValueError(f"polygon {i}: {xy.size} coordinates, expected x, y pairs")
        out.append(pb.Polygon(xy=xy.tolist()))
    return pb.Mask(polygons=pb.Polygons(polygons=out))


def mask_to_proto(mask: MaskLike) -> pb.Mask:
    """Converts any :data:`MaskLike` to a ``Mask`` proto (see the module docs)."""
    if isinstance(mask, pb.Mask):
        return mask
    if isinstance(mask, BitmapCrop):
        data = np.ascontiguousarray(np.asarray(mask.data) != 0, dtype=np.uint8)
        if data.ndim != 2:
            raise ValueError(f"BitmapCrop.data must be 2-D, got shape {data.shape}")
        h, w = data.shape
        return pb.Mask(bitmap=pb.BitmapCrop(x=mask.x, y=mask.y, width=w, height=h, data=data.tobytes()))
    if isinstance(mask, np.ndarray):
        return bitmap_to_proto(mask)
    if isinstance(mask, Mapping):
        if "counts" in mask and "size" in mask:
            return rle_to_proto(mask)
        raise ValueError(f"a dict mask must be a COCO RLE with 'size' and 'counts', got keys {sorted(mask)}")
    if isinstance(mask, (list, tuple)):
        return polygons_to_proto(mask)
    raise TypeError(f"unsupported mask type {type(mask).__name__}")


def image_size_of(mask: MaskLike) -> Optional[Tuple[int, int]]:
    """(height, width) of the image a mask states it belongs to, when it says (RLE, full bitmap)."""
    if isinstance(mask, Mapping) and "size" in mask:
        h, w = (int(v) for v in cast(Any, mask["size"]))
        return h, w
    if isinstance(mask, np.ndarray) and mask.ndim == 2:
        return int(mask.shape[0]), int(mask.shape[1])
    if isinstance(mask, pb.Mask) and mask.WhichOneof("kind") == "rle" and len(mask.rle.size) == 2:
        return int(mask.rle.size[0]), int(mask.rle.size[1])
    return None
