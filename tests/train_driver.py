"""A tiny training run in a subprocess, killed on purpose where ``COOPVLN_TEST_KILL`` says.

``python -m tests.train_driver RUN_DIR`` trains ``tests.helpers.tiny_train_config()`` on the tiny
procedural world, as ``coopvln train`` would (one-line error and exit 2 for the package's
errors). ``COOPVLN_TEST_KILL=KIND:N`` sends a signal to itself at a chosen point:

    batch:N        SIGKILL at the N-th imitation batch (phases 1 and 3)
    phase2:1       SIGKILL after phase 2 trained, before its checkpoint
    calibrate:1    SIGKILL at the start of the calibration
    write:N        SIGKILL half-way through the N-th checkpoint write
    after:P        SIGKILL right after the checkpoint of phase P
    term:N         SIGTERM at the N-th imitation batch (the run saves and stops)
"""

from __future__ import annotations

import os
import signal
import sys


def _arm(kind: str, n: int) -> None:
    import agents.training.checkpoint as checkpoint_mod
    import agents.training.imitation as imitation_mod
    import agents.training.run as run_mod
    import agents.training.trainer as trainer_mod

    calls = {"n": 0}

    def hit() -> bool:
        calls["n"] += 1
        return calls["n"] == n

    def die(sig: int = signal.SIGKILL) -> None:
        os.kill(os.getpid(), sig)

    if kind in ("batch", "term"):
        real_batch = imitation_mod.imitation_batch

        def batch(*args, **kwargs):
            if hit():
                die(signal.SIGKILL if kind == "batch" else signal.SIGTERM)
            return real_batch(*args, **kwargs)

        imitation_mod.imitation_batch = batch
    elif kind == "phase2":
        real_phase2 = trainer_mod.PHASES[2]

        def phase2(run):
            real_phase2(run)
            die()

        trainer_mod.PHASES[2] = phase2
    elif kind == "calibrate":
        trainer_mod.calibrate = lambda run: die()
    elif kind == "write":
        real_write = checkpoint_mod.atomic_write

        def write(path, writer, mode="wb", **kw):
            if not hit():
                return real_write(path, writer, mode, **kw)

            def half(f):
                import io

                buf = io.BytesIO()
                writer(buf)
                f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
                f.flush()
                os.fsync(f.fileno())
                die()

            return real_write(path, half, mode, **kw)

        checkpoint_mod.atomic_write = write
    elif kind == "after":
        real_save = run_mod.Run.save_phase

        def save_phase(self, phase):
            real_save(self, phase)
            if phase == n:
                die()

        run_mod.Run.save_phase = save_phase


def main(run_dir: str) -> int:
    from agents.training import train
    from coopvln_env.errors import CoopVLNError
    from coopvln_env.worlds import load_world
    from tests.helpers import tiny_procedural_config, tiny_train_config

    spec = os.environ.get("COOPVLN_TEST_KILL")
    if spec:
        kind, n = spec.split(":")
        _arm(kind, int(n))
    world = load_world(procedural_config=tiny_procedural_config())
    try:
        train(world, tiny_train_config(phase1_updates=6, phase3_updates=4), run_dir, progress=False)
    except CoopVLNError as exc:
        print(f"coopvln: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"coopvln: interrupted: {exc}", file=sys.stderr)
        return 128 + getattr(exc, "signum", 2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
