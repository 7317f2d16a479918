#!/usr/bin/env python3
"""Check that third-party readers (plyfile, laspy, IfcOpenShell, geojson) read what bridgeseg
writes, and that bridgeseg reads what a third-party E57 writer (pye57, libE57Format) writes.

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

import logging

import geojson
import ifcopenshell
import ifcopenshell.util.placement
import ifcopenshell.validate
import laspy
import numpy as np
import plyfile
import pye57

BIN = sys.argv[1]
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
# Label -> LAS classification (crates/pipeline/src/labels.rs, LasClassMap::default).
LAS_CODE = {0: 1, 1: 17, 2: 64, 3: 65, 4: 66, 5: 67, 6: 68, 7: 69, 8: 70}

from testlib import check, finish  # noqa: E402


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

        # A real LAS 1.4 with a WKT CRS and EVLRs: laspy sees the same records in bridgeseg's LAS.
        real = os.path.join(SHARED, "laspy", "1_4_w_evlr.las")
        if os.path.exists(real):
            out = os.path.join(d, "evlr_out.las")
            run("convert", real, out)
            src, got = laspy.read(real), laspy.read(out)
            key = lambda v: (v.user_id, v.record_id)
            want = sorted(key(v) for v in list(src.header.vlrs) + list(src.evlrs or []))
            have = sorted(key(v) for v in list(got.header.vlrs) + list(got.evlrs or []))
            check(set(want) <= set(have), f"LAS records kept: {want} within {have}")
            wkt = lambda l: next(bytes(v.record_data_bytes()) for v in l.header.vlrs if key(v) == ("LASF_Projection", 2112))
            check(wkt(got) == wkt(src), "the WKT CRS is byte for byte the input's")
            check(np.array_equal(np.asarray(got.classification), np.asarray(src.classification)), "classification kept")
        else:
            print(f"  SKIPPED CRS check: {real} not found")

        # E57 from libE57Format (pye57): two scans, the second posed 90 degrees about z and
        # 10 m along x; bridgeseg must place both.
        e57 = os.path.join(d, "two.e57")
        pts = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]])
        w = pye57.E57(e57, mode="w")
        data = {"cartesianX": pts[:, 0], "cartesianY": pts[:, 1], "cartesianZ": pts[:, 2], "intensity": np.array([0.0, 0.5, 1.0])}
        w.write_scan_raw(data, name="first")
        w.write_scan_raw(data, name="second", rotation=np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]), translation=np.array([10.0, 0.0, 0.0]))
        w.close()
        info = json.loads(run("info", e57, "--json"))
        check(info["points"] == 6 and info["format"] == "e57", f"pye57 file: {info['points']} points, format {info['format']}")
        out = os.path.join(d, "two.ply")
        run("convert", e57, out)
        p = plyfile.PlyData.read(out)["vertex"]
        got = np.c_[p["x"], p["y"], p["z"]]
        want = np.r_[pts, [[10.0, 1.0, 0.0], [8.0, 0.0, 0.0], [10.0, 0.0, 3.0]]]
        check(np.abs(got - want).max() < 1e-6, f"both scans placed by their poses (max error {np.abs(got - want).max():.2e} m)")
        check(list(np.asarray(p["scan_index"])) == [0, 0, 0, 1, 1, 1], "scan_index per point")

        check_inventory(d)

    finish("third-party checks")


def check_inventory(d):
    """Segment a georeferenced beam bridge in EPSG:25832 (a LAS with a WKT VLR added by laspy)
    and read its inventory with IfcOpenShell and the geojson package."""
    ply = os.path.join(d, "beam.ply")
    run("synth", "--kind", "beam", "--seed", "2", "--points", "60000", "--georef", "--out", ply)
    las_path = os.path.join(d, "beam.las")
    run("convert", ply, las_path)
    las = laspy.read(las_path)
    wkt = 'PROJCS["ETRS89 / UTM zone 32N",GEOGCS["ETRS89",DATUM["European_Terrestrial_Reference_System_1989",SPHEROID["GRS 1980",6378137,298.257222101]],PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],PARAMETER["latitude_of_origin",0],PARAMETER["central_meridian",9],PARAMETER["scale_factor",0.9996],PARAMETER["false_easting",500000],PARAMETER["false_northing",0],UNIT["metre",1],AUTHORITY["EPSG","25832"]]'
    las.header.vlrs.append(laspy.VLR("LASF_Projection", 2112, "OGC WKT", wkt.encode() + b"\0"))
    las.header.global_encoding.wkt = True
    las.write(las_path)
    views = os.path.join(d, "views")
    run("views", las_path, "--out", views)
    prompt = os.path.join(d, "prompt.png")
    run("prompt", ply, os.path.join(views, "view_000_index.npy"), "--out", prompt)
    out = os.path.join(d, "result.las")
    run("segment", las_path, "--prompt", prompt, "--out", out)
    inv = json.load(open(os.path.join(d, "result.inventory.json")))
    insts = inv["instances"]
    check(inv["crs"] and inv["crs"]["epsg"] == 25832, "inventory reports the input's CRS (EPSG:25832)")
    check(len(inv["pier_lines"]) >= 1 and any(i["class"] == "deck" for i in insts), f"{len(inv['pier_lines'])} pier lines, {len(insts)} instances")

    got = laspy.read(out)
    inst = np.asarray(got["instance"])
    counts = np.bincount(inst[inst >= 0], minlength=len(insts))
    check(all(counts[k] == i["points"] for k, i in enumerate(insts)), "laspy: the instance extra dimension matches the inventory's point counts")

    f = ifcopenshell.open(os.path.join(d, "result.inventory.ifc"))
    check(f.schema_identifier == "IFC4X3_ADD2", f"IfcOpenShell opens the IFC ({f.schema_identifier})")
    errors = []

    class Collect(logging.Handler):
        def emit(self, record):
            errors.append(record.getMessage())

    logger = logging.getLogger("ifc-validate")
    logger.addHandler(Collect())
    logger.propagate = False
    ifcopenshell.validate.validate(f, logger, express_rules=False)
    check(not errors, f"IfcOpenShell validation: {len(errors)} errors {errors[:1]}")
    entity = {"pier": ("IfcColumn", "PIERSTEM"), "pier_cap": ("IfcBeam", "PIERCAP"), "deck": ("IfcSlab", "USERDEFINED"), "parapet": ("IfcRailing", "GUARDRAIL")}
    for cls, (ent, ptype) in entity.items():
        want = sum(1 for i in insts if i["class"] == cls)
        have = [e for e in f.by_type(ent) if e.PredefinedType == ptype]
        check(len(have) == want, f"IFC: {len(have)} {ent}.{ptype} for {want} {cls} instances")
    check(len(f.by_type("IfcBridge")) == 1 and len(f.by_type("IfcBridgePart")) == len(inv["pier_lines"]) + 1, "IFC: one IfcBridge, a part per pier line and the deck")
    conv = f.by_type("IfcMapConversion")
    check(len(conv) == 1 and conv[0].TargetCRS.Name == "EPSG:25832", "IFC: IfcMapConversion to EPSG:25832")
    e0 = np.array([conv[0].Eastings, conv[0].Northings, conv[0].OrthogonalHeight]) if conv else np.zeros(3)
    worst = 0.0
    by_name = {e.Name: e for e in f.by_type("IfcElement")}
    for i in insts:
        e = by_name.get(i["id"])
        if e is None:
            worst = float("inf")
            continue
        m = ifcopenshell.util.placement.get_local_placement(e.ObjectPlacement)
        bottom = np.array(i["obb"]["center"]) - np.array(i["obb"]["axes"][2]) * i["obb"]["extents"][2] / 2
        worst = max(worst, np.abs(m[:3, 3] + e0 - bottom).max())
    check(worst < 1e-3, f"IFC placements + map conversion within 1 mm of the inventory (worst {worst:.2e} m)")

    g = geojson.load(open(os.path.join(d, "result.inventory.geojson")))
    check(g.is_valid and len(g["features"]) == len(insts), f"GeoJSON valid ({g.errors() if not g.is_valid else 'ok'}), {len(g['features'])} features")
    check(g.get("crs", {}).get("properties", {}).get("name") == "urn:ogc:def:crs:EPSG::25832", "GeoJSON names EPSG:25832")
    c = np.array(insts[0]["obb"]["center"][:2])
    ring = np.array(g["features"][0]["geometry"]["coordinates"][0])
    check(np.allclose(ring[:4].mean(0), c, atol=1e-3), "GeoJSON footprint centred on the instance's box")


if __name__ == "__main__":
    main()
