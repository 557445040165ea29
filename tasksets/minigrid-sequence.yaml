name: minigrid-sequence
description: >-
  Colored floor tiles to step on in a named order (TileSequence, the harness's own MiniGrid
  room): the tiles look the same before and after, so the task's progress is in no
  observation, only in the reward machine's state. Built to measure counterfactual experience
  (--crm) where the machine state is hidden; the held-out order recombines the train task's
  instructions. The 11x11 room is the same task with more floor between the tiles.
family: minigrid
tasks:
  - id: tiles-red-blue-yellow
    env: MiniGrid-TileSequence-7x7-v0
    env_kwargs: {order: [red, blue, yellow]}
    mission: step on the red tile, then the blue tile, then the yellow tile
    spec: {family: tile_sequence, size: 7}
    larm: reference/minigrid/tile_sequence.rm
    labels: reference/minigrid/tile_sequence_labels.py
    split: train
  - id: tiles-red-blue-yellow-11x11
    env: MiniGrid-TileSequence-11x11-v0
    env_kwargs: {order: [red, blue, yellow]}
    mission: step on the red tile, then the blue tile, then the yellow tile
    spec: {family: tile_sequence, size: 11}
    larm: reference/minigrid/tile_sequence.rm
    labels: reference/minigrid/tile_sequence_labels.py
    split: train
  - id: tiles-yellow-red-blue
    env: MiniGrid-TileSequence-7x7-v0
    env_kwargs: {order: [yellow, red, blue]}
    mission: step on the yellow tile, then the red tile, then the blue tile
    spec: {family: tile_sequence, size: 7}
    larm: reference/minigrid/tile_sequence_yellow_red_blue.rm
    labels: reference/minigrid/tile_sequence_labels.py
    split: held-out
