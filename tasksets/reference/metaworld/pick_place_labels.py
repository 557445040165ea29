# ruff: noqa: F821 - the labeling sandbox provides `np` (numpy); labeling sources may not import

# Labeling functions for pick_place.rm (Meta-World pick-place-v3): def event(obs, info) -> bool.
# obs[0:3] hand (end effector; the fingertips are 0.045 m lower), obs[4:7] puck, obs[36:39] goal.
# Regress events use wider thresholds than their progress events (hysteresis), so sensor noise
# at a boundary does not flip the machine back and forth.

TIP_OFFSET = 0.045


def success(obs, info):
    return float(info["success"]) > 0.5


def near_puck(obs, info):
    # fingertips within 0.03 m of the puck
    return float(info["near_object"]) > 0.5


def not_near_puck(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return bool(np.linalg.norm(tip - obs[4:7]) > 0.10)


def puck_grasped(obs, info):
    # info["grasp_success"] needs the puck lifted 2 cm; a puck held closed between the
    # fingertips also counts, since a goal near the table is reached without that lift
    held = float(info["near_object"]) > 0.5 and obs[3] < 0.6
    return float(info["grasp_success"]) > 0.5 or bool(held)


def puck_dropped(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return float(info["grasp_success"]) < 0.5 and bool(np.linalg.norm(tip - obs[4:7]) > 0.10)


def puck_near_goal(obs, info):
    return float(info["obj_to_target"]) < 0.15


def puck_away_from_goal(obs, info):
    return float(info["obj_to_target"]) > 0.20
