"""``coopvln bench env``: environment throughput, measured side by side in one run.

Each row reports agent-steps per second (an agent-step = one action of an agent that is still
acting), its ratio to the naive reference measured in the same run on the same world, and its
ratio to the memcpy bound: the rate at which this machine could merely copy the bytes of one
agent's observation (bytes per agent-step / memcpy bandwidth). Ratios, not absolute numbers,
are what carries over between machines.

Timing is in CPU time (``time.process_time``), in rounds that alternate an env window with a
memcpy window of the same row's bytes, so that another process on a shared host slows both sides
of a ratio alike; rows report the best and the median over the rounds. The ParallelEnv rows also
carry ``vs_naive_paired``, the median (and ``vs_naive_paired_range`` the spread) of ratios timed
in alternating naive / ParallelEnv windows, which one slow naive window cannot inflate. ``--real-widths`` adds
rows at ResNet/CLIP widths (synthetic D = 512, 768, 2048 tables on the real graph when real data
is given), ``--memory`` the peak RSS of a world, of its cores and of a training process, each
measured in its own subprocess as a multiple of the feature table. ``--device DEV`` adds the
device-resident torch core (:mod:`coopvln_env.core.torch_core`) on DEV in indices mode, beside the
numpy core at the same batch, both in wall-clock time (a GPU's work is not CPU time); torch is
imported only then, so ``import coopvln_env.bench`` stays torch-free.
"""

from __future__ import annotations

import logging
import re
import time

import numpy as np

from coopvln_env.bench.naive import NaiveCoopVLN
from coopvln_env.core.config import EnvConfig
from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.data.locations import CHECKOUT_DATA, DATA_ENV, real_data_dirs  # noqa: F401  (re-exported)

logger = logging.getLogger(__name__)


BATCHES = (1, 64, 1024)
MODES = ("features", "indices")
DTYPES = ("float32", "float16")
ROUNDS = 5  # env / memcpy rounds per row: best and median
REAL_WIDTHS = ((512, 1024), (768, 1024), (2048, 256))  # (D, E) of the real-width rows
DEVICE_BATCH = {"cpu": 1024, "cuda": 65536}  # default E of the device-core rows, per device type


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


def paired_rounds(step, copy_bytes: int, seconds: float, rounds: int = ROUNDS) -> dict:
    """CPU-time rounds of ``step()`` (returns (agent-steps, slots) it did), each followed by a memcpy
    window of ``copy_bytes``: per round the env's rates and the memcpy bandwidth beside them."""
    src = np.ones(max(int(copy_bytes), 1 << 16), dtype=np.uint8)
    dst = np.empty_like(src)
    np.copyto(dst, src)
    out: dict[str, list[float]] = {"agent": [], "slot": [], "bw": []}
    for _ in range(rounds):
        agents = slots = 0
        t0 = time.process_time()
        while (dt := time.process_time() - t0) < seconds / rounds or agents == 0:
            a, sl = step()
            agents, slots = agents + a, slots + sl
        out["agent"].append(agents / dt)
        out["slot"].append(slots / dt)
        copies, t0 = 0, time.process_time()
        while (ct := time.process_time() - t0) < seconds / (2 * rounds) or copies == 0:
            np.copyto(dst, src)
            copies += 1
        out["bw"].append(copies * src.size / ct)
    return out


PAIRED_ROUNDS = 8  # alternating naive / ParallelEnv windows per paired ratio


def paired_ratios(reference, step, seconds: float, rounds: int = PAIRED_ROUNDS) -> list[float]:
    """Per-round ratios of ``step``'s agent-step rate to ``reference``'s, the two timed in
    alternating CPU-time windows (reference, step, reference, ...): a slow window on a shared host
    then moves one ratio, not every row's ``vs_naive`` (which divides by one naive measurement)."""

    def rate(f) -> float:
        agents, t0 = 0, time.process_time()
        while (dt := time.process_time() - t0) < seconds / (2 * rounds) or agents == 0:
            agents += f()[0]
        return agents / dt

    return [rate(step) / rate(reference) for _ in range(rounds)]


def _row_rates(rounds: dict, nbytes: int) -> dict:
    """Best and median rates, and their paired memcpy ratios (best: min CPU time on both sides)."""
    bw_best = max(rounds["bw"])
    paired = [a * nbytes / bw for a, bw in zip(rounds["agent"], rounds["bw"])]
    return {
        "agent_steps_per_s": max(rounds["agent"]),
        "agent_steps_per_s_median": float(np.median(rounds["agent"])),
        "slot_steps_per_s": max(rounds["slot"]),
        "memcpy_bytes_per_s": bw_best,
        "vs_memcpy": max(rounds["agent"]) * nbytes / bw_best,
        "vs_memcpy_median": float(np.median(paired)),
        "slot_vs_memcpy": max(rounds["slot"]) * nbytes / bw_best,
    }


