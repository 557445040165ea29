# The paper's Fig. 9 in our form, sized for 2 CPU cores: xland-3 and xland-10 x the four
# variants x 3 training seeds (24 trials) with the small budget's PPO (GRU of 128 over fused
# features of 128). 600k env steps a run: 24 runs at about 2,000 env steps/s, two at a time,
# plus evaluation, is about 90 minutes on 2 cores (harness sweep sweeps/xland-small.yaml
# --plan estimates it). The paper's Fig. 9 is Rainbow at 5M steps: sweeps/paper-xland-fig9.yaml.
name: xland-small
description: xland-3 and xland-10 x four variants x 3 training seeds, PPO at 600k steps
tasksets: [xland-3, xland-10]
variants: [full, no-rm-reward, no-embedding, baseline]
train_seeds: [0, 1, 2]
budget: small
steps: 600000
eval_seeds: [0, 1, 2]
episodes: 8
