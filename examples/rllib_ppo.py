"""PPO on coopvln with RLlib's new API stack: one policy shared by both agents, masks on the logits.

Everything RLlib needs from the env lives in ``coopvln_env.integrations.rllib``. By default each
env runner steps one ``CoopVLNVectorMultiAgentEnv``: ``--num-envs`` episode slots (RLlib's
``num_envs_per_env_runner``) over one vectorized core, one RLlib episode per slot, finished slots
restarted on the next step. ``--one-episode`` uses RLlib's own vectorization instead
(``SyncVectorMultiAgentEnv`` of ``--num-envs`` one-episode ``CoopVLNMultiAgentEnv`` copies). Both
end episodes when the last agents finish on one step (by STOP and by ``max_steps``), observe flat
vectors with the move and send masks, and train ``MaskedPPOTorchRLModule``, which applies them.

    pip install "coopvln[rllib]"
    python examples/rllib_ppo.py --smoke                     # ~30 s, in this process
    python examples/rllib_ppo.py --smoke --one-episode       # the same through one-episode envs
    python examples/rllib_ppo.py --smoke --message-source token   # the discrete message channel
    python examples/rllib_ppo.py --num-env-runners 2         # env runners in separate processes
    python examples/rllib_ppo.py --address auto              # on a running Ray cluster (`ray start`)

Prints one JSON line: iterations, env_steps, illegal_moves, first and last loss, seconds per
iteration and env steps per second (wall clock of the whole training loop, learning included).
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="2 tiny iterations in this process")
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--num-env-runners", type=int, default=2, help="env runner processes (0: in the driver)")
    p.add_argument(
        "--num-envs",
        type=int,
        default=None,
        help="episodes per env runner (num_envs_per_env_runner); default 64, 16 with --smoke, 1 with --one-episode",
    )
    p.add_argument(
        "--one-episode",
        action="store_true",
        help="RLlib's SyncVectorMultiAgentEnv of one-episode envs instead of the vectorized env",
    )
    p.add_argument(
        "--message-source",
        choices=("observation", "token"),
        default="observation",
        help="token: the policy picks each message's ids too (EnvConfig's default vocab_size, message_tokens)",
    )
    p.add_argument("--batch", type=int, default=2000, help="env steps per training iteration")
    p.add_argument("--address", default=None, help='Ray cluster address, e.g. "auto"; default: a local Ray')
    args = p.parse_args()
    if args.smoke:
        args.iterations, args.num_env_runners, args.batch = 2, 0, 200
    if args.num_envs is None:
        args.num_envs = 1 if args.one_episode else (16 if args.smoke else 64)

    import ray

    from coopvln_env.integrations.rllib import ppo_config

    if args.address:
        ray.init(address=args.address)  # the driver joins the cluster; env runners go to its nodes
    else:
        ray.init(num_cpus=max(2, args.num_env_runners + 1), include_dashboard=False, log_to_driver=False)
    # budget 3, message_source="observation" (no continuous message to sample) or "token" (the
    # env's default V and T), episodes end at the 20-step cap; the module masks padded candidates,
    # sends with no budget left and the tokens of a message that cannot go out.
    env_config = {"budget": 3, "max_steps": 20, "message_source": args.message_source}
    config = (
        ppo_config(env_config, vectorized=not args.one_episode, num_envs=args.num_envs)
        .env_runners(num_env_runners=args.num_env_runners)
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=args.batch, minibatch_size=64, num_epochs=2, lr=3e-4)
    )
    algo = config.build_algo()
    losses, env_steps, illegal, t0 = [], 0, 0, time.perf_counter()
    for _ in range(args.iterations):
        result = algo.train()
        losses.append(float(result["learners"]["shared"]["total_loss"]))
        runners = result["env_runners"]
        env_steps = int(runners.get("num_env_steps_sampled_lifetime", 0))
        illegal += int(runners["illegal_moves"])  # logged by IllegalMoveCounter
    seconds = time.perf_counter() - t0
    algo.stop()
    ray.shutdown()
    summary = {
        "example": "rllib_ppo",
        "path": "one_episode" if args.one_episode else "vectorized",
        "message_source": args.message_source,
        "num_envs_per_env_runner": args.num_envs,
        "iterations": args.iterations,
        "env_steps": env_steps,
        "illegal_moves": illegal,
        "first_loss": losses[0],
        "last_loss": losses[-1],
        "seconds_per_iteration": round(seconds / args.iterations, 2),
        "env_steps_per_second": round(env_steps / seconds, 1),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
