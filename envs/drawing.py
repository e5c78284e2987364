"""Headless drawing of a driving environment's state (a matplotlib Agg canvas: no display and
no global backend needed).

A frame shows the vehicle lanelets in grey, background vehicles as blue boxes and controlled
agents as red boxes (a white line marks each box's front); an ``overlay(axes, env)`` callable is
called after the frame is drawn, in map metres, e.g. to draw forecasts. Each environment with
``render_mode="rgb_array"`` owns one :class:`FrameRenderer`, and the renderer owns its figure,
so two environments never share one and ``env.close()`` releases it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from envs.sim.collision import box_corners
from envs.sim.env import DrivingEnv, Overlay
from envs.sim.world import Kind


class FrameRenderer:
    """Draws frames of one :class:`~envs.sim.env.DrivingEnv` on a figure of its own (made at the
    first frame, released by :meth:`close`, left out when pickled); an
    :class:`envs.sim.env.Renderer`.

    Args:
        size_px: frame width and height in pixels.
    """

    def __init__(self, size_px: int = 600) -> None:
        self.size_px = size_px
        self._figure: Figure | None = None
        self._axes: Axes | None = None

    def _canvas(self) -> tuple[Figure, Axes]:
        if self._figure is None or self._axes is None:
            inches = self.size_px / 100
            self._figure = Figure(figsize=(inches, inches), dpi=100)
            FigureCanvasAgg(self._figure)
            self._axes = self._figure.add_axes((0, 0, 1, 1))
        return self._figure, self._axes

    def draw(self, env: DrivingEnv, overlay: Overlay | None = None) -> np.ndarray:
        """Draw the current state of ``env``.

        Args:
            env: the environment (after ``reset()``).
            overlay: ``overlay(axes, env)`` drawing extra things in map metres.

        Returns:
            ``[size_px, size_px, 3]`` uint8 RGB.
        """
        fig, ax = self._canvas()
        ax.clear()
        ax.set_axis_off()
        ax.set_facecolor("white")
        lanes = _lanelet_polygons(env)
        ax.add_collection(
            PolyCollection(lanes, facecolors="#d9d9d9", edgecolors="#bdbdbd", linewidths=0.5)
        )
        _draw_vehicles(ax, env)
        points = np.concatenate(lanes)
        lo, hi = points.min(0), points.max(0)
        centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 2.0
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        if overlay is not None:
            overlay(ax, env)
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Forget the figure (a later :meth:`draw` makes a new one)."""
        self._figure = self._axes = None

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the figure (an unpickled figure loses its Agg canvas): a copy makes
        its own at its first frame, as environments sent to worker processes do."""
        return {**self.__dict__, "_figure": None, "_axes": None}


def _lanelet_polygons(env: DrivingEnv) -> list[np.ndarray]:
    """``[P, 2]`` outline (left bound, then right bound reversed), metres, of every lanelet
    vehicles may use."""
    graph = env.scenario.lane_graph
    ids = graph.vehicle_ids if graph.vehicle_ids is not None else tuple(graph.lanelets)
    return [
        np.concatenate([graph.lanelets[i].left_bound, graph.lanelets[i].right_bound[::-1]])
        for i in ids
    ]


def _draw_vehicles(ax: Any, env: DrivingEnv) -> None:
    """The active vehicles as boxes: controlled red, others blue, a white front edge."""
    w = env.world
    act = np.flatnonzero(w.active)
    corners = box_corners(w.position[act], w.heading[act], w.length[act], w.width[act])
    controlled = w.kind[act] == Kind.CONTROLLED
    colours = np.where(controlled[:, None], [[0.85, 0.15, 0.15]], [[0.2, 0.4, 0.75]])
    ax.add_collection(
        PolyCollection(list(corners), facecolors=colours, edgecolors="black", linewidths=0.4)
    )
    ax.add_collection(LineCollection(list(corners[:, [0, 3]]), colors="white", linewidths=1.0))
