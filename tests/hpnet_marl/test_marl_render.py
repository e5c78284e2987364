"""python -m hpnet_marl.render: episodes drawn with their forecasts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence

from hpnet_marl import render
from tests.hpnet_marl.tiny_runs import tiny_marl_args
from training import marl


def _frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as gif:
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]


@pytest.mark.parametrize("forecasts", ["hpnet", "oracle"])
def test_a_short_gif_with_forecasts(forecasts: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / "episode.gif"
    assert (
        render.main(
            [
                "--env",
                "intersection_v0",
                "--forecasts",
                forecasts,
                "--steps",
                "4",
                "--num-agents",
                "2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "wrote 5 frames" in capsys.readouterr().out
    frames = _frames(out)
    assert len(frames) == 5 and frames[0].shape[2] == 3
    assert any(not np.array_equal(frames[0], f) for f in frames[1:])
    # the forecast lines are drawn: more non-grey pixels than without forecasts
    plain = tmp_path / "plain.gif"
    assert (
        render.main(
            ["--forecasts", "off", "--steps", "1", "--num-agents", "2", "--out", str(plain)]
        )
        == 0
    )
    coloured = [
        int((np.ptp(f.astype(int), axis=2) > 60).sum()) for f in (frames[0], _frames(plain)[0])
    ]
    assert coloured[0] > coloured[1]


def test_overlay_marks_collisions_and_forgets_them() -> None:
    overlay = render.ForecastOverlay(None)
    overlay.mark_collision(np.array([1.0, 2.0]))

    class Ax:
        def __init__(self) -> None:
            self.calls = 0

        def scatter(self, *args, **kwargs) -> None:
            self.calls += kwargs.get("marker") == "x"

    class Env:
        agents = ()
        world = None

    ax = Ax()
    for _ in range(render.MARK_FRAMES + 3):
        overlay(ax, Env())
    assert ax.calls == render.MARK_FRAMES


def test_bad_forecasts_and_policy_files(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        render.main(["--forecasts", "hpnett", "--steps", "1"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'hpnett'" in err and err.count("error:") == 1
    with pytest.raises(SystemExit):
        render.main(["--policy", str(tmp_path / "missing.pt"), "--steps", "1"])
    assert "missing.pt: no such policy file" in capsys.readouterr().err


def test_a_gif_of_a_trained_policy(tmp_path: Path, capsys) -> None:
    tiny = tiny_marl_args()
    assert (
        marl.main(["--policy", "set", "--forecasts", "cv", *tiny, "--output", str(tmp_path)]) == 0
    )
    saved = str(tmp_path / "marl_cv_seed0.pt")
    out = tmp_path / "trained.gif"
    assert render.main(["--policy", saved, "--steps", "3", "--out", str(out)]) == 0
    assert len(_frames(out)) == 4
    capsys.readouterr()
    for argv, match in (
        (["--env", "merge_v0"], "a policy of intersection_v0, not of merge_v0"),
        (["--forecasts", "oracle"], "another observation layout"),
    ):
        with pytest.raises(SystemExit):
            render.main(["--policy", saved, "--steps", "1", *argv])
        assert match in capsys.readouterr().err


def test_a_policy_file_names_its_environment(tmp_path: Path, capsys) -> None:
    # without --env the file's environment is drawn (before, intersection_v0 was assumed and
    # a roundabout policy was refused)
    argv = ["--env", "roundabout_v0", *tiny_marl_args(), "--output", str(tmp_path)]
    assert marl.main(["--policy", "set", "--forecasts", "off", *argv]) == 0
    out = tmp_path / "roundabout.gif"
    saved = str(tmp_path / "marl_off_seed0.pt")
    assert render.main(["--policy", saved, "--steps", "2", "--out", str(out)]) == 0
    assert len(_frames(out)) == 3
    capsys.readouterr()
    with pytest.raises(SystemExit):
        render.main(["--policy", saved, "--env", "intersection_v0", "--steps", "1"])
    assert "a policy of roundabout_v0, not of intersection_v0" in capsys.readouterr().err
