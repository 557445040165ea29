name: xland-zeroshot
description: >-
  The paper's zero-shot XLand experiment. Train on tasks A and B (medium chains with disjoint
  tiles); held out: task C, whose goal relates a product of A to a product of B, and 23 more
  novel compositions. Every production step of a held-out task occurs in A or B; its goal is
  a goal kind of the training distribution applied to their products, never A's or B's goal.
  Rulesets: tasksets/xland/zeroshot.npz (tasksets.xland_generator.generate_zeroshot, seed 103).
family: xland
env: XLand-MiniGrid-R1-9x9
benchmark: xland/zeroshot.npz
tasks:
  - {id: zeroshot-A, ruleset: 0, split: train}
  - {id: zeroshot-B, ruleset: 1, split: train}
  - {id: zeroshot-C, ruleset: 2, split: held-out}
  - {id: zeroshot-heldout-3, ruleset: 3, split: held-out}
  - {id: zeroshot-heldout-4, ruleset: 4, split: held-out}
  - {id: zeroshot-heldout-5, ruleset: 5, split: held-out}
  - {id: zeroshot-heldout-6, ruleset: 6, split: held-out}
  - {id: zeroshot-heldout-7, ruleset: 7, split: held-out}
  - {id: zeroshot-heldout-8, ruleset: 8, split: held-out}
  - {id: zeroshot-heldout-9, ruleset: 9, split: held-out}
  - {id: zeroshot-heldout-10, ruleset: 10, split: held-out}
  - {id: zeroshot-heldout-11, ruleset: 11, split: held-out}
  - {id: zeroshot-heldout-12, ruleset: 12, split: held-out}
  - {id: zeroshot-heldout-13, ruleset: 13, split: held-out}
  - {id: zeroshot-heldout-14, ruleset: 14, split: held-out}
  - {id: zeroshot-heldout-15, ruleset: 15, split: held-out}
  - {id: zeroshot-heldout-16, ruleset: 16, split: held-out}
  - {id: zeroshot-heldout-17, ruleset: 17, split: held-out}
  - {id: zeroshot-heldout-18, ruleset: 18, split: held-out}
  - {id: zeroshot-heldout-19, ruleset: 19, split: held-out}
  - {id: zeroshot-heldout-20, ruleset: 20, split: held-out}
  - {id: zeroshot-heldout-21, ruleset: 21, split: held-out}
  - {id: zeroshot-heldout-22, ruleset: 22, split: held-out}
  - {id: zeroshot-heldout-23, ruleset: 23, split: held-out}
  - {id: zeroshot-heldout-24, ruleset: 24, split: held-out}
  - {id: zeroshot-heldout-25, ruleset: 25, split: held-out}
