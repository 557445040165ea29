# The six reward machines the ARM-FM paper prints in its appendix ("Reward Machines"), as a
# LARM source: `harness train --larms paper`, `harness larm paper`.
#
# The .rm files and the four MiniGrid labeling files are the paper's text, unchanged (the
# verifier's findings on them are the point). What the paper does not print is ours, and
# marked so here:
# - instructions: the paper prints none for these machines; ours read the events in order.
# - metaworld_labels.py: the paper prints no Meta-World labeling functions. Ours read the
#   Meta-World info keys the event names are taken from (near_object, grasp_success, success,
#   obj_to_target), with plain negations as the paper's MiniGrid functions have.
# - tasks: which of our tasks each machine is for. The paper's Craftium is a Minetest game we
#   do not ship; its machine maps to our Craftax diamond task, and is refused there anyway
#   (it does not compile: its u4 is undeclared).
machines:
  doorkey:
    title: DoorKey
    rm: doorkey.rm
    labels: doorkey_labels.py
    tasks: [doorkey-5x5, doorkey-6x6, doorkey-8x8, doorkey-8x8-fixed, doorkey-16x16]
    instructions:
      u0: Pick up the key
      u1: Open the door with the key
      u2: Go to the green goal square
      u3: Task complete
  blocked_unlock_pickup:
    title: BlockedUnlockPickup
    rm: blocked_unlock_pickup.rm
    labels: blocked_unlock_pickup_labels.py
    tasks: [blocked-unlock-pickup]
    instructions:
      u0: Pick up the ball that blocks the door
      u1: Put the ball aside and pick up the key
      u2: Unlock the door with the key
      u3: Go through the door and pick up the box
      u4: Task complete
  unlock_to_unlock:
    title: UnlockToUnlock
    rm: unlock_to_unlock.rm
    labels: unlock_to_unlock_labels.py
    tasks: [unlock-to-unlock]
    instructions:
      u0: Pick up the yellow key
      u1: Open the yellow door with the yellow key
      u2: Pick up the red key
      u3: Open the red door with the red key
      u4: Enter the goal room and pick up the ball
      u5: Task complete
  key_corridor:
    title: KeyCorridor
    rm: key_corridor.rm
    labels: key_corridor_labels.py
    tasks: [key-corridor-s3r3]
    instructions:
      u0: Go to the purple door
      u1: Find and pick up the key
      u2: Go back to the purple door with the key
      u3: Open the red door
      u4: Task complete
  craftium:
    title: Craftium
    rm: craftium.rm
    labels: null
    tasks: [collect-diamond]
    instructions: {}
  metaworld:
    title: Metaworld
    rm: metaworld.rm
    labels: metaworld_labels.py
    tasks: [assembly, bin-picking, pick-place, shelf-place, stick-push]
    instructions:
      u0: Move the gripper to the object
      u1: Grasp the object
      u2: Carry the object to the goal
      u3: Hold the object at the goal
      u4: Task complete
