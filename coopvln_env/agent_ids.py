"""Agent ids, ``agent_0`` ... ``agent_{N-1}``: the one place that formats and parses them.

PettingZoo keys every observation, action and reward by these strings; the core, the adapter,
the naive benchmark twin and the agents all need the same spelling, so none of them writes it.
"""

from __future__ import annotations

from coopvln_env.errors import ConfigError

AGENT_PREFIX = "agent_"


def agent_id(index: int) -> str:
    """``3 -> "agent_3"``."""
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise ConfigError(f"an agent index must be an int >= 0, got {index!r}")
    return f"{AGENT_PREFIX}{index}"


def agent_ids(num_agents: int) -> list[str]:
    """The ids of ``num_agents`` agents, in index order."""
    if isinstance(num_agents, bool) or not isinstance(num_agents, int) or num_agents < 0:
        raise ConfigError(f"the number of agents must be an int >= 0, got {num_agents!r}")
    return [f"{AGENT_PREFIX}{k}" for k in range(num_agents)]


def agent_index(name: object) -> int:
    """``"agent_3" -> 3``; a ConfigError naming the id when it is not ``agent_<k>``.

    The digits must be canonical (``agent_03`` is refused), so that
    ``agent_id(agent_index(s)) == s`` for every accepted ``s``.
    """
    text = str(name)
    digits = text[len(AGENT_PREFIX) :]
    if (
        not text.startswith(AGENT_PREFIX)
        or not (digits.isascii() and digits.isdigit())
        or str(int(digits)) != digits
    ):
        raise ConfigError(f"agent ids look like 'agent_<k>' (k = 0, 1, ...), got {name!r}")
    return int(digits)
