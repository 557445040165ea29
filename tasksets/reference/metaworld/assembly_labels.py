# ruff: noqa: F821 - the labeling sandbox provides `np` (numpy); labeling sources may not import

# Labeling functions for assembly.rm (Meta-World assembly-v3): def event(obs, info) -> bool.
# obs[0:3] hand (end effector; the fingertips are 0.045 m lower), obs[3] gripper opening,
# obs[4:7] the nut's handle (0.13 m along +x from the nut's centre while the nut lies as it
# starts), obs[36:39] the peg. In this task info["near_object"] is an orientation score and
# info["obj_to_target"] is always 0, so the events read the observation instead.
# Regress events use wider thresholds than their progress events (hysteresis).

TIP_OFFSET = 0.045
HANDLE_OFFSET_X = 0.13


def success(obs, info):
    # nut centred on the peg and below its top
    return float(info["success"]) > 0.5


def near_nut(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return bool(np.linalg.norm(tip - obs[4:7]) < 0.04)


def not_near_nut(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return bool(np.linalg.norm(tip - obs[4:7]) > 0.10)


def nut_grasped(obs, info):
    # handle between the closed fingers and lifted 2 cm above the table (it starts at 0.02)
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    held = np.linalg.norm(tip - obs[4:7]) < 0.04 and obs[3] < 0.8
    return bool(held and obs[6] > 0.04)


def nut_dropped(obs, info):
    tip = obs[0:3] - np.array([0.0, 0.0, TIP_OFFSET])
    return bool(np.linalg.norm(tip - obs[4:7]) > 0.10)


def nut_above_peg(obs, info):
    centre = obs[4:6] - np.array([HANDLE_OFFSET_X, 0.0])
    return bool(np.linalg.norm(centre - obs[36:38]) < 0.04)


def nut_away_from_peg(obs, info):
    centre = obs[4:6] - np.array([HANDLE_OFFSET_X, 0.0])
    return bool(np.linalg.norm(centre - obs[36:38]) > 0.08)
