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


# ----------------------------------------------------------------------------- benchmark directories
# A finished tiny benchmark (the CLI's --quick training, one seed, one budget, 8 episodes), copied
# per case and broken in one place: every case is a named error with exit 2 before any work, or
# a correct result; nothing already saved is damaged.

BENCH_GRID = [
    "--quick",
    "--max-episodes",
    "8",
    "--seeds",
    "0",
    "--budgets",
    "1",
    "--policies",
    "learned,none",
    "--splits",
    "val_unseen",
    "--workers",
    "1",
]
LEARNED_CELL = "closed-loop__val_unseen__learned__B1__s0.npz"
NONE_CELL = "closed-loop__val_unseen__none__B1__s0.npz"


def bench_argv(out: Path, *extra: str, grid: list[str] | None = None) -> list[str]:
    return ["benchmark", *(BENCH_GRID if grid is None else grid), *extra, "--out", str(out)]


@pytest.fixture(scope="module")
def finished_bench(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("broken_bench") / "bench"
    assert main(bench_argv(root)) == 0
    return root


@pytest.fixture
def bench_copy(finished_bench, tmp_path) -> Path:
    dst = tmp_path / "bench"
    shutil.copytree(finished_bench, dst, symlinks=True)
    return dst


def _member_data_offset(npz: Path, member: str) -> tuple[int, int]:
    """(offset, size) of ``member``'s compressed bytes inside the zip ``npz``."""
    import zipfile

    with zipfile.ZipFile(npz) as z:
        info = z.getinfo(member)
    raw = npz.read_bytes()
    h = info.header_offset
    name_len = int.from_bytes(raw[h + 26 : h + 28], "little")
    extra_len = int.from_bytes(raw[h + 28 : h + 30], "little")
    return h + 30 + name_len + extra_len, info.compress_size


def _flip_member(member: str) -> Callable[[Path], object]:
    def flip(root: Path) -> None:
        cell = root / "cells" / LEARNED_CELL
        off, size = _member_data_offset(cell, member)
        data = bytearray(cell.read_bytes())
        data[off + size // 2] ^= 0xFF
        cell.write_bytes(bytes(data))

    return flip


def _cell_meta(change: Callable[[dict], object]) -> Callable[[Path], object]:
    def edit(root: Path) -> None:
        cell = root / "cells" / LEARNED_CELL
        with np.load(cell) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays["meta"]))
        change(meta)
        arrays["meta"] = np.array(json.dumps(meta))
        with cell.open("wb") as f:
            np.savez_compressed(f, **arrays)

    return edit


def _replace(name: str, make: Callable[[Path], object]) -> Callable[[Path], object]:
    def swap(root: Path) -> None:
        p = root / name
        shutil.rmtree(p) if p.is_dir() else p.unlink()
        make(p)

    return swap


