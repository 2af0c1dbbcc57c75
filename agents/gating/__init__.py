"""Communication gates: learned (hindsight), random, entropy, always, none, late, reinforce, guide-only.

All gates share :class:`Gate` (``gate(GateInputs) -> send``), work on any leading batch shape
((E, N) for the vectorized core, (N,) for one env) and never send beyond the budget or the
send mask. :func:`make_gate` builds one by name from the registry (:mod:`agents.gating.registry`);
:func:`register_gate` adds one.
"""

from __future__ import annotations

from agents.gating.base import Gate, GateInputs, enforce_budget
from agents.gating.heuristics import (
    AlwaysGate,
    EntropyGate,
    GuideOnlyGate,
    LateGate,
    NoneGate,
    RandomGate,
    guide_agents,
)
from agents.gating.learned import DEFAULT_TAU, GateMLP, LearnedGate
from agents.gating.registry import GATE_BUILDERS, GateContext, gate_names, make_gate, register_gate
from agents.gating.reinforce import ReinforceGate, TalkHead, discounted_returns, reinforce_loss

GATE_NAMES = gate_names()
"""The built-in gates; :func:`gate_names` also lists gates registered later."""


__all__ = [
    "DEFAULT_TAU",
    "GATE_BUILDERS",
    "GATE_NAMES",
    "GateContext",
    "AlwaysGate",
    "EntropyGate",
    "Gate",
    "GateInputs",
    "GateMLP",
    "GuideOnlyGate",
    "LateGate",
    "LearnedGate",
    "NoneGate",
    "RandomGate",
    "ReinforceGate",
    "TalkHead",
    "discounted_returns",
    "enforce_budget",
    "gate_names",
    "guide_agents",
    "make_gate",
    "register_gate",
    "reinforce_loss",
]
