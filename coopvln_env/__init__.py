"""coopvln_env: bandwidth-constrained cooperative VLN on the Matterport3D navigation graph.

Importing the package, the env or the numpy core never imports torch; three parts import it on
request: the device-resident core (``coopvln_env.core.torch_core``, when imported), the trainer
adapters (``coopvln_env.integrations``, inside the functions that build torch modules) and
``coopvln bench env --device``. Typical use::

    import coopvln_env
    env = coopvln_env.parallel_env()            # embedded procedural world, 2 agents, budget 3
    observations, infos = env.reset(seed=0)
"""

from __future__ import annotations

__version__ = "0.1.0"

ENV_IDS = {"coopvln-v0": "coopvln_env.coopvln_v0"}


def parallel_env(**options):
    """The latest ParallelEnv (``coopvln-v0``)."""
    from coopvln_env.coopvln_v0 import parallel_env as _parallel_env

    return _parallel_env(**options)


def env(**options):
    """The latest AEC env (``coopvln-v0``)."""
    from coopvln_env.coopvln_v0 import env as _env

    return _env(**options)


def make(env_id: str, *, aec: bool = False, **options):
    """Build a registered environment by id, e.g. ``make("coopvln-v0", budget=1)``."""
    import importlib

    if env_id not in ENV_IDS:
        from coopvln_env.errors import ConfigError

        raise ConfigError(f"unknown environment id {env_id!r}; registered: {sorted(ENV_IDS)}")
    module = importlib.import_module(ENV_IDS[env_id])
    return module.env(**options) if aec else module.parallel_env(**options)


def load_world(*args, **kwargs):
    """See :func:`coopvln_env.worlds.load_world`."""
    from coopvln_env.worlds import load_world as _load_world

    return _load_world(*args, **kwargs)


__all__ = ["ENV_IDS", "env", "load_world", "make", "parallel_env"]
