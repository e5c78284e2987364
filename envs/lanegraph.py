"""Lane maps as the rest of the project sees them: lanelets with geometry and relations.

A :class:`LaneGraph` is built by :mod:`envs.maps` from a lanelet2 map (a real INTERACTION map
or a procedural one). Geometry is in metres, in the dataset's local frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Lanelet:
    """One lanelet.

    Attributes:
        id: the lanelet2 id.
        centerline: ``[P, 2]`` float64 metres, from the lanelet's start to its end.
        left_bound: ``[L, 2]`` float64 metres, in driving direction.
        right_bound: ``[R, 2]`` float64 metres, in driving direction.
        length: centerline length in metres.
        type: the lanelet2 ``type`` attribute (``"lanelet"``).
        subtype: the lanelet2 ``subtype`` attribute (``"road"``, ``"highway"``, ``"crosswalk"``...).
        successors: ids of lanelets that follow this one (routing graph for vehicles).
        predecessors: ids of lanelets this one follows.
        left: id of the left neighbour (lane change possible or adjacent), or None.
        right: id of the right neighbour, or None.
    """

    id: int
    centerline: np.ndarray
    left_bound: np.ndarray
    right_bound: np.ndarray
    length: float
    type: str
    subtype: str
    successors: tuple[int, ...]
    predecessors: tuple[int, ...]
    left: int | None
    right: int | None


@dataclass(frozen=True, eq=False)
class LaneGraph:
    """A map: lanelets by id, in the file's order.

    Attributes:
        name: the map's name (file stem, e.g. ``"DR_USA_Intersection_EP0"``).
        lanelets: lanelet id -> :class:`Lanelet`.
    """

    name: str
    lanelets: dict[int, Lanelet]
