# ruff: noqa: F821 - the labeling sandbox provides `np` (numpy); labeling sources may not import

# Labeling functions for bin_picking.rm (Meta-World bin-picking-v3): def event(obs, info) -> bool.
# obs[0:3] hand (end effector; the fingertips are 0.045 m lower), obs[4:7] puck,
# obs[36:39] the target bin (z = 0). Regress events use wider thresholds than their progress
# events (hysteresis), so noise at a boundary does not flip the machine back and forth.

TIP_OFFSET = 0.045


def success(obs, info):
    # puck within 0.05 m of the target
    return float(info["success"]) > 0.5


def near_puck(obs, info):
    # info["near_object"] here measures from the end effector, not the fingertips
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return bool(np.linalg.norm(tip - obs[4:7]) < 0.03)


def not_near_puck(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return bool(np.linalg.norm(tip - obs[4:7]) > 0.10)


def puck_grasped(obs, info):
    # near the hand, lifted 2 cm above its start, gripper not closed on nothing
    return float(info["grasp_success"]) > 0.5


def puck_dropped(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return float(info["grasp_success"]) < 0.5 and bool(np.linalg.norm(tip - obs[4:7]) > 0.10)


def puck_above_target_bin(obs, info):
    return bool(np.linalg.norm(obs[4:6] - obs[36:38]) < 0.08)


def puck_away_from_target_bin(obs, info):
    return bool(np.linalg.norm(obs[4:6] - obs[36:38]) > 0.12)
