"""Overlap of oriented boxes (separating axis test), vectorised over all pairs."""

from __future__ import annotations

import numpy as np


def box_corners(
    position: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray
) -> np.ndarray:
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


def box_axes(heading: np.ndarray) -> np.ndarray:
    """``[N, 2, 2]`` unit axes of ``N`` boxes (radians ``[N]``): row 0 along the heading, row 1
    to its left."""
    c, s = np.cos(heading), np.sin(heading)
    out = np.empty((len(c), 2, 2))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, s, -s, c
    return out


def pair_overlaps(
    offset: np.ndarray,
    axes_a: np.ndarray,
    axes_b: np.ndarray,
    half_a: np.ndarray,
    half_b: np.ndarray,
) -> np.ndarray:
    """Separating axis test of ``P`` pairs of boxes on the four edge normals, in closed form.

    The boxes are apart when, on an axis ``u`` of either box, the centre offset projected on
    ``u`` exceeds the two boxes' projected half extents (``|u . u_b| hl_b + |u . v_b| hw_b`` for
    box ``b``); touching boxes overlap.

    Args:
        offset: ``[P, 2]`` metres, centre of box b minus centre of box a.
        axes_a, axes_b: ``[P, 2, 2]`` from :func:`box_axes`.
        half_a, half_b: ``[P, 2]`` metres, half length and half width.

    Returns:
        ``[P]`` bool.
    """
    rot = np.abs(axes_a @ axes_b.transpose(0, 2, 1))  # [P, 2, 2] |u_a,i . u_b,j|
    off_a = np.abs(axes_a @ offset[:, :, None])[..., 0]  # [P, 2] offset on a's axes
    off_b = np.abs(axes_b @ offset[:, :, None])[..., 0]
    apart_a = off_a > half_a + (rot @ half_b[:, :, None])[..., 0]
    apart_b = off_b > half_b + (rot.transpose(0, 2, 1) @ half_a[:, :, None])[..., 0]
    return ~(apart_a | apart_b).any(-1)
