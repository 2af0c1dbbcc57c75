"""The ``coopvln`` command as a user runs it: subprocesses, JSON output, exit codes on bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest


def run_cli(*args, check=True, env=None):
    proc = subprocess.run(
        [sys.executable, "-m", "agents.cli", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"coopvln {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def test_data_stats_on_real_data(connectivity_dir, r2r_dir):
    d = json.loads(
        run_cli("data", "stats", "--connectivity", connectivity_dir, "--r2r", r2r_dir, "--json").stdout
    )
    assert (d["scans"], d["nodes"], d["edges"], d["max_degree"]) == (72, 8589, 17563, 13)
    got = {s: (v["paths"], v["instructions"], v["scans"]) for s, v in d["splits"].items()}
    assert got == {"train": (4675, 14039, 61), "val_seen": (340, 1021, 56), "val_unseen": (783, 2349, 11)}
    only_graphs = json.loads(run_cli("data", "stats", "--connectivity", connectivity_dir, "--json").stdout)
    assert only_graphs["nodes"] == 8589 and only_graphs["splits"] == {}
    only_r2r = json.loads(run_cli("data", "stats", "--world", "r2r", "--r2r", r2r_dir, "--json").stdout)
    assert only_r2r["splits"]["val_seen"]["instructions"] == 1021 and "nodes" not in only_r2r
    text = run_cli("data", "stats", "--connectivity", connectivity_dir, "--r2r", r2r_dir).stdout
    assert "8,589 nodes" in text and "val_unseen" in text


def test_data_stats_on_graphs_never_seen(corridor_world_files):
    conn, r2r, _ = corridor_world_files
    d = json.loads(run_cli("data", "stats", "--connectivity", conn, "--r2r", r2r, "--json").stdout)
    assert (d["scans"], d["nodes"], d["edges"], d["max_degree"]) == (1, 8, 7, 2)
    assert d["splits"]["train"] == {**d["splits"]["train"], "paths": 3, "instructions": 9, "scans": 1}


def test_broken_copies_of_real_files_fail_with_the_file_named(tmp_path, connectivity_dir, r2r_dir):
    conn = tmp_path / "conn"
    conn.mkdir()
    src = connectivity_dir / "8194nk5LbLH_connectivity.json"
    broken = conn / src.name
    broken.write_text(src.read_text()[:5000])
    proc = run_cli("data", "stats", "--connectivity", conn, "--json", check=False)
    assert proc.returncode != 0 and str(broken) in proc.stderr and "malformed JSON" in proc.stderr
    # A reference path whose viewpoints are not adjacent, in a copy of the real val_unseen split.
    shutil.copy(src, broken)
    items = json.loads((r2r_dir / "R2R_val_unseen.json").read_text())
    items = [i for i in items if i["scan"] == "8194nk5LbLH"][:3]
    items[1]["path"] = [items[1]["path"][0], items[1]["path"][-1]]
    r2r = tmp_path / "r2r"
    r2r.mkdir()
    (r2r / "R2R_val_unseen.json").write_text(json.dumps(items))
    proc = run_cli("data", "stats", "--connectivity", conn, "--r2r", r2r, check=False)
    assert (
        proc.returncode == 2
        and "not adjacent" in proc.stderr
        and f"path_id {items[1]['path_id']}" in proc.stderr
    )
    items[1]["scan"] = "XXXXXXXXXXX"
    (r2r / "R2R_val_unseen.json").write_text(json.dumps(items))
    proc = run_cli("data", "stats", "--connectivity", conn, "--r2r", r2r, check=False)
    assert proc.returncode == 2 and "unknown scan 'XXXXXXXXXXX'" in proc.stderr


def test_policy_random_without_a_run_is_an_error_not_a_random_walk(corridor_world_files):
    """``random`` is the matched-rate gate of a run; without ``--run`` it must not mean the random walk."""
    conn, r2r, feats = corridor_world_files
    proc = run_cli("eval", "--policy", "random", "--connectivity", conn, "--r2r", r2r, check=False)
    assert proc.returncode == 2 and "--run" in proc.stderr and "random-walk" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_only_package_errors_are_one_line_messages(monkeypatch, capsys):
    """CoopVLNError -> one line and exit 2; any other exception is a bug and propagates (exit 1)."""
    from agents import cli
    from agents.commands import bench
    from coopvln_env.errors import ConfigError

    def bad_input(args):
        raise ConfigError("the input is bad")

    def bug(args):
        raise ValueError("a bug")

    monkeypatch.setattr(bench, "cmd_bench_env", bad_input)
    assert cli.main(["bench", "env"]) == 2
    assert capsys.readouterr().err.strip() == "coopvln: error: the input is bad"
    monkeypatch.setattr(bench, "cmd_bench_env", bug)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["bench", "env"])


def test_missing_directory_is_a_clear_error(tmp_path):
    proc = run_cli("data", "stats", "--connectivity", tmp_path / "absent", check=False)
    assert (
        proc.returncode == 2
        and "connectivity directory not found" in proc.stderr
        and "Traceback" not in proc.stderr
    )


def test_eval_stop_baseline_matches_the_standard_evaluator(connectivity_dir, r2r_dir):
    for split, (ne, ndtw, cls) in {
        "val_seen": (10.18, 0.209, 0.178),
        "val_unseen": (9.48, 0.225, 0.182),
    }.items():
        out = json.loads(
            run_cli(
                "eval",
                "--policy",
                "stop",
                "--world",
                "r2r",
                "--connectivity",
                connectivity_dir,
                "--r2r",
                r2r_dir,
                "--features",
                "geometric",
                "--split",
                split,
                "--json",
            ).stdout
        )
        m = out["metrics"]["agent_0"]
        assert set(m) == {"TL", "NE", "SR", "OSR", "SPL", "nDTW", "SDTW", "CLS"}
        assert (
            abs(m["NE"] - ne) < 0.01
            and abs(m["nDTW"] - ndtw) < 0.002
            and abs(m["CLS"] - cls) < 0.002
            and m["SR"] == 0
        )
        assert (
            out["episodes"] == {"val_seen": 1021, "val_unseen": 2349}[split] and out["messages"]["total"] == 0
        )


def test_eval_random_walk_writes_trajectories_that_score_offline(tmp_path, corridor_world_files):
    conn, r2r, feats = corridor_world_files
    flags = ["--connectivity", conn, "--r2r", r2r, "--features", feats, "--split", "val_unseen"]
    out = json.loads(run_cli("eval", "--policy", "random-walk", *flags, "--out", tmp_path, "--json").stdout)
    sr = out["metrics"]["agent_0"]["SR"]
    assert out["episodes"] == 6 and sr * 6 == pytest.approx(round(sr * 6)) and 0 <= round(sr * 6) <= 6
    for agent in ("agent_0", "agent_1"):
        sub = tmp_path / f"val_unseen_{agent}.json"
        scores = json.loads(run_cli("score", *flags, "--submission", sub, "--agent", agent, "--json").stdout)
        assert scores == pytest.approx(out["metrics"][agent])
    entries = json.loads((tmp_path / "val_unseen_agent_0.json").read_text())
    (tmp_path / "partial.json").write_text(json.dumps(entries[:-1]))
    proc = run_cli("score", *flags, "--submission", tmp_path / "partial.json", check=False)
    assert proc.returncode == 2 and "have no trajectory" in proc.stderr and "partial.json" in proc.stderr


def test_unknown_policy_without_run_and_bad_world_flags(corridor_world_files):
    conn, r2r, feats = corridor_world_files
    proc = run_cli(
        "eval", "--policy", "learned", "--connectivity", conn, "--r2r", r2r, "--features", feats, check=False
    )
    assert proc.returncode == 2 and "--run" in proc.stderr
    proc = run_cli("eval", "--world", "procedural", "--connectivity", conn, check=False)
    assert proc.returncode == 2 and "cannot be combined" in proc.stderr


def test_bench_rows_have_the_documented_fields(corridor_world):
    from coopvln_env.bench.env_bench import bench_world

    rows = bench_world(corridor_world, "line", seconds=0.02, batches=(1, 4))
    assert {r["impl"] for r in rows} == {"naive", "parallel_env", "vector_core"}
    for r in rows:
        assert {"impl", "batch", "mode", "dtype", "agent_steps_per_s", "vs_naive", "vs_memcpy"} <= set(r)
        assert r["agent_steps_per_s"] > 0 and r["vs_memcpy"] > 0
        # The ParallelEnv rows alone carry the ratio timed in alternating windows with the naive env.
        assert ("vs_naive_paired" in r) == (r["impl"] == "parallel_env")
        if r["impl"] == "parallel_env":
            low, high = r["vs_naive_paired_range"]
            assert 0 < low <= r["vs_naive_paired"] <= high
    assert {(r["mode"], r["dtype"]) for r in rows if r["impl"] == "vector_core"} == {
        ("features", "float32"),
        ("features", "float16"),
        ("indices", "float32"),
        ("indices", "float16"),
    }


@pytest.mark.slow
def test_train_quick_then_eval_beats_the_model_free_baselines(tmp_path):
    """The README's main job in miniature, as a user runs it: two subprocesses on the default world."""
    run = tmp_path / "run"
    run_cli("train", "--quick", "--out", run)
    assert (run / "config.json").is_file() and (run / "metrics.jsonl").is_file()
    learned = json.loads(
        run_cli(
            "eval", "--run", run, "--policy", "learned", "--budget", 3, "--split", "val_unseen", "--json"
        ).stdout
    )
    assert learned["episodes"] == 900 and learned["messages"]["per_episode"]["agent_0"] <= 3
    assert "gate" in learned
    sr = learned["metrics"]["agent_0"]["SR"]
    for baseline in ("random-walk", "stop"):
        base = json.loads(run_cli("eval", "--policy", baseline, "--split", "val_unseen", "--json").stdout)
        assert sr >= base["metrics"]["agent_0"]["SR"] + 0.05, (baseline, sr, base["metrics"]["agent_0"]["SR"])


