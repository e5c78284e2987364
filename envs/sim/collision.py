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
    hl, hw = 0.5 * length, 0.5 * width
    fx, fy, lx, ly = c * hl, s * hl, -s * hw, c * hw
    out = np.empty((len(position), 4, 2))
    for k, (a, b) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):  # the 4 corners
        out[:, k, 0] = position[:, 0] + a * fx + b * lx
        out[:, k, 1] = position[:, 1] + a * fy + b * ly
    return out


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
    idx = np.concatenate([a, b])
    corners = box_corners(position[idx], heading[idx], length[idx], width[idx])  # [2P, 4, 2]
    c, s = np.cos(heading[idx]), np.sin(heading[idx])
    axes = np.empty((len(idx), 2, 2))
    axes[:, 0, 0], axes[:, 0, 1], axes[:, 1, 0], axes[:, 1, 1] = c, s, -s, c
    p = len(a)
    pair_axes = np.concatenate([axes[:p], axes[p:]], axis=1)  # [P, 4, 2]
    pa = np.einsum("pac,pkc->pak", pair_axes, corners[:p])  # [P, 4 axes, 4 corners]
    pb = np.einsum("pac,pkc->pak", pair_axes, corners[p:])
    separated = ((pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))).any(-1)
    hit = ~separated
    out[a[hit], b[hit]] = True
    out[b[hit], a[hit]] = True
    return out
