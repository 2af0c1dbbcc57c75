"""The value sets of the agents' string options, and nothing else.

A constants-only module (no imports), so that the ``coopvln`` command offers them as
``choices=`` without importing torch; ``TrainConfig``, the evaluation and the benchmark check
their options against these same tuples.
"""

PHASE1_MODES = ("teacher", "student", "mixed")
STUDENT_ACTIONS = ("sample", "argmax")
GATE_KINDS = ("learned", "reinforce")
"""The gates ``coopvln train --gate`` trains (the others are heuristics over a trained run)."""
FINISHED_PARTNER_RULES = ("exclude", "zero")
GATE_LOSSES = ("balanced", "plain")
PHASE1_MESSAGES = ("off", "always", "random")
LABEL_RULES = ("paper", "sender", "counterfactual")
"""Phase-2 hindsight labels (agents.training.labels): whose gate a step trains and why."""
ENV_BACKENDS = ("auto", "numpy", "torch")
OBS_MODES = ("indices", "features")
PROTOCOLS = ("closed-loop", "open-loop")
"""Evaluation protocols: closed loop (the default, always) and the paper's open-loop replay."""
MESSAGE_CONTROLS = ("shuffled", "noise")
"""Message contents that carry no information about the sender's episode (None = real)."""
RECIPE_NAMES = ("paper", "leader", "split", "instruction-free")
"""The training recipes of :mod:`agents.training.recipes` (which checks it holds exactly these)."""
DEFAULT_RECIPES = {"leader": "leader", "split": "split"}
"""``instruction_access`` -> the recipe the CLI applies without ``--recipe`` (the paper setting and
the instruction-free control train as configured: no recipe)."""
MAX_SEED = 2**32 - 1
"""Largest training seed: numpy's and torch's generators both take it, and seeds are saved as JSON ints."""
MESSAGE_AGGREGATIONS = ("mean", "attention")
"""How a receiver combines several partners' messages (``BackboneConfig.message_aggregation``)."""
