"""``coopvln bench env``: environment throughput, measured side by side in one run.

Each row reports agent-steps per second (an agent-step = one action of an agent that is still
acting), its ratio to the naive reference measured in the same run on the same world, and its
ratio to the memcpy bound: the rate at which this machine could merely copy the bytes of one
agent's observation (bytes per agent-step / memcpy bandwidth). Ratios, not absolute numbers,
are what carries over between machines.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

from coopvln_env.bench.naive import NaiveCoopVLN
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN

logger = logging.getLogger(__name__)


DATA_ENV = "COOPVLN_DATA"
"""Environment variable naming a data root with ``matterport/connectivity`` and ``r2r`` beneath it."""


def real_data_dirs(connectivity_dir=None, r2r_dir=None) -> tuple[Path, Path] | None:
    """The real-data directories to benchmark: the explicit ones, else those under ``$COOPVLN_DATA``.

    None when neither names existing directories (the bench then runs the procedural world only).
    """
    root = os.environ.get(DATA_ENV)
    if connectivity_dir is None and root:
        connectivity_dir = Path(root) / "matterport" / "connectivity"
    if r2r_dir is None and root:
        r2r_dir = Path(root) / "r2r"
    if connectivity_dir is None or r2r_dir is None:
        return None
    conn, r2r = Path(connectivity_dir), Path(r2r_dir)
    return (conn, r2r) if conn.is_dir() and r2r.is_dir() else None


BATCHES = (1, 64, 1024)
MODES = ("features", "indices")
DTYPES = ("float32", "float16")
WINDOWS = 4  # timing windows per row; the best counts


def _actions(
    rng: np.random.Generator, shape: tuple[int, int], k: int, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """Uniform samples of the whole move space (masked moves stay in place) and of the send bit."""
    return rng.integers(0, k + 1, size=(count, *shape)), rng.integers(0, 2, size=(count, *shape))


def _space_bytes(space) -> int:
    return sum(int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize for s in space.spaces.values())


def obs_bytes_per_agent(core: VectorCoopVLN) -> int:
    """Bytes an agent-step must move: its action read in (move, send, message) and its observation written out."""
    return _space_bytes(core.single_observation_space) + _space_bytes(core.single_action_space)


def memcpy_bandwidth(nbytes: int, min_time: float = 0.3) -> float:
    """Bytes per second of ``np.copyto`` on a buffer of ``nbytes`` (best of repeated runs)."""
    nbytes = max(int(nbytes), 1 << 16)
    src = np.ones(nbytes, dtype=np.uint8)
    dst = np.empty_like(src)
    np.copyto(dst, src)
    best, spent = np.inf, 0.0
    while spent < min_time:
        t = time.perf_counter()
        np.copyto(dst, src)
        dt = time.perf_counter() - t
        best, spent = min(best, dt), spent + dt
    return nbytes / best


def _time_vector(world, batch: int, mode: str, dtype: str, seconds: float) -> tuple[float, int]:
    cfg = EnvConfig(
        split="val_unseen" if "val_unseen" in world.splits else "train", obs_mode=mode, feature_dtype=dtype
    )
    core = VectorCoopVLN(world, num_envs=batch, config=cfg, seed=0)
    rng = np.random.default_rng(0)
    moves, sends = _actions(rng, (batch, core.num_agents), core.max_candidates, 64)
    msg = np.zeros((batch, core.num_agents, core.msg_dim), dtype=np.float32)
    core.reset(seed=0)
    for i in range(3):  # warm-up
        core.step({"move": moves[i], "send": sends[i], "message": msg})
    steps = 0

    def window(length: float) -> float:
        nonlocal steps
        done, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < length or done == 0:
            done += int(np.count_nonzero(core.active))
            core.step({"move": moves[steps % 64], "send": sends[steps % 64], "message": msg})
            steps += 1
        return done / (time.perf_counter() - t0)

    return best_of_windows(window, seconds), obs_bytes_per_agent(core)


def best_of_windows(window, seconds: float, count: int = WINDOWS) -> float:
    """The best rate over ``count`` windows: the same best-of rule as the memcpy yardstick, so that
    interruptions by other processes on a shared machine bias neither side."""
    return max(window(seconds / count) for _ in range(count))


def _time_parallel(world, mode: str, dtype: str, seconds: float) -> tuple[float, int]:
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    split = "val_unseen" if "val_unseen" in world.splits else "train"
    env = CoopVLNParallelEnv(world, split=split, obs_mode=mode, feature_dtype=dtype)
    return _drive_per_agent(env, seconds), obs_bytes_per_agent(env.core)


def _drive_per_agent(env, seconds: float) -> float:
    """Step a per-agent env (ours or the naive one) with pre-drawn actions; agent-steps per second."""
    rng = np.random.default_rng(0)
    agents = list(getattr(env, "possible_agents", None) or env.agents)
    k = env.config.max_candidates
    moves, sends = _actions(rng, (1, len(agents)), k, 4096)
    msg = np.zeros(env.config.msg_dim, dtype=np.float32)
    table = [
        {
            a: {"move": int(moves[i, 0, j]), "send": int(sends[i, 0, j]), "message": msg}
            for j, a in enumerate(agents)
        }
        for i in range(4096)
    ]
    naive = isinstance(env, NaiveCoopVLN)
    env.reset(seed=0)
    steps = 0

    def window(length: float) -> float:
        nonlocal steps
        done, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < length or done == 0:
            acts = table[steps % 4096]
            if naive:
                done += sum(not st["done"] for st in env.state.values())
                env.step(acts)
                if env.all_done:
                    env.reset()
            else:
                live = env.agents
                done += len(live)
                env.step({a: acts[a] for a in live})
                if not env.agents:
                    env.reset()
            steps += 1
        return done / (time.perf_counter() - t0)

    return best_of_windows(window, seconds)


def bench_world(world, label: str, seconds: float, batches=BATCHES) -> list[dict]:
    """All rows for one world: naive, ParallelEnv (batch 1) and the core at each batch."""
    split = "val_unseen" if "val_unseen" in world.splits else "train"
    naive_env = NaiveCoopVLN(world, EnvConfig(split=split))
    rows = []
    world_agents = len(naive_env.agents)
    naive_rate = _drive_per_agent(naive_env, seconds)
    ref_core = VectorCoopVLN(world, num_envs=1, config=EnvConfig(split=split))
    rows.append(
        {
            "world": label,
            "impl": "naive",
            "batch": 1,
            "mode": "features",
            "dtype": "float32",
            "agent_steps_per_s": naive_rate,
            "bytes_per_agent_step": obs_bytes_per_agent(ref_core),
        }
    )
    for mode in MODES:
        for dtype in DTYPES:
            rate, nbytes = _time_parallel(world, mode, dtype, seconds)
            rows.append(
                {
                    "world": label,
                    "impl": "parallel_env",
                    "batch": 1,
                    "mode": mode,
                    "dtype": dtype,
                    "agent_steps_per_s": rate,
                    "bytes_per_agent_step": nbytes,
                }
            )
            for b in batches:
                rate, nbytes = _time_vector(world, b, mode, dtype, seconds)
                rows.append(
                    {
                        "world": label,
                        "impl": "vector_core",
                        "batch": b,
                        "mode": mode,
                        "dtype": dtype,
                        "agent_steps_per_s": rate,
                        "bytes_per_agent_step": nbytes,
                    }
                )
    # The memcpy bound of each row: copying its observation bytes for one full batch of agents.
    for r in rows:
        nbytes = r["bytes_per_agent_step"] * r["batch"] * world_agents
        bw = memcpy_bandwidth(nbytes)
        r["memcpy_bytes_per_s"] = bw
        r["vs_naive"] = r["agent_steps_per_s"] / naive_rate
        r["vs_memcpy"] = r["agent_steps_per_s"] / (bw / r["bytes_per_agent_step"])
    return rows


def run_env_bench(quick: bool = False, connectivity_dir=None, r2r_dir=None) -> list[dict]:
    """Rows for the real val_unseen episodes (geometric features, see :func:`real_data_dirs`)
    and the procedural world."""
    from coopvln_env.worlds import load_world

    seconds = 0.15 if quick else 0.8
    rows: list[dict] = []
    dirs = real_data_dirs(connectivity_dir, r2r_dir)
    if dirs is not None:
        world = load_world(
            "r2r",
            connectivity_dir=dirs[0],
            r2r_dir=dirs[1],
            features="geometric",
            splits=["train", "val_unseen"],
        )
        rows += bench_world(world, "r2r_val_unseen_geometric", seconds)
    else:
        logger.warning(
            "no real data (pass --connectivity and --r2r, or set $%s): benchmarking the procedural world only",
            DATA_ENV,
        )
    rows += bench_world(load_world("procedural"), "procedural", seconds)
    return rows


def format_rows(rows: list[dict]) -> str:
    head = f"{'world':<26} {'impl':<13} {'batch':>5} {'mode':<9} {'dtype':<8} {'agent-steps/s':>14} {'vs naive':>9} {'vs memcpy':>10} {'B/agent-step':>13}"
    out = [head, "-" * len(head)]
    for r in rows:
        out.append(
            f"{r['world']:<26} {r['impl']:<13} {r['batch']:>5} {r['mode']:<9} {r['dtype']:<8} "
            f"{r['agent_steps_per_s']:>14,.0f} {r['vs_naive']:>8.2f}x {r['vs_memcpy']:>9.2f}x {r['bytes_per_agent_step']:>13,}"
        )
    return "\n".join(out)
