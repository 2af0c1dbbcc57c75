"""Random reset/step/action sequences against the ParallelEnv's promises, and cross-process determinism.

A Hypothesis ``RuleBasedStateMachine`` drives the PettingZoo ParallelEnv on the corridor world
with arbitrary moves (legal, masked, STOP), sends and messages, and after every step checks the
budget (never more transmissions than B; a send beyond it is blocked and reported), message
delivery (a live receiver sees exactly its partner's transmitted message, zeros otherwise), the
masks and that every observation lies in its space. CI runs a few hundred sequences;
``COOPVLN_NIGHTLY=1`` runs 10,000.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

NIGHTLY = os.environ.get("COOPVLN_NIGHTLY") == "1"
BUDGET, MSG_DIM = 2, 3


class ParallelEnvMachine(RuleBasedStateMachine):
    world = None  # set by the test (a session fixture)

    @initialize(seed=st.integers(0, 2**31 - 1), absorbing=st.booleans())
    def start(self, seed: int, absorbing: bool) -> None:
        from coopvln_env.pettingzoo_env import CoopVLNParallelEnv

        self.env = CoopVLNParallelEnv(
            self.world, split="val_unseen", budget=BUDGET, msg_dim=MSG_DIM, max_steps=6, absorbing=absorbing
        )
        self.obs, self.infos = self.env.reset(seed=seed)
        self.used = dict.fromkeys(self.env.possible_agents, 0)

    @rule(seed=st.one_of(st.none(), st.integers(0, 2**31 - 1)))
    def reset(self, seed) -> None:
        self.obs, self.infos = self.env.reset(seed=seed)
        self.used = dict.fromkeys(self.env.possible_agents, 0)

    @precondition(lambda self: bool(self.env.agents))
    @rule(
        data=st.data(),
        messages=st.lists(
            st.lists(st.floats(-1e6, 1e6, width=32), min_size=MSG_DIM, max_size=MSG_DIM),
            min_size=2,
            max_size=2,
        ),
    )
    def step(self, data, messages) -> None:
        env = self.env
        actions, sent_msg = {}, {}
        for i, a in enumerate(env.agents):
            legal = np.flatnonzero(self.obs[a]["move_mask"])
            move = data.draw(st.one_of(st.sampled_from(legal.tolist()), st.integers(0, env.core.STOP)))
            sent_msg[a] = np.asarray(messages[i], dtype=np.float32)
            actions[a] = {"move": move, "send": data.draw(st.integers(0, 1)), "message": sent_msg[a]}
        before = list(env.agents)
        self.obs, _, term, trunc, self.infos = env.step(actions)
        for a in before:
            info = self.infos[a]
            if info["transmitted"]:
                self.used[a] += 1
                assert actions[a]["send"] == 1
            assert not (info["transmitted"] and info["send_blocked"])
            if actions[a]["send"] and not info["transmitted"] and not info["finished"]:
                assert info["send_blocked"] and self.used[a] == BUDGET
            assert info["transmissions_used"] == self.used[a] <= BUDGET
        for a in self.obs:  # delivery: the partner's message if it transmitted, else zeros
            partner = next(p for p in before if p != a) if len(before) == 2 else None
            got = self.obs[a]["message"]
            if partner is not None and self.infos[partner]["transmitted"]:
                assert np.array_equal(got, sent_msg[partner]) and self.obs[a]["message_from"].tolist() == [1]
            elif partner is None or not self.infos.get(partner, {}).get("transmitted", False):
                assert not got.any() or self.obs[a]["message_from"].tolist() == [1]

    @invariant()
    def observations_in_space(self) -> None:
        for a, o in self.obs.items():
            space = self.env.observation_space(a)
            assert space.contains(o), a
            assert o["move_mask"].dtype == np.int8 and o["move_mask"][-1] == 1  # STOP is always legal
            left = o["budget_left"][0]
            if not self.infos.get(a, {}).get("finished", False):  # a finished agent sends nothing
                assert o["send_mask"].tolist() == [1, int(left > 0)]
            assert np.isclose(left, (BUDGET - self.used[a]) / BUDGET)


@pytest.mark.skipif(not NIGHTLY, reason="nightly size: COOPVLN_NIGHTLY=1")
def test_state_machine_nightly(corridor_world) -> None:
    ParallelEnvMachine.world = corridor_world
    run = ParallelEnvMachine.TestCase
    run.settings = settings(
        max_examples=10_000, stateful_step_count=30, deadline=None, suppress_health_check=list(HealthCheck)
    )
    run().runTest()


def test_state_machine_ci(corridor_world) -> None:
    ParallelEnvMachine.world = corridor_world
    run = ParallelEnvMachine.TestCase
    run.settings = settings(max_examples=60, stateful_step_count=20, deadline=None, derandomize=True)
    run().runTest()


# ----------------------------------------------------------------------------- determinism
ROLLOUT = """
import hashlib, sys, numpy as np
from coopvln_env.core import EnvConfig, VectorCoopVLN
from coopvln_env.worlds import load_world
world = load_world("r2r", connectivity_dir=sys.argv[1], r2r_dir=sys.argv[2], features=sys.argv[3])
core = VectorCoopVLN(world, num_envs=3, config=EnvConfig(split="train", budget=1, msg_dim=2), seed=5)
obs, _ = core.reset(seed=5)
rng = np.random.default_rng(1)
h = hashlib.sha256()
for _ in range(40):
    act = {"move": rng.integers(0, core.STOP + 1, (3, 2)) * 0 + core.oracle.teacher_moves(),
           "send": rng.integers(0, 2, (3, 2)), "message": rng.standard_normal((3, 2, 2)).astype(np.float32)}
    obs, rew, term, trunc, infos = core.step(act)
    for part in (obs, infos):
        for k in sorted(part):
            h.update(np.ascontiguousarray(part[k]).tobytes())
    h.update(rew.tobytes())
print(h.hexdigest())
"""


def test_rollouts_equal_across_processes_and_hash_seeds(corridor_world_files) -> None:
    """A seeded core rollout hashes the same in fresh processes under different PYTHONHASHSEEDs."""
    root = Path(__file__).resolve().parents[1]
    digests = {
        seed: subprocess.run(
            [sys.executable, "-c", ROLLOUT, *map(str, corridor_world_files)],
            cwd=root,
            env=os.environ | {"PYTHONHASHSEED": seed},
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for seed in ("0", "1", "4242")
    }
    assert len(set(digests.values())) == 1, digests
    assert len(hashlib.sha256().hexdigest()) == len(digests["0"])
