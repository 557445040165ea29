# The paper's Meta-World comparison: 5 tasks, SAC with the LARM against SAC alone, each task
# its own policy, 1M env steps (the paper budget's), 3 training seeds.
name: paper-metaworld
description: the paper's Meta-World comparison, per-task SAC, LARM against baseline
tasksets: [metaworld-5]
variants: [full, baseline]
train_seeds: [0, 1, 2]
algos: [sac]
budget: paper
per_task: true
