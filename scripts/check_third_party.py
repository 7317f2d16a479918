#!/usr/bin/env python3
"""Check that third-party readers (plyfile, laspy) read what bridgeseg writes.

Usage: check_third_party.py PATH/TO/bridgeseg

Writes a georeferenced synthetic scan as PLY, converts it to LAS and LAZ, reads every file
with plyfile / laspy and compares points, order, attributes and classes against what
bridgeseg itself reports. Also converts a real LAS file from ../shared/data (when present)
to PLY and compares with laspy's reading of the original. Exits non-zero on any mismatch.
"""
import json
import os
import subprocess
import sys
import tempfile

import laspy
import numpy as np
import plyfile

BIN = sys.argv[1]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
# Label -> LAS classification (crates/pipeline/src/labels.rs, LasClassMap::default).
LAS_CODE = {0: 1, 1: 17, 2: 64, 3: 65, 4: 66, 5: 67, 6: 68, 7: 69, 8: 70}

passed = 0
failed = 0


def check(cond, what):
    global passed, failed
    if cond:
        passed += 1
        print(f"  ok    {what}")
    else:
        failed += 1
        print(f"  FAIL  {what}")


def run(*args):
    out = subprocess.run([BIN, "--quiet", *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"bridgeseg {' '.join(args)} failed:\n{out.stderr}")
    return out.stdout


def main():
    with tempfile.TemporaryDirectory() as d:
        ply = os.path.join(d, "scan.ply")
        run("synth", "--kind", "suspension", "--seed", "3", "--points", "30000", "--georef", "--out", ply)
        info = json.loads(run("info", ply, "--json"))

        v = plyfile.PlyData.read(ply)["vertex"]
        names = [p.name for p in v.properties]
        check(len(v) == info["points"], f"plyfile reads {len(v)} points")
        check(names[:3] == ["x", "y", "z"] and v["x"].dtype == np.float64, "coordinates are doubles")
        check({"red", "green", "blue", "intensity", "label"} <= set(names), f"properties {names}")
        comments = plyfile.PlyData.read(ply).comments
        check("class 1 deck" in comments and "class 8 light" in comments, "class table in header comments")
        xyz = np.c_[v["x"], v["y"], v["z"]]
        check(np.allclose(xyz.min(0), info["bounds"]["min"], atol=1e-6), "bounds agree with bridgeseg info")
        labels = np.asarray(v["label"])
        counts = {str(k): int(n) for k, n in zip(*np.unique(labels, return_counts=True))}
        names_by_id = ["other", "deck", "parapet", "pier", "pier_cap", "tower", "cable", "suspender", "light"]
        check({names_by_id[int(k)]: n for k, n in counts.items()} == info["classes"], "class counts agree")

        for ext in ("las", "laz"):
            path = os.path.join(d, f"scan.{ext}")
            run("convert", ply, path)
            las = laspy.read(path)
            check(len(las.points) == len(v), f"laspy reads {ext.upper()}: {len(las.points)} points")
            check(str(las.header.version) == "1.4" and las.header.point_format.id == 7, f"{ext}: LAS 1.4 point format 7")
            lxyz = np.c_[las.x, las.y, las.z]
            err = np.abs(lxyz - xyz).max()
            check(err < 1e-3, f"{ext}: same points in the same order (max error {err:.2e} m)")
            want = np.vectorize(LAS_CODE.get)(labels)
            check(np.array_equal(np.asarray(las.classification), want), f"{ext}: classification from labels")
            check(np.array_equal(np.asarray(las.intensity), np.asarray(v["intensity"])), f"{ext}: intensity carried")
            check(np.array_equal(np.asarray(las.red), np.asarray(v["red"]).astype(np.uint16) * 257), f"{ext}: RGB carried")

        real = os.path.join(SHARED, "laspy", "simple.las")
        if os.path.exists(real):
            out = os.path.join(d, "simple.ply")
            run("convert", real, out)
            src = laspy.read(real)
            p = plyfile.PlyData.read(out)["vertex"]
            err = np.abs(np.c_[p["x"], p["y"], p["z"]] - np.c_[src.x, src.y, src.z]).max()
            check(err < 1e-3, f"real LAS -> PLY keeps coordinates (max error {err:.2e} m)")
            check(np.array_equal(np.asarray(p["classification"]), np.asarray(src.classification)), "real LAS -> PLY keeps classification")
            check(np.array_equal(np.asarray(p["gps_time"]), np.asarray(src.gps_time)), "real LAS -> PLY keeps gps_time")
        else:
            print(f"  SKIPPED real-file check: {real} not found")

    print(f"third-party checks: {passed} passed, {failed} failed")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
