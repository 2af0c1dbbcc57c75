"""Three-phase training on a tiny world: checkpoints, resume, config mismatch, evaluation, analysis."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import agents.training.imitation as imitation_mod
from agents.analysis import alignment_table, firing_patterns, hidden_state_alignment, paired_ttest
from agents.evaluation import evaluate_run
from agents.training import (
    ConfigMismatchError,
    TrainConfig,
    fork_run,
    load_checkpoint,
    read_metrics,
    save_checkpoint,
    train,
)
from agents.training.rollout import episode_batch
from coopvln_env.errors import ConfigError
from tests.helpers import tiny_train_config

POLICIES = ("none", "learned", "random", "entropy", "always", "late")  # every gate of a learned run
METRICS = {"TL", "NE", "SR", "OSR", "SPL", "nDTW", "SDTW", "CLS"}


# ------------------------------------------------------------------ the shared run, layer by layer
# ``tiny_run`` (tests/conftest.py) is trained once with ``tiny_train_config()``; each test below
# reads one layer of it: the run directory, phase 1, phase 2, phase 3 (and calibration),
# evaluation of every policy, and the CLI on top.


def test_run_directory_has_the_config_and_atomic_checkpoints(tiny_run) -> None:
    assert (tiny_run / "config.json").exists()
    assert TrainConfig.load(tiny_run / "config.json") == tiny_train_config()
    for p in (1, 2, 3):
        assert (tiny_run / "checkpoints" / f"phase{p}.pt").exists()
        assert not (tiny_run / "checkpoints" / f"phase{p}.partial.pt").exists()
    assert not list((tiny_run / "checkpoints").glob(".*.tmp"))  # atomic writes leave no temp file


def test_phase1_logs_updates_and_validation(tiny_run) -> None:
    records = read_metrics(tiny_run / "metrics.jsonl")
    assert [r["update"] for r in records if r["phase"] == 1 and "loss" in r] == [1, 2, 3, 4]  # log_every=1
    summary = json.loads((tiny_run / "summary.json").read_text())
    assert "phase1" in summary["validation"] and "phase1" in summary["time_share"]


def test_phase2_trains_the_gate_and_reports_it(tiny_run) -> None:
    records = read_metrics(tiny_run / "metrics.jsonl")
    losses = [r for r in records if r["phase"] == 2 and "gate_train_loss" in r]
    assert [r["epoch"] for r in losses] == [1, 2]  # gate_epochs=2
    gate = json.loads((tiny_run / "summary.json").read_text())["gate"]
    assert {"balanced_accuracy", "chance_balanced_accuracy"} <= set(gate["val"])
    assert gate["train_loss"] == [r["gate_train_loss"] for r in losses]


def test_phase3_checkpoint_and_calibration(tiny_run, tiny_world) -> None:
    ckpt = load_checkpoint(tiny_run / "checkpoints" / "phase3.pt", tiny_train_config())
    assert set(ckpt["versions"]) == {"coopvln", "torch", "numpy"} and ckpt["seed"] == 0
    assert ckpt["config"] == tiny_train_config().to_dict()
    records = read_metrics(tiny_run / "metrics.jsonl")
    assert {r["phase"] for r in records} >= {1, 2, 3, "calibration"}
    stats = json.loads((tiny_run / "gate_stats.json").read_text())
    # The calibrated rate is the learned gate's share of sends over the steps it could send at,
    # measured on train episodes: an evaluation of the learned gate on train at the run's budget
    # fires at about that share (other episodes, so within sampling error).
    assert 0 < stats["sends"] <= stats["eligible_steps"] and "entropy_threshold" in stats
    budget = tiny_train_config().budget
    res = evaluate_run(tiny_world, tiny_run, "learned", budget, "train", num_envs=8, include_steps=True)
    assert res["gate"]["sends"] > 0
    measured = res["gate"]["firing_rate_eligible"]
    assert abs(measured - stats["rate"]) < 0.15, (measured, stats["rate"])
    assert json.loads((tiny_run / "summary.json").read_text())["calibration"]["rate"] == stats["rate"]


def test_every_policy_evaluates_within_the_budget(tiny_run, tiny_world) -> None:
    """Every gate through ``coopvln_env.closed_loop.evaluate_policy``, at B = 1."""
    results = {}
    for policy in POLICIES:
        res = evaluate_run(tiny_world, tiny_run, policy, 1, "val_unseen", num_envs=4, include_steps=True)
        assert set(res["metrics"]["agent_0"]) == METRICS
        assert res["episodes"] == len(tiny_world.episodes("val_unseen"))
        assert res["gate"]["messages_per_episode_by_agent"]["agent_0"] <= 1.0
        json.dumps({k: v for k, v in res.items()})  # JSON-ready
        results[policy] = res
    assert results["none"]["gate"]["sends"] == 0
    assert results["always"]["gate"]["share_steps_0_2"] == 1.0  # budget 1, sent at step 0
    table = alignment_table(results)
    # Messages are the only coupling of the two GRUs: with nothing sent (budget 0) the hidden
    # states are exactly those of `none`, and one message per agent moves them.
    silent = evaluate_run(tiny_world, tiny_run, "always", 0, "val_unseen", num_envs=4, include_steps=True)
    assert silent["gate"]["sends"] == 0
    assert alignment_table({"none": results["none"], "always": silent})["always"]["total"] == 0.0
    assert table["always"]["total"] != 0.0
    assert firing_patterns(results["always"])["sends"] == results["always"]["gate"]["sends"]


def test_model_free_baselines_through_a_run(tiny_run, tiny_world) -> None:
    episodes = len(tiny_world.episodes("val_unseen"))
    for base in ("stop", "random-walk"):
        res = evaluate_run(tiny_world, tiny_run, base, 1, "val_unseen", num_envs=4)
        sr = res["metrics"]["agent_0"]["SR"]
        assert sr * episodes == pytest.approx(round(sr * episodes))  # a share of whole episodes
        assert res["messages"]["total"] == 0  # model-free: nothing to send
    assert evaluate_run(tiny_world, tiny_run, "stop", 1, "val_unseen")["metrics"]["agent_0"]["TL"] == 0.0


def test_evaluation_writes_submissions_and_the_result(tiny_run, tiny_world, tmp_path) -> None:
    res = evaluate_run(tiny_world, tiny_run, "learned", None, "val_unseen", out_dir=tmp_path / "eval")
    assert (tmp_path / "eval" / "val_unseen_agent_0.json").exists()
    assert (
        json.loads((tmp_path / "eval" / "eval_learned_val_unseen_BNone.json").read_text())["episodes"]
        == res["episodes"]
    )


def test_cli_eval_of_a_run_prints_what_evaluate_run_returns(
    tiny_run, tiny_world, monkeypatch, capsys
) -> None:
    import agents.cli as cli
    from agents.commands import evaluate

    monkeypatch.setattr(evaluate, "load_world_from_flags", lambda args, splits=None: tiny_world)
    argv = ["eval", "--run", str(tiny_run), "--policy", "learned", "--budget", "1", "--split", "val_unseen"]
    assert cli.main([*argv, "--num-envs", "4", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = evaluate_run(tiny_world, tiny_run, "learned", 1, "val_unseen", num_envs=4)
    assert printed["metrics"] == expected["metrics"] and printed["messages"] == expected["messages"]
    assert cli.main([*argv, "--policy", "all"]) == 0
    table = capsys.readouterr().out
    assert all(name in table for name in ("learned", "always", "none", "entropy"))


def test_interrupted_run_resumes_to_the_same_weights(tiny_world, tmp_path, monkeypatch) -> None:
    cfg = tiny_train_config(phase1_updates=5, phase1_mode="student", student_action="sample")
    reference = train(tiny_world, cfg, tmp_path / "ref", phases=(1,))
    ref_state = load_checkpoint(reference / "checkpoints" / "phase1.pt")["backbone"]

    real_batch = imitation_mod.imitation_batch
    calls = {"n": 0}

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 4:  # during update 4, after the checkpoint of update 2
            raise KeyboardInterrupt
        return real_batch(*args, **kwargs)

    monkeypatch.setattr(imitation_mod, "imitation_batch", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_world, cfg, tmp_path / "run", phases=(1,))
    partial = tmp_path / "run" / "checkpoints" / "phase1.partial.pt"
    assert partial.exists() and load_checkpoint(partial)["update"] == 2
    monkeypatch.setattr(imitation_mod, "imitation_batch", real_batch)
    train(tiny_world, cfg, tmp_path / "run", phases=(1,))
    state = load_checkpoint(tmp_path / "run" / "checkpoints" / "phase1.pt")["backbone"]
    for name, value in ref_state.items():
        assert torch.allclose(value.float(), state[name].float(), atol=1e-6), name
    updates = [r["update"] for r in read_metrics(tmp_path / "run" / "metrics.jsonl") if "loss" in r]
    # Update 3 was logged before the interruption and re-done after it: logged once (issue 12).
    assert updates == [1, 2, 3, 4, 5]
    losses = [r["loss"] for r in read_metrics(tmp_path / "run" / "metrics.jsonl") if "loss" in r]
    assert losses == [r["loss"] for r in read_metrics(reference / "metrics.jsonl") if "loss" in r]

    # Later phases start from the saved phase 1.
    train(tiny_world, cfg, tmp_path / "run", phases=(2, 3))
    assert (tmp_path / "run" / "checkpoints" / "phase3.pt").exists()


def test_config_mismatch_is_a_clear_error(tiny_world, tmp_path) -> None:
    cfg = tiny_train_config(phase1_updates=1, phase3_updates=0)
    out = train(tiny_world, cfg, tmp_path / "run", phases=(1,))
    other = cfg.replace(phase1_lr=5e-4, budget=5)
    with pytest.raises(ConfigMismatchError) as err:
        train(tiny_world, other, out)
    assert "phase1_lr" in str(err.value) and "budget" in str(err.value)
    assert set(err.value.differences) == {"phase1_lr", "budget"}
    with pytest.raises(ConfigMismatchError, match="model.hidden_dim"):
        load_checkpoint(
            out / "checkpoints" / "phase1.pt", cfg.replace(model=cfg.model.replace(hidden_dim=32))
        )
    # Fields that only say where/how fast to run may change on resume.
    load_checkpoint(out / "checkpoints" / "phase1.pt", cfg.replace(threads=1, log_every=7))
    with pytest.raises(FileNotFoundError, match="phase 2"):
        train(tiny_world, cfg, tmp_path / "fresh", phases=(3,))


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch) -> None:
    cfg = tiny_train_config()
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"phase": 1, "x": torch.ones(2)}, cfg)

    def broken_save(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError):
        save_checkpoint(path, {"phase": 2}, cfg)
    monkeypatch.undo()
    assert load_checkpoint(path)["phase"] == 1  # the old file is intact
    assert list(tmp_path.iterdir()) == [path]
    with pytest.raises(ValueError, match="not a coopvln"):
        torch.save({"foo": 1}, tmp_path / "other.pt")
        load_checkpoint(tmp_path / "other.pt")


def test_train_config_validation_and_roundtrip(tmp_path) -> None:
    cfg = TrainConfig.quick(seed=3)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    cfg.save(tmp_path / "c.json")
    assert TrainConfig.load(tmp_path / "c.json") == cfg
    with pytest.raises(ValueError, match="phase1_mode"):
        TrainConfig(phase1_mode="sometimes")
    with pytest.raises(ValueError, match="unknown TrainConfig"):
        TrainConfig.from_dict({"learning_rate": 1})
    with pytest.raises(ValueError, match="seed"):
        TrainConfig(seed=2**64)  # beyond what numpy's and torch's generators take: refused up front
    with pytest.raises(ValueError, match="MAX_BUDGET"):
        TrainConfig(budget=2**40)


def test_episode_batches_are_stateless_passes() -> None:
    a = np.concatenate([episode_batch(0, 1, u, 5, 12) for u in range(12)])
    assert np.array_equal(episode_batch(0, 1, 7, 5, 12), episode_batch(0, 1, 7, 5, 12))
    for epoch in range(5):
        assert sorted(a[epoch * 12 : (epoch + 1) * 12].tolist()) == list(range(12))


def _steps(cos: np.ndarray, sends: np.ndarray | None = None) -> dict:
    p, t = cos.shape
    send = np.zeros((p, t, 2), np.int8) if sends is None else sends
    return {
        "steps": {
            "episode_index": list(range(p)),
            "cosine": cos.tolist(),
            "active": np.isfinite(cos)[..., None].repeat(2, -1).tolist(),
            "send": send.tolist(),
            "confidence": np.full((p, t, 2), 0.5).tolist(),
            "entropy": np.ones((p, t, 2)).tolist(),
        }
    }


def test_alignment_delta_and_cumulative_on_synthetic_runs() -> None:
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 0.4, size=(50, 5))
    base[:, 4] = np.nan  # episodes end after 4 steps
    comm = base + np.array([0.0, 0.1, 0.05, 0.02, 0.0]) + rng.normal(0, 0.01, size=base.shape)
    sends = np.zeros((50, 5, 2), np.int8)
    sends[:, 0] = 1
    al = hidden_state_alignment(_steps(comm, sends), _steps(base))
    assert len(al["delta"]) == 4
    assert al["delta"][1] == pytest.approx(0.1, abs=0.01)
    assert al["cumulative"][-1] == pytest.approx(al["total"]) == pytest.approx(0.17, abs=0.02)
    assert al["ttest"][1]["p"] < 1e-6 and al["messages_per_episode"] == 2.0
    assert al["per_transmission"] == pytest.approx(al["total"] / 2)
    # Episodes are paired by index, not by position.
    shuffled = _steps(comm[::-1], sends)
    shuffled["steps"]["episode_index"] = list(range(49, -1, -1))
    assert hidden_state_alignment(shuffled, _steps(base))["total"] == pytest.approx(al["total"])


def test_paired_ttest() -> None:
    a = np.array([1.0, 2.0, 3.0, 4.0, np.nan])
    b = np.array([0.5, 1.7, 2.1, 3.9, 1.0])
    r = paired_ttest(a, b)
    assert r["n"] == 4 and r["mean_diff"] == pytest.approx(0.45) and 0 < r["p"] < 1
    assert np.isnan(paired_ttest(a[:1], b[:1])["p"])


def test_fork_run_shares_phase1_across_budgets(tiny_world, tmp_path) -> None:
    cfg = tiny_train_config(phase1_updates=2, phase3_updates=1)
    src = train(tiny_world, cfg, tmp_path / "b3", phases=(1,))
    for budget in (1, None):
        other = cfg.replace(budget=budget)
        out = fork_run(src, tmp_path / f"b{budget}", other)
        train(tiny_world, other, out, phases=(2, 3))
        assert load_checkpoint(out / "checkpoints" / "phase3.pt", other)["config"]["budget"] == budget
    with pytest.raises(ConfigMismatchError, match="phase1_lr"):
        fork_run(src, tmp_path / "bad", cfg.replace(phase1_lr=0.5))


def test_reinforce_gate_variant(tiny_world, tmp_path) -> None:
    cfg = tiny_train_config(gate_kind="reinforce", reinforce_updates=3, phase3_updates=1, message_cost=0.1)
    out = train(tiny_world, cfg, tmp_path / "rf")
    ckpt = load_checkpoint(out / "checkpoints" / "phase3.pt", cfg)
    assert ckpt["talk_head"] is not None and ckpt["gate_mlp"] is None
    res = evaluate_run(tiny_world, out, "reinforce", 2, "val_unseen", num_envs=4)
    assert res["gate"]["messages_per_episode_by_agent"]["agent_0"] <= 2
    with pytest.raises(ValueError, match="no learned gate"):
        evaluate_run(tiny_world, out, "learned", 2, "val_unseen")


def test_import_agents_does_not_import_torch() -> None:
    import subprocess
    import sys

    code = "import sys, agents; assert 'torch' not in sys.modules; agents.TrainConfig; assert 'torch' in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_run_directory_errors_belong_to_the_hierarchy(tiny_world, tmp_path) -> None:
    from agents.training import MissingCheckpointError, NotACheckpointError
    from coopvln_env.errors import RunDirectoryError

    assert issubclass(ConfigMismatchError, RunDirectoryError)
    with pytest.raises(MissingCheckpointError, match="phase 2") as err:
        train(tiny_world, tiny_train_config(), tmp_path / "fresh", phases=(3,))
    assert isinstance(err.value, RunDirectoryError) and isinstance(err.value, FileNotFoundError)
    torch.save({"foo": 1}, tmp_path / "other.pt")
    with pytest.raises(NotACheckpointError):
        load_checkpoint(tmp_path / "other.pt")
    with pytest.raises(MissingCheckpointError):
        fork_run(tmp_path / "nowhere", tmp_path / "b", tiny_train_config())


def test_feature_rows_match_the_core_layout(tiny_world) -> None:
    from agents.training import feature_rows, make_core

    core = make_core(tiny_world, tiny_train_config(), "train", 0)
    rows = feature_rows(tiny_world)
    assert rows.dtype == np.float32 and np.array_equal(rows, core.feature_table)


def test_gate_loss_option_reaches_phase_2(tiny_world, tmp_path) -> None:
    reports = {}
    for loss in ("balanced", "plain"):
        cfg = tiny_train_config(phase1_updates=1, phase3_updates=0, gate_loss=loss)
        out = train(tiny_world, cfg, tmp_path / loss, phases=(1, 2), progress=False)
        reports[loss] = json.loads((out / "summary.json").read_text())["gate"]
    assert reports["plain"]["pos_weight"] == 1.0
    assert reports["balanced"]["pos_weight"] > 1.0  # positives are the rare class
    assert reports["plain"]["train_loss"] != reports["balanced"]["train_loss"]
    from coopvln_env.errors import ConfigError

    with pytest.raises(ConfigError, match="gate_loss"):
        TrainConfig(gate_loss="focal")


def test_train_writes_progress_lines_when_stderr_is_not_a_terminal(tiny_world, tmp_path, capsys) -> None:
    cfg = tiny_train_config(phase1_updates=4, log_every=2, phase3_updates=2)
    train(tiny_world, cfg, tmp_path / "run")
    lines = capsys.readouterr().err.splitlines()
    phase1 = [x for x in lines if x.startswith("phase 1: ")]
    assert [x.split(",")[0] for x in phase1] == ["phase 1: 2/4 updates", "phase 1: 4/4 updates"]
    assert "remaining ~" in phase1[0] and "elapsed 0:00:" in phase1[0] and "loss " in phase1[0]
    assert phase1[-1].split(", ")[2] == "done"
    for desc in ("phase 2 labels", "phase 2 gate", "phase 3", "calibration", "phase 3 validation"):
        assert any(x.startswith(f"{desc}: ") for x in lines), desc
    train(tiny_world, cfg, tmp_path / "quiet", progress=False)
    assert capsys.readouterr().err == ""


def test_progress_bar_on_a_terminal_and_lines_elsewhere() -> None:
    import io

    from agents.training import Progress

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    log = io.StringIO()
    with Progress(5, "phase 1", every=2, initial=1, stream=log) as p:
        for _ in range(4):
            p.update(1, loss=0.5)
    assert [x.split(",")[0] for x in log.getvalue().splitlines()] == [
        "phase 1: 2/5 updates",
        "phase 1: 4/5 updates",
        "phase 1: 5/5 updates",
    ]
    term = Terminal()
    with Progress(5, "phase 1", stream=term) as p:
        p.update(5)
    assert "\r" in term.getvalue() and "elapsed" not in term.getvalue()  # tqdm's bar, not lines
    silent = io.StringIO()
    with Progress(5, "phase 1", stream=silent, enabled=False) as p:
        p.update(5)
    assert silent.getvalue() == ""


def test_cli_train_flags_reach_the_config(monkeypatch, tmp_path) -> None:
    import agents.cli as cli
    import agents.training as training
    from coopvln_env.errors import CoopVLNError

    seen = {}
    from agents.commands import train as train_command

    monkeypatch.setattr(train_command, "load_world_from_flags", lambda args, splits=None: "world")
    monkeypatch.setattr(
        training, "train", lambda tiny_world, cfg, out, phases: seen.update(cfg=cfg, phases=phases) or out
    )
    argv = [
        "train",
        "--quick",
        "--threads",
        "2",
        "--gate-loss",
        "plain",
        "--phases",
        "1,2",
        "--out",
        str(tmp_path),
    ]
    assert cli.main(argv) == 0
    assert seen["cfg"].threads == 2 and seen["cfg"].gate_loss == "plain" and seen["phases"] == (1, 2)
    cli.main(["train", "--quick", "--out", str(tmp_path)])
    assert seen["cfg"].threads == 1 and seen["cfg"].gate_loss == "balanced"
    args = cli.build_parser().parse_args(["train", "--phases", "1,x"])
    with pytest.raises(CoopVLNError, match="--phases"):
        train_command.cmd_train(args)


def test_checkpoints_written_before_checksums_still_load(tmp_path):
    """A run directory from an earlier release (plain torch.save, torch's TorchVersion inside) loads."""
    import torch

    from agents.training.checkpoint import CHECKPOINT_FORMAT, load_checkpoint

    config = tiny_train_config()
    legacy = {
        "format": CHECKPOINT_FORMAT,
        "config": config.to_dict(),
        "versions": {"torch": torch.__version__},  # a torch.torch_version.TorchVersion, as earlier saves held
        "weights": {"w": torch.arange(3.0)},
    }
    path = tmp_path / "phase1.pt"
    torch.save(legacy, path)
    loaded = load_checkpoint(path, config)
    assert loaded["weights"]["w"].tolist() == [0.0, 1.0, 2.0]


@pytest.mark.parametrize(
    "field, value", [("num_envs", "8"), ("log_every", True), ("phase1_updates", 1.5), ("threads", 0)]
)
def test_train_config_integers_are_exact(field, value):
    """A config.json with a mistyped count is named as such, not caught later by a comparison."""
    with pytest.raises(ConfigError, match=f"TrainConfig.{field}"):
        TrainConfig(**{field: value})


def test_train_config_takes_numpy_integers_as_ints():
    assert type(TrainConfig(num_envs=np.int64(8)).num_envs) is int
