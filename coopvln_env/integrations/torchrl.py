"""TorchRL: the batched env over the vectorized core, and the one-episode ``PettingZooWrapper`` env.

:func:`make_batched_env` (the default path of the examples and of BenchMARL's task) steps E
episodes in arrays: :mod:`coopvln_env.integrations.torchrl_batched`, group ``"agents"``, leaves
``[E, N, ...]``, as VMAS's TorchRL env. :func:`make_env` below is the one-episode path: the
ParallelEnv behind TorchRL's ``PettingZooWrapper``, group ``"agent"``.

What the plain ``PettingZooWrapper(coopvln_env.parallel_env(), use_mask=True)`` gets wrong, and
how :func:`make_env` avoids it (docs/integrations.md):

- **Absorbing agents.** Without ``absorbing=True`` the first STOP removes an agent, TorchRL
  reads that as "done" and resets the episode with the partner still walking, silently. Here
  ``absorbing`` is always on: a finished agent stays, with only STOP legal, until all have finished.
- **Action keys, log-probs, masks.** The ``Dict(move, send, message)`` action needs two
  distribution heads whose log-probs must stay outside the ``action`` entry (else the collector
  sends ``move_log_prob`` into the env: ``KeyError``), and its int8 masks fail ``masked_fill_``.
  The flat-discrete view (:mod:`coopvln_env.integrations.flat`) has one ``Discrete((K+1)*2)``
  action and one ``action_mask``, which the wrapper turns into a bool ``("agent", "action_mask")``
  entry; any ``MaskedCategorical`` policy samples only legal moves and sends.
- **The message.** ``message_source="observation"``: a 512-d continuous action swamps PPO.

Infos arrive as ``("agent", "info", key)``, so ``illegal_move`` and ``send_blocked`` can be counted.
"""

from __future__ import annotations

from coopvln_env.errors import ConfigError
from coopvln_env.integrations.flat import flat_discrete_env

GROUP = "agent"  # PettingZooWrapper groups agent_0, agent_1, ... by their name prefix
OBSERVATION_KEY = (GROUP, "observation", "observation")
MASK_KEY = (GROUP, "action_mask")
ACTION_KEY = (GROUP, "action")


def make_batched_env(num_envs: int = 1, seed: int | None = None, device=None, **options):
    """The batched TorchRL env of ``num_envs`` episodes (numpy core; ``device=`` for the torch core).

    See :func:`coopvln_env.integrations.torchrl_batched.make_env`; this imports that module (and
    torch, torchrl) only when called.
    """
    from coopvln_env.integrations.torchrl_batched import make_env as batched

    return batched(num_envs, seed=seed, device=device, **options)


def make_env(seed: int = 0, **options):
    """The flat-discrete coopvln env as a TorchRL ``PettingZooWrapper`` (absorbing, masked).

    Args:
        seed: the wrapper's seed (episode draws).
        **options: ParallelEnv options; ``absorbing=False`` is refused (see the module docstring).
    """
    if options.get("absorbing", True) is not True:
        raise ConfigError("TorchRL needs absorbing=True: it resets the whole episode at the first STOP")
    import warnings

    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = flat_discrete_env(**{**options, "absorbing": True})
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*PettingZoo.*version.*")
        return PettingZooWrapper(env, use_mask=True, categorical_actions=True, seed=seed)


def count_illegal_td(td) -> int:
    """Illegal moves plus blocked sends recorded in a rollout's ``("agent", "info", ...)`` entries."""
    info = td.get(("next", GROUP, "info"))
    return int(info["illegal_move"].sum().item() + info["send_blocked"].sum().item())
