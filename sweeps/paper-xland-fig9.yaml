# The paper's XLand ablation (its Fig. 9): 4 task sets x 4 variants x 3 seeds = 48 runs of
# Rainbow at 5M env steps (the paper budget's algorithm), evaluated over 5 seeds x 32 episodes.
# A cluster's job: harness sweep sweeps/paper-xland-fig9.yaml --plan --address <head>.
name: paper-xland-fig9
description: the paper's Fig. 9, xland-1/3/5/10 x four variants x 3 seeds, Rainbow, 5M steps
tasksets: [xland-1, xland-3, xland-5, xland-10]
variants: [full, no-rm-reward, no-embedding, baseline]
train_seeds: [0, 1, 2]
algos: [rainbow]
budget: paper
