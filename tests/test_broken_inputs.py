"""Broken inputs, generated from the valid corridor world: each is a named error and exit 2.

Every case copies the corridor world's files (``tests/helpers.line_world``), breaks one thing,
and checks three promises of docs/reliability.md: the error is of the package's hierarchy and
of the expected kind, its message names the file and the item, and the CLI prints one line
(no traceback) and exits 2. The last test walks every CLI command with a missing, a directory,
a symlink-loop and an unreadable path for each of its path arguments.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from agents.cli import main
from coopvln_env.errors import ActionError, ConfigError, DataError, RunDirectoryError
from tests.helpers import line_world, write_npz_features

UNREADABLE_TARGET = Path("/proc/self/mem")
"""Reading it at offset 0 fails with EIO, for root too (chmod 000 does not stop root)."""


def unreadable(path: Path) -> Path:
    """Make ``path`` a file that exists but cannot be read (a link to /proc/self/mem)."""
    if not UNREADABLE_TARGET.exists():
        pytest.skip("no /proc/self/mem: cannot make a file unreadable for this user")
    if path.is_dir():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    path.symlink_to(UNREADABLE_TARGET)
    return path


def symlink_loop(path: Path) -> Path:
    if path.is_dir():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    path.symlink_to(path)
    return path


def as_directory(path: Path) -> Path:
    path.unlink(missing_ok=True)
    path.mkdir()
    return path


@pytest.fixture
def world_files(tmp_path):
    """Fresh corridor files per test: ``(connectivity dir, r2r dir, features.npz)``."""
    conn, r2r = line_world(tmp_path)
    feats = write_npz_features(tmp_path / "features.npz", [("line", f"vp{i}") for i in range(8)])
    return conn, r2r, feats


def world_args(conn: Path, r2r: Path, feats: Path) -> list[str]:
    return ["--world", "r2r", "--connectivity", str(conn), "--r2r", str(r2r), "--features", str(feats)]


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


def assert_cli_error(argv: list[str], capsys, *names: str) -> str:
    code, err = run_cli(argv, capsys)
    assert code == 2, err
    assert err.startswith("coopvln: error:") and "Traceback" not in err, err
    assert err.count("\n") == 1, err  # one line
    for name in names:
        assert name in err, (name, err)
    return err


# ----------------------------------------------------------------------------- file mutations
def edit_json(path: Path, change: Callable[[object], object]) -> Path:
    """Apply ``change`` to the parsed file in place and write it back."""
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))
    return path


def conn_file(files) -> Path:
    return files[0] / "line_connectivity.json"


def train_file(files) -> Path:
    return files[1] / "R2R_train.json"


def val_file(files) -> Path:
    return files[1] / "R2R_val_unseen.json"


def set_entry(i: int, key: str, value) -> Callable:
    def change(data):
        data[i][key] = value

    return change


def set_item(i: int, key: str, value) -> Callable:
    return set_entry(i, key, value)


@dataclass(frozen=True)
class FileCase:
    """One broken world file: which file, how it is broken, what the error must name."""

    target: Callable  # files -> the path that is broken
    breaks: Callable  # path -> None
    names: tuple[str, ...]  # substrings of the message besides the file name


def _j(change):
    return lambda p: edit_json(p, change)


def _whole(make: Callable[[object], object]):
    """Replace the file's whole content by ``make(parsed content)``."""
    return lambda p: p.write_text(json.dumps(make(json.loads(p.read_text()))))


def _raw(data: bytes):
    return lambda p: p.write_bytes(data)


