"""The Intelligent Driver Model (Treiber et al., 2000), vectorised over vehicles."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class IDMParams:
    """IDM parameters of one or more vehicles (scalars or ``[N]`` arrays).

    Attributes:
        desired_speed: m/s (``v0`` of IDM).
        time_headway: seconds (``T``).
        min_gap: metres (``s0``), the standstill gap.
        max_accel: m/s² (``a``).
        comfort_decel: m/s² (``b``), positive.
    """

    desired_speed: np.ndarray | float = 10.0
    time_headway: np.ndarray | float = 1.5
    min_gap: np.ndarray | float = 2.0
    max_accel: np.ndarray | float = 1.5
    comfort_decel: np.ndarray | float = 2.5

    @staticmethod
    def table(count: int) -> np.ndarray:
        """A ``[count]`` structured array of :data:`IDM_DTYPE`, one record per vehicle slot,
        holding the defaults (a plain array, so copies of a world copy it)."""
        out = np.empty(count, dtype=IDM_DTYPE)
        for f in _FIELDS:
            out[f.name] = f.default
        return out

    @classmethod
    def from_table(cls, table: np.ndarray, slots: np.ndarray) -> IDMParams:
        """The parameters of ``slots`` (``[N]`` int) of a :meth:`table`, as ``[N]`` arrays."""
        return cls(**{f.name: table[f.name][slots] for f in _FIELDS})

    def write(self, table: np.ndarray, slots: np.ndarray) -> None:
        """Write these parameters (scalars or ``[N]`` arrays) into ``slots`` (``[N]`` int) of a
        :meth:`table`."""
        for f in _FIELDS:
            table[f.name][slots] = getattr(self, f.name)


_FIELDS = dataclasses.fields(IDMParams)
IDM_DTYPE = np.dtype([(f.name, np.float64) for f in _FIELDS])
"""One record of IDM parameters, fields named as :class:`IDMParams`'s, float64."""


def idm_acceleration(
    speed: np.ndarray,
    desired_speed: np.ndarray,
    gap: np.ndarray,
    leader_speed: np.ndarray,
    params: IDMParams,
    max_decel: float = 9.0,
    exponent: float = 4.0,
) -> np.ndarray:
    """IDM acceleration of ``N`` followers, m/s²::

        s* = s0 + max(0, v T + v (v - v_lead) / (2 sqrt(a b)))
        accel = a (1 - (v / v0)^delta - (s* / max(gap, 0.1))^2),  clipped to [-max_decel, a]

    (the gap term is 0 on a free road).

    Args:
        speed: ``[N]`` m/s.
        desired_speed: ``[N]`` m/s, > 0 (``v0``: ``params.desired_speed``, or less on a curve).
        gap: ``[N]`` metres bumper to bumper to the obstacle ahead; ``inf`` for a free road.
        leader_speed: ``[N]`` m/s of the obstacle ahead (ignored where ``gap`` is inf).
        params: ``time_headway``, ``min_gap``, ``max_accel`` and ``comfort_decel``, scalars or
            ``[N]`` (its ``desired_speed`` is not read).
        max_decel: physical braking limit, m/s².
        exponent: ``delta`` of IDM.

    Returns:
        ``[N]`` accelerations in ``[-max_decel, max_accel]``.
    """
    a = params.max_accel
    root = 2.0 * np.sqrt(a * params.comfort_decel)
    free = 1.0 - (speed / desired_speed) ** exponent
    closing = speed - leader_speed
    s_star = params.min_gap + np.maximum(0.0, speed * params.time_headway + speed * closing / root)
    interaction = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
    # min/max: np.clip's Python wrapper is slower (docs/envs.md, Speed)
    return np.minimum(np.maximum(a * (free - interaction), -max_decel), a)
