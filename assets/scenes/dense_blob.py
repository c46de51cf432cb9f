#!/usr/bin/env python3
"""Writes the dense test mesh of docs/occlusion.md ("A scene where rays cost more"): a displaced
sphere of radius ~0.5 (z up), 500 x 1000 quads = 998 002 triangles, as OBJ.

    python3 assets/scenes/dense_blob.py out/blob.obj
    cargo run --release --example occlusion -- --scene out/blob.obj

The occlusion example places any OBJ on its ground plane (unit size, plastic material). CC0 1.0,
like the other scenes (assets/scenes/LICENSE.md).
"""
import math
import sys

RINGS, SEGMENTS = 500, 1000


def main(path):
    with open(path, "w") as out:
        out.write("# displaced sphere, z up, %d x %d (adaptive-bmc, CC0 1.0)\n" % (RINGS, SEGMENTS))
        for i in range(RINGS + 1):
            th = math.pi * i / RINGS
            for j in range(SEGMENTS):
                ph = 2 * math.pi * j / SEGMENTS
                r = 0.5 * (1 + 0.12 * math.sin(5 * th) * math.cos(7 * ph)
                           + 0.05 * math.sin(13 * th + 3 * ph))
                out.write("v %.6f %.6f %.6f\n" % (r * math.sin(th) * math.cos(ph),
                                                  r * math.sin(th) * math.sin(ph),
                                                  r * math.cos(th)))

        def vid(i, j):
            return i * SEGMENTS + (j % SEGMENTS) + 1

        for i in range(RINGS):
            for j in range(SEGMENTS):
                a, b, c, d = vid(i, j), vid(i, j + 1), vid(i + 1, j + 1), vid(i + 1, j)
                if i > 0:
                    out.write("f %d %d %d\n" % (a, b, c))
                if i < RINGS - 1:
                    out.write("f %d %d %d\n" % (a, c, d))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "blob.obj")
