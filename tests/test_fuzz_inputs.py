"""Fuzzing every input a user hands the project (issue 12): random mutations of real-layout
track, case, map and checkpoint files, and random config values. Each ends in a correct result
or the project's own error (``InteractionDataError`` / ``CheckpointError`` / ``ValueError`` from
the config), never another exception, and a failed run never changes its output folder.

Bounded in time: few examples each, no deadline (the machine is shared), no database.
"""

from __future__ import annotations

import contextlib
import io
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.cases import read_cases
from envs.errors import InteractionDataError
from envs.maps import load_lane_graph
from envs.tracks import VALUE_RANGES, read_tracks
from hpnet_marl.checkpoint import load_hpnet
from prediction import HPNet, HPNetConfig
from prediction.checkpoint_file import CheckpointError
from tests.file_tree import file_tree
from training import checkpoint as ckpt
from training import joint
from training.config import TrainConfig
from training.optim import build_optimizer, build_scheduler
from training.quickstart_data import write_route_cases

FIXTURES = Path(__file__).parent / "envs" / "fixtures" / "interaction"
TRACKS = FIXTURES / "recorded_trackfiles" / "SYN_Straight" / "vehicle_tracks_000.csv"
CASES = FIXTURES / "train" / "SYN_Straight_train.csv"
MAP = FIXTURES / "maps" / "SYN_Straight.osm"
FUZZ = settings(
    max_examples=30,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(
        [
            "1e308",
            "-1e39",
            "3.5e38",
            "nan",
            "inf",
            "",
            " ",
            "P4",
            "1.5",
            "-0",
            '"',
            '"a,b"',
            "car",
            "pedestrian/bicycle",
            "1e7",
            "10000001",
            "0x10",
        ]
    ),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.text(max_size=6),
)


@st.composite
def mutated_text(draw: st.DrawFn, text: str) -> str:
    """``text`` (a CSV file) with 1 to 3 random edits: a cell replaced, a line dropped or
    repeated, random characters inserted, or the file cut short."""
    lines = text.splitlines()
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["cell", "cell", "cell", "drop", "repeat", "insert", "cut"]))
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "cell":
            cells = lines[i].split(",")
            cells[draw(st.integers(0, len(cells) - 1))] = draw(CELLS)
            lines[i] = ",".join(cells)
        elif kind == "drop" and len(lines) > 1:
            del lines[i]
        elif kind == "repeat":
            lines.insert(i, lines[i])
        elif kind == "insert":
            at = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:at] + draw(st.text(max_size=4)) + lines[i][at:]
        elif kind == "cut":
            lines = lines[: i + 1]
            lines[i] = lines[i][: draw(st.integers(0, len(lines[i])))]
    return "\n".join(lines) + "\n"


def _check_table(table) -> None:
    """A table that was accepted holds only values within the documented ranges."""
    for name, (low, high) in VALUE_RANGES.items():
        values = np.asarray(getattr(table, name), dtype=np.float64)
        assert np.all(values >= low) and np.all(values <= high), name
        assert np.all(np.isfinite(values.astype(np.float32))), name


@FUZZ
@given(text=mutated_text(TRACKS.read_text()))
def test_fuzz_track_files(tmp_path_factory: pytest.TempPathFactory, text: str) -> None:
    path = tmp_path_factory.mktemp("tracks") / "vehicle_tracks_000.csv"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        table = read_tracks(path)
    except InteractionDataError as error:
        assert str(path) in str(error) and "\n" not in str(error)
        return
    _check_table(table)


@pytest.fixture(scope="module")
def fixture_graph():
    return load_lane_graph(MAP)


@FUZZ
@given(text=mutated_text(CASES.read_text()))
def test_fuzz_case_files(
    tmp_path_factory: pytest.TempPathFactory, fixture_graph, text: str
) -> None:
    path = tmp_path_factory.mktemp("cases") / "SYN_Straight_train.csv"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        scenes = read_cases(path, fixture_graph)
    except InteractionDataError as error:
        assert str(path) in str(error)
        return
    for scene in scenes:
        agents = scene.agents
        for values in (
            agents.position,
            agents.velocity,
            agents.heading,
            agents.length,
            agents.width,
        ):
            assert np.all(np.isfinite(np.asarray(values, dtype=np.float32)))


@st.composite
def mutated_map(draw: st.DrawFn) -> str:
    """The fixture map with 1 to 2 attribute values (coordinates, ids, refs, tags) replaced,
    or cut short."""
    text = MAP.read_text()
    for _ in range(draw(st.integers(1, 2))):
        if draw(st.integers(0, 5)) == 0:
            text = text[: draw(st.integers(0, len(text)))]
            continue
        quotes = [i for i, c in enumerate(text) if c == '"']
        if len(quotes) < 2:
            continue
        start = draw(st.sampled_from(quotes[0:-1:2]))
        end = text.index('"', start + 1)
        value = draw(st.one_of(CELLS, st.sampled_from(["1e12", "-91", "181", "99999", "0"])))
        text = text[: start + 1] + value.replace('"', "") + text[end:]
    return text