def _core_stepper(core: VectorCoopVLN):
    """A ``step()`` for :func:`paired_rounds`: pre-drawn uniform actions, (acting agents, slots)."""
    batch = core.num_envs
    rng = np.random.default_rng(0)
    moves, sends = _actions(rng, (batch, core.num_agents), core.max_candidates, 64)
    msg = np.zeros((batch, core.num_agents, core.msg_dim), dtype=np.float32)
    core.reset(seed=0)
    for i in range(3):  # warm-up
        core.step({"move": moves[i], "send": sends[i], "message": msg})
    count = [0]
    slots = batch * core.num_agents

    def step() -> tuple[int, int]:
        i = count[0] = count[0] + 1
        done = int(np.count_nonzero(core.active))
        core.step({"move": moves[i % 64], "send": sends[i % 64], "message": msg})
        return done, slots

    return step


def _time_vector(world, batch: int, mode: str, dtype: str, seconds: float) -> tuple[dict, int]:
    cfg = EnvConfig(
        split="val_unseen" if "val_unseen" in world.splits else "train", obs_mode=mode, feature_dtype=dtype
    )
    core = VectorCoopVLN(world, num_envs=batch, config=cfg, seed=0)
    nbytes = obs_bytes_per_agent(core)
    rounds = paired_rounds(_core_stepper(core), nbytes * batch * core.num_agents, seconds)
    return _row_rates(rounds, nbytes), nbytes


def _time_parallel(world, mode: str, dtype: str, seconds: float) -> tuple[dict, int, object]:
    """The ParallelEnv's row rates and bytes, and the env (for the paired ratio to the naive env)."""
    from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

    split = "val_unseen" if "val_unseen" in world.splits else "train"
    env = CoopVLNParallelEnv(world, split=split, obs_mode=mode, feature_dtype=dtype)
    nbytes = obs_bytes_per_agent(env.core)
    rounds = paired_rounds(_drive_per_agent(env), nbytes * env.core.num_agents, seconds)
    return _row_rates(rounds, nbytes), nbytes, env


def _drive_per_agent(env):
    """A ``step()`` for :func:`paired_rounds` over a per-agent env (ours or the naive one)."""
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
    count = [0]

    def step() -> tuple[int, int]:
        acts = table[count[0] % 4096]
        count[0] += 1
        if naive:
            done = sum(not st["done"] for st in env.state.values())
            env.step(acts)
            if env.all_done:
                env.reset()
            return done, len(agents)
        live = env.agents
        env.step({a: acts[a] for a in live})
        if not env.agents:
            env.reset()
        return len(live), len(agents)

    return step


def bench_world(world, label: str, seconds: float, batches=BATCHES) -> list[dict]:
    """All rows for one world: naive, ParallelEnv (batch 1) and the core at each batch."""
    split = "val_unseen" if "val_unseen" in world.splits else "train"
    naive_env = NaiveCoopVLN(world, EnvConfig(split=split))
    ref_core = VectorCoopVLN(world, num_envs=1, config=EnvConfig(split=split))
    nbytes = obs_bytes_per_agent(ref_core)
    naive = _row_rates(
        paired_rounds(_drive_per_agent(naive_env), nbytes * ref_core.num_agents, seconds), nbytes
    )
    rows = [_row(label, "naive", 1, "features", "float32", naive, nbytes)]
    for mode in MODES:
        for dtype in DTYPES:
            rates, nb, env = _time_parallel(world, mode, dtype, seconds)
            row = _row(label, "parallel_env", 1, mode, dtype, rates, nb)
            ratios = paired_ratios(_drive_per_agent(naive_env), _drive_per_agent(env), seconds)
            row["vs_naive_paired"] = float(np.median(ratios))
            row["vs_naive_paired_range"] = [min(ratios), max(ratios)]
            rows.append(row)
            for b in batches:
                rates, nb = _time_vector(world, b, mode, dtype, seconds)
                rows.append(_row(label, "vector_core", b, mode, dtype, rates, nb))
    for r in rows:
        r["vs_naive"] = r["agent_steps_per_s"] / naive["agent_steps_per_s"]
    return rows


def _row(world: str, impl: str, batch: int, mode: str, dtype: str, rates: dict, nbytes: int) -> dict:
    return {
        "world": world,
        "impl": impl,
        "batch": batch,
        "mode": mode,
        "dtype": dtype,
        **rates,
        "bytes_per_agent_step": nbytes,
        "vs_naive": None,
    }


