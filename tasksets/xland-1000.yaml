name: xland-1000
description: >-
  1,000 generated medium XLand tasks (rulesets 0-999 of tasksets/xland/medium-2k.npz), for
  comparing FM families on LARM correctness against the reference compiler.
family: xland
env: XLand-MiniGrid-R1-9x9
benchmark: xland/medium-2k.npz
id_prefix: xland-medium
ruleset_range: [0, 1000]
tasks: []
