name: xland-10
description: >-
  The paper's 10-task XLand setting on our generated medium rulesets (tasksets/xland/medium-2k.npz, seed 0); each set is nested in the next.
family: xland
env: XLand-MiniGrid-R1-9x9
benchmark: xland/medium-2k.npz
tasks:
  - {id: xland-medium-1, ruleset: 1, split: train}
  - {id: xland-medium-3, ruleset: 3, split: train}
  - {id: xland-medium-6, ruleset: 6, split: train}
  - {id: xland-medium-10, ruleset: 10, split: train}
  - {id: xland-medium-13, ruleset: 13, split: train}
  - {id: xland-medium-14, ruleset: 14, split: train}
  - {id: xland-medium-19, ruleset: 19, split: train}
  - {id: xland-medium-23, ruleset: 23, split: train}
  - {id: xland-medium-31, ruleset: 31, split: train}
  - {id: xland-medium-32, ruleset: 32, split: train}
