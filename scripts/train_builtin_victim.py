"""Reproduce the built-in Hopper victim shipped in ``imap_rl/victims/data``.

Trains Stable-Baselines3 PPO (MlpPolicy, 64x64 tanh) with its VecNormalize observation
normaliser on Gymnasium ``Hopper-v4``, then exports the deterministic actor and the
normaliser statistics into imap-rl's native victim format (a plain ``.npz``, no pickle)
with :func:`imap_rl.envs.victims.native.save_native_mlp`.

    python scripts/train_builtin_victim.py --steps 1000000 --out src/imap_rl/envs/victims/data/hopper_builtin.npz

Afterwards measure it with ``imap-rl evaluate --task hopper --victim builtin:hopper
--episodes 50`` and record the figure in ``docs/victims.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from imap_rl.envs.victims.native import save_native_mlp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("src/imap_rl/envs/victims/data/hopper_builtin.npz"))
    parser.add_argument("--sb3-out", type=Path, default=None, help="also keep the SB3 zip and VecNormalize stats here")
    args = parser.parse_args()
    torch.set_num_threads(1)

    venv = VecNormalize(
        make_vec_env("Hopper-v4", n_envs=8, seed=args.seed), norm_obs=True, norm_reward=True, clip_obs=10.0
    )
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=512,
        batch_size=256,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        seed=args.seed,
        verbose=0,
    )
    model.learn(total_timesteps=args.steps, progress_bar=False)
    if args.sb3_out is not None:
        args.sb3_out.mkdir(parents=True, exist_ok=True)
        model.save(args.sb3_out / "model.zip")
        venv.save(str(args.sb3_out / "vec_normalize.pkl"))

    policy = model.policy
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)] + [policy.action_net]
    space = gym.make("Hopper-v4").action_space
    save_native_mlp(
        args.out,
        weights=[m.weight.detach().numpy() for m in linears],
        biases=[m.bias.detach().numpy() for m in linears],
        obs_mean=venv.obs_rms.mean,
        obs_scale=np.sqrt(venv.obs_rms.var + venv.epsilon),
        obs_clip=float(venv.clip_obs),
        activation="tanh",
        action_low=space.low,
        action_high=space.high,
        metadata={
            "task": "hopper",
            "trained_with": f"stable-baselines3 PPO, VecNormalize, Hopper-v4, {args.steps} steps, seed {args.seed}",
            "script": "scripts/train_builtin_victim.py",
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
