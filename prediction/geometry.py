"""Frame arithmetic and the relative spatio-temporal edge features of HPNet.

Every node (an agent at a step, a lane, a lane segment) has a position (metres) and an
orientation (radians). Edge features describe a source node in the frame of a target node, so
they are unchanged when the whole scene is rotated and translated.
"""

from __future__ import annotations

import math

import torch

_EPS = 1e-6
"""Metres (or m/s) below which a vector counts as zero and has no direction."""

EDGE_FEATURES = 5
"""Features of a spatial edge: distance, unit direction (2), relative heading (cos, sin)."""

TEMPORAL_EDGE_FEATURES = EDGE_FEATURES + 1
"""Spatial edge features plus the time difference in seconds."""


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to ``[-pi, pi)``, same shape."""
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


def stack_xy(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``torch.stack([x, y], dim=-1)`` of two tensors of one shape, ``[..., 2]``, by two strided
    copies: torch's stack on the last dim takes a slow path there (84 against 21 µs on
    ``[8, 1, 16, 6, 30]`` pairs, torch 2.13)."""
    out = x.new_empty((*x.shape, 2))
    out[..., 0] = x
    out[..., 1] = y
    return out


def rotate(
    vector: torch.Tensor, angle: torch.Tensor, offset: torch.Tensor | None = None
) -> torch.Tensor:
    """Rotate ``[..., 2]`` vectors counter-clockwise by ``[...]`` angles (radians), then add
    ``offset`` ``[..., 2]`` (broadcast) when given: added per component, as a broadcast add onto
    the pairs is several times slower."""
    cos, sin = torch.cos(angle), torch.sin(angle)
    x, y = vector[..., 0], vector[..., 1]
    rotated_x, rotated_y = cos * x - sin * y, sin * x + cos * y
    if offset is not None:
        rotated_x, rotated_y = rotated_x + offset[..., 0], rotated_y + offset[..., 1]
    return stack_xy(rotated_x, rotated_y)


def unit_or_zero(vector: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The norm ``[...]`` and unit direction ``[..., 2]`` of ``[..., 2]`` vectors.

    A vector shorter than 1e-6 gets direction ``(0, 0)``, so a zero vector has the same
    features in every frame (``atan2(0, 0)`` would depend on the frame's orientation).
    """
    norm = torch.linalg.vector_norm(vector, dim=-1)
    direction = vector / norm.clamp_min(_EPS).unsqueeze(-1)
    return norm, torch.where((norm > _EPS).unsqueeze(-1), direction, torch.zeros_like(direction))


def edge_features(
    src_position: torch.Tensor,
    src_heading: torch.Tensor,
    dst_position: torch.Tensor,
    dst_heading: torch.Tensor,
    time_delta: torch.Tensor | None = None,
) -> torch.Tensor:
    """Relative position features of source nodes seen from target nodes.

    All arguments broadcast against each other: positions ``[..., 2]`` metres, headings
    ``[...]`` radians, ``time_delta`` ``[...]`` seconds (source time minus target time).

    Returns:
        ``[..., 5]`` (or ``[..., 6]`` with ``time_delta``): the distance ``d_e`` (metres); the
        direction of the edge in the target's frame ``phi_e`` as a unit vector (zero when
        ``d_e`` is 0); the relative heading ``psi_e`` as ``(cos, sin)``; then ``delta_e``.
    """
    offset = src_position - dst_position
    local = rotate(offset, -dst_heading)
    distance, direction = unit_or_zero(local)
    relative = src_heading - dst_heading
    parts = [distance.unsqueeze(-1), direction, torch.cos(relative).unsqueeze(-1)]
    parts.append(torch.sin(relative).unsqueeze(-1))
    if time_delta is not None:
        parts.append(time_delta.expand(distance.shape).unsqueeze(-1))
    if relative.shape != distance.shape:  # broadcast inputs (edges gathered by index are not)
        shape = torch.broadcast_shapes(distance.shape, relative.shape)
        parts = [p.expand(*shape, p.shape[-1]) for p in parts]
    return torch.cat(parts, dim=-1)


STANDING_DISPLACEMENT = 0.05
"""Metres: a path whose central difference at a point (over 0.2 s) is shorter than this has no
direction of travel there (a standing agent); :func:`path_pose` then keeps the path frame's
orientation."""


def path_pose(path: torch.Tensor, index: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose of point ``index`` of paths given in their own frame (origin: the point before the
    first, i.e. the agent's current position; x along the agent's heading).

    Args:
        path: ``[..., F, 2]`` metres, the path points at ``dt`` spacing.
        index: the point, ``0 <= index < F``.

    Returns:
        The point ``[..., 2]`` metres and its direction of travel ``[...]`` radians in the path's
        frame: the angle of the central difference ``path[index + 1] - path[index - 1]`` (the
        origin before the first point; a one-sided difference at the last point), and 0 (the
        frame's own orientation) where that difference is below :data:`STANDING_DISPLACEMENT`.
        Both are unchanged when the scene is rotated or translated, as the path's frame moves
        with it.
    """
    steps = path.shape[-2]
    if not 0 <= index < steps:
        raise ValueError(f"path_pose: index {index} outside 0..{steps - 1}")
    before = path[..., index - 1, :] if index > 0 else torch.zeros_like(path[..., 0, :])
    after = path[..., min(index + 1, steps - 1), :]
    difference = after - before
    moving = torch.linalg.vector_norm(difference, dim=-1) >= STANDING_DISPLACEMENT
    angle = torch.atan2(difference[..., 1], difference[..., 0])
    return path[..., index, :], torch.where(moving, angle, torch.zeros_like(angle))
