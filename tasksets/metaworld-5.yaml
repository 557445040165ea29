name: metaworld-5
description: >-
  The paper's five Meta-World v3 manipulation tasks with sparse reward (1 on success
  only), labeling over (obs, info).
family: metaworld
tasks:
  - id: assembly
    env: Meta-World/MT1
    env_kwargs: {env_name: assembly-v3, seed: 0}
    mission: Pick up the nut by its handle and place it onto the peg
    spec: {task: assembly-v3, reward: sparse}
    larm: reference/metaworld/assembly.rm
    labels: reference/metaworld/assembly_labels.py
    split: train
  - id: bin-picking
    env: Meta-World/MT1
    env_kwargs: {env_name: bin-picking-v3, seed: 0}
    mission: Pick up the puck from one bin and place it in the other bin
    spec: {task: bin-picking-v3, reward: sparse}
    larm: reference/metaworld/bin_picking.rm
    labels: reference/metaworld/bin_picking_labels.py
    split: train
  - id: pick-place
    env: Meta-World/MT1
    env_kwargs: {env_name: pick-place-v3, seed: 0}
    mission: Pick up the puck and place it at the goal
    spec: {task: pick-place-v3, reward: sparse}
    larm: reference/metaworld/pick_place.rm
    labels: reference/metaworld/pick_place_labels.py
    split: train
  - id: shelf-place
    env: Meta-World/MT1
    env_kwargs: {env_name: shelf-place-v3, seed: 0}
    mission: Pick up the puck and place it on the shelf at the goal
    spec: {task: shelf-place-v3, reward: sparse}
    larm: reference/metaworld/shelf_place.rm
    labels: reference/metaworld/shelf_place_labels.py
    split: train
  - id: stick-push
    env: Meta-World/MT1
    env_kwargs: {env_name: stick-push-v3, seed: 0}
    mission: Grasp the stick and use it to push the box to the goal
    spec: {task: stick-push-v3, reward: sparse}
    larm: reference/metaworld/stick_push.rm
    labels: reference/metaworld/stick_push_labels.py
    split: train
