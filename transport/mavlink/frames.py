"""The one place where MAVLink's frames meet the map's: ArduPilot and PX4 speak NED (x north,
y east, z down) for the world and FRD (x forward, y right, z down) for the body; asv-slam speaks
ENU and FLU (REP-103/105). Both changes of axes are their own inverse."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # swaps e/n, flips up
FLU_FRD = np.diag([1.0, -1.0, -1.0])


def ned_from_enu(vector: np.ndarray) -> np.ndarray:
    return ENU_NED @ np.asarray(vector, dtype=float)


def enu_from_ned(vector: np.ndarray) -> np.ndarray:
    return ENU_NED @ np.asarray(vector, dtype=float)


def flu_from_frd(vector: np.ndarray) -> np.ndarray:
    return FLU_FRD @ np.asarray(vector, dtype=float)


def frd_from_flu(vector: np.ndarray) -> np.ndarray:
    return FLU_FRD @ np.asarray(vector, dtype=float)


def enu_flu_from_ned_frd(rotation: Rotation) -> Rotation:
    """A body's attitude as MAVLink gives it (FRD in NED) as the map's (FLU in ENU)."""
    return Rotation.from_matrix(ENU_NED @ rotation.as_matrix() @ FLU_FRD)


def ned_frd_from_enu_flu(rotation: Rotation) -> Rotation:
    return Rotation.from_matrix(ENU_NED @ rotation.as_matrix() @ FLU_FRD)


def ned_covariance(covariance: np.ndarray) -> np.ndarray:
    """A 3x3 covariance in map (ENU) axes in NED axes."""
    return ENU_NED @ np.asarray(covariance, dtype=float) @ ENU_NED.T


def upper_triangle(matrix: np.ndarray) -> list[float]:
    """Row-major upper right triangle (21 values of a 6x6), as MAVLink's covariance fields."""
    rows, cols = np.triu_indices(matrix.shape[0])
    return [float(value) for value in np.asarray(matrix)[rows, cols]]