BENCH_BREAKS: dict[str, tuple[Callable[[Path], object], tuple[str, ...], tuple[str, ...]]] = {
    # name: (break the copy, extra flags, what the message must name)
    "cell-holds-another-cell": (
        lambda r: shutil.copyfile(r / "cells" / NONE_CELL, r / "cells" / LEARNED_CELL),
        (),
        (LEARNED_CELL, NONE_CELL, "delete"),
    ),
    "cell-truncated": (
        lambda r: (r / "cells" / LEARNED_CELL).write_bytes((r / "cells" / LEARNED_CELL).read_bytes()[:100]),
        (),
        (LEARNED_CELL, "unreadable", "delete"),
    ),
    "cell-empty": (lambda r: (r / "cells" / LEARNED_CELL).write_bytes(b""), (), (LEARNED_CELL, "delete")),
    "cell-bit-flip-in-meta": (_flip_member("meta.npy"), (), (LEARNED_CELL, "delete")),
    "cell-bit-flip-in-arrays": (_flip_member("step_cosine.npy"), (), (LEARNED_CELL, "delete")),
    "cell-meta-without-key": (_cell_meta(lambda m: m.pop("key")), (), (LEARNED_CELL, "key", "delete")),
    "cell-meta-other-max-episodes": (
        _cell_meta(lambda m: m["settings"].update(max_episodes=10)),
        (),
        (LEARNED_CELL, "max_episodes", "delete"),
    ),
    "cell-without-settings-record": (
        _cell_meta(lambda m: m.pop("settings")),
        (),
        (LEARNED_CELL, "no settings"),
    ),
    "cell-is-a-directory": (_replace(f"cells/{LEARNED_CELL}", Path.mkdir), (), (LEARNED_CELL,)),
    "settings-truncated": (
        lambda r: (r / "benchmark.json").write_text((r / "benchmark.json").read_text()[:40]),
        (),
        ("benchmark.json", "delete it"),
    ),
    "settings-not-an-object": (
        lambda r: (r / "benchmark.json").write_text("[1, 2]"),
        (),
        ("benchmark.json", "JSON object"),
    ),
    "settings-identity-not-an-object": (
        lambda r: (r / "benchmark.json").write_text('{"identity": 3}'),
        (),
        ("benchmark.json", "settings record"),
    ),
    "settings-is-a-directory": (_replace("benchmark.json", Path.mkdir), (), ("benchmark.json",)),
    "results-csv-is-a-directory": (_replace("results.csv", Path.mkdir), (), ("results.csv", "directory")),
    "cells-is-a-file": (_replace("cells", Path.touch), (), ("cells", "not a directory")),
    "runs-is-a-file": (_replace("runs", Path.touch), (), ("runs", "not a directory")),
    "other-max-episodes-without-settings-file": (
        lambda r: (r / "benchmark.json").unlink(),
        ("--max-episodes", "6"),
        (LEARNED_CELL, "max_episodes: saved 8 != requested 6"),
    ),
    "full-training-on-quick-cells-without-settings-file": (
        lambda r: (r / "benchmark.json").unlink(),
        ("--full",),
        ("phase1_updates", "delete"),
    ),
    "full-training-on-quick-runs-without-settings-file-or-cells": (
        lambda r: ((r / "benchmark.json").unlink(), shutil.rmtree(r / "cells")),
        ("--full",),
        ("runs/seed0/phase1", "phase1_updates", "delete"),
    ),
    "run-config-missing": (
        lambda r: ((r / "benchmark.json").unlink(), (r / "runs/seed0/learned-B1/config.json").unlink()),
        (),
        ("learned-B1", "no config.json"),
    ),
    "run-config-corrupt": (
        lambda r: (r / "runs/seed0/phase1/config.json").write_text("{"),
        (),
        ("phase1/config.json", "delete"),
    ),
}


def _outputs_digest(root: Path) -> dict[str, str]:
    import hashlib

    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.is_symlink()
    }


@pytest.mark.parametrize("case", list(BENCH_BREAKS), ids=list(BENCH_BREAKS))
def test_broken_benchmark_directory_is_named(case, bench_copy, capsys, monkeypatch) -> None:
    from agents.benchmark import cells

    brk, extra, names = BENCH_BREAKS[case]
    brk(bench_copy)
    grid = BENCH_GRID
    if "--full" in extra:
        grid, extra = [g for g in BENCH_GRID if g != "--quick"], ()
    before = _outputs_digest(bench_copy)

    def no_evaluation(*a, **k):  # the error comes before any work (or, for arrays, instead of a row)
        raise AssertionError("a cell was evaluated")

    monkeypatch.setattr(cells, "evaluate_cell", no_evaluation)
    err = assert_cli_error(bench_argv(bench_copy, *extra, grid=grid), capsys, *names)
    assert "Traceback" not in err
    assert _outputs_digest(bench_copy) == before  # nothing saved was touched
    assert not list(bench_copy.rglob("*.tmp"))


def test_finished_benchmark_rerun_rewrites_nothing(bench_copy, capsys) -> None:
    stamps = {p: p.stat().st_mtime_ns for p in bench_copy.rglob("*") if p.is_file()}
    assert main(bench_argv(bench_copy)) == 0
    assert "reused 3" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in bench_copy.rglob("*") if p.is_file()} == stamps


