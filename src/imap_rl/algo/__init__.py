"""The algorithm: two-stream PPO (:mod:`.ppo`, :mod:`.critics`), its rollout, the temperature schedules, the
adversarial intrinsic regularisers (:mod:`.bonuses`), the trainer that runs them, and the saved adversary."""
