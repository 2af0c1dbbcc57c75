"""BenchMARL: a task for coopvln, so MAPPO, IPPO, QMIX, ... run on it from one config.

BenchMARL reads one action entry named ``action`` per group and one ``action_mask``: the
flat-discrete view (:mod:`coopvln_env.integrations.flat`, absorbing agents) is exactly that.
By default the task is **batched**: BenchMARL's ``n_envs_per_worker`` episodes step in one
vectorized core (:mod:`coopvln_env.integrations.torchrl_batched`, group ``"agents"``, leaves
``[E, N, ...]``, as VMAS's tasks), so BenchMARL uses it as it is (no ``SerialEnv``). With
``batched=False`` it is the one-episode path: TorchRL's ``PettingZooWrapper``
(:func:`coopvln_env.integrations.torchrl.make_env`, group ``"agent"``), which BenchMARL
vectorises with a ``SerialEnv`` of ParallelEnvs.

The task's config (:data:`DEFAULT_CONFIG`, overridden by :func:`task`'s arguments) holds
``batched``, ``device`` (None: the numpy core on the CPU; a torch device: the torch core there,
batched only) and every ParallelEnv option (world flags, EnvConfig fields).
BenchMARL 1.5.2 pins ``torchrl<0.12`` and pulls torchvision, which replaces a CPU torch:
install it with ``--no-deps`` beside ``torchrl==0.11.1`` (docs/integrations.md).
"""

from __future__ import annotations

DEFAULT_CONFIG = {"batched": True, "device": None, "budget": 3, "max_steps": 20}
"""The task's config: ``batched``, ``device``, then ParallelEnv options (EnvConfig's defaults for the rest)."""


def _task_class():
    from benchmarl.environments.common import TaskClass

    from coopvln_env.integrations.torchrl import make_batched_env, make_env

    class CoopVLNTask(TaskClass):
        """``CoopVLNTask("coopvln", {"batched": True, "budget": 3, ...})``: see the module docstring."""

        def _options(self) -> tuple[bool, object, dict]:
            options = dict(self.config)
            return bool(options.pop("batched", True)), options.pop("device", None), options

        def get_env_fun(self, num_envs, continuous_actions, seed, device):
            batched, core_device, options = self._options()
            if batched:
                return lambda: make_batched_env(num_envs, seed=seed, device=core_device, **options)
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
            # Per-agent specs without the env batch (BenchMARL builds its models from them).
            spec = env.full_observation_spec_unbatched.clone()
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
            return env.full_action_spec_unbatched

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


def task(batched: bool = True, device=None, **options):
    """A BenchMARL task instance for coopvln.

    Args:
        batched: the batched env over the vectorized core (default) or, False, the one-episode
            ``PettingZooWrapper`` path.
        device: batched only: None for the numpy core, a torch device for the torch core there.
        **options: ParallelEnv options over :data:`DEFAULT_CONFIG` (e.g. ``budget=3``).
    """
    config = {**DEFAULT_CONFIG, **options, "batched": batched, "device": device}
    return __getattr__("CoopVLNTask")("coopvln", config)