FILE_CASES = {
    # connectivity
    "conn-included-string": FileCase(conn_file, _j(set_entry(2, "included", "false")), ("included", "vp2")),
    "conn-included-number": FileCase(conn_file, _j(set_entry(1, "included", 1)), ("included", "vp1")),
    "conn-unobstructed-numbers": FileCase(
        conn_file, _j(set_entry(0, "unobstructed", [0, 1, 0, 0, 0, 0, 0, 0])), ("unobstructed", "vp0")
    ),
    "conn-unobstructed-null": FileCase(
        conn_file, _j(set_entry(3, "unobstructed", [None] * 8)), ("unobstructed", "vp3")
    ),
    "conn-unobstructed-short": FileCase(
        conn_file, _j(set_entry(3, "unobstructed", [False] * 3)), ("unobstructed", "vp3")
    ),
    "conn-pose-short": FileCase(conn_file, _j(set_entry(4, "pose", [0, 1, 2])), ("pose", "vp4")),
    "conn-pose-strings": FileCase(conn_file, _j(set_entry(4, "pose", ["a"] * 16)), ("pose", "vp4")),
    "conn-image-id-number": FileCase(conn_file, _j(set_entry(5, "image_id", 5)), ("image_id", "entry 5")),
    "conn-missing-field": FileCase(
        conn_file, _j(lambda d: d[6].pop("unobstructed")), ("unobstructed", "entry 6")
    ),
    "conn-duplicate-id": FileCase(conn_file, _j(set_entry(1, "image_id", "vp0")), ("duplicate", "vp0")),
    "conn-entry-not-object": FileCase(conn_file, _j(lambda d: d.__setitem__(2, [1, 2])), ("entry 2",)),
    "conn-top-level-object": FileCase(conn_file, _whole(lambda d: {"viewpoints": d}), ("JSON list",)),
    "conn-empty-list": FileCase(conn_file, _whole(lambda d: []), ("non-empty",)),
    "conn-visible-partial": FileCase(conn_file, _j(lambda d: d[3].pop("visible")), ("visible", "vp3")),
    "conn-malformed-json": FileCase(conn_file, _raw(b'[{"image_id": "vp0",'), ("malformed JSON",)),
    "conn-not-utf8": FileCase(conn_file, _raw(b"[\xff\xfe]"), ("UTF-8",)),
    "conn-empty-file": FileCase(conn_file, _raw(b""), ("malformed JSON",)),
    "conn-directory": FileCase(conn_file, as_directory, ("directory",)),
    "conn-symlink-loop": FileCase(conn_file, symlink_loop, ("symbolic links",)),
    "conn-unreadable": FileCase(conn_file, unreadable, ("cannot read",)),
    # R2R splits
    "r2r-path-id-float": FileCase(train_file, _j(set_item(0, "path_id", 1.5)), ("path_id",)),
    "r2r-path-id-bool": FileCase(train_file, _j(set_item(1, "path_id", True)), ("path_id",)),
    "r2r-path-id-string": FileCase(train_file, _j(set_item(1, "path_id", "7")), ("path_id",)),
    "r2r-heading-string": FileCase(train_file, _j(set_item(0, "heading", "north")), ("heading",)),
    "r2r-heading-bool": FileCase(train_file, _j(set_item(0, "heading", False)), ("heading",)),
    "r2r-scan-list": FileCase(train_file, _j(set_item(2, "scan", ["line"])), ("scan", "item 2")),
    "r2r-scan-unknown": FileCase(val_file, _j(set_item(0, "scan", "nowhere")), ("nowhere", "path_id 100")),
    "r2r-viewpoint-unknown": FileCase(
        val_file, _j(set_item(1, "path", ["vp3", "vp99"])), ("vp99", "path_id 101")
    ),
    "r2r-path-teleports": FileCase(
        val_file, _j(set_item(1, "path", ["vp3", "vp6"])), ("not adjacent", "path_id 101")
    ),
    "r2r-path-one-viewpoint": FileCase(train_file, _j(set_item(0, "path", ["vp0"])), ("path", "item 0")),
    "r2r-instructions-empty": FileCase(train_file, _j(set_item(0, "instructions", [])), ("instructions",)),
    "r2r-instructions-string": FileCase(
        train_file, _j(set_item(0, "instructions", "walk")), ("instructions",)
    ),
    "r2r-item-not-object": FileCase(train_file, _j(lambda d: d.__setitem__(1, "x")), ("item 1",)),
    "r2r-missing-field": FileCase(train_file, _j(lambda d: d[0].pop("heading")), ("heading", "item 0")),
    "r2r-duplicate-path-id": FileCase(train_file, _j(set_item(1, "path_id", 0)), ("duplicate path_id",)),
    "r2r-empty-train": FileCase(train_file, _whole(lambda d: []), ("train split holds no items",)),
    "r2r-not-utf8": FileCase(val_file, _raw('[{"scan": "l\xe9"}]'.encode("latin-1")), ("UTF-8",)),
    "r2r-malformed-json": FileCase(val_file, _raw(b"[{]"), ("malformed JSON",)),
    "r2r-top-level-object": FileCase(val_file, _whole(lambda d: {"items": d}), ("JSON list",)),
    "r2r-directory": FileCase(val_file, as_directory, ("directory",)),
    "r2r-symlink-loop": FileCase(val_file, symlink_loop, ("symbolic links",)),
    "r2r-unreadable": FileCase(val_file, unreadable, ("cannot read",)),
    # features
    "features-missing-viewpoint": FileCase(
        lambda f: f[2],
        lambda p: write_npz_features(p, [("line", f"vp{i}") for i in range(7)]),
        ("vp7",),
    ),
    "features-random-bytes": FileCase(lambda f: f[2], _raw(os.urandom(256)), (".npz",)),
    "features-directory": FileCase(lambda f: f[2], as_directory, ("directory",)),
    "features-symlink-loop": FileCase(lambda f: f[2], symlink_loop, ("symbolic links",)),
    "features-unreadable": FileCase(lambda f: f[2], unreadable, ("features.npz",)),
}


