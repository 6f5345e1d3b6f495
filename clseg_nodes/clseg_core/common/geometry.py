"""Rigid transforms: rotation matrix <-> quaternion, validation."""
from __future__ import annotations

import numpy as np


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method, w >= 0)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    qv = np.asarray(q)
    qv /= np.linalg.norm(qv)
    return -qv if qv[3] < 0 else qv


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a quaternion (x, y, z, w); normalises it first."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def pose_to_matrix(translation: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(quaternion)
    T[:3, 3] = translation
    return T


def rigid_error(T: np.ndarray) -> str | None:
    """Why T is not a rigid 4x4 transform, or None when it is (tolerance 1e-3)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        return f"shape {T.shape}, expected (4, 4)"
    if not np.all(np.isfinite(T)):
        return "contains inf or NaN"
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        return f"last row {T[3].tolist()}, expected [0, 0, 0, 1]"
    R = T[:3, :3]
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > 1e-3:
        return f"rotation part is not orthonormal (|R R^T - I| = {err:.2g})"
    if np.linalg.det(R) < 0:
        return "rotation part is a reflection (det < 0)"
    return None


def pose_step(Ta: np.ndarray, Tb: np.ndarray) -> tuple[float, float]:
    """How far camera pose Tb is from Ta (4 x 4 rigid): (distance of the camera centres in metres,
    rotation angle between them in degrees)."""
    c = (np.trace(Ta[:3, :3].T @ Tb[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(Tb[:3, 3] - Ta[:3, 3])), float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