# ----------------------------------------------------------------------------- mounts (root only)


def _mount(*args: str) -> bool:
    import subprocess

    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def _umount(path: Path) -> None:
    import subprocess

    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture
def read_only_view(tmp_path):
    """``read_only_view(src)``: a read-only bind mount of ``src`` (skips where mounting is refused)."""
    mounted: list[Path] = []

    def make(src: Path) -> Path:
        dst = tmp_path / f"ro{len(mounted)}"
        dst.mkdir()
        if not (_mount("--bind", str(src), str(dst)) and _mount("-o", "remount,ro,bind", str(dst))):
            _umount(dst)
            pytest.skip("cannot make a read-only bind mount here (needs root and mount)")
        mounted.append(dst)
        return dst

    yield make
    for d in mounted:
        _umount(d)


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 64 KiB tmpfs (skips where mounting is refused): a real full disk."""
    d = tmp_path / "tmpfs"
    d.mkdir()
    if not _mount("-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield d
    _umount(d)


def test_finished_benchmark_reports_from_a_read_only_mount(finished_bench, read_only_view, capsys) -> None:
    ro = read_only_view(finished_bench)
    before = _outputs_digest(finished_bench)
    assert main(bench_argv(ro)) == 0, capsys.readouterr().err
    assert "reused 3" in capsys.readouterr().out
    assert _outputs_digest(finished_bench) == before


@pytest.mark.parametrize("command", ["benchmark", "reproduce"])
def test_out_on_a_read_only_mount_is_named_before_any_work(command, tmp_path, read_only_view, capsys) -> None:
    src = tmp_path / "empty"
    src.mkdir()
    ro = read_only_view(src)
    argv = (
        bench_argv(ro / "bench")
        if command == "benchmark"
        else ["reproduce", "--quick", "--out", str(ro / "r")]
    )
    assert_cli_error(argv, capsys, "read-only", str(ro / ("bench" if command == "benchmark" else "r")))


@pytest.mark.parametrize("command", ["benchmark", "reproduce"])
@pytest.mark.parametrize("kind", ["file", "under-a-file", "symlink-loop", "read-only"])
def test_out_of_benchmark_and_reproduce(command, kind, tmp_path, capsys, monkeypatch) -> None:
    """--out at a file, under a file, at a symlink loop, or unwritable (EROFS simulated): a named
    error before any world is loaded or any run trained."""
    from agents.benchmark import benchmark, execute

    for module in (benchmark, execute):
        monkeypatch.setattr(module, "world_of", lambda spec: pytest.fail("work started"))
    f = tmp_path / "a-file"
    f.write_text("x")
    out = {
        "file": f,
        "under-a-file": f / "sub" / "dir",
        "symlink-loop": symlink_loop(tmp_path / "loop"),
        "read-only": tmp_path / "ro" / "bench",
    }[kind]
    if kind == "read-only":
        import errno
        import tempfile

        real = tempfile.mkstemp

        def refuse(*a, dir=None, **k):
            if dir is not None and str(tmp_path / "ro") in str(dir):
                raise OSError(errno.EROFS, "Read-only file system", str(dir))
            return real(*a, dir=dir, **k)

        monkeypatch.setattr(tempfile, "mkstemp", refuse)
    argv = bench_argv(out) if command == "benchmark" else ["reproduce", "--quick", "--out", str(out)]
    expected = {"file": "a-file", "under-a-file": "a-file", "symlink-loop": "loop", "read-only": "read-only"}
    assert_cli_error(argv, capsys, expected[kind])


# ----------------------------------------------------------------------------- full disks


def _enospc(*a, **k):
    import errno

    raise OSError(errno.ENOSPC, "No space left on device")


class _FullFile:
    """Wraps ``os.fdopen``'s file so that its writes fail with ENOSPC (a simulated full disk)."""

    def __init__(self, f):
        self._f = f

    def write(self, data):
        _enospc()

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


