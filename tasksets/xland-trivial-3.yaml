name: xland-trivial-3
description: >-
  Three trivial XLand tasks (tasksets/xland/trivial-256.npz, rulesets 17, 29 and 36: pick up an
  object, no rules), which PPO solves in a few hundred thousand steps: a quick check that
  training learns at all (CI's XLand learning test).
family: xland
env: XLand-MiniGrid-R1-9x9
benchmark: xland/trivial-256.npz
tasks:
  - {id: xland-trivial-17, ruleset: 17, split: train}
  - {id: xland-trivial-29, ruleset: 29, split: train}
  - {id: xland-trivial-36, ruleset: 36, split: train}
