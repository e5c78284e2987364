"""The one angle wrap of ``envs``: its range ``[-pi, pi)``, and the angle it stands for."""

from __future__ import annotations

import numpy as np

from envs.angles import wrap_angle


def test_wrap_angle_range() -> None:
    out = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi + 0.1, -0.2]))
    np.testing.assert_allclose(out, [-np.pi, -np.pi, -np.pi + 0.1, -0.2], atol=1e-12)
    wide = np.random.default_rng(0).uniform(-30.0, 30.0, 1000)
    wrapped = wrap_angle(wide)
    assert np.all((wrapped >= -np.pi) & (wrapped < np.pi))
    np.testing.assert_allclose(np.cos(wrapped), np.cos(wide), atol=1e-12)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(wide), atol=1e-12)
