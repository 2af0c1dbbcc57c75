"""The bodies of the ``coopvln`` commands, one module per command group, each with ``register``.

``data`` (stats, convert-features), ``score``, ``bench`` need no model; ``eval`` and ``train``
import torch inside the command, so ``coopvln --help`` and the model-free commands start fast.
``benchmark`` and ``reproduce`` live beside what they run, in :mod:`agents.benchmark.commands`.
"""
