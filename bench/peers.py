"""The peers' side of the comparisons in bench/run: Open3D and plyfile on the same file.

Each operation runs RUNS times in this process (file in the page cache) and prints one JSON
line with the median, every time and what it produced, like bridgeseg's bench `peers`.

  python bench/peers.py read-open3d FILE RUNS
  python bench/peers.py read-plyfile FILE RUNS
  python bench/peers.py visibility FILE X Y Z RUNS        # radius = diameter * 100 (Open3D docs)
  python bench/peers.py plane FILE DISTANCE ITERATIONS RUNS  # ransac_n = 3, probability = 1
  python bench/peers.py voxel FILE SIZE RUNS
  python bench/peers.py knn FILE K STRIDE RUNS             # core.nns batch search, every STRIDE-th point
  python bench/peers.py cluster FILE EPS RUNS              # cluster_dbscan per class of the label field

`probability = 1` makes Open3D's segment_plane run every iteration (its adaptive early stop
needs probability < 1), as bridgeseg does, so both score the same number of hypotheses.
"""
import json
import statistics
import sys
import time

import numpy as np


def timed(runs, f):
    times, out = [], None
    for _ in range(max(1, runs)):
        t = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times, out


def main():
    op, path = sys.argv[1], sys.argv[2]
    a = sys.argv[3:]
    if op == "read-plyfile":
        from plyfile import PlyData

        def read():
            v = PlyData.read(path)["vertex"]
            return np.column_stack([v["x"], v["y"], v["z"]])

        med, times, xyz = timed(int(a[0]), read)
        res = {"tool": "plyfile", "points": len(xyz)}
    else:
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        if op == "read-open3d":
            med, times, pcd = timed(int(a[0]), lambda: o3d.io.read_point_cloud(path))
            res = {"tool": "open3d", "points": len(pcd.points)}
        else:
            pcd = o3d.io.read_point_cloud(path)
            res = {"tool": "open3d", "points": len(pcd.points)}
            if op == "visibility":
                eye = [float(x) for x in a[:3]]
                diameter = float(np.linalg.norm(np.asarray(pcd.get_max_bound()) - np.asarray(pcd.get_min_bound())))
                med, times, (_, idx) = timed(int(a[3]), lambda: pcd.hidden_point_removal(eye, diameter * 100))
                res["visible_points"] = len(idx)
            elif op == "plane":
                d, iters = float(a[0]), int(a[1])
                med, times, (model, inl) = timed(
                    int(a[2]), lambda: pcd.segment_plane(distance_threshold=d, ransac_n=3, num_iterations=iters, probability=1.0)
                )
                res["inliers"] = len(inl)
                res["normal"] = [float(x) for x in model[:3]]
            elif op == "voxel":
                size = float(a[0])
                med, times, down = timed(int(a[1]), lambda: pcd.voxel_down_sample(size))
                res["output_points"] = len(down.points)
            elif op == "knn":
                k, stride = int(a[0]), int(a[1])
                pts = np.asarray(pcd.points, dtype=np.float32)
                queries = pts[::stride]

                builds = []  # each run times its own index build too

                def knn():
                    t = time.perf_counter()
                    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(pts))
                    nns.knn_index()
                    builds.append(time.perf_counter() - t)
                    _, d2 = nns.knn_search(o3d.core.Tensor(queries), k)
                    return float(np.sqrt(d2.numpy()[:, -1].astype(np.float64)).mean())

                med, times, mean_kth = timed(int(a[2]), knn)
                res.update({"queries": len(queries), "mean_kth_distance": mean_kth, "build_median_s": statistics.median(builds)})
            elif op == "cluster":
                from plyfile import PlyData

                eps = float(a[0])
                label = np.asarray(PlyData.read(path)["vertex"]["label"])
                pts = np.asarray(pcd.points)
                classes = [c for c in range(1, 9) if (label == c).any()]
                parts = {c: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[label == c])) for c in classes}

                def cluster():
                    return sum(int(np.asarray(parts[c].cluster_dbscan(eps=eps, min_points=1)).max()) + 1 for c in classes)

                med, times, n = timed(int(a[1]), cluster)
                res.update({"component_points": int((label > 0).sum()), "clusters": n})
            else:
                sys.exit(f"unknown operation {op}")
    res.update({"op": op.split("-")[0], "median_s": med, "times_s": times})
    print(json.dumps(res))


if __name__ == "__main__":
    main()
