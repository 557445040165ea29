# Ours, not the paper's: it prints the Meta-World machine (metaworld.rm) but no labeling
# functions. Its event names are Meta-World's info keys, so these read them, with plain
# negations as the paper's MiniGrid functions have (no hysteresis, unlike our references).
# object_near_goal uses our reference machines' 0.15 m, so a comparison with them differs in
# the machine, not in where "near the goal" starts.


def near_object(obs, info):
    return info["near_object"] > 0.5


def not_near_object(obs, info):
    return not near_object(obs, info)


def grasp_success(obs, info):
    return info["grasp_success"] > 0.5


def not_grasp_success(obs, info):
    return not grasp_success(obs, info)


def object_near_goal(obs, info):
    return bool(info["obj_to_target"] < 0.15)


def not_object_near_goal(obs, info):
    return not object_near_goal(obs, info)


def success(obs, info):
    return info["success"] > 0.5
