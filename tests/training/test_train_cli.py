"""training/cli.py: settings dataclasses as --flags and key=value, help from their docstrings."""

from __future__ import annotations

import dataclasses

import pytest

from training import joint, marl
from training.cli import field_help, parse_overrides
from training.config import TrainConfig
from training.marl_settings import Args


@dataclasses.dataclass(frozen=True)
class _Two:
    """Two settings.

    Attributes:
        alpha: the first, on
            two lines.
        beta: the second.
    """

    alpha: int = 1
    beta: bool | None = None


def test_field_help_reads_the_attributes_section() -> None:
    assert field_help(_Two) == {"alpha": "the first, on two lines.", "beta": "the second."}

    @dataclasses.dataclass
    class Undocumented:
        """No attributes."""

        gamma: int = 0

    with pytest.raises(TypeError, match=r"no Attributes entry .* \['gamma'\]"):
        field_help(Undocumented)


@pytest.mark.parametrize(("cls", "parser"), [(Args, marl.build_parser), (TrainConfig, None)])
def test_every_field_has_a_flag_with_its_help(cls, parser, capsys) -> None:
    helps = field_help(cls)
    assert all(text.strip() for text in helps.values())
    with pytest.raises(SystemExit):
        if parser is None:
            joint.parse_args(["--help"])
        else:
            parser().parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name, entry in helps.items():
        assert f"--{name.replace('_', '-')} " in text, name
        assert " ".join(entry.split()[:3]).replace("``", "") in text, name


def test_overrides_are_typed_and_flags_win() -> None:
    values, _ = parse_overrides(["alpha=3", "beta=none"], _Two)
    assert values == {"alpha": 3, "beta": None}
    with pytest.raises(ValueError, match="override 'beta=maybe': expected a boolean"):
        parse_overrides(["beta=maybe"], _Two)
    with pytest.raises(ValueError, match="unknown key 'gamma'; valid keys are: alpha, beta"):
        parse_overrides(["gamma=1"], _Two)
    args, _ = marl.parse_args(["forecasts=off", "seed=3", "--seed", "4", "streaming=no"])
    assert (args.forecasts, args.seed, args.streaming) == ("off", 4, False)


def test_joint_takes_every_field_as_a_flag_over_the_config_and_overrides(tmp_path) -> None:
    config = tmp_path / "c.yaml"
    config.write_text("epochs: 3\nlr: 0.01\n")
    args = joint.parse_args(["--config", str(config), "epochs=5", "lr=0.02", "--epochs", "7"])
    loaded = joint.load_config(args)
    assert (loaded.epochs, loaded.lr) == (7, 0.02)
    args = joint.parse_args(["--config", str(config), "--loss-vehicles-only", "yes"])
    assert joint.load_config(args).loss_vehicles_only is True


@pytest.mark.parametrize(
    ("parse", "argv", "flag"),
    [
        (marl.parse_args, ["--streaming", "maybe"], "--streaming"),
        (joint.parse_args, ["--loss-vehicles-only", "maybe"], "--loss-vehicles-only"),
    ],
)
def test_a_bad_boolean_flag_is_an_error_naming_it(parse, argv, flag, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        parse(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: expected a boolean (true/false), got 'maybe'" in err