@settings(
    max_examples=20,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(text=mutated_map(), suffix=st.sampled_from([".osm", ".osm_xy"]))
def test_fuzz_map_files(tmp_path_factory: pytest.TempPathFactory, text: str, suffix: str) -> None:
    path = tmp_path_factory.mktemp("maps") / f"SYN_Straight{suffix}"
    if suffix == ".osm_xy":
        text = text.replace(' lat="', ' x="').replace(' lon="', ' y="')
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        graph = load_lane_graph(path)
    except InteractionDataError as error:
        assert str(path) in str(error)
        return
    assert graph.lanelets
    for lanelet in graph.lanelets.values():
        assert np.all(np.abs(lanelet.centerline) <= 1e5)


TINY = {
    "hidden_dim": 8,
    "num_heads": 2,
    "num_tfa_layers": 1,
    "ff_multiplier": 1,
    "num_lane_layers": 1,
}


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A checkpoint of a tiny HPNet as ``training/joint.py`` writes it."""
    config = HPNetConfig.from_dict({**HPNetConfig().to_dict(), **TINY})
    model = HPNet(config)
    optimizer = build_optimizer(model, 1e-3, 1e-4)
    scheduler = build_scheduler(optimizer, 0, 10)
    state = {
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "scaler": None,
        "epoch": 0,
        "step": 0,
        "sums": torch.zeros(5, dtype=torch.float64),
        "rng": ckpt.rng_state(),
        "train_config": TrainConfig().to_dict(),
        "model_config": config.to_dict(),
        "best": {"minJointFDE": math.inf, "epoch": 0},
    }
    path = tmp_path_factory.mktemp("ckpt") / "last.pt"
    ckpt.save_checkpoint(path, state)
    return path, state


FIELD_VALUES = st.one_of(
    st.none(),
    st.integers(-3, 3),
    st.floats(),
    st.text(max_size=4),
    st.lists(st.integers(), max_size=3),
    st.just({}),
    st.just(torch.zeros(2)),
    st.just({"state": {}, "param_groups": [1]}),
)


@FUZZ
@given(data=st.data())
def test_fuzz_checkpoints(
    tmp_path_factory: pytest.TempPathFactory, tiny_checkpoint, data: st.DataObject
) -> None:
    source, state = tiny_checkpoint
    path = tmp_path_factory.mktemp("fuzzed") / "last.pt"
    kind = data.draw(st.sampled_from(["bytes", "cut", "field", "drop"]))
    if kind in ("bytes", "cut"):
        raw = bytearray(source.read_bytes())
        at = data.draw(st.integers(0, len(raw) - 1))
        if kind == "cut":
            raw = raw[:at]
        else:
            for offset in range(data.draw(st.integers(1, 64))):
                if at + offset < len(raw):
                    raw[at + offset] ^= data.draw(st.integers(1, 255))
        path.write_bytes(bytes(raw))
    else:
        changed = dict(state)
        field = data.draw(st.sampled_from(sorted(state)))
        if kind == "drop":
            del changed[field]
        else:
            changed[field] = data.draw(FIELD_VALUES)
        ckpt.save_checkpoint(path, changed)
    for load in (
        lambda p: load_hpnet(p),
        lambda p: ckpt.check_training_state(p, ckpt.load_checkpoint(p)),
    ):
        try:
            load(path)
        except CheckpointError as error:
            assert str(path) in str(error) and "\n" not in str(error)


OVERRIDE_KEYS = sorted(
    set(TrainConfig.valid_keys()) - {"model", "output", "data_root", "data_source", "device"}
)
OVERRIDE_VALUES = st.one_of(
    CELLS,
    st.sampled_from(["0", "-1", "1", "2", "0.5", "1.5", "true", "none", "/proc/x", "nope.yaml"]),
)


@pytest.fixture(scope="module")
def broken_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny official-layout root whose validation file has a bad value: any run that gets
    past its config fails while reading, so none ever trains."""
    root = tmp_path_factory.mktemp("broken_root")
    write_route_cases(root, "intersection", num_cases=5, seed=1)
    path = root / "val" / "quickstart_intersection_val.csv"
    lines = path.read_text().splitlines()
    lines[-1] = lines[-1].replace(",car,", ",truck,")
    path.write_text("\n".join(lines) + "\n")
    return root


@settings(
    max_examples=12,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    overrides=st.lists(
        st.tuples(st.sampled_from(OVERRIDE_KEYS), OVERRIDE_VALUES), min_size=1, max_size=3
    ),
    existing=st.booleans(),
)
def test_fuzz_config_values_never_touch_the_output(
    tmp_path_factory: pytest.TempPathFactory,
    broken_root: Path,
    overrides: list[tuple[str, str]],
    existing: bool,
) -> None:
    folder = tmp_path_factory.mktemp("fuzzrun")
    out = folder / "out"
    if existing:
        out.mkdir()
        (out / "keep.txt").write_text("mine")
    config = folder / "c.yaml"
    config.write_text(
        yaml.safe_dump(
            {
                "model_config": "configs/model/small.yaml",
                "model": TINY,
                "data_source": "cases",
                "data_root": str(broken_root),
                "output": str(out),
                "epochs": 1,
                "batch_size": 2,
                "num_plots": 0,
            }
        )
    )
    before = file_tree(out)
    args = [f"{key}={value}" for key, value in overrides]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = joint.main(["--config", str(config), *args])
    assert code == 2
    assert file_tree(out) == before
    for value in args:
        if "cache_dir=" in value:
            cache = Path(value.split("=", 1)[1])
            if cache.is_absolute() and cache.is_relative_to(folder):
                shutil.rmtree(cache, ignore_errors=True)
