"""Masks from COCO json: a dataset file, or the bare results list detectors write.

Two shapes are read:

* a COCO **dataset** ``{"images": [...], "annotations": [...], "categories": [...]}``
  (what ``wysiwyd synth`` writes under ``masks/``): an image is matched to a
  frame by its ``file_name`` stem (``000001.png`` -> ``"000001"``), else by
  its numeric ``id``;
* a COCO **results** list ``[{"image_id", "category_id", "segmentation", "score"}, ...]``
  (detectron2's and mmdetection's ``*.segm.json``): ``image_id`` is matched
  to the frame id read as an integer (``"000001"`` -> 1) or as a string.

``segmentation`` may be RLE (str or list counts) or polygons. Instance ids
are the annotation ``id`` when present, else the position in the file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Union

from .request import Instance


def _frame_key(frame_id: str) -> Union[int, str]:
    try:
        return int(frame_id)
    except ValueError:
        return frame_id


class CocoMasks:
    """Instances per frame from a COCO dataset or results json.

    ``categories`` maps category ids to class names; a dataset's own
    ``categories`` fill in the rest; an id with no name becomes its
    number as a string. ``min_score`` drops weaker detections.
    """

    def __init__(
        self,
        source: Union[str, os.PathLike, Mapping, List],
        *,
        categories: Optional[Mapping[int, str]] = None,
        min_score: float = 0.0,
    ) -> None:
        data = json.loads(Path(source).read_text()) if isinstance(source, (str, os.PathLike)) else source
        self.categories: Dict[int, str] = {}
        self._by_image: Dict[Union[int, str], List[Instance]] = {}
        if isinstance(data, Mapping):
            self.categories.update({int(c["id"]): str(c["name"]) for c in data.get("categories", [])})
            images = data.get("images", [])
            annotations = data.get("annotations", [])
            # image id -> the keys a frame id can match: its numeric id and its file stem
            keys: Dict[object, List[Union[int, str]]] = {}
            for im in images:
                k: List[Union[int, str]] = [im["id"]]
                if "file_name" in im:
                    k.append(_frame_key(Path(str(im["file_name"])).stem))
                keys[im["id"]] = k
        elif isinstance(data, list):
            annotations, keys = data, {}
        else:
            raise ValueError("a COCO json is either a dataset object or a results list")
        if categories:
            self.categories.update({int(k): v for k, v in categories.items()})
        for i, ann in enumerate(annotations):
            if "segmentation" not in ann:
                raise ValueError(f"annotations[{i}]: no 'segmentation'")
            score = float(ann.get("score", 1.0))
            if score < min_score:
                continue
            cat = int(ann.get("category_id", 0))
            inst = Instance(
                id=int(ann.get("id", i)),
                mask=ann["segmentation"],
                class_name=self.categories.get(cat, str(cat)),
                score=score,
            )
            for key in dict.fromkeys(keys.get(ann["image_id"], [_frame_key(str(ann["image_id"]))])):
                self._by_image.setdefault(key, []).append(inst)

    def instances_for(self, frame_id: str) -> List[Instance]:
        """The frame's instances (an empty list when the file has none for it)."""
        return list(self._by_image.get(_frame_key(frame_id), []))
