"""Agent ids and the "reject unknown keys" plumbing: the small rules every layer shares."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from coopvln_env.agent_ids import agent_id, agent_ids, agent_index
from coopvln_env.config_fields import dataclass_from_mapping
from coopvln_env.core.config import EnvConfig
from coopvln_env.errors import ConfigError


def test_agent_ids_round_trip():
    assert agent_ids(3) == ["agent_0", "agent_1", "agent_2"] and agent_ids(0) == []
    assert [agent_index(a) for a in agent_ids(12)] == list(range(12))
    assert agent_id(7) == "agent_7"


@pytest.mark.parametrize(
    "bad", ["agent", "agent_", "agent_x", "agent_03", "agent_-1", "robot_1", "agent_²", 3]
)
def test_bad_agent_ids_name_the_id(bad):
    with pytest.raises(ConfigError, match="agent_<k>") as err:
        agent_index(bad)
    assert repr(bad) in str(err.value)


def test_bad_agent_counts():
    with pytest.raises(ConfigError):
        agent_ids(-1)
    with pytest.raises(ConfigError):
        agent_id(True)


@dataclass(frozen=True)
class _Inner:
    a: int = 1


@dataclass(frozen=True)
class _Outer:
    inner: _Inner = field(default_factory=_Inner)
    b: int = 2


def test_dataclass_from_mapping_checks_nested_configs():
    build = lambda d: dataclass_from_mapping(_Inner, d)  # noqa: E731 - a one-line builder
    assert dataclass_from_mapping(_Outer, {"inner": {"a": 5}}, nested={"inner": build}) == _Outer(_Inner(5))
    with pytest.raises(ConfigError, match=r"unknown _Outer fields \['c'\]; known: \['b', 'inner'\]"):
        dataclass_from_mapping(_Outer, {"c": 1})
    with pytest.raises(ConfigError, match=r"unknown _Inner fields \['z'\]"):
        dataclass_from_mapping(_Outer, {"inner": {"z": 1}}, nested={"inner": build})
    with pytest.raises(ConfigError, match="mapping"):
        dataclass_from_mapping(_Outer, [("b", 1)])  # type: ignore[arg-type]


def test_env_config_from_kwargs():
    cfg = EnvConfig.from_kwargs(num_agents=3, rewards={"success": 5.0})
    assert cfg.num_agents == 3 and cfg.rewards.success == 5.0 and cfg.rewards.failure == -2.0
    with pytest.raises(ConfigError, match=r"unknown reward option\(s\) \['bonus'\]"):
        EnvConfig.from_kwargs(rewards={"bonus": 1.0})
    with pytest.raises(ConfigError, match=r"unknown environment option\(s\) \['agents'\]"):
        EnvConfig.from_kwargs(agents=2)
