"""The scripted driver as a policy's starting point (``NetworkConfig.base_driver``).

With it, a policy's pre-tanh action location is the scripted lane keeper's
(:func:`envs.lane_keeping.lane_keeping_policy`: pure pursuit, a speed controller, full braking
when a neighbour extrapolated at constant velocity comes close) plus the network's output. The
network's output layer starts near zero, so the untrained policy drives as the lane keeper does
(with the policy's exploration noise) and PPO learns corrections to it: when to go although
the lane keeper would brake, when to brake although it would go. On the ``crossing`` task PPO
from scratch mostly learns to creep and collides in 17-61 % of episodes; the lane keeper
collides in about 5 % (``docs/marl.md``).

With ``NetworkConfig.driver_forecasts`` the lane keeper's braking reads the forecasts instead
of extrapolating the observed neighbours at constant velocity: it brakes when the most probable
mode's path of one of the ``M`` forecast neighbours comes within 5 m of where the agent will be
in the next 2 s. The forecasts then reach the action through a planner's rule as well as through
the network. ``NetworkConfig.driver_plan`` chooses where the agent "will be": straight ahead at
its current speed (``"straight"``, 2 s), or along its route at the speed it would reach by not
braking (``"route"``, 3 s), which makes a waiting agent wait for a gap it could drive through.
``NetworkConfig.driver_horizon`` replaces the plan's look-ahead (seconds), and
``NetworkConfig.driver_look_ahead`` is how far ahead along the lane it steers to (metres).
"""

from __future__ import annotations

import torch
from torch import nn

from envs.lane_keeping import (
    LOOK_AHEAD,
    check_horizon,
    check_look_ahead,
    check_plan,
    lane_keeping_policy,
)
from envs.sim.observation import ObservationLayout

SATURATION = 0.99
"""The largest ``|action| / half-box`` the base location stands for: ``atanh(0.99) = 2.65``
(full braking) instead of infinity."""


class ScriptedDriverLocation(nn.Module):
    """The lane keeper's action as a ``TanhNormal`` location: ``[*, A, O]`` observations (the
    environment's, :mod:`envs.sim.observation`) to ``[*, A, 2]``, ``atanh`` of the action
    (m/s², radians) over the half-box, clipped to ``±`` :data:`SATURATION`. No gradient flows
    through it (the lane keeper is numpy) and it has no parameters.

    Args:
        layout: the environment's observation layout.
        low, high: ``[2]`` or ``[A, 2]`` (every agent's the same) the action box
            (``(-max_accel, -max_steer)``, ``(max_accel, max_steer)``).
        forecasts: the braking rule reads the forecast keys (:meth:`forward`).
        neighbours: without ``forecasts``, the braking rule reads the nearest this many observed
            neighbours only (0: all), e.g. as many as the forecasts cover.
        plan: the agent's own future the braking rule checks, a key of
            :data:`envs.lane_keeping.PLAN_HORIZONS` (``"route"``: along its route at the speed it
            would reach by not braking, 3 s).
        look_ahead: metres ahead along the lane of the point the lane keeper steers to.
        horizon: seconds the braking rule looks ahead; None: the plan's
            (:data:`envs.lane_keeping.PLAN_HORIZONS`).
    """

    def __init__(
        self,
        layout: ObservationLayout,
        low: torch.Tensor,
        high: torch.Tensor,
        forecasts: bool = False,
        neighbours: int = 0,
        plan: str = "straight",
        look_ahead: float = LOOK_AHEAD,
        horizon: float | None = None,
    ) -> None:
        super().__init__()
        check_plan(plan, "ScriptedDriverLocation: plan")
        check_horizon(horizon, "ScriptedDriverLocation: horizon")
        check_look_ahead(look_ahead, layout, "ScriptedDriverLocation: look_ahead")
        self.plan = plan
        self.look_ahead = look_ahead
        self.horizon = horizon
        self.layout = layout
        self.forecasts = forecasts
        self.neighbours = neighbours
        low, high = low.reshape(-1, 2)[0], high.reshape(-1, 2)[0]
        self.max_accel, self.max_steer = float(high[0]), float(high[1])
        self.register_buffer("middle", ((high + low) / 2).float(), persistent=False)
        self.register_buffer("half_box", ((high - low) / 2).float(), persistent=False)

    def forward(
        self,
        observation: torch.Tensor,
        forecast: torch.Tensor | None = None,
        forecast_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The location ``[*, A, 2]``.

        Args:
            observation: ``[*, A, O]``.
            forecast: with ``forecasts``, ``[*, A, K, M, F, 2]`` metres in each agent's frame,
                modes most probable first (:mod:`hpnet_marl.transform`); mode 0 is braked for.
            forecast_mask: with ``forecasts``, ``[*, A, M]`` bool, the real neighbours.
        """
        paths = valid = None
        if self.forecasts:
            if forecast is None or forecast_mask is None:
                raise ValueError("ScriptedDriverLocation(forecasts=True) needs the forecast keys")
            first = forecast.detach()[..., 0, :, :, :]  # [*, A, M, F, 2]
            paths = first.reshape(-1, *first.shape[-3:]).cpu().numpy()
            valid = forecast_mask.reshape(-1, forecast_mask.shape[-1]).cpu().numpy()
        flat = observation.detach().reshape(-1, observation.shape[-1]).cpu().numpy()
        action = lane_keeping_policy(
            flat,
            self.layout,
            max_accel=self.max_accel,
            max_steer=self.max_steer,
            paths=paths,
            paths_valid=valid,
            neighbours=self.neighbours,
            plan=self.plan,
            look_ahead=self.look_ahead,
            horizon=self.horizon,
        )
        action = torch.from_numpy(action).to(observation.device)
        unit = ((action - self.middle) / self.half_box).clamp(-SATURATION, SATURATION)
        return torch.atanh(unit).reshape(*observation.shape[:-1], 2).to(observation.dtype)
