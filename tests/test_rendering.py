"""Rendering: the top-down plan marks trajectories and sends; the text summary tells the state."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import render_test
from pettingzoo.utils.conversions import parallel_to_aec

from coopvln_env.errors import ConfigError
from coopvln_env.pettingzoo_env import CoopVLNParallelEnv


def _play(env):
    env.reset(options={"episode_index": 0})
    msg = np.zeros(512, np.float32)
    while env.agents:
        env.step({a: {"move": env.oracle.teacher_action(a), "send": 1, "message": msg} for a in env.agents})


def test_rgb_array_plan(corridor_world):
    pytest.importorskip("matplotlib")
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", render_mode="rgb_array")
    env.reset(options={"episode_index": 0})
    before = env.render()
    _play(env)
    after = env.render()
    assert before.dtype == np.uint8 and before.ndim == 3 and before.shape[2] == 3
    assert before.shape == after.shape and not np.array_equal(before, after)  # the walks and sends are drawn
    colours = {tuple(c) for c in after.reshape(-1, 3)[::7]}
    assert (31, 119, 180) in colours and (214, 39, 40) in colours  # agent_0 and agent_1 lines


def test_ansi_summary_and_no_mode(corridor_world):
    env = CoopVLNParallelEnv(corridor_world, split="val_unseen", render_mode="ansi", budget=2)
    _play(env)
    text = env.render()
    assert "agent_0" in text and "sent 2/2 at steps [0, 1]" in text and "stopped" in text
    assert CoopVLNParallelEnv(corridor_world, split="val_unseen").render() is None


def test_pettingzoo_render_harness(corridor_world, capsys):
    """PettingZoo's ``render_test`` on the AEC form, every mode of ``metadata["render_modes"]``.

    ``human`` prints the ansi summary to stdout (the env has no window) and returns None.
    """
    pytest.importorskip("matplotlib")

    def make(render_mode=None):
        return parallel_to_aec(
            CoopVLNParallelEnv(corridor_world, split="val_unseen", render_mode=render_mode)
        )

    assert make().metadata["render_modes"] == ["human", "rgb_array", "ansi"]
    render_test(make, custom_tests={"ansi": lambda res: "agent_0" in res})
    assert "agent_0" in capsys.readouterr().out  # what human mode showed
    with pytest.raises(ConfigError, match="render_mode='window'"):
        make("window")
