"""Overlap of oriented boxes (separating axis test), vectorised over all pairs."""

from __future__ import annotations

import numpy as np


def box_corners(position: np.ndarray, heading: np.ndarray, length: np.ndarray,
                width: np.ndarray) -> np.ndarray:
    """Corners of ``N`` boxes, ``[N, 4, 2]`` metres, counter-clockwise from front-left.

    Args:
        position: ``[N, 2]`` box centres, metres.
        heading: ``[N]`` radians.
        length: ``[N]`` metres along the heading.
        width: ``[N]`` metres across.
    """
    c, s = np.cos(heading), np.sin(heading)
    fwd = np.stack([c, s], -1) * (0.5 * length)[:, None]
    left = np.stack([-s, c], -1) * (0.5 * width)[:, None]
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
    return (position[:, None, :] + signs[None, :, 0:1] * fwd[:, None, :]
            + signs[None, :, 1:2] * left[:, None, :])


def box_overlaps(position: np.ndarray, heading: np.ndarray, length: np.ndarray,
                 width: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Which pairs of boxes overlap.

    Only pairs whose centres are closer than the sum of their half-diagonals are tested, each
    on the four edge normals of the two boxes.

    Args:
        position, heading, length, width: as in :func:`box_corners`, ``N`` boxes.
        active: ``[N]`` bool; inactive boxes overlap nothing.

    Returns:
        ``[N, N]`` bool, symmetric, False on the diagonal.
    """
    n = len(position)
    out = np.zeros((n, n), dtype=bool)
    reach = 0.5 * np.hypot(length, width)
    diff = position[:, None] - position[None]
    d2 = np.einsum("ijc,ijc->ij", diff, diff)
    near = np.triu(d2 < (reach[:, None] + reach[None]) ** 2, 1) & active[:, None] & active[None]
    a, b = np.nonzero(near)
    if not len(a):
        return out
    corners = box_corners(position, heading, length, width)  # [N, 4, 2]
    c, s = np.cos(heading), np.sin(heading)
    axes = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], axis=1)  # [N, 2, 2]
    pair_axes = np.concatenate([axes[a], axes[b]], axis=1)  # [P, 4, 2]
    pa = np.einsum("pac,pkc->pak", pair_axes, corners[a])  # [P, 4 axes, 4 corners]
    pb = np.einsum("pac,pkc->pak", pair_axes, corners[b])
    separated = ((pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))).any(-1)
    hit = ~separated
    out[a[hit], b[hit]] = True
    out[b[hit], a[hit]] = True
    return out
