name: minigrid-doorkey
description: >-
  MiniGrid DoorKey at four sizes with procedural layouts, and the 8x8 fixed-layout variant
  of the paper's DoorKey figure (every episode resets to layout seed 0). The 16x16 task is
  held out: train on the smaller ones, evaluate zero-shot on the large one.
family: minigrid
tasks:
  - id: doorkey-5x5
    env: MiniGrid-DoorKey-5x5-v0
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 5}
    larm: reference/minigrid/doorkey.rm
    labels: reference/minigrid/doorkey_labels.py
    split: train
  - id: doorkey-6x6
    env: MiniGrid-DoorKey-6x6-v0
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 6}
    larm: reference/minigrid/doorkey.rm
    labels: reference/minigrid/doorkey_labels.py
    split: train
  - id: doorkey-8x8
    env: MiniGrid-DoorKey-8x8-v0
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 8}
    larm: reference/minigrid/doorkey.rm
    labels: reference/minigrid/doorkey_labels.py
    split: train
  - id: doorkey-8x8-fixed
    env: MiniGrid-DoorKey-8x8-v0
    env_kwargs: {layout_seed: 0}
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 8, layout_seed: 0}
    larm: reference/minigrid/doorkey.rm
    labels: reference/minigrid/doorkey_labels.py
    split: train
  - id: doorkey-16x16
    env: MiniGrid-DoorKey-16x16-v0
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 16}
    larm: reference/minigrid/doorkey.rm
    labels: reference/minigrid/doorkey_labels.py
    split: held-out