@pytest.fixture
def full_disk(monkeypatch):
    """Every file :mod:`coopvln_env.io` opens for writing refuses its writes with ENOSPC."""
    import coopvln_env.io as io_mod

    real = io_mod.os.fdopen
    monkeypatch.setattr(io_mod.os, "fdopen", lambda fd, *a, **k: _FullFile(real(fd, *a, **k)))


def test_atomic_write_on_a_full_disk_is_named_and_leaves_the_old_file(tmp_path, full_disk) -> None:
    from coopvln_env.errors import DiskFullError
    from coopvln_env.io import atomic_write_text

    target = tmp_path / "result.json"
    target.write_text("old")
    with pytest.raises(DiskFullError, match="result.json") as info:
        atomic_write_text(target, "new")
    assert info.value.errno == 28 and isinstance(info.value, OSError)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]  # no temp file left


def test_checkpoint_on_a_full_disk_is_named_and_keeps_the_saved_one(run_copy, full_disk) -> None:
    import hashlib

    from agents.training import TrainConfig
    from agents.training.checkpoint import load_checkpoint, save_checkpoint
    from coopvln_env.errors import DiskFullError

    ckpt = run_copy / "checkpoints" / "phase3.pt"
    digest = hashlib.sha256(ckpt.read_bytes()).hexdigest()
    config = TrainConfig.from_dict(json.loads((run_copy / "config.json").read_text()))
    with pytest.raises(DiskFullError, match="phase3.pt") as info:
        save_checkpoint(ckpt, {"phase": 3}, config, keep_previous=True)
    assert "unexpected pos" not in str(info.value)
    assert hashlib.sha256(ckpt.read_bytes()).hexdigest() == digest
    assert not list(ckpt.parent.glob("*.tmp")) and not list(ckpt.parent.glob("*.prev.pt"))
    load_checkpoint(ckpt)


def test_checkpoint_on_a_real_full_tmpfs(small_tmpfs) -> None:
    import torch

    from agents.training import TrainConfig
    from agents.training.checkpoint import save_checkpoint
    from coopvln_env.errors import DiskFullError

    with pytest.raises(DiskFullError, match="big.pt"):
        save_checkpoint(small_tmpfs / "big.pt", {"weights": torch.randn(64, 1024)}, TrainConfig())
    assert list(small_tmpfs.iterdir()) == []  # the temp file is gone: the disk is not left full


def test_convert_features_on_a_full_disk_keeps_the_old_pair(world_files, tmp_path, monkeypatch) -> None:
    import coopvln_env.io as io_mod
    from coopvln_env.errors import DiskFullError
    from coopvln_env.features import convert_features
    from coopvln_env.features.npy import keys_path

    *_, feats = world_files
    out = tmp_path / "feats.npy"
    convert_features(feats, out)
    old = (out.read_bytes(), keys_path(out).read_bytes())
    real = io_mod.os.fdopen
    opened = []

    def second_file_full(fd, *a, **k):  # the .npy fits; its key index does not
        opened.append(fd)
        f = real(fd, *a, **k)
        return _FullFile(f) if len(opened) == 2 else f

    monkeypatch.setattr(io_mod.os, "fdopen", second_file_full)
    with pytest.raises(DiskFullError, match="keys.txt"):
        convert_features(feats, out, dtype="float16")
    assert (out.read_bytes(), keys_path(out).read_bytes()) == old
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_convert_features_on_a_real_full_tmpfs(world_files, small_tmpfs, monkeypatch) -> None:
    from coopvln_env.errors import DiskFullError
    from coopvln_env.features import convert_features
    from coopvln_env.features.table import FeatureTable

    *_, feats = world_files
    real = FeatureTable.flat_rows
    monkeypatch.setattr(
        FeatureTable, "flat_rows", lambda self: np.resize(real(self), (4096, real(self).shape[1]))
    )
    with pytest.raises(DiskFullError, match="feats.npy"):
        convert_features(feats, small_tmpfs / "feats.npy")
    assert list(small_tmpfs.iterdir()) == []


