"""Rendering: a top-down plan of the scan (``rgb_array``) and a text summary (``ansi``).

Pure functions of the env's state; matplotlib is imported only when a picture is asked for
(the ``render`` extra), with the Agg backend so that it works without a display.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from coopvln_env.core.vector_env import VectorCoopVLN
from coopvln_env.worlds import World


class RenderableEnv(Protocol):
    """The public state rendering reads (what :class:`~coopvln_env.pettingzoo_env.CoopVLNParallelEnv` offers)."""

    core: VectorCoopVLN
    world: World
    possible_agents: list[str]

    def trajectories(self) -> list[dict]: ...

    def sends(self, agent: str) -> list[tuple[int, int]]: ...

    def stopped(self, agent: str) -> bool: ...


AGENT_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


def render_ansi(env: RenderableEnv) -> str:
    """One line per agent: where it is, how far it walked, messages used, whether it finished."""
    core = env.core
    ep = core.episode(0)
    lines = [
        f"{ep.instr_id} scan {ep.scan}  step {int(core.steps.max())}/{core.config.max_steps}  {ep.instruction[:70]}"
    ]
    budget = "inf" if core.config.budget is None else core.config.budget
    trajectories = _walks(env)
    for i, agent in enumerate(env.possible_agents):
        walk = trajectories.get(agent, [])
        state = "active" if core.active[i] else ("stopped" if env.stopped(agent) else "done")
        sent_at = [step for step, _ in env.sends(agent)]
        lines.append(
            f"  {agent}: at {walk[-1][:8] if walk else '?'}  moves {max(len(walk) - 1, 0)}  "
            f"sent {int(core.used[i])}/{budget} at steps {sent_at}  {state}"
        )
    return "\n".join(lines)


def _walks(env: RenderableEnv) -> dict[str, list[str]]:
    """Each agent's viewpoint ids this episode, from the env's R2R trajectory records."""
    return {t["agent"]: [vp for vp, _, _ in t["trajectory"]] for t in env.trajectories()}


def plan_figure(
    world: World,
    scan: str,
    trajectories: dict[str, list[str]],
    reference: list[str],
    sent_at: dict[str, list[int]],
    title: str = "",
):
    """A matplotlib Figure: graph edges, the reference path, each agent's walk and its send points."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    g = world.graphs[scan]
    fig = Figure(figsize=(6, 6), dpi=80)
    ax = fig.add_subplot(1, 1, 1)
    xy = g.positions[:, :2]
    for i in range(g.num_nodes):
        for j in g.neighbours_of(i):
            if i < j:
                ax.plot(*xy[[i, j]].T, color="#cccccc", lw=0.6, zorder=1)
    ax.scatter(*xy.T, s=6, color="#999999", zorder=2)
    ref = np.array([xy[g.node(v)] for v in reference])
    ax.plot(*ref.T, ls="--", lw=2.5, color="black", alpha=0.5, zorder=3, label="reference")
    ax.scatter(*ref[-1], marker="*", s=220, color="gold", edgecolor="black", zorder=6, label="goal")
    for k, (agent, traj) in enumerate(trajectories.items()):
        c = AGENT_COLOURS[k % len(AGENT_COLOURS)]
        pts = np.array([xy[g.node(v)] for v in traj])
        ax.plot(*pts.T, lw=2, color=c, zorder=4, label=agent)
        ax.scatter(*pts[0], s=60, color=c, edgecolor="black", zorder=5)
        for s in sent_at.get(agent, []):
            p = pts[min(s, len(pts) - 1)]
            ax.scatter(*p, marker="o", s=160, facecolors="none", edgecolors=c, lw=2, zorder=5)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="best", fontsize=7)
    ax.set_xticks([])
    ax.set_yticks([])
    return fig


def figure_to_array(fig) -> np.ndarray:
    """(H, W, 3) uint8 pixels of a Figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def render_rgb(env: RenderableEnv) -> np.ndarray:
    """The ParallelEnv's current episode as an (H, W, 3) uint8 top-down plan."""
    ep = env.core.episode(0)
    # Sends are marked at the viewpoint the sender stood on when it sent (its trajectory entry then).
    sent = {a: [entry for _, entry in env.sends(a)] for a in env.possible_agents}
    return figure_to_array(
        plan_figure(env.world, ep.scan, _walks(env), list(ep.path), sent, title=ep.instruction[:90])
    )
