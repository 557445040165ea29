name: xland-1
description: >-
  The paper's 1-task XLand setting on our generated medium rulesets (tasksets/xland/medium-2k.npz, seed 0); each set is nested in the next.
family: xland
env: XLand-MiniGrid-R1-9x9
benchmark: xland/medium-2k.npz
tasks:
  - {id: xland-medium-1, ruleset: 1, split: train}
