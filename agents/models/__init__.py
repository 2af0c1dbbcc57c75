"""The navigation backbone: instruction encoders, CrossModalAttention, GRU and dot-product scoring."""

from __future__ import annotations

from agents.models.backbone import (
    MASKED_LOGIT,
    CrossModalAttention,
    InstructionMemory,
    NavBackbone,
    RecurrentState,
    StepInputs,
    StepOutput,
    masked_entropy,
    merge_state,
)
from agents.models.config import BackboneConfig
from agents.models.encoders import (
    GRUInstructionEncoder,
    InstructionEncoder,
    MiniLMEncoder,
    TransformerInstructionEncoder,
    build_encoder,
    load_minilm,
)

__all__ = [
    "MASKED_LOGIT",
    "BackboneConfig",
    "CrossModalAttention",
    "GRUInstructionEncoder",
    "InstructionEncoder",
    "InstructionMemory",
    "MiniLMEncoder",
    "NavBackbone",
    "RecurrentState",
    "StepInputs",
    "StepOutput",
    "TransformerInstructionEncoder",
    "build_encoder",
    "load_minilm",
    "masked_entropy",
    "merge_state",
]
