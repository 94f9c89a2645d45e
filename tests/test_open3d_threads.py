"""Open3D through hdlr.perception.open3d_threads: one thread, so a registration repeated gives the
same transform bit for bit (on two threads 20 runs of this one gave 4 different transforms)."""

import numpy as np

from hdlr.perception.open3d_threads import THREADS, open3d


def test_point_to_plane_icp_is_bitwise_reproducible():
    o3d = open3d()
    assert THREADS == 1 and o3d.utility.get_max_threads() == 1
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 1, (20000, 3))
    p[:, 2] = 0.1 * np.sin(3 * p[:, 0]) + 0.05 * np.cos(5 * p[:, 1])
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    moved = p + [0.01, -0.02, 0.005] + rng.normal(0, 1e-3, p.shape)
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(moved))
    target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=20))
    registration = o3d.pipelines.registration
    results = {registration.registration_icp(source, target, 0.05, np.eye(4),
                                             registration.TransformationEstimationPointToPlane(),
                                             registration.ICPConvergenceCriteria(max_iteration=30)
                                             ).transformation.tobytes() for _ in range(12)}
    assert len(results) == 1