@pytest.mark.parametrize("case", list(FILE_CASES), ids=list(FILE_CASES))
def test_broken_world_file_is_named(case, world_files, capsys) -> None:
    from coopvln_env.worlds import load_world

    spec = FILE_CASES[case]
    path = spec.target(world_files)
    spec.breaks(path)
    with pytest.raises(DataError) as err:
        load_world("r2r", connectivity_dir=world_files[0], r2r_dir=world_files[1], features=world_files[2])
    message = str(err.value)
    assert path.name in message, message
    for name in spec.names:
        assert name in message, (name, message)
    argv = ["eval", "--policy", "stop", *world_args(*world_files), "--split", "val_unseen"]
    assert_cli_error(argv, capsys, path.name, *spec.names)


def test_huge_tsv_line_is_refused_without_reading_it_whole(tmp_path) -> None:
    import resource

    from coopvln_env.features.envdrop_tsv import MAX_LINE_CHARS, read_envdrop_tsv

    path = tmp_path / "huge.tsv"
    with open(path, "w") as f:  # one line, no tab, past the guard
        chunk = "A" * (1 << 20)
        for _ in range(MAX_LINE_CHARS // len(chunk) + 2):
            f.write(chunk)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(DataError, match="line 1 is longer") as err:
        read_envdrop_tsv(path, [("line", "vp0")])
    assert "huge.tsv" in str(err.value)
    grown_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grown_kib < 8 * MAX_LINE_CHARS // 1024 + 64 * 1024  # bounded by the guard, not the file


# ----------------------------------------------------------------------------- submissions
def _submission(world_files, tmp_path, change) -> Path:
    from coopvln_env.closed_loop import agent_episodes
    from coopvln_env.worlds import load_world

    world = load_world(
        "r2r", connectivity_dir=world_files[0], r2r_dir=world_files[1], features=world_files[2]
    )
    entries = [
        {"instr_id": e.instr_id, "trajectory": [[vp, 0.0, 0.0] for vp in e.path]}
        for e in agent_episodes(world, "val_unseen", 0, 2)
    ]
    change(entries)
    path = tmp_path / "submission.json"
    path.write_text(json.dumps(entries))
    return path


def _teleport(entries):
    entries[0]["trajectory"] = [entries[0]["trajectory"][0], ["vp5", 0, 0]]


SUBMISSION_CASES = {
    "submission-teleports": (_teleport, ("not adjacent", "100_0")),
    "submission-unknown-viewpoint": (
        lambda e: e[1]["trajectory"].append(["vp42", 0, 0]),
        ("vp42",),
    ),
    "submission-missing-episode": (lambda e: e.pop(), ("101_2",)),
    "submission-duplicate": (lambda e: e.append(dict(e[0])), ("100_0",)),
    "submission-wrong-start": (lambda e: e[0]["trajectory"].pop(0), ("100_0",)),
    "submission-not-a-list": (lambda e: e.__setitem__(0, "x"), ("submission.json",)),
}


@pytest.mark.parametrize("case", list(SUBMISSION_CASES), ids=list(SUBMISSION_CASES))
def test_broken_submission_is_named(case, world_files, tmp_path, capsys) -> None:
    change, names = SUBMISSION_CASES[case]
    path = _submission(world_files, tmp_path, change)
    argv = ["score", *world_args(*world_files), "--submission", str(path), "--split", "val_unseen"]
    assert_cli_error(argv, capsys, "submission.json", *names)


def test_valid_submission_scores(world_files, tmp_path, capsys) -> None:
    """The generator of the broken submissions makes a valid one when nothing is changed."""
    path = _submission(world_files, tmp_path, lambda e: None)
    code, err = run_cli(
        ["score", *world_args(*world_files), "--submission", str(path), "--split", "val_unseen"], capsys
    )
    assert code == 0, err


# ----------------------------------------------------------------------------- configs
CONFIG_CASES = {
    "include_panorama-string": ({"include_panorama": "no"}, "include_panorama"),
    "absorbing-string": ({"absorbing": "false"}, "absorbing"),
    "autoreset-int": ({"autoreset": 1}, "autoreset"),
    "angle_feat_size-float": ({"angle_feat_size": 4.0}, "angle_feat_size"),
    "num_agents-bool": ({"num_agents": True}, "num_agents"),
    "budget-float": ({"budget": 2.5}, "budget"),
    "budget-negative": ({"budget": -1}, "budget"),
    "max_steps-string": ({"max_steps": "20"}, "max_steps"),
    "reward-nan": ({"rewards": {"progress": float("nan")}}, "progress"),
    "reward-inf": ({"rewards": {"success": float("inf")}}, "success"),
    "reward-string": ({"rewards": {"failure": "-2"}}, "failure"),
    "reward-unknown": ({"rewards": {"bonus": 1.0}}, "bonus"),
    "option-unknown": ({"budgett": 3}, "budgett"),
    "obs_mode-list": ({"obs_mode": ["features"]}, "obs_mode"),
    "split-none": ({"split": None}, "split"),
}


@pytest.mark.parametrize("case", list(CONFIG_CASES), ids=list(CONFIG_CASES))
def test_bad_config_is_named(case, corridor_world) -> None:
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    options, name = CONFIG_CASES[case]
    with pytest.raises(ConfigError, match=name):
        CoopVLNParallelEnv(corridor_world, **options)


def test_numpy_scalars_are_accepted_and_normalised(corridor_world) -> None:
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    cfg = EnvConfig(split="val_unseen", budget=np.int64(3), num_agents=np.int32(2), absorbing=np.bool_(True))
    assert cfg == EnvConfig(split="val_unseen", budget=3, num_agents=2, absorbing=True)
    assert type(cfg.budget) is int and type(cfg.absorbing) is bool
    core = VectorCoopVLN(corridor_world, num_envs=np.int64(2), config=cfg, seed=np.uint8(1))
    core.reset(seed=np.int64(3))
    with pytest.raises(ConfigError, match="num_envs"):
        VectorCoopVLN(corridor_world, num_envs=True, config=cfg)


def test_world_seed_must_be_an_integer() -> None:
    from coopvln_env.worlds import world_from_flags

    with pytest.raises(ConfigError, match="world_seed"):
        world_from_flags(world="procedural", world_seed="abc")


# ----------------------------------------------------------------------------- reset and actions
RESET_CASES = {
    "episode_index-float": {"options": {"episode_index": 1.7}},
    "episode_index-below-one": {"options": {"episode_index": 0.9}},
    "episode_index-none": {"options": {"episode_index": None}},
    "episode_index-string": {"options": {"episode_index": "abc"}},
    "episode_index-nan": {"options": {"episode_index": float("nan")}},
    "episode_index-bool": {"options": {"episode_index": True}},
    "episode_index-out-of-range": {"options": {"episode_index": 99}},
    "options-string": {"options": "abc"},
    "seed-bool": {"seed": True},
    "seed-float": {"seed": 1.5},
    "seed-negative": {"seed": -1},
    "instr_id-unknown": {"options": {"instr_id": "nope_0"}},
}


@pytest.mark.parametrize("case", list(RESET_CASES), ids=list(RESET_CASES))
def test_bad_reset_is_a_config_error(case, corridor_world) -> None:
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    env = CoopVLNParallelEnv(corridor_world, split="val_unseen")
    with pytest.raises(ConfigError):
        env.reset(**RESET_CASES[case])
    env.reset(seed=np.int64(3), options={"episode_index": np.int64(1)})  # exact numpy values are fine


def test_core_reset_refuses_float_episode_indices(corridor_world) -> None:
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    core = VectorCoopVLN(corridor_world, num_envs=2, config=EnvConfig(split="val_unseen"))
    for bad in ([0.0, 1.0], [0, None], "01", [True, False]):
        with pytest.raises(ConfigError, match="episode"):
            core.reset(options={"episode_indices": bad})
    core.reset(options={"episode_indices": np.array([1, 0], dtype=np.int32)})


def _message_case(value):
    return lambda m: np.full(m, value)


ACTION_CASES = {
    "message-overflows-float32": lambda shape: np.full(shape, 1e39),
    "message-nan": lambda shape: np.full(shape, np.nan),
    "message-string": lambda shape: np.full(shape, "x"),
    "message-wrong-width": lambda shape: np.zeros((*shape[:-1], shape[-1] + 1)),
}


@pytest.mark.parametrize("case", list(ACTION_CASES), ids=list(ACTION_CASES))
def test_core_and_parallel_env_agree_on_messages(case, corridor_world) -> None:
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", msg_dim=4)
    env.reset(seed=0)
    message = ACTION_CASES[case]((1, 2, 4))
    batched = {"move": np.zeros((1, 2), int), "send": np.ones((1, 2), int), "message": message}
    with pytest.raises(ActionError):
        env.core.step(batched)
    env.reset(seed=0)
    per_agent = {a: {"move": 0, "send": 1, "message": message[0, i]} for i, a in enumerate(env.agents)}
    with pytest.raises(ActionError):
        env.step(per_agent)


def test_int_messages_and_finished_agents_agree(corridor_world) -> None:
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", msg_dim=4)
    env.reset(seed=0)
    ints = np.ones((1, 2, 4), dtype=np.int64)
    env.core.step({"move": np.zeros((1, 2), int), "send": np.ones((1, 2), int), "message": ints})
    env.reset(seed=0)
    env.step({a: {"move": 0, "send": 1, "message": ints[0, i]} for i, a in enumerate(env.agents)})
    # agent_0 stops; a NaN message for it afterwards is refused by both surfaces.
    stop = env.core.STOP
    env.step(
        {
            "agent_0": {"move": stop, "send": 0, "message": np.zeros(4)},
            "agent_1": {"move": 0, "send": 0, "message": np.zeros(4)},
        }
    )
    assert "agent_0" not in env.agents
    nan = np.full(4, np.nan)
    with pytest.raises(ActionError, match="agent_0"):
        env.step(
            {
                "agent_0": {"move": stop, "send": 0, "message": nan},
                "agent_1": {"move": 0, "send": 0, "message": np.zeros(4)},
            }
        )
    batch = {
        "move": np.array([[stop, 0]]),
        "send": np.zeros((1, 2), int),
        "message": np.stack([nan, np.zeros(4)])[None],
    }
    with pytest.raises(ActionError, match="agent_0"):
        env.core.step(batch)


@pytest.mark.parametrize("actions", [None, "x", 3, [1, 2]], ids=["none", "string", "int", "list"])
def test_actions_that_are_not_a_dict(actions, corridor_world) -> None:
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    env = CoopVLNParallelEnv(corridor_world, split="val_unseen")
    env.reset(seed=0)
    with pytest.raises(ActionError):
        env.step(actions)
    with pytest.raises(ActionError):
        env.core.step(actions)


def test_empty_evaluated_split_is_named(world_files, capsys) -> None:
    val_file(world_files).write_text("[]")
    argv = ["eval", "--policy", "stop", *world_args(*world_files), "--split", "val_unseen"]
    assert_cli_error(argv, capsys, "val_unseen", "no episodes")


# ----------------------------------------------------------------------------- runs and checkpoints
@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A finished tiny run (phases 1-3) on the tiny world, copied per test by ``run_copy``."""
    from agents.training import train
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config, tiny_train_config

    world = load_world(procedural_config=tiny_procedural_config())
    out = tmp_path_factory.mktemp("broken_run") / "run"
    return train(world, tiny_train_config(), out, progress=False)


@pytest.fixture
def run_copy(trained_run, tmp_path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(trained_run, dst)
    return dst


CHECKPOINT_BREAKS = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "zero-byte": lambda p: p.write_bytes(b""),
    "random-bytes": lambda p: p.write_bytes(os.urandom(4096)),
    "bit-flip": lambda p: p.write_bytes(_flip(p.read_bytes())),
    "directory": lambda p: (p.unlink(), p.mkdir()),
}


def _flip(data: bytes) -> bytes:
    i = len(data) * 2 // 3
    return data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :]


@pytest.mark.parametrize("case", list(CHECKPOINT_BREAKS), ids=list(CHECKPOINT_BREAKS))
def test_broken_checkpoint_is_named(case, run_copy) -> None:
    from agents.training.checkpoint import load_checkpoint

    path = run_copy / "checkpoints" / "phase3.pt"
    CHECKPOINT_BREAKS[case](path)
    with pytest.raises(RunDirectoryError, match="phase3.pt"):
        load_checkpoint(path)


def test_malformed_run_config_is_named(run_copy, capsys) -> None:
    (run_copy / "config.json").write_text("{not json")
    assert_cli_error(["eval", "--run", str(run_copy), "--policy", "learned"], capsys, "config.json")
    (run_copy / "config.json").write_text(json.dumps({"no_such_field": 1}))
    assert_cli_error(["eval", "--run", str(run_copy), "--policy", "learned"], capsys, "config.json")
    (run_copy / "config.json").write_text(json.dumps([1, 2]))
    assert_cli_error(["eval", "--run", str(run_copy), "--policy", "learned"], capsys, "config.json")


def test_eval_refuses_flags_the_run_ignores(run_copy, capsys) -> None:
    assert_cli_error(["eval", "--run", str(run_copy), "--num-agents", "3"], capsys, "--num-agents")


FLAG_CASES = {
    "phases-comma": (["--phases", ","], "--phases"),
    "phases-zero": (["--phases", "0"], "--phases"),
    "device-bogus": (["--device", "warp9"], "--device"),
}


@pytest.mark.parametrize("case", list(FLAG_CASES), ids=list(FLAG_CASES))
def test_bad_train_flags(case, tmp_path, capsys) -> None:
    flags, name = FLAG_CASES[case]
    assert_cli_error(["train", "--out", str(tmp_path / "run"), *flags], capsys, name)


def test_cuda_without_cuda(tmp_path, capsys) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    assert_cli_error(["train", "--out", str(tmp_path / "run"), "--device", "cuda"], capsys, "CUDA")


def test_out_is_a_regular_file(tmp_path, capsys) -> None:
    out = tmp_path / "file"
    out.write_text("x")
    assert_cli_error(["train", "--out", str(out)], capsys, "--out", "file")
    assert_cli_error(["eval", "--policy", "stop", "--out", str(out)], capsys, "--out")


def test_world_mismatch_found_before_generation(run_copy, capsys, monkeypatch) -> None:
    import coopvln_env.procedural as procedural

    def never(*args, **kwargs):
        raise AssertionError("a world was generated before the run directory was checked")

    monkeypatch.setattr(procedural, "ensure_procedural_world", never)
    assert_cli_error(
        ["train", "--out", str(run_copy), "--world-seed", "987654"], capsys, "world.json", "987654"
    )
    assert_cli_error(["train", "--out", str(run_copy), "--feature-dtype", "float16"], capsys, "float16")


# ----------------------------------------------------------------------------- every path argument
def _bad_paths(tmp_path: Path) -> dict[str, Path]:
    out = {"missing": tmp_path / "missing" / "nothing.json"}
    out["directory"] = tmp_path / "a_directory"
    out["directory"].mkdir()
    out["symlink-loop"] = symlink_loop(tmp_path / "loop.json")
    if UNREADABLE_TARGET.exists():
        out["unreadable"] = unreadable(tmp_path / "unreadable.json")
    return out


PATH_ARGUMENTS = [
    # (command, flag, kinds that are errors: a directory is right for a folder flag)
    (["data", "stats", "--world", "r2r"], "--connectivity", ("missing", "symlink-loop", "unreadable")),
    (["data", "stats", "--world", "r2r"], "--r2r", ("missing", "symlink-loop", "unreadable")),
    (["eval", "--policy", "stop"], "--connectivity", ("missing", "symlink-loop", "unreadable")),
    (["eval", "--policy", "stop"], "--r2r", ("missing", "symlink-loop", "unreadable")),
    (["eval", "--policy", "stop"], "--features", ("missing", "directory", "symlink-loop", "unreadable")),
    (["eval", "--policy", "stop"], "--out", ("symlink-loop", "unreadable")),
    (["eval", "--policy", "learned"], "--run", ("missing", "directory", "symlink-loop", "unreadable")),
    (["train", "--phases", "1"], "--connectivity", ("missing", "symlink-loop", "unreadable")),
    (["train", "--phases", "1"], "--r2r", ("missing", "symlink-loop", "unreadable")),
    (["train", "--phases", "1"], "--features", ("missing", "directory", "symlink-loop", "unreadable")),
    (["train", "--phases", "1"], "--out", ("symlink-loop", "unreadable")),
    (["score"], "--submission", ("missing", "directory", "symlink-loop", "unreadable")),
    (["score"], "--connectivity", ("missing", "symlink-loop", "unreadable")),
    (["score"], "--r2r", ("missing", "symlink-loop", "unreadable")),
    (["bench", "env", "--quick"], "--connectivity", ("missing", "symlink-loop", "unreadable")),
]


@pytest.mark.parametrize(
    "command,flag,kinds", PATH_ARGUMENTS, ids=[f"{' '.join(c[:2])} {f}" for c, f, _ in PATH_ARGUMENTS]
)
def test_every_path_argument(command, flag, kinds, world_files, tmp_path, capsys) -> None:
    conn, r2r, feats = world_files
    good = {"--connectivity": conn, "--r2r": r2r, "--features": feats}
    bad_paths = _bad_paths(tmp_path)
    for kind in kinds:
        if kind not in bad_paths:
            continue  # unreadable needs /proc/self/mem (see UNREADABLE_TARGET)
        argv = list(command)
        if command[0] != "data" and command[0] != "bench" and "--run" != flag:
            argv += ["--world", "r2r"]
        for name, value in good.items():
            if command[0] == "data" and name == "--features":
                continue
            if command[0] == "bench" and name == "--features":
                continue
            argv += [name, str(bad_paths[kind] if name == flag else value)]
        if flag == "--run":
            argv = list(command) + ["--run", str(bad_paths[kind])]
        if flag == "--submission":
            argv += ["--submission", str(bad_paths[kind])]
        elif command[0] == "score":
            argv += ["--submission", str(bad_paths["missing"])]
        if flag == "--out":
            argv += ["--out", str(bad_paths[kind])]
        code, err = run_cli(argv, capsys)
        assert code == 2, (kind, argv, err)
        assert err.startswith("coopvln: error:") and "Traceback" not in err, (kind, err)


def test_case_count() -> None:
    """The promise of issue 12: at least 60 generated broken-input cases."""
    count = len(FILE_CASES) + len(SUBMISSION_CASES) + len(CONFIG_CASES) + len(RESET_CASES) + len(ACTION_CASES)
    count += len(CHECKPOINT_BREAKS) + len(FLAG_CASES) + sum(len(k) for *_, k in PATH_ARGUMENTS)
    assert count >= 60, count
    assert sys.platform != "linux" or UNREADABLE_TARGET.exists()


def test_atomic_writes_use_the_users_file_mode(tmp_path) -> None:
    from coopvln_env.io import atomic_write_text

    old = os.umask(0o027)
    try:
        path = atomic_write_text(tmp_path / "result.json", "{}")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o640  # 0666 & ~umask, not mkstemp's 0600
