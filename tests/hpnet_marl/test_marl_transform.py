"""ForecastObservation on a PettingZooWrapper: specs, shapes, geometry, streams."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType, check_env_specs

from hpnet_marl.forecaster import ConstantVelocityForecaster
from hpnet_marl.transform import ForecastObservation
from prediction.baselines import CV_MODES


def _env(factory, num_neighbors: int = 2, max_steps: int = 20) -> TransformedEnv:
    return TransformedEnv(
        PettingZooWrapper(env=factory(max_steps), group_map=MarlGroupMapType.ALL_IN_ONE_GROUP),
        ForecastObservation(ConstantVelocityForecaster(), num_neighbors=num_neighbors),
    )


def test_specs_pass_check_env_specs(straight_env_factory) -> None:
    env = _env(straight_env_factory)
    spec = env.observation_spec["agents"]
    assert spec["forecast"].shape == (3, 6, 2, 30, 2)
    assert spec["forecast_mask"].shape == (3, 2)
    assert spec["forecast_probs"].shape == (3, 6)
    check_env_specs(env, seed=0)


def test_rollout_shapes_and_values_follow_the_cv_geometry(straight_env_factory) -> None:
    env = _env(straight_env_factory, num_neighbors=2)
    data = env.rollout(5, break_when_any_done=False)
    assert data["next", "agents", "forecast"].shape == (5, 3, 6, 2, 30, 2)
    assert data["next", "agents", "forecast_mask"].all()
    probs = data["next", "agents", "forecast_probs"]
    prior = torch.tensor([m[2] for m in CV_MODES])
    torch.testing.assert_close(probs[0, 0], prior / prior.sum())
    # Agent 1 (track "11") is 3.5 m to the left of agent 0, both driving +x: agent 0's nearest
    # neighbour is agent 1 (at y = +3.5 in agent 0's frame), agent 1's is agent 0 (y = -3.5).
    first = data["agents", "forecast"][0]  # reset observation [A, K, M, F, 2]
    speed0 = 5.0
    f = torch.arange(1, 31, dtype=torch.float32) * 0.1
    torch.testing.assert_close(first[0, 0, 0, :, 0], speed0 * f)
    torch.testing.assert_close(first[0, 0, 0, :, 1], torch.full((30,), 3.5))
    torch.testing.assert_close(first[1, 0, 0, :, 1], torch.full((30,), -3.5))


def test_straight_driver_seen_from_the_side_has_the_geometric_forecast(
    straight_env_factory,
) -> None:
    """Agent 2 drives north (+y) from (20, -10) at 4 m/s; the traffic vehicle "13" drives
    north-east from (-15, 2) at 3 m/s on each axis. In agent 2's frame (x north, y west) after
    ``s`` steps of zero action, vehicle 13's mode-0 forecast at ``f`` frames ahead is
    ``R(-pi/2) (p13 + (s + f) dt v13 - p2 - s dt v2)``, and the 0.7-speed mode is the same with
    ``v13`` scaled by 0.7 beyond ``s``."""
    env = _env(straight_env_factory, num_neighbors=4)
    td = env.reset()
    steps = 3
    for _ in range(steps):
        td["agents", "action"] = torch.zeros(3, 1)
        td = env.step(td)["next"]
    dt = 0.1
    p2 = np.array([20.0, -10.0]) + steps * dt * np.array([0.0, 4.0])
    p13 = np.array([-15.0, 2.0]) + steps * dt * np.array([3.0, 3.0])
    f = dt * np.arange(1, 31)[:, None]
    forecast = td["agents", "forecast"][2].double().numpy()  # [K, M, F, 2]
    mask = td["agents", "forecast_mask"][2].numpy()
    assert mask.all()  # four other vehicles exist
    for mode, factor in ((0, 1.0), (1, 0.7), (2, 1.3)):
        world = p13 + f * factor * np.array([3.0, 3.0])  # [F, 2]
        rel = world - p2
        local = np.stack([rel[:, 1], -rel[:, 0]], axis=-1)  # rotate by -pi/2
        match = [m for m in range(4) if np.allclose(forecast[mode, m], local, atol=1e-4)]
        # slot 2: after agent 0 (20.5 m away) and agent 1 (22.2 m); vehicle 13 is 36 m away
        assert match == [2], f"mode {mode}: slot {match} holds vehicle 13's forecast"


def test_nearest_first_and_padding_when_fewer_neighbours(straight_env_factory) -> None:
    env = _env(straight_env_factory, num_neighbors=6)  # only 4 others exist
    td = env.reset()
    mask = td["agents", "forecast_mask"]
    assert mask.sum(-1).tolist() == [4, 4, 4]
    assert not mask[:, 4:].any()
    assert (td["agents", "forecast"][:, :, 4:] == 0).all()
    # Agent 0 at (0, 0) heading +x: neighbours sorted by distance: 11 (3.5), 13 (15.1),
    # 12 (22.4), 14 (56.6); at mode 0, the first forecast frame is 0.1 s ahead.
    expected_now = np.array([[0.0, 3.5], [-15.0, 2.0], [20.0, -10.0], [40.0, 40.0]])
    vel = np.array([[5.0, 0.0], [3.0, 3.0], [0.0, 4.0], [-2.0, 0.0]])
    np.testing.assert_allclose(
        td["agents", "forecast"][0, 0, :4, 0].numpy(), expected_now + 0.1 * vel, atol=1e-5
    )


def test_on_a_batched_env_it_refuses_clearly(straight_env_factory) -> None:
    from torchrl.envs import SerialEnv

    base = SerialEnv(
        2,
        lambda: PettingZooWrapper(
            env=straight_env_factory(), group_map=MarlGroupMapType.ALL_IN_ONE_GROUP
        ),
    )
    with pytest.raises(TypeError, match="inside each worker"):
        TransformedEnv(base, ForecastObservation(ConstantVelocityForecaster())).reset()


def test_specs_under_a_two_worker_parallel_env(straight_env_factory) -> None:
    """Forked workers (the scripted env lives in this test folder, which spawned workers cannot
    import); ``test_marl_envs`` checks spawned workers on intersection_v0 (slow)."""
    from functools import partial

    from torchrl.envs import ParallelEnv

    env = ParallelEnv(2, partial(_env, straight_env_factory), mp_start_method="fork")
    try:
        check_env_specs(env, seed=0)
        data = env.rollout(3)
        assert data["next", "agents", "forecast"].shape == (2, 3, 3, 6, 2, 30, 2)
    finally:
        env.close()


def test_out_keys_name_where_the_forecasts_go(straight_env_factory) -> None:
    """Other keys, inside the group or not, get the same values and specs as the defaults."""
    keys = [("agents", "cv_forecast"), ("agents", "cv_mask"), ("scene", "cv_probs")]
    custom = TransformedEnv(
        PettingZooWrapper(env=straight_env_factory(), group_map=MarlGroupMapType.ALL_IN_ONE_GROUP),
        ForecastObservation(ConstantVelocityForecaster(), num_neighbors=2, out_keys=keys),
    )
    check_env_specs(custom, seed=0)
    assert custom.observation_spec["scene", "cv_probs"].shape == (3, 6)
    assert "forecast" not in custom.observation_spec["agents"]
    runs = []
    for env in (custom, _env(straight_env_factory)):
        torch.manual_seed(0)  # the same random actions
        runs.append(env.rollout(4, break_when_any_done=False))
    got, want = runs
    for key, default in zip(keys, ["forecast", "forecast_mask", "forecast_probs"], strict=True):
        assert torch.equal(got["next"][key], want["next", "agents", default]), key
    with pytest.raises(ValueError, match=r"out_keys: expected three keys"):
        ForecastObservation(ConstantVelocityForecaster(), out_keys=keys[:2])
