# The paper's Craftax-Classic runs: PPO at 10M env steps on the diamond chain, the LARM
# against the baseline, 3 training seeds.
name: paper-craftax
description: the paper's Craftax-Classic runs, PPO at 10M steps, LARM against baseline
tasksets: [craftax-diamond]
variants: [full, baseline]
train_seeds: [0, 1, 2]
algos: [ppo]
budget: paper
