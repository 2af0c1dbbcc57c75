"""The value sets of the environment's string options, and nothing else.

A constants-only module (no imports), so that the ``coopvln`` command can offer these values as
``choices=`` without importing the env's config and its numpy stack at start-up. The modules that
check the options (``core.config``, ``worlds``) take the sets from here.
"""

WORLD_KINDS = ("procedural", "r2r")
FEATURE_DTYPES = ("float32", "float16")
INSTRUCTION_ACCESS = ("all", "leader", "split", "none")
PARTNER_HEADINGS = ("arrival", "uniform")
ADDRESSING = ("broadcast", "direct")
MAX_BUDGET = 2**31 - 1
"""The largest ``EnvConfig.budget``; any budget above ``talk_rounds + max_steps`` already behaves
as unlimited (and costs what None costs)."""
