# The paper's MiniGrid table: each task its own policy (the paper's protocol: --per-task),
# DQN at 10M env steps, the LARM's arm against the baseline and its exploration bonuses
# (DQN + ICM, RND and Disagreement), 3 training seeds.
name: paper-minigrid
description: the paper's MiniGrid table, per-task DQN, LARM against baseline and bonuses
tasksets: [minigrid-doorkey, minigrid-hard]
variants: [full, baseline, baseline+icm, baseline+rnd, baseline+disagreement]
train_seeds: [0, 1, 2]
algos: [dqn]
budget: paper
per_task: true
