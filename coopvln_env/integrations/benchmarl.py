"""BenchMARL: a task for coopvln, so MAPPO, IPPO, QMIX, ... run on it from one config.

BenchMARL reads one action entry named ``action`` per group and one ``action_mask``: the
flat-discrete view (:mod:`coopvln_env.integrations.flat`, absorbing agents) through TorchRL's
``PettingZooWrapper`` (:func:`coopvln_env.integrations.torchrl.make_env`) is exactly that.
BenchMARL 1.5.2 pins ``torchrl<0.12`` and pulls torchvision, which replaces a CPU torch:
install it with ``--no-deps`` beside ``torchrl==0.11.1`` (docs/integrations.md).
"""

from __future__ import annotations


def _task_class():
    from benchmarl.environments.common import TaskClass

    from coopvln_env.integrations.torchrl import make_env

    class CoopVLNTask(TaskClass):
        """``CoopVLNTask("coopvln", {"budget": 3, ...})``: the config holds ParallelEnv options."""

        def get_env_fun(self, num_envs, continuous_actions, seed, device):
            options = dict(self.config)
            return lambda: make_env(seed=seed or 0, **options).to(device)

        def supports_continuous_actions(self) -> bool:
            return False

        def supports_discrete_actions(self) -> bool:
            return True

        def has_render(self, env) -> bool:
            return False

        def max_steps(self, env) -> int:
            return int(self.config.get("max_steps", 20)) + 1  # STOP after the last move

        def group_map(self, env):
            return env.group_map

        def state_spec(self, env):
            return None

        def _only(self, env, keep: str):
            spec = env.observation_spec.clone()
            for group in self.group_map(env):
                for key in list(spec[group].keys()):
                    if key != keep:
                        del spec[group][key]
            return spec

        def action_mask_spec(self, env):
            return self._only(env, "action_mask")

        def observation_spec(self, env):
            return self._only(env, "observation")

        def info_spec(self, env):
            return self._only(env, "info")

        def action_spec(self, env):
            return env.full_action_spec

        @staticmethod
        def env_name() -> str:
            return "coopvln"

    CoopVLNTask.__module__, CoopVLNTask.__qualname__ = __name__, "CoopVLNTask"
    return CoopVLNTask


def __getattr__(name: str):
    # Built on first access and cached here, so BenchMARL can pickle tasks by reference.
    if name == "CoopVLNTask":
        globals()[name] = cls = _task_class()
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def task(**options):
    """A BenchMARL task instance for coopvln; ``options`` are ParallelEnv options (e.g. ``budget=3``)."""
    return __getattr__("CoopVLNTask")("coopvln", options)
