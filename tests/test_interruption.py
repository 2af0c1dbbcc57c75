"""Interruption anywhere: a tiny run killed at many points and re-run ends where an uninterrupted one does.

Each kill runs ``tests/train_driver.py`` in a subprocess (SIGKILL at a chosen point: during each
phase, inside a checkpoint write, between phases, plus a few random times), re-runs it until it
finishes, and compares the final weights, summary and metrics with a run never interrupted.
Two processes on one run directory: the second is refused. SIGTERM saves and stops with a message.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from agents.training.checkpoint import RunLock, load_checkpoint, read_metrics

REPO = Path(__file__).resolve().parents[1]
TIMING_KEYS = ("time_share", "time_seconds", "seconds")


def drive(run_dir: Path, kill: str | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    env.pop("COOPVLN_TEST_KILL", None)
    if kill:
        env["COOPVLN_TEST_KILL"] = kill
    cmd = [sys.executable, "-m", "tests.train_driver", str(run_dir)]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


def strip_timings(obj):
    if isinstance(obj, dict):
        return {k: strip_timings(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [strip_timings(v) for v in obj]
    return obj


def outcome(run_dir: Path) -> dict:
    """What an interruption must not change: weights, gate, summary, metrics (timings aside)."""
    ckpt = load_checkpoint(run_dir / "checkpoints" / "phase3.pt")
    return {
        "backbone": {k: v.clone() for k, v in ckpt["backbone"].items()},
        "gate": ckpt["gate_mlp"],
        "summary": strip_timings(json.loads((run_dir / "summary.json").read_text())),
        "gate_stats": strip_timings(json.loads((run_dir / "gate_stats.json").read_text())),
        "metrics": strip_timings(read_metrics(run_dir / "metrics.jsonl")),
    }


def assert_same(a: dict, b: dict) -> None:
    assert a["backbone"].keys() == b["backbone"].keys()
    for k in a["backbone"]:
        assert torch.equal(a["backbone"][k], b["backbone"][k]), k
    for k in a["gate"] or {}:
        assert torch.equal(a["gate"][k], b["gate"][k]), k
    assert a["summary"] == b["summary"]
    assert a["gate_stats"] == b["gate_stats"]
    assert a["metrics"] == b["metrics"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    done = drive(run_dir)
    assert done.returncode == 0, done.stderr
    return outcome(run_dir)


KILL_CHAIN = [
    "batch:2",  # phase 1, before its first partial checkpoint
    "write:1",  # inside the first checkpoint write (phase 1's partial at update 2)
    "after:1",  # between phases 1 and 2
    "phase2:1",  # phase 2 trained, its checkpoint not yet written
    "after:2",  # between phases 2 and 3
    "batch:2",  # phase 3
    "write:2",  # inside the checkpoint of phase 3's end
    "calibrate:1",  # after phase 3, in the calibration
]
"""Kill points, one process each, all on one run directory: each re-run resumes the last one."""


@pytest.mark.slow
def test_sigkill_anywhere_then_rerun_equals_an_uninterrupted_run(reference, tmp_path) -> None:
    run_dir = tmp_path / "run"
    for point in KILL_CHAIN:
        killed = drive(run_dir, kill=point)
        assert killed.returncode == -signal.SIGKILL, (point, killed.stderr)  # the kill point was reached
    done = drive(run_dir)
    assert done.returncode == 0, done.stderr
    assert not list(run_dir.rglob("*.tmp"))  # the killed writes' temp files were cleaned
    assert_same(outcome(run_dir), reference)

    rng = random.Random(12)
    run_dir = tmp_path / "random"
    for _ in range(2):  # kills at random wall-clock times, wherever the run is then
        proc = subprocess.Popen(
            [sys.executable, "-m", "tests.train_driver", str(run_dir)],
            cwd=REPO,
            env={**os.environ, "PYTHONHASHSEED": "0"},
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(rng.uniform(2.0, 6.0))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    done = drive(run_dir)
    assert done.returncode == 0, done.stderr
    assert_same(outcome(run_dir), reference)


def test_corrupted_latest_checkpoint_is_named_and_skipped(reference, tmp_path) -> None:
    run_dir = tmp_path / "run"
    assert drive(run_dir, kill="batch:6").returncode == -signal.SIGKILL  # partials at updates 2 and 4
    partial = run_dir / "checkpoints" / "phase1.partial.pt"
    assert (run_dir / "checkpoints" / "phase1.partial.prev.pt").exists()
    data = partial.read_bytes()
    partial.write_bytes(data[: len(data) // 3])
    done = drive(run_dir)
    assert done.returncode == 0, done.stderr
    assert "phase1.partial.pt" in done.stderr and "corrupt" in done.stderr + "truncated", done.stderr
    assert_same(outcome(run_dir), reference)


def test_sigterm_saves_and_says_so(reference, tmp_path) -> None:
    run_dir = tmp_path / "run"
    stopped = drive(run_dir, kill="term:3")
    assert stopped.returncode == 128 + signal.SIGTERM, stopped.stderr
    assert "SIGTERM" in stopped.stderr and "update 3" in stopped.stderr, stopped.stderr
    assert load_checkpoint(run_dir / "checkpoints" / "phase1.partial.pt")["update"] == 3
    done = drive(run_dir)
    assert done.returncode == 0, done.stderr
    assert_same(outcome(run_dir), reference)


def test_second_process_on_a_run_directory_is_refused(tmp_path) -> None:
    run_dir = tmp_path / "run"
    with RunLock(run_dir):
        refused = drive(run_dir)
    assert refused.returncode == 2, refused.stderr
    assert "in use by another process" in refused.stderr and str(os.getpid()) in refused.stderr
    with RunLock(run_dir):  # released by the holder: free again
        pass