def wall_rounds(step, seconds: float, sync=None, rounds: int = ROUNDS) -> dict:
    """Wall-clock rounds of ``step()`` (returns the acting agents it stepped, a number or a device
    tensor, summed only after ``sync()`` at the end of each round): best and median rates."""
    rates, slot_rates = [], []
    for _ in range(rounds):
        if sync is not None:
            sync()
        agents, calls, t0 = 0, 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds / rounds or calls == 0:
            agents, calls = agents + step(), calls + 1
        if sync is not None:
            sync()
        dt = time.perf_counter() - t0
        rates.append(float(agents) / dt)
        slot_rates.append(calls / dt)
    return {
        "agent_steps_per_s": max(rates),
        "agent_steps_per_s_median": float(np.median(rates)),
        "steps_per_s": max(slot_rates),
    }


def _numpy_wall_rates(world, cfg: EnvConfig, batch: int, seconds: float) -> tuple[dict, int]:
    """The numpy core's wall-clock rates (its buffers are gone before the device core is built)."""
    core = VectorCoopVLN(world, num_envs=batch, config=cfg, seed=0)
    step = _core_stepper(core)
    return wall_rounds(lambda: step()[0], seconds), obs_bytes_per_agent(core)


def device_core_rows(world, label: str, device: str, batch: int | None, seconds: float) -> list[dict]:
    """The torch core on ``device`` and the numpy core at the same batch, indices mode, wall clock.

    Both step pre-drawn uniform actions with a zero message (the numpy core's rows' protocol);
    the torch core's come as tensors on the device and its acting agents are summed there, so a
    round synchronizes once at its end (``torch.cuda.synchronize`` on CUDA).
    """
    import torch

    from coopvln_env.core.torch_core import TorchVectorCoopVLN

    dev = torch.device(device)
    batch = batch or DEVICE_BATCH.get(dev.type, 1024)
    sync = (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else None
    cfg = EnvConfig(split="val_unseen" if "val_unseen" in world.splits else "train", obs_mode="indices")
    numpy_rates, nbytes = _numpy_wall_rates(world, cfg, batch, seconds)
    core = TorchVectorCoopVLN(world, num_envs=batch, config=cfg, seed=0, device=dev)
    rng = np.random.default_rng(0)
    moves, sends = (
        torch.as_tensor(a, device=dev)
        for a in _actions(rng, (batch, core.num_agents), core.max_candidates, 64)
    )
    msg = torch.zeros((batch, core.num_agents, core.msg_dim), dtype=torch.float32, device=dev)
    core.reset(seed=0)
    count = [0]

    def device_step():
        i = count[0] = count[0] + 1
        acting = core.active.sum()
        core.step({"move": moves[i % 64], "send": sends[i % 64], "message": msg})
        return acting

    for _ in range(3):  # warm-up (allocator, kernels)
        device_step()
    device_rates = wall_rounds(device_step, seconds, sync)
    rows = []
    for impl, rates in (("vector_core", numpy_rates), ("torch_core", device_rates)):
        row = _row(label, impl, batch, "indices", "float32", rates, nbytes)
        row["device"] = "cpu" if impl == "vector_core" else str(dev)
        if impl == "torch_core" and dev.type == "cuda":
            row["device_name"] = torch.cuda.get_device_name(dev)
        row["timing"] = "wall"
        row["vs_numpy"] = rates["agent_steps_per_s"] / numpy_rates["agent_steps_per_s"]
        rows.append(row)
    return rows


def synthetic_world(base, dim: int, dtype: str):
    """``base`` (graphs, splits, vocabulary) with a synthetic (R, 36, ``dim``) table of ``dtype``.

    Values are written (not left as untouched zero pages, which the kernel would share), so that
    the gathers read real memory as with real features; graph tables and tokens are shared.
    """
    from coopvln_env.core.vector_env import graph_tables_for
    from coopvln_env.features import FeatureTable
    from coopvln_env.graph.geometry import NUM_VIEWS
    from coopvln_env.worlds import World, derived_table

    keys = base.features.keys
    flat = np.empty((len(keys) * NUM_VIEWS + 1, dim), dtype=dtype)
    flat[:-1] = (np.arange(dim, dtype=np.float32) / dim).astype(dtype)
    flat[-1] = 0
    table = FeatureTable.from_flat(keys, flat, source=f"synthetic(D={dim})")
    world = World(f"{base.name}+synthetic(D={dim})", base.graphs, base.splits, table, base.vocab)
    k = EnvConfig().max_candidates
    derived_table(world, ("graph_tables", k), lambda: graph_tables_for(base, k))
    derived_table(world, "instruction_tokens", lambda: derived_table(base, "instruction_tokens", dict))
    return world


def real_width_rows(base, label: str, seconds: float) -> list[dict]:
    """The core at ResNet/CLIP widths (:data:`REAL_WIDTHS`), float32 and float16, both modes."""
    rows = []
    for dim, batch in REAL_WIDTHS:
        for dtype in DTYPES:
            world = synthetic_world(base, dim, dtype)
            for mode in MODES:
                rates, nb = _time_vector(world, batch, mode, dtype, seconds)
                row = _row(f"{label}_D{dim}", "vector_core", batch, mode, dtype, rates, nb)
                row["feature_dim"] = dim
                rows.append(row)
            del world
    return rows


def run_env_bench(
    quick: bool = False,
    connectivity_dir=None,
    r2r_dir=None,
    *,
    real_widths: bool = False,
    memory: bool = False,
    device: str | None = None,
    device_batch: int | None = None,
    device_only: bool = False,
) -> list[dict]:
    """Rows for the real val_unseen episodes (geometric features, see :func:`real_data_dirs`) and the
    procedural world; with ``real_widths`` / ``memory`` the heavy rows too; with ``device`` the
    torch core there at ``device_batch`` (:func:`device_core_rows`), alone with ``device_only``."""
    from coopvln_env.worlds import load_world

    seconds = 0.15 if quick else 0.8
    rows: list[dict] = []
    dirs = real_data_dirs(connectivity_dir, r2r_dir)
    real = None
    if dirs is not None:
        real = load_world(
            "r2r",
            connectivity_dir=dirs[0],
            r2r_dir=dirs[1],
            features="geometric",
            splits=["train", "val_unseen"],
        )
        if not device_only:
            rows += bench_world(real, "r2r_val_unseen_geometric", seconds)
        if device is not None:
            rows += device_core_rows(real, "r2r_val_unseen_geometric", device, device_batch, seconds)
    else:
        logger.warning(
            "no real data (pass --connectivity and --r2r, or set $%s): benchmarking the procedural world only",
            DATA_ENV,
        )
    procedural = load_world("procedural")
    if not device_only:
        rows += bench_world(procedural, "procedural", seconds)
    if device is not None:
        rows += device_core_rows(procedural, "procedural", device, device_batch, seconds)
    if real_widths:
        base, label = (real, "r2r_real_graph") if real is not None else (procedural, "procedural")
        rows += real_width_rows(base, label, seconds)
    if memory:
        from coopvln_env.bench.memory import memory_rows

        rows += memory_rows(dirs, quick=quick)
    return rows


def format_rows(rows: list[dict]) -> str:
    head = f"{'world':<26} {'impl':<18} {'batch':>5} {'mode':<9} {'dtype':<8} {'agent-steps/s':>14} {'vs naive':>9} {'vs memcpy':>10} {'B/agent-step':>13}"
    out = [head, "-" * len(head)]
    for r in rows:
        if r.get("impl") == "memory":
            out.append(
                f"{r['world']:<26} memory  {r['what']:<22} peak RSS {r['peak_rss_bytes'] / 2**20:>9,.0f} MiB = "
                f"{r['rss_vs_table']:.2f}x the table ({r['beyond_python_vs_table']:.2f}x beyond the interpreter)"
            )
            continue
        cells = [
            _cell(r.get(k), spec)
            for k, spec in (
                ("world", "<26"),
                ("impl", "<18"),
                ("batch", ">5"),
                ("mode", "<9"),
                ("dtype", "<8"),
                ("agent_steps_per_s", ">14,.0f"),
                ("vs_naive", ">8.2f"),
                ("vs_memcpy", ">9.2f"),
                ("bytes_per_agent_step", ">13,"),
            )
        ]
        if r.get("device"):  # a device-core row: its device, wall-clock timing, its ratio to numpy
            cells[1] = f"{r['impl'] + '[' + r['device'] + ']':<18}"
        ratios = [c if c.strip() == "-" else c + "x" for c in cells[6:8]]
        line = " ".join(cells[:5]) + f" {cells[5]} {ratios[0]:>9} {ratios[1]:>10} {cells[8]}"
        if r.get("vs_naive_paired") is not None:
            low, high = r["vs_naive_paired_range"]
            line += f"  paired with naive: median {r['vs_naive_paired']:.2f}x ({low:.2f}-{high:.2f}x)"
        if r.get("vs_numpy") is not None:
            line += f"  wall clock, {r['vs_numpy']:.2f}x the numpy core" + (
                f" ({r['device_name']})" if r.get("device_name") else ""
            )
        out.append(line)
    return "\n".join(out)


def _cell(value, spec: str) -> str:
    """``value`` formatted with ``spec``; a row without that figure (e.g. no naive at real widths) shows '-'."""
    if value is None:
        width = re.match(r"[<>^]?(\d*)", spec).group(1) or "1"
        return f"{'-':>{int(width)}}"
    return f"{value:{spec}}"
