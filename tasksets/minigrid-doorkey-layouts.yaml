name: minigrid-doorkey-layouts
description: >-
  The paper's MiniGrid protocol for DoorKey: every size it trains on (5x5, 6x6, 8x8, 16x16),
  each with procedural layouts (a new layout every episode) and with a fixed one (every
  episode resets to layout seed 0). Meant for one policy per env (harness run --per-task),
  as the paper trains; every task is a train task.
family: minigrid
tasks:
  - id: doorkey-5x5
    env: MiniGrid-DoorKey-5x5-v0
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 5}
    larm: reference/minigrid/doorkey.rm
    labels: reference/minigrid/doorkey_labels.py
    split: train
  - id: doorkey-5x5-fixed
    env: MiniGrid-DoorKey-5x5-v0
    env_kwargs: {layout_seed: 0}
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 5, layout_seed: 0}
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
  - id: doorkey-6x6-fixed
    env: MiniGrid-DoorKey-6x6-v0
    env_kwargs: {layout_seed: 0}
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 6, layout_seed: 0}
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
    split: train
  - id: doorkey-16x16-fixed
    env: MiniGrid-DoorKey-16x16-v0
    env_kwargs: {layout_seed: 0}
    mission: use the key to open the door and then get to the goal
    spec: {family: doorkey, size: 16, layout_seed: 0}
    larm: reference/minigrid/doorkey.rm
    labels: reference/minigrid/doorkey_labels.py
    split: train
