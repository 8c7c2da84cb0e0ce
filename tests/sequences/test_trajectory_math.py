"""sequences.trajectory's numpy rotation helpers (they keep scipy out of `scvo eval`) against scipy."""

import numpy as np
from scipy.spatial.transform import Rotation

from sequences.trajectory import poses_from_tum_rows, quaternions_to_matrices, rotation_angles


def test_quaternions_to_matrices_equals_scipy():
    r = Rotation.random(500, random_state=3)
    np.testing.assert_allclose(quaternions_to_matrices(r.as_quat()), r.as_matrix(), atol=1e-15)
    q = r.as_quat()
    np.testing.assert_allclose(quaternions_to_matrices(-q), r.as_matrix(), atol=1e-15)  # q and -q: one rotation
    rows = np.hstack([np.zeros((500, 3)), q])
    np.testing.assert_allclose(poses_from_tum_rows(rows)[:, :3, :3], r.as_matrix(), atol=1e-15)


def test_rotation_angles_equal_scipy_small_and_large():
    rng = np.random.default_rng(0)
    for scale in (1e-6, 1e-3, 1.0):
        r = Rotation.from_rotvec(rng.normal(size=(500, 3)) * scale)
        want = np.linalg.norm(r.as_rotvec(), axis=1)
        np.testing.assert_allclose(rotation_angles(r.as_matrix()), want, rtol=1e-9, atol=1e-15)
    near_pi = Rotation.from_rotvec(np.array([[0, 0, np.pi - 1e-7], [np.pi, 0, 0]]))
    np.testing.assert_allclose(rotation_angles(near_pi.as_matrix()), [np.pi - 1e-7, np.pi], atol=1e-8)
