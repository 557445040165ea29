name: minigrid-hard
description: >-
  The paper's hard MiniGrid/BabyAI tasks: BlockedUnlockPickup, UnlockToUnlock and
  KeyCorridorS3R3 (procedural layouts; object colours vary per episode).
family: minigrid
tasks:
  - id: blocked-unlock-pickup
    env: MiniGrid-BlockedUnlockPickup-v0
    mission: pick up the box (a ball blocks the locked door; its key is in the first room)
    spec: {family: blocked_unlock_pickup}
    larm: reference/minigrid/blocked_unlock_pickup.rm
    labels: reference/minigrid/blocked_unlock_pickup_labels.py
    split: train
  - id: unlock-to-unlock
    env: BabyAI-UnlockToUnlock-v0
    mission: pick up the ball (behind two locked doors; the key of each is in the room before it)
    spec: {family: unlock_to_unlock}
    larm: reference/minigrid/unlock_to_unlock.rm
    labels: reference/minigrid/unlock_to_unlock_labels.py
    split: train
  - id: key-corridor-s3r3
    env: MiniGrid-KeyCorridorS3R3-v0
    mission: pick up the ball named in the mission (it is behind a locked door; the key is in another room off the corridor)
    spec: {family: key_corridor, size: 3, rooms: 3}
    larm: reference/minigrid/key_corridor.rm
    labels: reference/minigrid/key_corridor_labels.py
    split: train
