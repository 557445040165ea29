def has_key(env):
    return env.carrying is not None and env.carrying.type == "key"


def is_door_in_env_open(env):
    for j in range(env.height):
        for i in range(env.width):
            obj = env.grid.get(i, j)
            if obj is not None and obj.type == "door" and obj.is_open:
                return True
    return False


def not_has_key(env):
    return not (env.carrying is not None and env.carrying.type == "key")


def at_goal(env):
    x, y = env.agent_pos
    obj = env.grid.get(x, y)
    return obj is not None and obj.type == "goal"
