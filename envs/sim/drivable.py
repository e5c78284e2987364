"""The drivable area as a boolean raster, for O(1) off-road tests of many points at once."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as PolygonPath

from envs.lanegraph import LaneGraph


@dataclass(frozen=True, eq=False)
class DrivableArea:
    """Union of the vehicle lanelets' polygons (``LaneGraph.vehicle_ids``), rasterised.

    Attributes:
        origin: ``[2]`` metres, the lower-left corner of cell ``(0, 0)``.
        resolution: metres per cell.
        grid: ``[H, W]`` bool, ``grid[row, col]`` covers ``x`` in
            ``origin[0] + col * resolution`` and ``y`` in ``origin[1] + row * resolution``.
    """

    origin: np.ndarray
    resolution: float
    grid: np.ndarray

    @classmethod
    def from_lane_graph(
        cls, graph: LaneGraph, resolution: float = 0.25, margin: float = 2.0
    ) -> DrivableArea:
        """Rasterise every vehicle lanelet of ``graph`` (polygon: left bound, then the
        right bound reversed) at ``resolution`` metres per cell."""
        ids = graph.vehicle_ids if graph.vehicle_ids is not None else tuple(graph.lanelets)
        polys = [
            np.concatenate([graph.lanelets[i].left_bound, graph.lanelets[i].right_bound[::-1]])
            for i in ids
        ]
        if not polys:
            raise ValueError(f"map {graph.name!r} has no drivable lanelet")
        allpts = np.concatenate(polys)
        origin = allpts.min(0) - margin
        shape = np.ceil((allpts.max(0) + margin - origin) / resolution).astype(int)
        grid = np.zeros((shape[1], shape[0]), dtype=bool)
        for poly in polys:
            c0 = np.floor((poly.min(0) - origin) / resolution).astype(int)
            c1 = np.ceil((poly.max(0) - origin) / resolution).astype(int) + 1
            cols = np.arange(c0[0], min(c1[0], shape[0]))
            rows = np.arange(c0[1], min(c1[1], shape[1]))
            xx, yy = np.meshgrid(
                origin[0] + (cols + 0.5) * resolution, origin[1] + (rows + 0.5) * resolution
            )
            inside = PolygonPath(poly).contains_points(
                np.stack([xx.ravel(), yy.ravel()], -1), radius=1e-9
            )
            grid[np.ix_(rows, cols)] |= inside.reshape(xx.shape)
        return cls(origin=origin, resolution=resolution, grid=grid)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether points (``[..., 2]`` metres) lie in the drivable area; outside the raster: no."""
        cell = np.floor((np.asarray(points) - self.origin) / self.resolution).astype(np.int64)
        # cells outside the raster land on the False border of the padded grid
        cell = np.minimum(np.maximum(cell, -1), self._cell_max)
        return self._padded_flat.take(cell @ self._cell_strides + self._border)

    @functools.cached_property
    def _padded(self) -> np.ndarray:
        """``[H + 2, W + 2]`` the grid with a border of False cells."""
        return np.pad(self.grid, 1)

    @functools.cached_property
    def _padded_flat(self) -> np.ndarray:
        """``[(H + 2) * (W + 2)]`` the padded grid, row by row."""
        return self._padded.ravel()

    @functools.cached_property
    def _cell_max(self) -> np.ndarray:
        """``[2]`` (W, H): one past the last column and row."""
        return np.array(self.grid.shape[::-1])

    @functools.cached_property
    def _cell_strides(self) -> np.ndarray:
        """``[2]`` int64: flat steps of a column and of a row in the padded grid."""
        return np.array([1, self._padded.shape[1]], dtype=np.int64)

    @functools.cached_property
    def _border(self) -> int:
        """Flat index in the padded grid of cell ``(0, 0)`` of the grid."""
        return int(self._padded.shape[1]) + 1
