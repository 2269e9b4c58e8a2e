"""Plane geometry shared by the setup and the identification: a plane's in-plane axes."""

from __future__ import annotations

import numpy as np

# Axes are built from the base x axis projected onto the plane, or from the
# base y axis when the normal is within about 25 deg of x (|n_x| > 0.9), where
# the projection of x becomes short and ill-defined.
NEAR_X = 0.9


def in_plane_axes(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the unit in-plane axes ``(u, v)`` of planes with these unit normals.

    Parameters
    ----------
    normals : ndarray, shape (k, 3)
        Unit normals, base frame.

    Returns
    -------
    u, v : ndarray, shape (k, 3)
        ``u`` is the base x axis projected onto the plane (y when the normal is
        near x), ``v = normal x u``; both unit, base frame.
    """
    ref = np.where(np.abs(normals[:, :1]) > NEAR_X, np.array([0.0, 1.0, 0.0]), np.eye(3)[0])
    u = ref - np.sum(ref * normals, axis=1, keepdims=True) * normals
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(normals, u)
