"""Small rigid-body helpers shared by the adapters and later stages (numpy, float64)."""

import numpy as np

# Flips y and z: converts camera axes between OpenCV (x right, y down, z forward)
# and OpenGL/ARKit (x right, y up, z backward). It is its own inverse.
CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def quat_to_rot(qxyzw) -> np.ndarray:
    """Rotation matrix of a quaternion given as (qx, qy, qz, qw); normalises it first."""
    x, y, z, w = np.asarray(qxyzw, dtype=np.float64) / np.linalg.norm(qxyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rot_to_quat(R) -> np.ndarray:
    """Quaternion (qx, qy, qz, qw) with qw >= 0 of a rotation matrix (projected onto SO(3) first)."""
    R = project_to_so3(R)
    # Largest-diagonal branch (Shepperd) for numerical stability.
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i] = s / 4
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    return q if q[3] >= 0 else -q


def project_to_so3(R) -> np.ndarray:
    """Nearest rotation (in Frobenius norm) to a 3x3 matrix, by SVD."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def pose_from_quat_trans(qxyzw, t) -> np.ndarray:
    """4x4 transform from a quaternion (qx, qy, qz, qw) and a translation."""
    T = np.eye(4)
    T[:3, :3] = quat_to_rot(qxyzw)
    T[:3, 3] = t
    return T


def rotation_angle(R) -> float:
    """Angle in radians of a rotation matrix (robust near 0 and pi)."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.arccos(c))


def pose_difference(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(metres, degrees) of T_a⁻¹ T_b: how far pose b is moved and turned from pose a."""
    D = np.linalg.inv(T_a) @ T_b
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(rotation_angle(D[:3, :3])))


def adjoint(T: np.ndarray) -> np.ndarray:
    """6x6 adjoint of SE(3) transforms (..., 4, 4) in GTSAM's tangent order (rotation, then
    translation): T exp(xi) = exp(Ad(T) xi) T."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    t_hat = np.zeros(t.shape[:-1] + (3, 3))
    t_hat[..., 0, 1], t_hat[..., 0, 2], t_hat[..., 1, 2] = -t[..., 2], t[..., 1], -t[..., 0]
    t_hat = t_hat - np.swapaxes(t_hat, -1, -2)
    A = np.zeros(t.shape[:-1] + (6, 6))
    A[..., :3, :3] = A[..., 3:, 3:] = R
    A[..., 3:, :3] = t_hat @ R
    return A


def scale_intrinsics(K: np.ndarray, size_from: tuple[int, int], size_to: tuple[int, int]) -> np.ndarray:
    """K of an image of ``size_from`` (w, h) for the same field at ``size_to``: focal lengths scaled, and
    with pixel centres at integers a principal point c becomes (c + 0.5) s - 0.5."""
    sx, sy = size_to[0] / size_from[0], size_to[1] / size_from[1]
    K = K.astype(np.float64).copy()
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K
