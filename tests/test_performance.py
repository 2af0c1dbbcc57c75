"""Issue 10: one shared (memory-mapped) feature table, reused observation buffers, float16 end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coopvln_env.core import EnvConfig, VectorCoopVLN
from coopvln_env.core.vector_env import flat_feature_table
from coopvln_env.errors import DataError
from coopvln_env.features import convert_features, load_features
from coopvln_env.features.npy import keys_path, write_npy_features
from coopvln_env.worlds import load_world
from tests.helpers import TINY_MSG_DIM, tiny_procedural_config


def _rollout(core: VectorCoopVLN, steps: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Copies of every observation of ``steps`` seeded random steps."""
    rng = np.random.default_rng(seed)
    obs, _ = core.reset(seed=seed)
    out = [{k: np.array(v) for k, v in obs.items()}]
    b = (core.num_envs, core.num_agents)
    for _ in range(steps):
        act = {
            "move": rng.integers(0, core.max_candidates + 1, size=b),
            "send": rng.integers(0, 2, size=b),
            "message": rng.standard_normal(b + (core.msg_dim,)).astype(np.float32),
        }
        obs, *_ = core.step(act)
        out.append({k: np.array(v) for k, v in obs.items()})
    return out


def _same(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for t, (x, y) in enumerate(zip(a, b)):
        assert x.keys() == y.keys()
        for k in x:
            assert x[k].dtype == y[k].dtype and np.array_equal(x[k], y[k]), (t, k)


@pytest.fixture(scope="module")
def npy_world(tiny_world, tmp_path_factory):
    """The tiny world with its features written to, and mapped from, the .npy format."""
    path = write_npy_features(tiny_world.features, tmp_path_factory.mktemp("npy") / "feats.npy")
    return load_world(procedural_config=tiny_procedural_config(), features=path)


def test_memmapped_table_is_a_view_and_gives_the_same_observations(tiny_world, npy_world) -> None:
    flat = flat_feature_table(npy_world, "float32")
    assert isinstance(flat.base, np.memmap) or isinstance(flat, np.memmap) or _maps(flat)
    assert not flat.flags.writeable
    assert np.array_equal(flat, flat_feature_table(tiny_world, "float32"))
    for mode in ("features", "indices"):
        cfg = EnvConfig(split="train", obs_mode=mode, include_panorama=True)
        _same(
            _rollout(VectorCoopVLN(tiny_world, 4, cfg, seed=1), 30),
            _rollout(VectorCoopVLN(npy_world, 4, cfg, seed=1), 30),
        )


def _maps(a: np.ndarray) -> bool:
    while a is not None and not isinstance(a, np.memmap):
        a = a.base if isinstance(a.base, np.ndarray) else None
    return a is not None


def test_one_table_per_process(tiny_world) -> None:
    """Cores of the world's dtype read the world's own table: no copy per core, none per process."""
    own = tiny_world.features.flat_rows()
    cores = [VectorCoopVLN(tiny_world, 2, EnvConfig(split=s), seed=0) for s in ("train", "val_unseen")]
    for c in cores:
        assert np.shares_memory(c.feature_table, own)
    assert np.shares_memory(tiny_world.features.data, own)


def _tsv_and_hdf5(tmp_path: Path):
    from tests.test_features import make_rows, vp, write_hdf5, write_tsv

    keys = [("scanB", vp(i)) for i in range(3)] + [("scanA", vp(7))]
    rows = make_rows(keys, 8)
    return keys, rows, write_tsv(tmp_path / "f.tsv", rows), write_hdf5(tmp_path / "f.hdf5", rows)


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_convert_features_round_trips_tsv_and_hdf5(tmp_path: Path, dtype: str) -> None:
    pytest.importorskip("h5py")
    keys, rows, tsv, h5 = _tsv_and_hdf5(tmp_path)
    for src in (tsv, h5):
        out = tmp_path / f"{src.suffix[1:]}.npy"
        convert_features(src, out, dtype=dtype)
        assert keys_path(out).is_file()
        flat = np.load(out, mmap_mode="r")
        assert flat.shape == (len(keys) * 36 + 1, 8) and flat.dtype == np.dtype(dtype)
        assert not flat[-1].any()
        # Any subset of the keys, in any order, reads back what the source holds.
        wanted = [keys[3], keys[0]]
        table = load_features(out, wanted, dtype=dtype)
        again = load_features(src, wanted, dtype=dtype)
        for key in wanted:
            assert np.array_equal(table.get(*key), again.get(*key))
            np.testing.assert_allclose(table.get(*key), rows[key], rtol=1e-3 if dtype == "float16" else 0)


def test_npy_reader_names_missing_keys_and_index(tmp_path: Path, tiny_world) -> None:
    out = write_npy_features(tiny_world.features, tmp_path / "feats.npy")
    with pytest.raises(DataError, match="no features"):
        load_features(out, [("nowhere", "vp")])
    keys_path(out).unlink()
    with pytest.raises(DataError, match="key index"):
        load_features(out, tiny_world.features.keys[:1])


@pytest.mark.parametrize("mode", ["features", "indices"])
def test_observation_buffers_are_bit_identical_to_fresh_arrays(tiny_world, mode) -> None:
    cfg = EnvConfig(split="train", obs_mode=mode, include_panorama=True, angle_feat_size=8)
    reused = VectorCoopVLN(tiny_world, 5, cfg, seed=3)
    fresh = VectorCoopVLN(tiny_world, 5, cfg, seed=3)
    fresh.reuse_observations = False
    _same(_rollout(reused, 60, seed=2), _rollout(fresh, 60, seed=2))


def test_observation_is_valid_until_the_next_step(tiny_world) -> None:
    """Documented: the reused arrays are refilled at every step (Gymnasium's vector-env rule)."""
    core = VectorCoopVLN(tiny_world, 3, EnvConfig(split="train"), seed=0)
    obs0, _ = core.reset(seed=0)
    kept = obs0["candidates"]
    snapshot = kept.copy()
    act = {"move": np.zeros((3, 2), np.int64), "send": np.zeros((3, 2), np.int64)}
    act["message"] = np.zeros((3, 2, core.msg_dim), np.float32)
    obs1, *_ = core.step(act)
    assert obs1["candidates"] is kept  # the same array, now holding step 1
    assert np.array_equal(kept, obs1["candidates"])
    # The step changed what the reused array holds (else this test could not see the reuse).
    assert not np.array_equal(snapshot, kept), "step 1 left every candidate row as at reset"
    # The ParallelEnv hands out fresh arrays: PettingZoo callers own their observations.
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    env = CoopVLNParallelEnv(tiny_world, split="train")
    o0, _ = env.reset(seed=0)
    before = {a: o["candidates"].copy() for a, o in o0.items()}
    env.step({a: env.action_space(a).sample() for a in env.agents})
    for a in before:
        assert np.array_equal(o0[a]["candidates"], before[a])


def test_float16_end_to_end_gives_the_moves_of_float32(tiny_world) -> None:
    torch = pytest.importorskip("torch")
    from agents.agent import CoopAgent
    from tests.helpers import tiny_backbone

    half = load_world(procedural_config=tiny_procedural_config(), feature_dtype="float16")
    moves = {}
    for name, world in (("float32", tiny_world), ("float16", half)):
        core = VectorCoopVLN(
            world, 4, EnvConfig(split="train", obs_mode="indices", msg_dim=TINY_MSG_DIM), seed=0
        )
        torch.manual_seed(0)
        agent = CoopAgent(tiny_backbone(world), feature_table=flat_feature_table(world, world.features.dtype))
        assert agent.feature_table.dtype == (torch.float16 if name == "float16" else torch.float32)
        obs, info = core.reset(seed=0)
        agent.observe(info)
        seq = []
        for _ in range(10):
            act = agent.act(obs)
            seq.append(act["move"].copy())
            obs, _, _, _, info = core.step(act)
            agent.observe(info)
        moves[name] = np.stack(seq)
    agree = (moves["float32"] == moves["float16"]).mean()
    assert agree >= 0.95, agree


def test_cli_convert_features_errors_name_the_file(tmp_path: Path, capsys) -> None:
    from agents.cli import main

    bad = tmp_path / "broken.tsv"
    bad.write_text("only\ttwo\n")
    assert main(["data", "convert-features", str(bad), "--out", str(tmp_path / "o.npy")]) == 2
    assert "broken.tsv" in capsys.readouterr().err
    missing = tmp_path / "missing.h5"
    assert main(["data", "convert-features", str(missing), "--out", str(tmp_path / "o.npy")]) == 2
    assert "missing.h5" in capsys.readouterr().err
    wrong = tmp_path / "feats.txt"
    wrong.write_text("x")
    assert main(["data", "convert-features", str(wrong), "--out", str(tmp_path / "o.npy")]) == 2
    assert "feats.txt" in capsys.readouterr().err


def test_bench_table_shows_rows_without_a_naive_figure():
    """Real-width rows have no naive reference (vs_naive None): the text table shows '-' there."""
    from coopvln_env.bench.env_bench import format_rows

    row = {
        "world": "r2r",
        "impl": "VectorCoopVLN",
        "batch": 256,
        "mode": "features",
        "dtype": "float32",
        "agent_steps_per_s": 2.5e6,
        "vs_naive": None,
        "vs_memcpy": 0.81,
        "bytes_per_agent_step": 9000,
    }
    line = format_rows([row]).splitlines()[-1]
    assert "2,500,000" in line and "0.81x" in line and " - " in line


# ---------------------------------------------------------------- rows read, not mapped (issue 10)
def test_npy_row_file_reads_the_mapped_rows(npy_world) -> None:
    import pickle

    reader = npy_world.features.row_file
    flat = flat_feature_table(npy_world, "float32")
    assert reader is not None and reader.shape == flat.shape and reader.dtype == flat.dtype
    rng = np.random.default_rng(0)
    for rows in (
        rng.integers(0, len(flat), size=(7, 15)),  # repeats
        rng.permutation(len(flat))[:9],  # distinct, unsorted
        np.array([len(flat) - 1, -1, 0, 0]),  # the padding row, a negative index
        np.zeros((0, 15), dtype=np.int64),
    ):
        got = reader.take(rows)
        assert got.dtype == flat.dtype and np.array_equal(got, flat[rows])
    assert np.array_equal(pickle.loads(pickle.dumps(reader)).take(rows[:3]), flat[rows[:3]])
    with pytest.raises(IndexError):
        reader.take(np.array([len(flat)]))
    # A cast copy is not the file's table: no reader then.
    path = Path(npy_world.features.source)
    assert load_features(path, npy_world.features.keys[:2], dtype="float16").row_file is None


def test_trainer_agent_reads_rows_from_the_file_with_the_same_numbers(tiny_world, npy_world) -> None:
    """The trainer's agent gathers rows of a .npy table with reads, not through the mapping
    (mapped pages stay in the RSS), and acts exactly as on the in-memory table."""
    import torch

    from agents.agent import CoopAgent
    from agents.training import TrainConfig
    from agents.training.run import (
        agent_feature_rows,
        build_backbone,
        feature_rows,
        make_core,
        resolve_model_config,
    )
    from coopvln_env.features.npy import NpyRowFile

    assert isinstance(agent_feature_rows(npy_world), NpyRowFile)
    assert isinstance(agent_feature_rows(tiny_world), np.ndarray)
    cfg = TrainConfig.quick(num_envs=3)
    outs = []
    for world, rows in ((tiny_world, feature_rows(tiny_world)), (npy_world, agent_feature_rows(npy_world))):
        torch.manual_seed(0)
        backbone = build_backbone(resolve_model_config(world, cfg), world)
        agent = CoopAgent(backbone, feature_table=rows, greedy=False, seed=1)
        assert isinstance(agent.feature_table, torch.Tensor) == (world is tiny_world)  # else a reader
        core = make_core(world, cfg, "train", 0)
        obs, _ = core.reset(options={"episode_indices": np.arange(3)})
        agent.reset(None)
        logits = []
        for _ in range(4):
            torch.manual_seed(1)
            result = agent.forward(obs)
            logits.append(result.output.logits.detach().clone())
            moves = agent.choose_moves(result)
            agent.advance(result, moves, torch.zeros_like(moves))
            msg = result.output.outgoing.detach().numpy().reshape(3, 2, -1)
            act = {"move": moves.numpy().reshape(3, 2), "send": np.zeros((3, 2), np.int64), "message": msg}
            obs, *_ = core.step(act)
        outs.append(torch.stack(logits))
    assert torch.equal(outs[0], outs[1])


def test_memory_rows_report_anon_and_file_shares() -> None:
    from coopvln_env.bench.memory import memory_rows

    rows = memory_rows(quick=True, train=False)
    assert [r["what"] for r in rows] == ["world", "cores"]
    for r in rows:
        assert r["peak_rss_bytes"] >= r["table_bytes"] * 0.9  # every page of the table touched
        assert r["peak_rss_file_bytes"] > 0 and r["peak_rss_anon_bytes"] > 0
