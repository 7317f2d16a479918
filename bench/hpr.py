"""Open3D hidden_point_removal from one viewpoint (radius = diameter * 100, as in Open3D's docs)."""
import sys, time
import numpy as np
import open3d as o3d

path, x, y, z = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
runs = int(sys.argv[5]) if len(sys.argv) > 5 else 3
pcd = o3d.io.read_point_cloud(path)
diameter = np.linalg.norm(np.asarray(pcd.get_max_bound()) - np.asarray(pcd.get_min_bound()))
times = []
for _ in range(runs):
    t = time.perf_counter()
    _, idx = pcd.hidden_point_removal([x, y, z], diameter * 100)
    times.append(time.perf_counter() - t)
print(f"open3d points={len(pcd.points)} hpr_median_s={sorted(times)[len(times)//2]:.4f} visible_points={len(idx)}")
