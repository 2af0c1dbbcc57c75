"""The naive reference: the cooperative env as a research script would write it.

Same semantics as :class:`coopvln_env.pettingzoo_env.CoopVLNParallelEnv` (same observations,
rewards, budget and message latency), but built the usual way: a ``networkx`` graph queried for
neighbours at every step, each edge's geometry computed once with ``math`` and memoised per
(scan, viewpoint, neighbour) as EnvDrop caches candidates, the candidate order recomputed at
every step, features in a dict keyed by ``(scan, viewpoint)``, and observations assembled per
agent as fresh dicts of arrays. ``coopvln bench env`` times it beside our implementation; tests check that both agree.
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np

from coopvln_env.agent_ids import agent_ids
from coopvln_env.data.episodes import agent_start_indices
from coopvln_env.graph.geometry import (
    HEADING_CENTRES,
    NUM_HEADINGS,
    candidate_order,
    start_view_index,
    view_of_direction,
    wrap_heading,
)
from coopvln_env.task import SUCCESS_RADIUS_M


class NaiveCoopVLN:
    """A per-agent, dict-of-dicts implementation (batch 1), for benchmarking only."""

    def __init__(self, world, config) -> None:
        self.config = cfg = config
        self.world = world
        self.episodes = world.episodes(cfg.split)
        self.agents = agent_ids(cfg.num_agents)
        self.graphs = {s: g.to_networkx() for s, g in world.graphs.items()}
        self.dist = {s: dict(nx.all_pairs_dijkstra_path_length(self.graphs[s])) for s in world.graphs}
        self.features = {k: world.features.get(*k) for k in world.features.keys}
        self.rng = np.random.default_rng(0)
        self._edge_cache: dict[tuple[str, str, str], dict] = {}

    def _edge(self, scan: str, vp: str, nb: str) -> dict:
        """Geometry of one edge, memoised per (scan, viewpoint, neighbour) as EnvDrop caches candidates."""
        key = (scan, vp, nb)
        if key not in self._edge_cache:
            g = self.graphs[scan]
            here, p = g.nodes[vp]["position"], g.nodes[nb]["position"]
            dx, dy, dz = p[0] - here[0], p[1] - here[1], p[2] - here[2]
            heading = float(wrap_heading(math.atan2(dx, dy)))
            elevation = math.atan2(dz, math.hypot(dx, dy))
            self._edge_cache[key] = {
                "viewpoint": nb,
                "heading": heading,
                "elevation": elevation,
                "point_id": int(view_of_direction(heading, elevation)),
            }
        return self._edge_cache[key]

    def _candidates(self, scan: str, vp: str) -> list[dict]:
        """Neighbours from networkx at every call, in the candidate order of the conventions."""
        cands = [self._edge(scan, vp, nb) for nb in self.graphs[scan].neighbors(vp)]
        order = candidate_order(
            np.array([c["heading"] for c in cands]), np.array([c["elevation"] for c in cands])
        )
        return [cands[int(j)] for j in order]

    def reset(self, seed: int | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        ep = self.episodes[int(self.rng.integers(len(self.episodes)))]
        self.ep = ep
        starts = agent_start_indices(len(ep.path), len(self.agents))
        self.state = {}
        for a, s in zip(self.agents, starts):
            if s == 0:
                view = start_view_index(ep.heading)
            else:
                view = next(
                    c["point_id"]
                    for c in self._candidates(ep.scan, ep.path[s - 1])
                    if c["viewpoint"] == ep.path[s]
                )
            self.state[a] = {"vp": ep.path[s], "view": view, "steps": 0, "used": 0, "done": False}
        tokens, mask = self.world.vocab.encode(ep.instruction, self.config.instruction_len)
        self.tokens, self.mask = tokens, mask
        self.inbox = {a: [] for a in self.agents}
        return {a: self._obs(a) for a in self.agents}

    def _obs(self, a: str) -> dict:
        cfg, st = self.config, self.state[a]
        feats = self.features[(self.ep.scan, st["vp"])]
        theta = float(HEADING_CENTRES[st["view"] % NUM_HEADINGS])
        k = cfg.max_candidates
        cand = np.zeros((k, feats.shape[1]), dtype=np.float32)
        ang = np.zeros((k, 4), dtype=np.float32)
        mask = np.zeros(k + 1, dtype=np.int8)
        for j, c in enumerate(self._candidates(self.ep.scan, st["vp"])):
            cand[j] = feats[c["point_id"]]
            rel = c["heading"] - theta
            ang[j] = [math.sin(rel), math.cos(rel), math.sin(c["elevation"]), math.cos(c["elevation"])]
            mask[j] = 0 if st["done"] else 1
        mask[k] = 1
        received = self.inbox[a]
        message = (
            np.mean([m for _, m in received], axis=0).astype(np.float32)
            if received
            else np.zeros(cfg.msg_dim, np.float32)
        )
        senders = {s for s, _ in received}
        budget = cfg.budget
        left = 1.0 if budget is None else (0.0 if budget == 0 else (budget - st["used"]) / budget)
        can_send = not st["done"] and (budget is None or st["used"] < budget)
        return {
            "view": feats[st["view"]].copy(),
            "candidates": cand,
            "candidate_angles": ang,
            "move_mask": mask,
            "send_mask": np.array([1, int(can_send)], dtype=np.int8),
            "instruction": self.tokens.copy(),
            "instruction_mask": self.mask.copy(),
            "message": message,
            "message_from": np.array([int(p in senders) for p in self.agents if p != a], dtype=np.int8),
            "budget_left": np.array([left], dtype=np.float32),
            "step_fraction": np.array([min(st["steps"], cfg.max_steps) / cfg.max_steps], dtype=np.float32),
        }

    def step(self, actions: dict):
        cfg = self.config
        goal = self.ep.path[-1]
        d = self.dist[self.ep.scan]
        rewards, terms, truncs, outbox = {}, {}, {}, {a: [] for a in self.agents}
        for a in self.agents:
            st, act = self.state[a], actions[a]
            rewards[a], terms[a], truncs[a] = 0.0, False, False
            if st["done"]:
                continue
            if act["send"] == 1 and (cfg.budget is None or st["used"] < cfg.budget):
                st["used"] += 1
                for b in self.agents:
                    if b != a:
                        outbox[b].append((a, np.asarray(act["message"], dtype=np.float32)))
            cands = self._candidates(self.ep.scan, st["vp"])
            before = d[st["vp"]][goal]
            move = int(act["move"])
            st["steps"] += 1
            if move == cfg.max_candidates:
                st["done"] = True
                terms[a] = True
                ok = before < SUCCESS_RADIUS_M
                rewards[a] = cfg.rewards.success if ok else cfg.rewards.failure
                continue
            if move < len(cands):
                st["vp"], st["view"] = cands[move]["viewpoint"], cands[move]["point_id"]
            rewards[a] = cfg.rewards.progress * (before - d[st["vp"]][goal])
            if st["steps"] >= cfg.max_steps:
                st["done"] = True
                truncs[a] = True
        self.inbox = outbox
        obs = {a: self._obs(a) for a in self.agents}
        return obs, rewards, terms, truncs, {a: {"viewpoint": self.state[a]["vp"]} for a in self.agents}

    @property
    def all_done(self) -> bool:
        return all(st["done"] for st in self.state.values())
