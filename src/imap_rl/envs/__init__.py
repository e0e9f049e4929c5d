"""What is attacked: tasks, threat models (how an adversary reaches a victim), the two-player games, victims
and their loaders, the public zoo, and the training of victims for tasks that have none."""
