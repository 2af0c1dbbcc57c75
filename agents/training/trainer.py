"""The paper's Algorithm 1 in three phases, on the vectorized core, resumable.

Phase 1: imitation learning of the backbone without messages (budget 0), teacher forcing,
student forcing or a mix. Phase 2: roll the phase-1 policy out on training episodes without
messages, label every step with the hindsight rule and train the gate (or train a
REINFORCE gate instead). Phase 3: fine-tune the backbone (shared by all agents) with the gate
frozen, messages delivered through the environment's budget at the steps the gate picks,
student-forcing imitation loss for every agent. Then a calibration pass measures the gate's
firing rate in closed loop (for the matched-rate random gate) and calibrates the entropy
gate to it.

Run directory::

    config.json          the TrainConfig (checked on resume)
    metrics.jsonl        one JSON object per line (phase, update, loss, SR, timings)
    checkpoints/phase{1,2,3}.pt          end of each phase
    checkpoints/phase{1,3}.partial.pt    every ``checkpoint_every`` updates (resume point)
    gate_stats.json      firing rate, entropy threshold, gate report (for evaluation)
    summary.json         validation numbers and timings of each phase
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from agents.agent import CoopAgent
from agents.gating import (
    GateMLP,
    LearnedGate,
    NoneGate,
    ReinforceGate,
    TalkHead,
    discounted_returns,
    reinforce_loss,
)
from agents.models import BackboneConfig, NavBackbone
from agents.training.checkpoint import (
    MetricsLog,
    atomic_write_json,
    check_run_dir,
    load_checkpoint,
    save_checkpoint,
)
from agents.training.config import ConfigMismatchError, TrainConfig
from agents.training.gate_training import train_gate
from agents.training.labels import hindsight_labels, simulated_budget_left
from agents.training.rollout import PhaseTimer, episode_batch, run_batch

logger = logging.getLogger(__name__)

STREAM_PHASE1, STREAM_PHASE2, STREAM_PHASE3, STREAM_CALIBRATION, STREAM_REINFORCE = 1, 2, 3, 4, 5


def world_fingerprint(world) -> dict[str, Any]:
    """What identifies the data a run was trained on (checked on resume and on evaluation)."""
    feats = world.features
    return {
        "name": world.name,
        "feature_dim": int(feats.dim) if feats is not None else None,
        "vocab_size": len(world.vocab) if world.vocab is not None else None,
        "train_episodes": len(world.splits.get("train", [])),
    }


def resolve_model_config(world, config: TrainConfig) -> BackboneConfig:
    """The backbone config with the world- and env-given sizes filled in."""
    if world.features is None:
        raise ValueError(f"world {world.name} has no features; the backbone needs them")
    if world.vocab is None:
        raise ValueError(f"world {world.name} has no vocabulary (no train split)")
    return config.model.replace(
        feature_dim=int(world.features.dim),
        angle_dim=4,
        vocab_size=len(world.vocab),
        msg_dim=config.model.context_dim,
        max_agents=max(config.model.max_agents, config.num_agents),
    )


def build_backbone(
    model_config: BackboneConfig, world=None, device: str | torch.device = "cpu"
) -> NavBackbone:
    """A fresh backbone (the vocabulary is passed for the MiniLM encoder)."""
    itos = list(world.vocab.tokens) if (world is not None and world.vocab is not None) else None
    return NavBackbone(model_config, itos=itos, device=device)


def make_core(world, config: TrainConfig, split: str, budget: int | None, num_envs: int | None = None):
    """A core for training or validation: whole-episode batches (no autoreset)."""
    from coopvln_env.core import EnvConfig, VectorCoopVLN

    env_cfg = EnvConfig(
        split=split,
        num_agents=config.num_agents,
        budget=budget,
        max_steps=config.max_steps,
        msg_dim=config.model.context_dim,
        obs_mode=config.obs_mode,
        autoreset=False,
    )
    return VectorCoopVLN(world, num_envs=num_envs or config.num_envs, config=env_cfg, seed=config.seed)


def _progress(total: int, desc: str):
    return tqdm(total=total, desc=desc, disable=not sys.stderr.isatty(), leave=False)


class Trainer:
    """Runs the phases of one run directory; see the module docstring for the layout."""

    def __init__(self, world, config: TrainConfig, run_dir: str | Path):
        self.world = world
        self.config = config
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        check_run_dir(self.run_dir, config)
        self.fingerprint = world_fingerprint(world)
        self.model_config = resolve_model_config(world, config)
        self.device = torch.device(config.device)
        self.log = MetricsLog(self.run_dir / "metrics.jsonl")
        self.summary: dict[str, Any] = {}
        # Built from the seeded torch RNG (see run); a fresh one here for direct use.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.backbone = build_backbone(self.model_config, world, self.device)
        self.gate_mlp: GateMLP | None = None
        self.talk_head: TalkHead | None = None
        self._cores: dict[tuple[str, Any, int], Any] = {}
        self._feature_table = None

    # ------------------------------------------------------------ helpers
    def core(self, split: str, budget: int | None, num_envs: int | None = None):
        key = (split, budget, num_envs or self.config.num_envs)
        if key not in self._cores:
            self._cores[key] = make_core(self.world, self.config, split, budget, num_envs)
            if self._feature_table is None:
                self._feature_table = self._cores[key].feature_table
        return self._cores[key]

    def agent(self, gate=None, *, greedy: bool = True, seed_offset: int = 0) -> CoopAgent:
        if self._feature_table is None:
            self.core("train", 0)
        return CoopAgent(
            self.backbone,
            gate or NoneGate(),
            greedy=greedy,
            seed=self.config.seed * 1000 + seed_offset,
            feature_table=self._feature_table if self.config.obs_mode == "indices" else None,
        )

    def gate(self):
        """The trained gate (learned MLP or REINFORCE head), frozen and greedy."""
        if self.config.gate_kind == "reinforce":
            if self.talk_head is None:
                raise RuntimeError("no REINFORCE gate trained yet (phase 2)")
            return ReinforceGate(self.talk_head, greedy=True, seed=self.config.seed)
        if self.gate_mlp is None:
            raise RuntimeError("no gate trained yet (phase 2)")
        return LearnedGate(self.gate_mlp, tau=self.config.tau)

    def _payload(self, phase: int, **extra: Any) -> dict[str, Any]:
        return {
            "phase": phase,
            "world": self.fingerprint,
            "model_config": self.model_config.to_dict(),
            "backbone": self.backbone.state_dict(),
            "gate_mlp": None if self.gate_mlp is None else self.gate_mlp.state_dict(),
            "gate_width": self.config.gate_width,
            "talk_head": None if self.talk_head is None else self.talk_head.state_dict(),
            "summary": self.summary,
            **extra,
        }

    def _load(self, path: Path) -> dict[str, Any]:
        data = load_checkpoint(path, self.config, map_location=self.device)
        if data.get("world") != self.fingerprint:
            raise ValueError(
                f"checkpoint {path} was trained on world {data.get('world')}, not {self.fingerprint}"
            )
        self.backbone.load_state_dict(data["backbone"])
        if data.get("gate_mlp") is not None:
            self.gate_mlp = GateMLP(self.model_config.hidden_dim, self.config.gate_width).to(self.device)
            self.gate_mlp.load_state_dict(data["gate_mlp"])
        if data.get("talk_head") is not None:
            self.talk_head = TalkHead(self.model_config.hidden_dim).to(self.device)
            self.talk_head.load_state_dict(data["talk_head"])
        self.summary = dict(data.get("summary", {}))
        return data

    def _save_phase(self, phase: int) -> None:
        save_checkpoint(self.ckpt_dir / f"phase{phase}.pt", self._payload(phase), self.config)
        partial = self.ckpt_dir / f"phase{phase}.partial.pt"
        partial.unlink(missing_ok=True)
        atomic_write_json(self.run_dir / "summary.json", self.summary)

    # ------------------------------------------------------------ driver
    def run(self, phases: Iterable[int] = (1, 2, 3)) -> Path:
        phases = sorted(set(int(p) for p in phases))
        bad = [p for p in phases if p not in (1, 2, 3)]
        if bad:
            raise ValueError(f"phases must be among 1, 2, 3; got {bad}")
        old_threads = torch.get_num_threads()
        torch.set_num_threads(self.config.threads)
        try:
            cuda = [self.device.index or 0] if self.device.type == "cuda" else []
            with torch.random.fork_rng(devices=cuda):
                torch.manual_seed(self.config.seed)
                self._run(phases)
        finally:
            torch.set_num_threads(old_threads)
            self.log.close()
        return self.run_dir

    def _run(self, phases: list[int]) -> None:
        # Start from the latest finished phase below the first one asked for.
        first = phases[0]
        for p in range(first - 1, 0, -1):
            path = self.ckpt_dir / f"phase{p}.pt"
            if path.exists():
                self._load(path)
                break
            if p == first - 1:
                raise FileNotFoundError(
                    f"phase {first} needs the checkpoint of phase {p}: {path} does not exist"
                )
        ran = False
        for p in phases:
            done = self.ckpt_dir / f"phase{p}.pt"
            if done.exists():
                logger.info("phase %d already done (%s); loading it", p, done)
                self._load(done)
                continue
            ran = True
            # Each phase draws from its own stream, so a phase restarted from scratch after an
            # interruption draws what it would have drawn in an uninterrupted run.
            torch.manual_seed(self.config.seed * 1000 + p)
            t0 = time.perf_counter()
            {1: self.phase1, 2: self.phase2, 3: self.phase3}[p]()
            self.summary.setdefault("seconds", {})[f"phase{p}"] = time.perf_counter() - t0
            self._save_phase(p)
        if 2 in phases or 3 in phases:
            if ran or not (self.run_dir / "gate_stats.json").exists():
                self.calibrate()
                atomic_write_json(self.run_dir / "summary.json", self.summary)

    # ------------------------------------------------------------ phase 1 / 3
    def _imitation(self, phase: int, updates: int, lr: float, budget: int | None, gate, mode_of) -> None:
        """Shared loop of phases 1 and 3: rollouts with a CE loss against the oracle."""
        cfg = self.config
        core = self.core("train", budget)
        params = [p for p in self.backbone.parameters() if p.requires_grad]
        opt = torch.optim.Adam(params, lr=lr)
        agent = self.agent(gate, greedy=False, seed_offset=phase)
        start = 0
        partial = self.ckpt_dir / f"phase{phase}.partial.pt"
        if partial.exists():
            data = self._load(partial)
            opt.load_state_dict(data["optimizer"])
            start = int(data["update"])
            torch.set_rng_state(data["torch_rng"].cpu())
            agent.generator.set_state(data["agent_rng"].cpu())
            logger.info("resuming phase %d at update %d", phase, start)
        timer = PhaseTimer()
        stream = STREAM_PHASE1 if phase == 1 else STREAM_PHASE3
        num_eps = len(core.episodes)
        bar = _progress(updates, f"phase {phase}")
        bar.update(start)
        window: list[float] = []
        for u in range(start, updates):
            mode = mode_of(u)
            idx = episode_batch(cfg.seed, stream, u, core.num_envs, num_eps)
            self.backbone.train()
            res = run_batch(core, agent, idx, move_source=mode, gate=gate is not None, loss=True, timer=timer)
            with timer("backward"):
                opt.zero_grad(set_to_none=True)
                res.loss.backward()
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
                opt.step()
            window.append(float(res.loss.detach()))
            bar.update(1)
            if (u + 1) % cfg.log_every == 0 or u + 1 == updates:
                self.log.log(
                    phase=phase,
                    update=u + 1,
                    loss=float(np.mean(window)),
                    mode=mode,
                    train_sr_agent0=float(res.success[:, 0].mean()),
                    time_share=timer.shares(),
                )
                bar.set_postfix(loss=f"{np.mean(window):.3f}")
                window = []
            if (u + 1) % cfg.checkpoint_every == 0 and u + 1 < updates:
                save_checkpoint(
                    partial,
                    self._payload(
                        phase,
                        optimizer=opt.state_dict(),
                        update=u + 1,
                        torch_rng=torch.get_rng_state(),
                        agent_rng=agent.generator.get_state(),
                    ),
                    cfg,
                )
        bar.close()
        self.backbone.eval()
        key = f"phase{phase}"
        self.summary.setdefault("time_share", {})[key] = timer.shares()
        self.summary.setdefault("time_seconds", {})[key] = dict(timer.seconds)
        val = self.validate(budget=0 if phase == 1 else cfg.budget, gate=None if phase == 1 else gate)
        if val is not None:
            self.summary.setdefault("validation", {})[key] = val
            self.log.log(phase=phase, event="validation", **val)

    def phase1(self) -> None:
        """Imitation learning without messages (budget 0)."""
        cfg = self.config
        self._imitation(1, cfg.phase1_updates, cfg.phase1_lr, 0, None, self._mode_of(cfg.phase1_mode))

    def _mode_of(self, mode: str):
        """Update index -> rollout move source for a phase mode."""
        cfg = self.config
        if mode == "teacher":
            return lambda u: "teacher"
        if mode == "student":
            return lambda u: cfg.student_action
        return lambda u: "teacher" if u % 2 == 0 else cfg.student_action

    def phase3(self) -> None:
        """Joint fine-tuning with the frozen gate, messages through the env's budget."""
        cfg = self.config
        gate = self.gate()
        for p in (self.gate_mlp, self.talk_head):
            if p is not None:
                p.requires_grad_(False)
        self._imitation(
            3, cfg.phase3_updates, cfg.phase3_lr, cfg.budget, gate, self._mode_of(cfg.phase3_mode)
        )

    # ------------------------------------------------------------ phase 2
    def collect_labels(self, episodes: int) -> dict[str, np.ndarray]:
        """Roll the current policy out without messages; return the gate's training tuples."""
        cfg = self.config
        core = self.core("train", 0)
        agent = self.agent(NoneGate(), greedy=True, seed_offset=2)
        self.backbone.eval()
        batches = max(1, -(-episodes // core.num_envs))
        hs, bs, ys, gs, stats = [], [], [], [], {"steps": 0, "positives": 0, "valid": 0}
        bar = _progress(batches, "phase 2 labels")
        with torch.no_grad():
            for u in range(batches):
                idx = episode_batch(cfg.seed, STREAM_PHASE2, u, core.num_envs, len(core.episodes))
                res = run_batch(
                    core,
                    agent,
                    idx,
                    move_source="argmax",
                    collect=("predicted", "teacher", "active", "hidden"),
                )
                a = res.arrays
                y, valid = hindsight_labels(a["predicted"], a["teacher"], a["active"], cfg.finished_partner)
                b_rem = simulated_budget_left(y, valid, cfg.budget)
                t_idx, e_idx, n_idx = np.nonzero(valid)
                hs.append(a["hidden"][t_idx, e_idx, n_idx])
                bs.append(b_rem[t_idx, e_idx, n_idx])
                ys.append(y[t_idx, e_idx, n_idx])
                gs.append(u * core.num_envs + e_idx)  # one group per rolled-out episode
                stats["steps"] += int(a["active"].sum())
                stats["valid"] += int(valid.sum())
                stats["positives"] += int(y.sum())
                bar.update(1)
        bar.close()
        return {
            "hidden": np.concatenate(hs),
            "budget_left": np.concatenate(bs),
            "labels": np.concatenate(ys),
            "groups": np.concatenate(gs),
            "stats": stats,
        }

    def phase2(self) -> None:
        """Hindsight labels + gate training (or the REINFORCE gate)."""
        cfg = self.config
        if cfg.gate_kind == "reinforce":
            self.train_reinforce_gate()
            return
        t0 = time.perf_counter()
        data = self.collect_labels(cfg.phase2_episodes)
        t_collect = time.perf_counter() - t0
        stats = data["stats"]
        logger.info("phase 2: %d labelled steps, %d positive", stats["valid"], stats["positives"])

        def progress(epoch: int, train_loss: float, val_loss: float) -> None:
            self.log.log(phase=2, epoch=epoch + 1, gate_train_loss=train_loss, gate_val_loss=val_loss)

        t1 = time.perf_counter()
        with torch.random.fork_rng(devices=[]):
            self.gate_mlp, report = train_gate(
                data["hidden"],
                data["budget_left"],
                data["labels"],
                data["groups"],
                width=cfg.gate_width,
                epochs=cfg.gate_epochs,
                lr=cfg.gate_lr,
                batch_size=cfg.gate_batch,
                val_fraction=cfg.gate_val_fraction,
                tau=cfg.tau,
                seed=cfg.seed,
                device=self.device,
                progress=progress,
            )
        self.gate_mlp.eval()
        rep = report.to_dict()
        rep["labels"] = stats
        rep["seconds"] = {"collect": t_collect, "train": time.perf_counter() - t1}
        self.summary["gate"] = rep
        self.log.log(phase=2, event="gate_report", **{f"val_{k}": v for k, v in report.val.items()})

    def train_reinforce_gate(self) -> None:
        """IC3Net-style: sample talk/silent, team return, REINFORCE + value baseline (phase 2)."""
        cfg = self.config
        core = self.core("train", cfg.budget)
        self.talk_head = TalkHead(self.model_config.hidden_dim).to(self.device)
        gate = ReinforceGate(self.talk_head, greedy=False, seed=cfg.seed)
        opt = torch.optim.RMSprop(self.talk_head.parameters(), lr=cfg.reinforce_lr)
        agent = self.agent(NoneGate(), greedy=True, seed_offset=5)
        self.backbone.eval()
        for p in self.backbone.parameters():
            p.requires_grad_(False)
        bar = _progress(cfg.reinforce_updates, "phase 2 reinforce")
        e, n = core.num_envs, core.num_agents
        for u in range(cfg.reinforce_updates):
            idx = episode_batch(cfg.seed, STREAM_REINFORCE, u, e, len(core.episodes))
            res = run_batch(
                core,
                agent,
                idx,
                move_source="argmax",
                reinforce_gate=gate,
                collect=("active", "reward", "send"),
            )
            active = torch.as_tensor(res.arrays["active"].reshape(-1, e * n), device=self.device)
            rewards = torch.as_tensor(res.arrays["reward"], device=self.device)  # (T, E, N)
            team = rewards.mean(dim=-1, keepdim=True).expand_as(rewards).reshape(-1, e * n)
            sends = torch.as_tensor(res.arrays["send"].reshape(-1, e * n), device=self.device).float()
            team = team - cfg.message_cost * sends
            returns = discounted_returns(team, active)
            loss, stats = reinforce_loss(res.tensors["log_prob"], res.tensors["value"], returns, active)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            bar.update(1)
            if (u + 1) % cfg.log_every == 0:
                self.log.log(
                    phase=2,
                    update=u + 1,
                    gate="reinforce",
                    sends_per_agent=float(sends.sum() / (e * n)),
                    **stats,
                )
        bar.close()
        for p in self.backbone.parameters():
            p.requires_grad_(True)
        if not self.backbone.encoder.trainable:
            for p in self.backbone.encoder.parameters():
                p.requires_grad_(False)
        self.summary["gate"] = {"kind": "reinforce", "updates": cfg.reinforce_updates}

    # ------------------------------------------------------------ evaluation
    def validate(self, budget: int | None, gate) -> dict[str, float] | None:
        """SR per agent on ``eval_split`` (greedy, closed loop); None when disabled."""
        cfg = self.config
        if cfg.eval_episodes is None or cfg.eval_split not in self.world.splits:
            return None
        core = self.core(cfg.eval_split, budget)
        total = len(core.episodes) if cfg.eval_episodes == 0 else min(cfg.eval_episodes, len(core.episodes))
        return closed_loop_sr(core, self.agent(gate, greedy=True, seed_offset=9), total)

    def calibrate(self) -> dict[str, Any]:
        """Closed-loop firing rate of the trained gate; entropy threshold at that rate."""
        cfg = self.config
        stats: dict[str, Any] = {"budget": cfg.budget, "tau": cfg.tau, "gate_kind": cfg.gate_kind}
        core = self.core("train", cfg.budget)
        agent = self.agent(self.gate(), greedy=True, seed_offset=4)
        self.backbone.eval()
        batches = max(1, -(-cfg.calibration_episodes // core.num_envs))
        sends, allowed, ent = [], [], []
        with torch.no_grad():
            for u in range(batches):
                idx = episode_batch(cfg.seed, STREAM_CALIBRATION, u, core.num_envs, len(core.episodes))
                res = run_batch(
                    core,
                    agent,
                    idx,
                    move_source="argmax",
                    gate=True,
                    collect=("send", "send_allowed", "entropy"),
                )
                ok = res.arrays["send_allowed"]
                sends.append(res.arrays["send"][ok])
                ent.append(res.arrays["entropy"][ok])
                allowed.append(ok.sum())
        s = np.concatenate(sends)
        e = np.concatenate(ent)
        rate = float(s.mean()) if s.size else 0.0
        from agents.gating import EntropyGate

        eg = EntropyGate()
        stats["rate"] = rate
        stats["entropy_threshold"] = eg.calibrate(e, rate) if e.size else 1.0
        stats["eligible_steps"] = int(sum(allowed))
        stats["sends"] = int(s.sum())
        if "gate" in self.summary and "val" in self.summary["gate"]:
            stats["phase2_rate"] = self.summary["gate"]["val"].get("firing_rate")
        stats["gate_report"] = self.summary.get("gate")
        atomic_write_json(self.run_dir / "gate_stats.json", stats)
        self.summary["calibration"] = {k: v for k, v in stats.items() if k != "gate_report"}
        self.log.log(phase="calibration", **self.summary["calibration"])
        return stats


def closed_loop_sr(core, agent: CoopAgent, total: int) -> dict[str, float]:
    """SR of every agent over the first ``total`` episodes of the core's split (greedy).

    As the evaluator: success is ending within the success radius of the goal, at a STOP or
    at the step cap (VLN-CONVENTIONS section 4 (d)); ``stop_SR`` counts STOPs only.
    """
    from coopvln_env.metrics import SUCCESS_RADIUS_M

    agent.backbone.eval()
    succ, stops = [], []
    with torch.no_grad():
        for start in range(0, total, core.num_envs):
            idx = np.arange(start, start + core.num_envs) % len(core.episodes)
            res = run_batch(core, agent, idx, move_source="argmax", gate=not isinstance(agent.gate, NoneGate))
            keep = min(core.num_envs, total - start)
            succ.append(res.final_distance[:keep] < SUCCESS_RADIUS_M)
            stops.append(res.success[:keep])
    s = np.concatenate(succ).astype(np.float64)
    st = np.concatenate(stops).astype(np.float64)
    out = {f"SR_agent_{i}": float(s[:, i].mean()) for i in range(s.shape[1])}
    out |= {f"stop_SR_agent_{i}": float(st[:, i].mean()) for i in range(st.shape[1])}
    return out | {"episodes": int(len(s))}


PHASE1_FIELDS = frozenset(
    {
        "seed",
        "num_agents",
        "max_steps",
        "num_envs",
        "obs_mode",
        "phase1_mode",
        "student_action",
        "phase1_updates",
        "phase1_lr",
        "grad_clip",
    }
)
"""TrainConfig fields that phase 1 depends on (``model.*`` too): runs that agree on them can share it."""


def fork_run(src_dir: str | Path, out_dir: str | Path, config: TrainConfig) -> Path:
    """Start a new run from another run's phase 1 (e.g. one phase 1 for budgets 1, 3, 5, None).

    The new run directory gets ``config.json`` and a copy of the source's phase-1 checkpoint
    re-stamped with ``config``; ``train(world, config, out_dir, phases=(2, 3))`` then continues.

    Raises:
        ConfigMismatchError: the configs differ in a field phase 1 depends on.
        FileNotFoundError: the source has no finished phase 1.
    """
    src_dir, out_dir = Path(src_dir), Path(out_dir)
    src = src_dir / "checkpoints" / "phase1.pt"
    data = load_checkpoint(src)
    diff = TrainConfig.from_dict(data["config"]).differences(config)
    relevant = {k: v for k, v in diff.items() if k.split(".")[0] in PHASE1_FIELDS or k.startswith("model.")}
    if relevant:
        raise ConfigMismatchError(f"phase 1 of {src_dir}", relevant)
    check_run_dir(out_dir, config)
    payload = {k: v for k, v in data.items() if k not in ("format", "config", "seed", "versions")}
    save_checkpoint(out_dir / "checkpoints" / "phase1.pt", payload, config)
    return out_dir


def train(world, config: TrainConfig, out_dir: str | Path, phases: Iterable[int] = (1, 2, 3)) -> Path:
    """Train (or resume) a run: the phases asked for, in order; returns the run directory.

    Args:
        world: a loaded ``coopvln_env`` World (with features and a vocabulary).
        config: the TrainConfig; saved as ``out_dir/config.json`` (an existing one must match).
        out_dir: the run directory (created if needed). A run interrupted there resumes from its
            last checkpoint when ``train`` is called again with the same config.
        phases: which of 1, 2, 3 to run; a later phase loads the earlier phase's checkpoint.

    Raises:
        ConfigMismatchError: ``out_dir`` holds a run made with another config.
        FileNotFoundError: a phase needs an earlier phase that has not been run.
    """
    return Trainer(world, config, out_dir).run(phases)
