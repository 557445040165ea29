# The key lies in a room on the left of the corridor; the ball to pick up (its color is in the
# mission) lies in a room on the right behind a locked door of the key's color. A door "of" a
# room is found by a flood fill from the door's neighbours that stops at walls and doors (door
# colors are not unique: the corridor's other doors may have the locked door's color).


def on_key_room_door_and_not_has_key(env):
    if env.carrying is not None and env.carrying.type == "key":
        return False
    x, y = env.agent_pos
    here = env.grid.get(x, y)
    if here is None or here.type != "door":
        return False
    seen = [(x, y)]
    stack = [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)]
    while stack:
        i, j = stack.pop()
        if (i, j) in seen or i < 0 or j < 0 or i >= env.width or j >= env.height:
            continue
        seen.append((i, j))
        obj = env.grid.get(i, j)
        if obj is not None and obj.type == "key":
            return True
        if obj is None or obj.type not in ("wall", "door"):
            stack.extend([(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)])
    return False


def got_key(env):
    return env.carrying is not None and env.carrying.type == "key"


def on_other_door_and_has_key(env):
    if env.carrying is None or env.carrying.type != "key":
        return False
    x, y = env.agent_pos
    here = env.grid.get(x, y)
    if here is None or here.type != "door":
        return False
    seen = [(x, y)]
    stack = [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)]
    while stack:
        i, j = stack.pop()
        if (i, j) in seen or i < 0 or j < 0 or i >= env.width or j >= env.height:
            continue
        seen.append((i, j))
        obj = env.grid.get(i, j)
        if obj is not None and obj.type != "key" and obj.type not in ("wall", "door") \
                and (obj.color + " " + obj.type) in env.mission:
            return False
        if obj is None or obj.type not in ("wall", "door"):
            stack.extend([(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)])
    return True


def opened_locked_door(env):
    x, y = env.agent_pos
    here = env.grid.get(x, y)
    if here is None or here.type != "door" or not here.is_open:
        return False
    seen = [(x, y)]
    stack = [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)]
    while stack:
        i, j = stack.pop()
        if (i, j) in seen or i < 0 or j < 0 or i >= env.width or j >= env.height:
            continue
        seen.append((i, j))
        obj = env.grid.get(i, j)
        if obj is not None and obj.type != "key" and obj.type not in ("wall", "door") \
                and (obj.color + " " + obj.type) in env.mission:
            return True
        if obj is None or obj.type not in ("wall", "door"):
            stack.extend([(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)])
    return False


def has_ball(env):
    # The env's success: carrying the object the mission names ("pick up the <color> <type>").
    c = env.carrying
    return c is not None and c.type != "key" and (c.color + " " + c.type) in env.mission
