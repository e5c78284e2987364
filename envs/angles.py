"""Angle wrapping for the whole of ``envs`` (numpy; ``prediction.geometry.wrap_angle`` is the
torch counterpart, with the same convention)."""

from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angles (radians, any shape) wrapped into ``[-pi, pi)``: ``(angle + pi) mod 2 pi - pi``.

    The data files and :class:`~envs.scene.Scene` write headings in ``(-pi, pi]``; that range is
    the mirror image, ``-wrap_angle(-angle)``.
    """
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi
