def on_red_tile(env):
    cell = env.grid.get(*env.agent_pos)
    return cell is not None and cell.type == "floor" and cell.color == "red"


def on_blue_tile(env):
    cell = env.grid.get(*env.agent_pos)
    return cell is not None and cell.type == "floor" and cell.color == "blue"


def on_yellow_tile(env):
    cell = env.grid.get(*env.agent_pos)
    return cell is not None and cell.type == "floor" and cell.color == "yellow"
