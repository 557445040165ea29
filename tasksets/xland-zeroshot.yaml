name: xland-zeroshot
description: >-
  Zero-shot composition on XLand. Four train tasks T1-T4, each a skill: make its product
  with one rule, then put the product next to a placed tile. Held out, the twelve ordered
  pairs: make the products of Ti and Tj and put them next to each other. Every held-out
  task needs exactly two train skills' productions and the relation all train goals ask
  for, in a pairing no train task has, and as Tj x Ti the other order of its instructions.
  Rulesets: tasksets/xland/zeroshot.npz (tasksets.xland_generator.generate_zeroshot, seed 103).
family: xland
env: XLand-MiniGrid-R1-9x9
benchmark: xland/zeroshot.npz
tasks:
  - {id: zeroshot-T1, ruleset: 0, split: train}
  - {id: zeroshot-T2, ruleset: 1, split: train}
  - {id: zeroshot-T3, ruleset: 2, split: train}
  - {id: zeroshot-T4, ruleset: 3, split: train}
  - {id: zeroshot-T1xT2, ruleset: 4, split: held-out}
  - {id: zeroshot-T1xT3, ruleset: 5, split: held-out}
  - {id: zeroshot-T1xT4, ruleset: 6, split: held-out}
  - {id: zeroshot-T2xT1, ruleset: 7, split: held-out}
  - {id: zeroshot-T2xT3, ruleset: 8, split: held-out}
  - {id: zeroshot-T2xT4, ruleset: 9, split: held-out}
  - {id: zeroshot-T3xT1, ruleset: 10, split: held-out}
  - {id: zeroshot-T3xT2, ruleset: 11, split: held-out}
  - {id: zeroshot-T3xT4, ruleset: 12, split: held-out}
  - {id: zeroshot-T4xT1, ruleset: 13, split: held-out}
  - {id: zeroshot-T4xT2, ruleset: 14, split: held-out}
  - {id: zeroshot-T4xT3, ruleset: 15, split: held-out}
