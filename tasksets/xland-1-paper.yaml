name: xland-1-paper
description: >-
  The paper's 1-task XLand setting: its rulesets of the official medium-1m benchmark (appendix). Needs that file locally (see the error message for how).
family: xland
env: XLand-MiniGrid-R1-9x9
benchmark: official:medium-1m
tasks:
  - {id: medium-1m-197, ruleset: 197, split: train}
