def has_ball(env):
    return env.carrying is not None and env.carrying.type == "ball"


def has_key(env):
    return env.carrying is not None and env.carrying.type == "key"


def door_unlocked(env):
    for i in range(env.width):
        for j in range(env.height):
            obj = env.grid.get(i, j)
            if obj is not None and obj.type == "door" and not obj.is_locked:
                return True
    return False


def no_key(env):
    return not has_key(env)


def has_box(env):
    return env.carrying is not None and env.carrying.type == "box"