def test_eval_message_control_flag_runs_the_control(tiny_world, tiny_run, monkeypatch, capsys):
    """``coopvln eval --run R --message-control shuffled`` is the API's ``message_control``: same
    sends, other contents; without a run the flag is refused (a model-free policy sends nothing)."""
    from agents import cli
    from agents.commands import evaluate
    from agents.evaluation import evaluate_run

    monkeypatch.setattr(evaluate, "load_world_from_flags", lambda args, splits=None: tiny_world)
    argv = ["eval", "--run", str(tiny_run), "--policy", "always", "--budget", "none"]
    argv += ["--split", "val_unseen", "--num-envs", "4", "--threads", "1", "--json"]
    assert cli.main(argv + ["--message-control", "shuffled"]) == 0
    shuffled = json.loads(capsys.readouterr().out)
    api = evaluate_run(
        tiny_world, tiny_run, "always", None, "val_unseen", num_envs=4, threads=1, message_control="shuffled"
    )
    assert shuffled["message_control"] == "shuffled"
    assert shuffled["metrics"] == json.loads(json.dumps(api["metrics"]))
    assert cli.main(argv) == 0
    real = json.loads(capsys.readouterr().out)
    assert real["message_control"] is None and real["messages"] == shuffled["messages"]
    assert real["steps"]["cosine"] != shuffled["steps"]["cosine"]  # the contents did change
    assert cli.main(["eval", "--policy", "stop", "--message-control", "noise"]) == 2
    assert "--message-control needs a trained run" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--policies", ""], "--policies"),
        (["--policies", "learned,,none"], "--policies"),
        (["--budgets", ""], "--budgets"),
        (["--budgets", "1,-2"], "--budgets"),
        (["--budgets", str(2**40)], "--budgets"),
        (["--seeds", "3-1,0"], "--seeds"),
        (["--seeds", "0-10000000000"], "--seeds"),
        (["--seeds", str(2**64)], "--seeds"),
        (["--splits", ",,"], "--splits"),
    ],
)
def test_axis_strings_are_parsed_strictly_before_any_work(argv, flag, tmp_path, capsys):
    """Empty lists, empty ranges and out-of-range values: exit 2 naming the flag, nothing created."""
    from agents.cli import main

    out = tmp_path / "bench"
    assert main(["benchmark", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert flag in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("argv", [["--workers", "0"], ["--threads", "0"], ["--max-episodes", "-1"]])
def test_counts_must_be_positive(argv, tmp_path, capsys):
    from agents.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["benchmark", *argv, "--out", str(tmp_path / "b")])
    assert exc.value.code == 2 and argv[0] in capsys.readouterr().err
