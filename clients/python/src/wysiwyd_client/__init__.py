"""Python client for the wysiwyd lidar densification service (gRPC ``wysiwyd.v1.Densifier``).

>>> from wysiwyd_client import Client
>>> with Client("127.0.0.1:50051") as c:                        # doctest: +SKIP
...     r = c.densify(points, "calib/000001.txt", [rle], frame_id="000001")
...     r.instances[0].virtual_points                             # (M, 4) float32
"""

from ._common import MAX_MESSAGE_BYTES
from ._proto import densify_pb2 as pb
from .aio import AsyncClient
from .calibration import GenericCalibration, KittiCalibration
from .client import Client
from .coco import CocoMasks
from .errors import WysiwydError
from .kitti import KittiFolder, read_velodyne
from .masks import BitmapCrop
from .request import METHODS, Frame, Instance, build_request
from .result import DensifyResult, InstanceResult, Timings
from .retry import NO_RETRY, RetryPolicy

__version__ = "0.1.0"

__all__ = [
    "AsyncClient",
    "BitmapCrop",
    "Client",
    "CocoMasks",
    "DensifyResult",
    "Frame",
    "GenericCalibration",
    "Instance",
    "InstanceResult",
    "KittiCalibration",
    "KittiFolder",
    "MAX_MESSAGE_BYTES",
    "METHODS",
    "NO_RETRY",
    "RetryPolicy",
    "Timings",
    "WysiwydError",
    "build_request",
    "pb",
    "read_velodyne",
]