def test_write_on_a_read_only_mount_is_named(tmp_path, read_only_view) -> None:
    from coopvln_env.errors import DiskFullError, OutputError
    from coopvln_env.io import atomic_write_text

    src = tmp_path / "src"
    src.mkdir()
    (src / "a.txt").write_text("old")
    ro = read_only_view(src)
    with pytest.raises(OutputError, match="read-only") as info:
        atomic_write_text(ro / "a.txt", "new")
    assert not isinstance(info.value, DiskFullError) and "a.txt" in str(info.value)
    assert (src / "a.txt").read_text() == "old"


@pytest.mark.parametrize("code", ["EROFS", "EACCES"])
def test_unwritable_targets_are_output_errors(code, tmp_path, monkeypatch) -> None:
    """Root ignores chmod, so EROFS / EACCES are simulated at the temp file's creation."""
    import errno
    import tempfile

    from coopvln_env.errors import OutputError
    from coopvln_env.io import atomic_write_text

    def refuse(*a, **k):
        raise OSError(getattr(errno, code), os.strerror(getattr(errno, code)))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(OutputError, match="out.json"):
        atomic_write_text(tmp_path / "out.json", "{}")


def test_benchmark_on_a_full_disk_is_named_and_keeps_its_cells(bench_copy, capsys, monkeypatch) -> None:
    (bench_copy / "cells" / LEARNED_CELL).unlink()
    keep = _outputs_digest(bench_copy / "cells")
    import coopvln_env.io as io_mod

    real = io_mod.os.fdopen
    monkeypatch.setattr(io_mod.os, "fdopen", lambda fd, *a, **k: _FullFile(real(fd, *a, **k)))
    err = assert_cli_error(bench_argv(bench_copy), capsys, "no space left", LEARNED_CELL)
    assert "Traceback" not in err
    assert _outputs_digest(bench_copy / "cells") == keep
    assert not list(bench_copy.rglob("*.tmp"))


# ----------------------------------------------------------------------------- budgets


def test_budget_above_the_documented_maximum_is_refused() -> None:
    from coopvln_env.core.config import MAX_BUDGET, EnvConfig

    assert EnvConfig(budget=MAX_BUDGET).budget == MAX_BUDGET
    for bad in (MAX_BUDGET + 1, 2**63, 10**30):
        with pytest.raises(ConfigError, match="MAX_BUDGET"):
            EnvConfig(budget=bad)


def _table_bytes(core) -> int:
    import dataclasses

    return sum(int(getattr(v, "nbytes", 0)) for v in dataclasses.asdict(core.lut).values())


def _huge_budget_cores(world, budgets):
    from coopvln_env.core.config import EnvConfig
    from coopvln_env.core.vector_env import VectorCoopVLN

    return {
        b: VectorCoopVLN(world, num_envs=2, config=EnvConfig(split="val_unseen", budget=b), seed=0)
        for b in budgets
    }


def test_a_budget_above_max_steps_costs_what_unlimited_costs_and_behaves_alike(corridor_world) -> None:
    """10**6 (a 4 MB table before the fix: harmless to try) against None; 10**9 and 2**31 - 1 in
    the subprocess test below, under a memory limit."""
    cores = _huge_budget_cores(corridor_world, (None, 3, 10**6))
    steps = cores[None].config.max_steps + getattr(cores[None].config, "talk_rounds", 0)
    # one float32 row per transmission count an episode can reach: a few hundred bytes
    assert _table_bytes(cores[10**6]) - _table_bytes(cores[None]) <= 4 * (steps + 1)
    for c in cores.values():
        c.reset(seed=3)
    act = {"move": np.zeros((2, 2), dtype=np.int64), "send": np.ones((2, 2), dtype=np.int64)}
    if "message" in cores[None].action_checker.fields:
        act["message"] = np.ones((2, 2, cores[None].msg_dim), dtype=np.float32)
    for _ in range(5):
        out = {b: c.step(act) for b, c in cores.items()}
        assert np.array_equal(out[10**6][4]["transmitted"], out[None][4]["transmitted"])
        for b in (3, 10**6):  # budget_left is (B - used) / B, as before: not clamped
            used = np.asarray(out[b][4]["transmissions_used"])
            expected = ((b - used) / b).astype(np.float32)
            assert np.array_equal(np.asarray(out[b][0]["budget_left"])[..., 0], expected)


