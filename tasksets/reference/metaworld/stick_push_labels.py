# ruff: noqa: F821 - the labeling sandbox provides `np` (numpy); labeling sources may not import

# Labeling functions for stick_push.rm (Meta-World stick-push-v3): def event(obs, info) -> bool.
# obs[0:3] hand (end effector; the fingertips are 0.045 m lower), obs[4:7] stick,
# obs[11:14] box, obs[36:39] goal; info["obj_to_target"] is the box's distance to the goal
# (about 0.20 m at the start). Regress events use wider thresholds than their progress events.

TIP_OFFSET = 0.045


def success(obs, info):
    # box within 0.12 m of the goal while the stick is held
    return float(info["success"]) > 0.5


def near_stick(obs, info):
    # fingertips within 0.03 m of the stick
    return float(info["near_object"]) > 0.5


def not_near_stick(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return bool(np.linalg.norm(tip - obs[4:7]) > 0.10)


def stick_grasped(obs, info):
    # touching, gripper closed, stick lifted 1 cm above its start
    return float(info["grasp_success"]) > 0.5


def stick_dropped(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return float(info["grasp_success"]) < 0.5 and bool(np.linalg.norm(tip - obs[4:7]) > 0.10)


def box_pushed_toward_goal(obs, info):
    return float(info["obj_to_target"]) < 0.17


def box_not_pushed(obs, info):
    return float(info["obj_to_target"]) > 0.19
