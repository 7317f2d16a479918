"""Write the oracle view-0 prompt of a labelled synthetic scan, as a careful annotator would
paint it: every pixel of view 0 with a point gets that point's ground-truth label, empty
pixels 255. Usage: oracle_prompt.py SCAN.ply VIEWS_DIR OUT.png"""
import struct
import sys
import zlib

import numpy as np
from plyfile import PlyData


def write_png_gray(path, img):
    h, w = img.shape
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)) + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    open(path, "wb").write(png)


scan, views, out = sys.argv[1:4]
labels = np.asarray(PlyData.read(scan)["vertex"]["label"], dtype=np.uint8)
index = np.load(f"{views}/view_000_index.npy")
mask = np.full(index.shape, 255, dtype=np.uint8)
hit = index >= 0
mask[hit] = labels[index[hit]]
write_png_gray(out, mask)
