"""TrainConfig: every option of the three-phase training, one frozen dataclass.

The whole config is saved into the run directory as ``config.json`` and into every
checkpoint; resuming a run with a different config is an error that names the fields that
differ (:class:`ConfigMismatchError`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.models.config import BackboneConfig
from agents.options import (  # noqa: F401  (re-exported; their home is agents.options)
    ENV_BACKENDS,
    FINISHED_PARTNER_RULES,
    GATE_KINDS,
    GATE_LOSSES,
    LABEL_RULES,
    MAX_SEED,
    OBS_MODES,
    PHASE1_MESSAGES,
    PHASE1_MODES,
    STUDENT_ACTIONS,
)
from agents.training.errors import ConfigMismatchError
from coopvln_env.config_fields import exact_int
from coopvln_env.errors import ConfigError
from coopvln_env.options import ADDRESSING, INSTRUCTION_ACCESS, MAX_BUDGET, PARTNER_HEADINGS

RUN_ENV_FIELDS = (
    "num_agents",
    "max_steps",
    "instruction_access",
    "finished_can_send",
    "partner_heading",
    "talk_rounds",
    "addressing",
)
"""TrainConfig fields that are env options of the run: training and every evaluation of it set
them (:meth:`TrainConfig.env_options`), since another value would be another task."""

__all__ = ["GATE_KINDS", "GATE_LOSSES", "PHASE1_MODES", "ConfigMismatchError", "TrainConfig"]


_POSITIVE_INTS = (
    "num_agents", "max_steps", "num_envs", "threads", "gate_epochs", "gate_batch", "gate_width",
    "checkpoint_every", "log_every",
)  # fmt: skip
_COUNT_INTS = (
    "talk_rounds",
    "phase1_updates",
    "phase2_episodes",
    "phase3_updates",
    "reinforce_updates",
    "calibration_episodes",
)


@dataclass(frozen=True)
class TrainConfig:
    """Options of ``agents.training.train`` (the paper's Algorithm 1).

    Attributes:
        seed: seed of everything: model initialisation, episode order, sampling, dropout
            (through a forked torch RNG), and the environment.
        budget: B, transmissions per agent and episode in phases 2-3 (None = unlimited).
        num_agents: N agents per episode (agent k starts at floor(k*T/N) of the path).
        max_steps: moves per agent before truncation (the environment's ``max_steps``).
        num_envs: episodes stepped together, i.e. the batch of one update.
        device: torch device (``"cpu"``, ``"cuda"``).
        env_backend: the core the rollouts step: ``"numpy"`` (VectorCoopVLN), ``"torch"`` (the
            device-resident TorchVectorCoopVLN on ``device``: observations never leave it) or
            ``"auto"`` (torch on a CUDA device, numpy otherwise). Both give the same numbers, so
            resuming with another value is allowed.
        threads: torch CPU threads. 1 by default: on a shared 2-core host two intra-op threads
            per process oversubscribe the cores (a quick run measured 1,220 s against 73-91 s
            with one thread), and one thread gives the same numbers on every host. Resuming
            with another value is allowed, but the last bits of the sums change (so the run is
            no longer bit-identical to an uninterrupted one).
        obs_mode: ``"indices"`` (features gathered from the table on the model's device; less
            copying) or ``"features"`` (feature vectors in observations).
        model: backbone sizes; ``feature_dim``, ``angle_dim``, ``max_candidates``,
            ``vocab_size``, ``msg_dim`` are filled in from the world and environment.
        phase1_mode: ``"teacher"`` (step with the teacher's move, CE against it),
            ``"student"`` (step with the model's own move, CE against the oracle's move at the
            state reached; the oracle is valid off the reference path) or ``"mixed"`` (each
            update alternates teacher and student, as EnvDrop's ML mix).
        student_action: how a student-forcing rollout picks its move: ``"argmax"`` (the
            states greedy evaluation visits; measured better here) or ``"sample"`` (EnvDrop's).
        phase1_updates: optimizer updates of phase 1.
        phase1_lr: Adam learning rate of phase 1.
        phase2_episodes: training episodes rolled out (no messages) to collect hindsight labels.
        finished_partner: a step of agent i is labelled when i is active and so is at least
            one partner; a finished partner never counts as "right" (it can no longer send).
            ``"exclude"`` drops steps where every partner has finished; ``"zero"`` keeps them
            with label 0.
        gate_epochs: epochs of gate training over the label set.
        gate_lr: Adam learning rate of the gate.
        gate_batch: minibatch size of gate training.
        gate_width: width of the gate MLP's hidden layers.
        gate_val_fraction: share of label episodes held out to measure the gate.
        tau: the gate's decision threshold (p_send > tau).
        gate_kind: ``"learned"`` (hindsight BCE, the paper) or ``"reinforce"`` (IC3Net-style
            REINFORCE gate trained in phase 2 instead, with the navigation policy frozen).
        gate_loss: the phase-2 BCE of the learned gate: ``"balanced"`` (positives weighted by
            #neg / #pos, so that "never send" is not the optimum; fires often) or ``"plain"``
            (the paper's unweighted BCE; for the ablation, it fires rarely at tau = 0.4).
        reinforce_updates: phase-2 updates of the REINFORCE gate.
        reinforce_lr: its learning rate (RMSprop, as IC3Net).
        message_cost: per-message cost subtracted from the sender's reward (REINFORCE only).
        phase3_updates: optimizer updates of phase 3 (0 skips the fine-tuning).
        phase3_mode: rollouts of phase 3, as ``phase1_mode``. The paper fine-tunes with
            student forcing; pure ``"student"`` fine-tuning of a teacher-forced policy made
            agents forget to STOP in our measurements (SR fell from 18% to 4% in 40
            updates), so the default alternates teacher- and student-forcing updates
            (``"mixed"``), which keeps the student-forcing signal without that collapse.
        phase3_lr: Adam learning rate of phase 3.
        grad_clip: gradient norm clip of every optimizer.
        checkpoint_every: write a resumable checkpoint every this many updates within a phase.
        eval_split: split of the end-of-phase validation (SR of agent_0), e.g. ``"val_unseen"``.
        eval_episodes: episodes of that validation (0 = the whole split, None = skip).
        calibration_episodes: training episodes rolled out after phase 3 to measure the
            learned gate's firing rate and calibrate the entropy gate to it.
        log_every: updates between two metrics lines.
        instruction_access: the env variant trained and evaluated (``EnvConfig.instruction_access``:
            ``"all"``, the paper; ``"leader"``; ``"split"``; ``"none"``, the instruction-free
            control); ``coopvln eval --run`` reads it.
        finished_can_send: the env's ``finished_can_send`` (a stopped agent may keep sending).
        partner_heading: the env's ``partner_heading``: agents k >= 1 start facing along the
            path (``"arrival"``) or a fixed uniform heading per episode (``"uniform"``).
        phase1_messages: messages in phase 1: ``"off"`` (the paper: budget 0, nobody sends),
            ``"always"`` (every active agent sends at every step, unlimited budget) or
            ``"random"`` (each active agent-step sends with probability 0.5, unlimited budget).
            A variant in which a partner's message is the only route to the instruction needs
            them: a policy imitated without messages learns to ignore the message input.
        label_rule: phase-2 hindsight label: ``"paper"`` (Eq. 2 on the agent's own state: it is
            wrong, a partner right) or ``"sender"`` (the agent is right and a partner will be wrong
            when the message lands, one step later) or ``"counterfactual"`` (a partner's next move is
            right with the agent's message and wrong without it; :mod:`agents.training.labels`).
        message_grad: messages carry gradient in training: the rollout delivers the senders'
            message tensors in torch, where the env's infos say a message was transmitted, so
            the receiver's loss reaches the sender's parameters (CommNet / DIAL).
        talk_rounds: the env's ``talk_rounds``: send-only rounds before the first move (0: none).
        addressing: the env's ``addressing``: ``"broadcast"`` (every message to every partner) or
            ``"direct"`` (the action's recipient mask ``to``).
        recipe: the training recipe this config was made with, ``name@version``
            (:mod:`agents.training.recipes`; set by :func:`~agents.training.recipes.configure`),
            or None: the fields as given.
    """

    seed: int = 0
    budget: int | None = 3
    num_agents: int = 2
    max_steps: int = 20
    num_envs: int = 64
    device: str = "cpu"
    env_backend: str = "auto"
    threads: int = 1
    obs_mode: str = "indices"
    model: BackboneConfig = field(default_factory=BackboneConfig)
    phase1_mode: str = "teacher"
    student_action: str = "argmax"
    phase1_updates: int = 400
    phase1_lr: float = 1e-3
    phase2_episodes: int = 2048
    finished_partner: str = "exclude"
    gate_epochs: int = 30
    gate_lr: float = 1e-3
    gate_batch: int = 512
    gate_width: int = 128
    gate_val_fraction: float = 0.2
    tau: float = 0.4
    gate_kind: str = "learned"
    gate_loss: str = "balanced"
    reinforce_updates: int = 100
    reinforce_lr: float = 1e-3
    message_cost: float = 0.0
    phase3_updates: int = 100
    phase3_mode: str = "mixed"
    phase3_lr: float = 2e-4
    grad_clip: float = 5.0
    checkpoint_every: int = 50
    eval_split: str = "val_unseen"
    eval_episodes: int | None = 0
    calibration_episodes: int = 512
    log_every: int = 10
    instruction_access: str = "all"
    finished_can_send: bool = False
    partner_heading: str = "arrival"
    phase1_messages: str = "off"
    label_rule: str = "paper"
    message_grad: bool = False
    talk_rounds: int = 0
    addressing: str = "broadcast"
    recipe: str | None = None

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"TrainConfig.{name}={getattr(self, name)!r}: {why}")

        object.__setattr__(self, "seed", exact_int(self.seed, "TrainConfig.seed", low=0))
        if self.seed > MAX_SEED:
            raise bad("seed", f"must be <= {MAX_SEED} (numpy's and torch's generators take it)")
        if self.budget is not None:
            object.__setattr__(self, "budget", exact_int(self.budget, "TrainConfig.budget", low=0))
            if self.budget > MAX_BUDGET:
                raise bad("budget", f"must be <= {MAX_BUDGET} (MAX_BUDGET), or None for unlimited")
        # The one integer rule of every config (numpy integers accepted and stored as int; bools,
        # floats and strings refused), so a malformed config.json is named as such.
        for low, names in ((1, _POSITIVE_INTS), (0, _COUNT_INTS)):
            for name in names:
                object.__setattr__(self, name, exact_int(getattr(self, name), f"TrainConfig.{name}", low=low))
        for name, options in (
            ("phase1_mode", PHASE1_MODES),
            ("phase3_mode", PHASE1_MODES),
            ("student_action", STUDENT_ACTIONS),
            ("gate_kind", GATE_KINDS),
            ("gate_loss", GATE_LOSSES),
            ("finished_partner", FINISHED_PARTNER_RULES),
            ("obs_mode", OBS_MODES),
            ("instruction_access", INSTRUCTION_ACCESS),
            ("partner_heading", PARTNER_HEADINGS),
            ("phase1_messages", PHASE1_MESSAGES),
            ("label_rule", LABEL_RULES),
            ("env_backend", ENV_BACKENDS),
            ("addressing", ADDRESSING),
        ):
            if getattr(self, name) not in options:
                raise bad(name, f"must be one of {options}")
        if not 0.0 < self.gate_val_fraction < 1.0:
            raise bad("gate_val_fraction", "must be in (0, 1)")
        if not 0.0 < self.tau < 1.0:
            raise bad("tau", "must be in (0, 1)")
        if not isinstance(self.model, BackboneConfig):
            raise bad("model", "must be a BackboneConfig")
        if self.recipe is not None and not isinstance(self.recipe, str):
            raise bad("recipe", "must be a recipe tag 'name@version' or None")

    # ------------------------------------------------------------ the run's env
    def env_options(self) -> dict[str, Any]:
        """The env options every core of this run is built with (training and evaluation)."""
        out = {name: getattr(self, name) for name in RUN_ENV_FIELDS}
        out["msg_dim"] = self.model.message_width
        return out

    def env_config(self, split: str, budget: int | None, **overrides: Any):
        """The :class:`~coopvln_env.core.EnvConfig` of this run on ``split`` at ``budget``."""
        from coopvln_env.core.config import EnvConfig

        return EnvConfig(
            split=split, budget=budget, obs_mode=self.obs_mode, **self.env_options(), **overrides
        )

    # ------------------------------------------------------------ presets
    @classmethod
    def quick(cls, **overrides: Any) -> TrainConfig:
        """A small, fast run (smoke tests, CI, demos; its time: docs/performance.md#command-times).

        Smaller model (hidden 128), fewer updates; still well above the random and stop
        baselines on the default world (measured: agent_0 SR 16% on val_unseen vs 1% and 0%).
        Its short phase 3 fine-tunes with teacher forcing: 20 updates of a 150-update model
        cannot absorb student forcing (measured: SR 16% -> 11% with ``"mixed"``), whereas the
        full run's 100 ``"mixed"`` updates raise SR.
        """
        model = BackboneConfig(
            hidden_dim=128,
            context_dim=128,
            msg_dim=128,
            text_dim=128,
            msg_hidden_dim=64,
            word_dim=64,
            action_dim=32,
        )
        base: dict[str, Any] = dict(
            model=model,
            num_envs=64,
            phase1_updates=150,
            phase2_episodes=512,
            gate_epochs=20,
            gate_batch=256,
            gate_width=64,
            phase3_updates=20,
            phase3_mode="teacher",
            checkpoint_every=20,
            calibration_episodes=256,
            log_every=10,
        )
        base.update(overrides)
        return cls(**base)

    # ------------------------------------------------------------ (de)serialise
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`; an unknown key (here or in ``model``) is a ConfigError naming it."""
        from coopvln_env.config_fields import dataclass_from_mapping

        return dataclass_from_mapping(cls, data, nested={"model": BackboneConfig.from_dict})

    def replace(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def save(self, path: str | Path) -> None:
        from coopvln_env.io import atomic_write_text

        atomic_write_text(Path(path), json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        from coopvln_env.errors import DataError
        from coopvln_env.io import read_json

        data = read_json(path, "run config file", expect=dict)
        try:
            return cls.from_dict(data)
        except (ConfigError, TypeError) as exc:  # a field of the wrong kind, or one that is missing
            raise DataError(f"run config file does not hold a TrainConfig: {exc}", path=path) from None

    def differences(self, other: TrainConfig) -> dict[str, tuple[Any, Any]]:
        """Fields (dotted for the model) whose values differ: name -> (self's, other's)."""
        a, b = _flatten(self.to_dict()), _flatten(other.to_dict())
        return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out
