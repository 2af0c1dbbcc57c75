"""Soak: run the core and the ParallelEnv for a long time and report whether memory stays flat.

    python -m coopvln_env.bench.soak [--core-steps 1000000] [--parallel-steps 100000] [--json]

Counts are agent-steps. The resident set size is sampled as the run goes; the report gives the
least-squares slope of RSS against agent-steps over the second half of each run (the first half
includes warm-up allocations), in MiB per million agent-steps. A leak of one small array per step
shows as a slope of tens of MiB; a flat run is within noise of zero. Not a timed test: it takes
minutes, and is run by hand before a release (docs/reliability.md keeps the last figures).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

SAMPLES = 200


def rss_mib() -> float:
    """Current resident set size (Linux ``/proc``), else the peak from ``getrusage``."""
    statm = Path("/proc/self/statm")
    if statm.exists():
        pages = int(statm.read_text().split()[1])
        return pages * resource.getpagesize() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _measure(name: str, total: int, per_call: int, call: Callable[[], None]) -> dict:
    calls = max(1, total // per_call)
    every = max(1, calls // SAMPLES)
    steps, rss = [], []
    t0 = time.perf_counter()
    for i in range(calls):
        call()
        if i % every == 0 or i == calls - 1:
            steps.append((i + 1) * per_call)
            rss.append(rss_mib())
    seconds = time.perf_counter() - t0
    x, y = np.asarray(steps[len(steps) // 2 :], float), np.asarray(rss[len(rss) // 2 :])
    slope = float(np.polyfit(x / 1e6, y, 1)[0]) if len(x) > 1 else 0.0
    return {
        "surface": name,
        "agent_steps": calls * per_call,
        "seconds": round(seconds, 1),
        "rss_start_mib": round(rss[0], 1),
        "rss_end_mib": round(rss[-1], 1),
        "rss_max_mib": round(max(rss), 1),
        "slope_mib_per_million_agent_steps": round(slope, 3),
    }


def soak_core(world, agent_steps: int, num_envs: int = 64, seed: int = 0) -> dict:
    """The vectorized core with autoreset, random legal moves, sends and messages."""
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    core = VectorCoopVLN(world, num_envs=num_envs, config=EnvConfig(budget=3, msg_dim=16), seed=seed)
    obs, _ = core.reset(seed=seed)
    rng = np.random.default_rng(seed)
    shape = (num_envs, core.num_agents)
    state = {"obs": obs}

    def step() -> None:
        mask = state["obs"]["move_mask"].astype(bool)
        scores = np.where(mask, rng.random(mask.shape), -1.0)
        action = {
            "move": scores.argmax(axis=-1),
            "send": rng.integers(0, 2, shape),
            "message": rng.standard_normal((*shape, 16), dtype=np.float32),
        }
        state["obs"] = core.step(action)[0]

    return _measure("VectorCoopVLN", agent_steps, num_envs * core.num_agents, step)


def soak_parallel(world, agent_steps: int, seed: int = 0) -> dict:
    """The PettingZoo ParallelEnv, reset whenever every agent has finished."""
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    env = CoopVLNParallelEnv(world, budget=3, msg_dim=16)
    rng = np.random.default_rng(seed)
    state = {"obs": env.reset(seed=seed)[0]}

    def step() -> None:
        if not env.agents:
            state["obs"] = env.reset()[0]
        actions = {}
        for a in env.agents:
            legal = np.flatnonzero(state["obs"][a]["move_mask"])
            actions[a] = {
                "move": int(rng.choice(legal)),
                "send": int(rng.integers(0, 2)),
                "message": rng.standard_normal(16, dtype=np.float32),
            }
        state["obs"] = env.step(actions)[0]

    return _measure("CoopVLNParallelEnv", agent_steps, env.num_agents, step)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coopvln_env.bench.soak", description=__doc__.split("\n")[0])
    p.add_argument("--core-steps", type=int, default=1_000_000, help="agent-steps of the core")
    p.add_argument("--parallel-steps", type=int, default=100_000, help="agent-steps of the ParallelEnv")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    from coopvln_env.worlds import load_world

    world = load_world("procedural")
    rows = [soak_core(world, args.core_steps), soak_parallel(world, args.parallel_steps)]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(
                f"{r['surface']:<20} {r['agent_steps']:>9} agent-steps {r['seconds']:>7.1f} s  "
                f"RSS {r['rss_start_mib']:.1f} -> {r['rss_end_mib']:.1f} MiB (max {r['rss_max_mib']:.1f})  "
                f"slope {r['slope_mib_per_million_agent_steps']:+.3f} MiB / M agent-steps"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
