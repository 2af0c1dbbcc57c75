"""Every script in examples/ runs with --smoke, as a user would run it, in a subprocess."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCRIPTS = sorted(p.name for p in EXAMPLES.glob("*.py"))


def run_example(name: str, *args: str, cwd: Path) -> dict:
    """Run one example with ``--smoke`` and return its last JSON line."""
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), "--smoke", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"{name} exited {proc.returncode}:\n{proc.stderr[-3000:]}"
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, f"{name} printed no JSON line:\n{proc.stdout[-2000:]}"
    return json.loads(lines[-1])


# Examples with a test of their own below; every other one gets the plain smoke run.
CHECKED_BELOW = {"vector_oracle.py", "random_rollout.py", "render_episode.py", "token_channel.py"}


def test_the_design_card_examples_exist():
    for name in (
        "random_rollout.py",
        "vector_oracle.py",
        "compare_gates.py",
        "custom_gate.py",
        "real_r2r_geometric.py",
        "render_episode.py",
    ):
        assert name in SCRIPTS, f"examples/{name} is missing"


# Examples of optional trainers, and the packages their extras install (README, "Optional extras").
# Without them the example is skipped with the reason; CI installs every extra and sets
# COOPVLN_REQUIRE_EXTRAS=1, which turns such a skip into a failure, so CI still proves each trains.
NEEDS = {
    "benchmarl_mappo.py": ("benchmarl", "[benchmarl] + benchmarl"),
    "rllib_ppo.py": ("ray.rllib", "[rllib]"),
    "sb3_vector.py": ("stable_baselines3", "[sb3]"),
    "token_channel.py": ("sb3_contrib", "[sb3]"),
}


def require_extra(name: str) -> None:
    """Skip (or fail under COOPVLN_REQUIRE_EXTRAS=1) an example whose trainer is not installed."""
    if name not in NEEDS:
        return
    module, extra = NEEDS[name]
    try:
        found = importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # the parent package (ray) is absent
        found = False
    if found:
        return
    reason = f"examples/{name} needs {module}: pip install -e '.{extra}'"
    if os.environ.get("COOPVLN_REQUIRE_EXTRAS") == "1":
        pytest.fail(f"COOPVLN_REQUIRE_EXTRAS=1 but {reason}")
    pytest.skip(reason)


def test_every_optional_example_names_its_package():
    """An example importing a trainer outside the test extra must be listed in NEEDS."""
    optional = ("benchmarl", "ray", "stable_baselines3", "sb3_contrib")
    for name in SCRIPTS:
        text = (EXAMPLES / name).read_text()
        imported = [m for m in optional if f"import {m}" in text or f"from {m}" in text]
        assert not imported or name in NEEDS, f"examples/{name} imports {imported} but is not in NEEDS"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(SCRIPTS) - CHECKED_BELOW))
def test_example_runs_with_smoke(name, tmp_path):
    require_extra(name)
    out = run_example(name, cwd=tmp_path)
    assert out, f"{name} printed an empty JSON object"


def test_vector_oracle_reaches_every_goal(tmp_path):
    out = run_example("vector_oracle.py", cwd=tmp_path)
    assert out["agents_finished"] > 0
    assert out["oracle_success_rate"] == 1.0


def test_random_rollout_respects_the_budget(tmp_path):
    out = run_example("random_rollout.py", cwd=tmp_path)
    # 3 episodes, budget 3 per agent per episode: the env never lets more through.
    assert all(0 < n <= 3 * 3 for n in out["sends"].values()), out
    assert out["aec_turns"] > 0


def test_render_episode_writes_png_frames_and_a_gif(tmp_path):
    out = run_example("render_episode.py", "--out", str(tmp_path / "frames"), cwd=tmp_path)
    frames = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert len(frames) == out["frames"] >= 2
    assert frames[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "frames" / "episode.gif").read_bytes()[:6] == b"GIF89a"


@pytest.mark.slow
def test_token_channel_trains_and_evaluates_three_ways(tmp_path):
    require_extra("token_channel.py")
    out = run_example("token_channel.py", cwd=tmp_path)
    for key in ("iterations", "env_steps", "illegal_moves", "seconds_per_iteration", "env_steps_per_second"):
        assert key in out, key
    assert out["illegal_moves"] == 0 and out["iterations"] == 2
    for mode in ("real", "shuffled", "random"):
        assert len(out[mode]["success_rate"]) == 2 and len(out[mode]["return"]) == 2
