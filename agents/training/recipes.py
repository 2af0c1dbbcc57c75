"""Training recipes: named, versioned sets of TrainConfig choices, applied by one function of values.

A recipe is what a variant needs beyond its env option (docs/variants.md measured each part):
under ``leader`` and ``split`` a guided agent learns to read messages only when phase 1 sends
them, with gradient to the sender, off the reference path too, and its start heading must not
give its first moves away. The CLI (``coopvln train|benchmark --instruction-access leader``) and
the Python API apply the same recipe through :func:`configure`, so both train the same thing,
and the config records which recipe (and version) it was made with (``TrainConfig.recipe``).

A recipe's choices are frozen: changing one means a new version (``RECIPES`` keeps the tag in
every run's ``config.json``, so results made with an older version are told apart).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from agents.options import RECIPE_NAMES
from agents.training.config import TrainConfig
from coopvln_env.errors import ConfigError


@dataclass(frozen=True)
class Recipe:
    """One recipe: the TrainConfig fields it sets unless the caller set them.

    Attributes:
        name: the recipe's name (``paper``, ``leader``, ``split``, ``instruction-free``).
        version: bumped whenever a choice below changes.
        instruction_access: the env variant the recipe is for (always set).
        train: other TrainConfig fields and their values.
        min_phase1_updates: phase 1 runs at least this many updates (0: as configured).
        message_tokens: ``BackboneConfig.message_tokens`` (0: the model's own), unless the
            model broadcasts a learned message head instead.
        message_memory: ``BackboneConfig.message_memory`` when the model has message tokens
            (None: the model's own).
    """

    name: str
    version: int
    instruction_access: str
    train: Mapping[str, Any] = field(default_factory=dict)
    min_phase1_updates: int = 0
    message_tokens: int = 0
    message_memory: bool | None = None

    @property
    def tag(self) -> str:
        """``name@version``, as stored in ``TrainConfig.recipe``."""
        return f"{self.name}@{self.version}"


_GUIDED = MappingProxyType(
    {"phase1_messages": "always", "partner_heading": "uniform", "message_grad": True, "phase1_mode": "mixed"}
)

RECIPES: Mapping[str, Recipe] = MappingProxyType(
    {
        "paper": Recipe("paper", 1, "all"),
        # Message memory measured to help under split (one message worth +0.041 SR instead of
        # +0.019) and not under leader; 400 phase-1 updates: at 150 the leader's messages did not
        # yet help (docs/variants.md, the tuning history).
        "leader": Recipe("leader", 1, "leader", _GUIDED, 400, 4, False),
        "split": Recipe("split", 1, "split", _GUIDED, 400, 4, True),
        "instruction-free": Recipe("instruction-free", 1, "none"),
    }
)
"""Every recipe by name."""
assert tuple(RECIPES) == RECIPE_NAMES, "agents.options.RECIPE_NAMES must list the recipes"


def recipe(name: str) -> Recipe:
    """The recipe ``name`` (a ConfigError naming the known ones otherwise)."""
    if name not in RECIPES:
        raise ConfigError(f"unknown recipe {name!r}; choose one of {tuple(RECIPES)}")
    return RECIPES[name]


def configure(base: TrainConfig, recipe_name: str | None = None, **choices: Any) -> TrainConfig:
    """``base`` with the caller's ``choices``, and recipe ``recipe_name`` applied to every field they leave unset.

    The one way a variant's config is made, by the CLI and the Python API alike: ``coopvln train
    --quick --instruction-access leader`` trains ``configure(TrainConfig.quick(), "leader")``.

    Args:
        base: the base configuration (``TrainConfig()``, ``TrainConfig.quick()``).
        recipe_name: a key of :data:`RECIPES`, or None (the choices only).
        **choices: TrainConfig fields, and the model's ``message_head``, ``message_tokens``
            (k tokens: ``msg_dim = k * text_dim``) and ``message_memory``; None means "not chosen".

    Raises:
        ConfigError: a choice that is no field, or an ``instruction_access`` other than the recipe's.
    """
    choices = {k: v for k, v in choices.items() if v is not None}
    model_choices = {k: choices.pop(k) for k in MODEL_CHOICES if k in choices}
    r = None if recipe_name is None else recipe(recipe_name)
    if r is not None and choices.get("instruction_access", r.instruction_access) != r.instruction_access:
        raise ConfigError(
            f"recipe {r.name!r} is for instruction_access={r.instruction_access!r}, "
            f"not {choices['instruction_access']!r}"
        )
    changes: dict[str, Any] = {}
    if r is not None:
        changes.update(r.train, instruction_access=r.instruction_access, recipe=r.tag)
        if r.min_phase1_updates:
            changes["phase1_updates"] = max(base.phase1_updates, r.min_phase1_updates)
    changes.update(choices)  # the caller's choices win over the recipe's
    model = base.model
    if model_choices.get("message_head"):
        model = model.replace(message_head=True)
    tokens = model_choices.get("message_tokens")
    if tokens is None and r is not None and not model.message_head:
        tokens = r.message_tokens
    if tokens:
        model = model.replace(message_tokens=tokens, msg_dim=tokens * model.text_dim)
    for name in ("message_aggregation", "address_head"):  # plain model options: no recipe sets them
        if name in model_choices:
            model = model.replace(**{name: model_choices[name]})
    memory = model_choices.get("message_memory")
    if memory is None and r is not None and model.message_tokens:
        memory = r.message_memory
    if memory is not None:
        model = model.replace(message_memory=memory)  # BackboneConfig refuses it without tokens
    if model != base.model:
        changes["model"] = model
    return base.replace(**changes)


MODEL_CHOICES = ("message_head", "message_tokens", "message_memory", "message_aggregation", "address_head")
"""The model options :func:`configure` takes beside TrainConfig's fields."""