HUGE_BUDGET_SCRIPT = """
import resource, sys
resource.setrlimit(resource.RLIMIT_DATA, (3 << 30, resource.RLIM_INFINITY))  # 10**9 would need 7.45 GiB
from pathlib import Path
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.worlds import load_world
conn, r2r, feats = sys.argv[1:4]
world = load_world("r2r", connectivity_dir=conn, r2r_dir=r2r, features=feats)
sizes = {}
for b in (None, 10**9, 2**31 - 1):
    core = VectorCoopVLN(world, num_envs=2, config=EnvConfig(split="val_unseen", budget=b), seed=0)
    core.reset(seed=0)
    sizes[b] = int(core.lut.budget_left.nbytes)
steps = core.config.max_steps + getattr(core.config, "talk_rounds", 0)
print(sizes[10**9] - sizes[None], sizes[2**31 - 1] - sizes[None], 4 * (steps + 1))
"""


def test_budgets_of_a_billion_cost_what_unlimited_costs(corridor_world_files) -> None:
    import subprocess

    conn, r2r, feats = corridor_world_files
    proc = subprocess.run(
        [sys.executable, "-c", HUGE_BUDGET_SCRIPT, str(conn), str(r2r), str(feats)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]  # a MemoryError: the table grows with the budget
    extra_1e9, extra_max, bound = map(int, proc.stdout.split())
    assert extra_1e9 <= bound and extra_max <= bound


# ----------------------------------------------------------------------------- ParallelEnv dtypes


@pytest.mark.parametrize(
    "bad",
    [np.ones(4, dtype=bool), np.array(["a"] * 4)],
    ids=["bool-beside-float", "string-beside-float"],
)
def test_per_agent_message_dtype_names_the_agent(bad, corridor_world) -> None:
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", msg_dim=4)
    env.reset(seed=0)
    actions = {
        "agent_0": {"move": 0, "send": 1, "message": np.zeros(4, dtype=np.float32)},
        "agent_1": {"move": 0, "send": 1, "message": bad},
    }
    with pytest.raises(ActionError, match="agent_1: action field 'message'"):
        env.step(actions)
    with pytest.raises(ActionError):  # the core refuses the same bool message batched
        env.core.step(
            {
                "move": np.zeros((1, 2), int),
                "send": np.ones((1, 2), int),
                "message": np.stack([np.zeros(4, bool), np.ones(4, bool)])[None],
            }
        )


def test_plots_of_a_grid_without_curves_warn_nothing(tmp_path) -> None:
    import warnings

    from agents.benchmark import plots

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plots.plot_firing_by_step({}, "val_unseen", tmp_path / "a.png")
        plots.plot_sr_vs_budget([], "val_unseen", tmp_path / "b.png")
        plots.plot_delta_by_step({}, "val_unseen", 3, tmp_path / "c.png")
    assert (tmp_path / "a.png").stat().st_size > 0


def test_an_unusable_world_cache_falls_back_to_no_cache_with_one_warning(tmp_path, monkeypatch, caplog):
    """$COOPVLN_CACHE naming a file: the world is generated without a cache, with one warning."""
    import logging

    from coopvln_env.procedural import ProceduralConfig, ensure_procedural_world
    from tests.helpers import tiny_procedural_config

    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    monkeypatch.setenv("COOPVLN_CACHE", str(blocker))
    cfg = ProceduralConfig(**{**tiny_procedural_config().to_dict(), "seed": 5150})
    with caplog.at_level(logging.WARNING, logger="coopvln_env.procedural.writer"):
        first = ensure_procedural_world(cfg)
        again = ensure_procedural_world(cfg)
    assert first == again and (first / "world.json").is_file()
    assert blocker.read_text() == "x"  # nothing written over the file
    warnings = [r for r in caplog.records if "cannot use the procedural world cache" in r.getMessage()]
    assert len(warnings) == 1
