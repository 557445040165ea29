name: craftax-chains
description: >-
  Shorter links of Craftax-Classic's tech tree for training (collect stone, make a stone
  pickaxe, collect iron) and the diamond held out for zero-shot evaluation: its LARM's
  states past iron are instructions the policy never saw. Sparse env reward (1 on the goal
  achievement only); episodes end on the goal, on death or lava, or after 10,000 steps.
family: craftax
env: Craftax-Classic-Symbolic-v1
tasks:
  - {id: collect-stone, goal: collect_stone, split: train}
  - {id: make-stone-pickaxe, goal: make_stone_pickaxe, split: train}
  - {id: collect-iron, goal: collect_iron, split: train}
  - {id: collect-diamond, goal: collect_diamond, mission: "Mine a diamond.", split: held-out}
