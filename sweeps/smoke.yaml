# Every stage of a sweep in a few minutes: xland-1, full and baseline, 3 training seeds, the
# smoke budget (4k env steps a run): 6 trials. Checks that a sweep runs and joins up; it shows
# no learning (at 4k steps no XLand episode ends).
name: smoke
description: xland-1, full and baseline x 3 training seeds, smoke budget
tasksets: [xland-1]
variants: [full, baseline]
train_seeds: [0, 1, 2]
budget: smoke
eval_seeds: [0]
episodes: 4
