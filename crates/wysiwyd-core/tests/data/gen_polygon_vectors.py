"""Writes polygon_vectors.json: random polygons rasterised by pycocotools.

Run offline (not in CI), in a venv with pycocotools and numpy:

    python3 -m venv /tmp/pc && /tmp/pc/bin/pip install pycocotools numpy
    /tmp/pc/bin/python crates/wysiwyd-core/tests/data/gen_polygon_vectors.py

Each vector is one polygon (COCO `[x0, y0, x1, y1, ...]`, float32 values),
the image size, and the mask pycocotools makes of it
(`mask.frPyObjects` then `mask.decode`), as the column-major runs
pycocotools' `encode` writes (compressed string). The Rust test
`tests/polygon_vs_pycocotools.rs` rasterises every polygon with
`masks::rasterize_polygons` and compares.
"""

import json
import pathlib
from importlib.metadata import version

import numpy as np
from pycocotools import mask as mask_util

SEED = 20261215
COUNT = 300
OUT = pathlib.Path(__file__).with_name("polygon_vectors.json")


def random_polygon(rng, w, h):
    """Star-shaped (sorted angles) or, one time in five, any vertex order
    (self-intersecting); one in six reaches past the image border."""
    n = int(rng.integers(3, 12))
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    reach = 1.6 if rng.random() < 1 / 6 else 0.6
    r = rng.uniform(0.5, reach * min(w, h) / 2, n)
    a = rng.uniform(0, 2 * np.pi, n)
    if rng.random() >= 0.2:
        a = np.sort(a)
    xy = np.empty(2 * n, dtype=np.float32)
    xy[0::2] = cx + r * np.cos(a)
    xy[1::2] = cy + r * np.sin(a)
    if rng.random() < 0.25:  # vertices on the pixel grid, where ties are
        xy = np.round(xy * 2) / 2
    return [float(v) for v in xy.astype(np.float32)]


def main():
    rng = np.random.default_rng(SEED)
    vectors = []
    for _ in range(COUNT):
        w, h = int(rng.integers(4, 48)), int(rng.integers(4, 48))
        poly = random_polygon(rng, w, h)
        rles = mask_util.frPyObjects([poly], h, w)
        decoded = mask_util.decode(rles)[:, :, 0]
        rle = mask_util.encode(np.asfortranarray(decoded))
        vectors.append({"width": w, "height": h, "polygon": poly, "counts": rle["counts"].decode("ascii")})
    doc = {
        "generator": "gen_polygon_vectors.py",
        "pycocotools": version("pycocotools"),
        "seed": SEED,
        "vectors": vectors,
    }
    OUT.write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    print(f"{OUT}: {len(vectors)} vectors, {OUT.stat().st_size} bytes")


if __name__ == "__main__":
    main()
