"""One measured process of ``coopvln bench env --memory`` (:mod:`coopvln_env.bench.memory`).

Run as a program, in a fresh interpreter, so that its peak RSS is its own::

    python -m coopvln_env.bench.memory_probe WHAT FEATURES WORLD_JSON

``WHAT`` is ``python`` (the bare interpreter with numpy and this module: the baseline),
``world`` (the world loaded on the ``.npy`` table ``FEATURES``, every page touched) or ``cores``
(that, plus the four cores a training run builds, 20 steps each); ``WORLD_JSON`` holds the
world's keyword arguments (``{}``: the procedural world). The training process is measured by
``agents.bench_memory_probe`` (it runs ``coopvln train``, and ``coopvln_env`` never imports
``agents``), with the sampler and the report below. The last line of stdout is one JSON object:
``peak`` (``VmHWM``), ``anon`` and ``file`` (``RssAnon`` / ``RssFile`` at the end) and their
sampled peaks ``peak_anon``, ``peak_file``, all in bytes.
"""

from __future__ import annotations

import json
import resource
import sys
import threading
import time

import numpy as np

SAMPLE_SECONDS = 0.02
"""How often the sampler reads ``/proc/self/status`` for the peaks of ``RssAnon`` and ``RssFile``."""


def status() -> dict[str, int]:
    """``VmHWM``, ``RssAnon`` and ``RssFile`` of this process in bytes (empty where /proc is absent)."""
    try:
        with open("/proc/self/status") as f:
            fields = (line.partition(":") for line in f)
            return {k: int(v.split()[0]) * 1024 for k, _, v in fields if k in ("VmHWM", "RssAnon", "RssFile")}
    except OSError:
        return {}


class PeakSampler:
    """The peaks of ``RssAnon`` and ``RssFile``, sampled by a daemon thread from its creation on."""

    def __init__(self, interval: float = SAMPLE_SECONDS) -> None:
        self.peaks = {"RssAnon": 0, "RssFile": 0}
        self._interval = interval
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        while True:
            now = status()
            for k in self.peaks:
                self.peaks[k] = max(self.peaks[k], now.get(k, 0))
            time.sleep(self._interval)

    def report(self) -> dict[str, int | None]:
        """The figures of the module docstring, at the end of the measured work."""
        end = status()
        # VmHWM is this process image's own peak. ru_maxrss is not: Linux carries the forking
        # parent's peak across exec into it, so a child of a big benchmark would report the parent.
        peak = end.get("VmHWM") or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        return {
            "peak": peak,
            "anon": end.get("RssAnon"),
            "file": end.get("RssFile"),
            "peak_anon": self.peaks["RssAnon"],
            "peak_file": self.peaks["RssFile"],
        }


def run_env(what: str, features: str, world_args: dict) -> None:
    """Load the world (``world``), and build and step the cores a training run builds (``cores``)."""
    from coopvln_env.core import EnvConfig, VectorCoopVLN
    from coopvln_env.worlds import load_world

    kind = world_args.get("world", "procedural")
    world = load_world(kind, **{k: v for k, v in world_args.items() if k != "world"}, features=features)
    table = world.features.flat_rows()
    float(table.sum(dtype=np.float64))  # every page resident, as after a long run
    if what == "cores":
        cores = [
            VectorCoopVLN(world, 64, EnvConfig(split=s, obs_mode=m), seed=0)
            for s in ("train", "val_unseen")
            for m in ("features", "indices")
        ]
        for c in cores:
            c.reset(seed=0)
            for _ in range(20):
                c.step(
                    {
                        "move": np.zeros((64, 2), np.int64),
                        "send": np.zeros((64, 2), np.int64),
                        "message": np.zeros((64, 2, c.msg_dim), np.float32),
                    }
                )


PROBES = ("python", "world", "cores")


def main(argv: list[str] | None = None) -> int:
    """``WHAT FEATURES WORLD_JSON``: measure one process and print its figures as a JSON line."""
    what, features, world_json = sys.argv[1:] if argv is None else argv
    if what not in PROBES:
        raise SystemExit(
            f"unknown probe {what!r}; known: {list(PROBES)} (training: agents.bench_memory_probe)"
        )
    sampler = PeakSampler()
    if what != "python":
        run_env(what, features, json.loads(world_json))
    print(json.dumps(sampler.report()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
