name: craftax-diamond
description: >-
  The paper's open-world experiment (its Craftium task) on Craftax-Classic: mine a diamond.
  The env's only reward is 1 on the diamond (Craftax's own per-achievement rewards are not
  paid); the chain to it is wood, table, wooden pickaxe, stone, stone pickaxe, coal, iron,
  furnace, iron pickaxe, diamond. Episodes end on the diamond, on death or lava, or after
  10,000 steps (Craftax-Classic's limit).
family: craftax
env: Craftax-Classic-Symbolic-v1
tasks:
  - {id: collect-diamond, goal: collect_diamond, mission: "Mine a diamond.", split: train}
