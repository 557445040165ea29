def has_right_door_key(env):
    best = None
    best_x = -1
    for i in range(env.width):
        for j in range(env.height):
            obj = env.grid.get(i, j)
            if obj is not None and obj.type == "door" and i > best_x:
                best, best_x = obj, i
    c = env.carrying
    return best is not None and c is not None and c.type == "key" and c.color == best.color


def right_door_open(env):
    best = None
    best_x = -1
    for i in range(env.width):
        for j in range(env.height):
            obj = env.grid.get(i, j)
            if obj is not None and obj.type == "door" and i > best_x:
                best, best_x = obj, i
    return best is not None and bool(best.is_open)


def lost_right_door_key(env):
    return not has_right_door_key(env)


def has_left_door_key(env):
    best = None
    best_x = env.width
    for i in range(env.width):
        for j in range(env.height):
            obj = env.grid.get(i, j)
            if obj is not None and obj.type == "door" and i < best_x:
                best, best_x = obj, i
    c = env.carrying
    return best is not None and c is not None and c.type == "key" and c.color == best.color


def left_door_open(env):
    best = None
    best_x = env.width
    for i in range(env.width):
        for j in range(env.height):
            obj = env.grid.get(i, j)
            if obj is not None and obj.type == "door" and i < best_x:
                best, best_x = obj, i
    return best is not None and bool(best.is_open)


def lost_left_door_key(env):
    return not has_left_door_key(env)


def entered_ball_room(env):
    left_x = env.width
    for i in range(env.width):
        for j in range(env.height):
            obj = env.grid.get(i, j)
            if obj is not None and obj.type == "door" and i < left_x:
                left_x = i
    return env.agent_pos[0] < left_x


def has_ball(env):
    # The env's success: the mission is "pick up the ball" and the ball room holds one ball.
    return env.carrying is not None and env.carrying.type == "ball"
