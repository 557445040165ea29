name: xland-5-paper
description: >-
  The paper's 5-task XLand setting: its rulesets of the official medium-1m benchmark (appendix). Needs that file locally (see the error message for how).
family: xland
env: XLand-MiniGrid-R1-9x9
benchmark: official:medium-1m
tasks:
  - {id: medium-1m-212, ruleset: 212, split: train}
  - {id: medium-1m-197, ruleset: 197, split: train}
  - {id: medium-1m-260, ruleset: 260, split: train}
  - {id: medium-1m-859, ruleset: 859, split: train}
  - {id: medium-1m-594, ruleset: 594, split: train}
