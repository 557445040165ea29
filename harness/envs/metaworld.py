"""Meta-World (v3, metaworld 3.1.1): the five tasks of the paper, their sparse-reward setting,
the ``(obs, info)`` interface that labeling functions see, and the scripted expert policies.

The paper (appendix "Meta-World") replaces Meta-World's dense reward with a sparse one: the
agent is paid only on success, and the LARM's reward is added to it. :func:`make_metaworld`
builds that env; :data:`METAWORLD_API` is the interface text a labeling-function prompt needs.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

from harness.envs import UnsupportedEnvError

METAWORLD_TASKS: tuple[str, ...] = (
    "assembly-v3", "bin-picking-v3", "pick-place-v3", "shelf-place-v3", "stick-push-v3")

#: One-line mission per task (the paper's task descriptions, imperative).
MISSIONS: dict[str, str] = {
    "assembly-v3": "Pick up the nut by its handle and place it onto the peg",
    "bin-picking-v3": "Pick up the puck from one bin and place it in the other bin",
    "pick-place-v3": "Pick up the puck and place it at the goal",
    "shelf-place-v3": "Pick up the puck and place it on the shelf at the goal",
    "stick-push-v3": "Grasp the stick and use it to push the box to the goal",
}

METAWORLD_API = """\
Meta-World (v3) labeling functions have the signature `def event(obs, info) -> bool` and are
evaluated after every env step; `np` (numpy) is available. Return a Python or numpy bool.

obs: numpy float64 array of shape (39,), two stacked frames plus the goal:
  obs[0:3]    hand: end-effector position x, y, z in metres (the fingertip centre, where an
              object is held, is about 0.045 m below it: obs[0:3] - [0, 0, 0.045])
  obs[3]      gripper opening, normalised distance between the fingers: 1.0 fully open,
              about 0.3 fully closed (on nothing); closed on a puck it reads about 0.3-0.5,
              so near the object, a value under about 0.6 means it is being gripped
  obs[4:7]    object 1 position x, y, z (the main object: the puck; the stick in stick-push;
              in assembly the nut's handle, about 0.13 m along +x from the nut's centre)
  obs[7:11]   object 1 orientation quaternion
  obs[11:14]  object 2 position (stick-push: the box; zeros in the other four tasks)
  obs[14:18]  object 2 orientation quaternion (zeros when there is no object 2)
  obs[18:36]  the same 18 values (obs[0:18]) from the previous step
  obs[36:39]  goal position x, y, z (assembly: the peg; bin-picking: the target bin, z = 0;
              stick-push: where the box must go)
  The table surface is at z = 0; objects rest at z of about 0.02 (the puck, the nut's handle).

info: a dict of floats computed by the env at this step:
  success          1.0 when the task is solved at this step, else 0.0 (not latched: it can
                   drop back to 0.0). pick-place / shelf-place: object within 0.07 of the goal;
                   bin-picking: puck within 0.05 of the target; assembly: nut centred on the
                   peg (xy within 0.02) and below its top; stick-push: box within 0.12 of the
                   goal while the stick is held.
  near_object      1.0 when the fingertips are within 0.03 of the object (bin-picking: the
                   hand within 0.04), else 0.0. Assembly: NOT a distance; it is the nut's
                   orientation score (about 1.0 whenever the nut lies flat).
  grasp_success    1.0 (assembly: True) when the object is held: fingers touching it, gripper
                   closed and the object lifted (2 cm; stick-push 1 cm) above its start.
                   Assembly: True when grasp_reward >= 0.5, which flickers while carrying.
  grasp_reward     dense score in [0, 1] for caging / grasping the object
  in_place_reward  dense score in [0, 1] for the object's (stick-push: the stick's) distance
                   to the goal
  obj_to_target    distance from the object to the goal in metres (stick-push: box to goal;
                   assembly: always 0, do not use it)
  unscaled_reward  Meta-World's dense reward in [0, 10] (10 on success)
"""


class SparseSuccessReward(gym.Wrapper):
    """Pay 1.0 on a step where ``info["success"]`` holds, else 0.0 (the paper's sparse
    Meta-World setting); the env's dense reward is kept in ``info["dense_reward"]``.

    Example:
        >>> env = make_metaworld("pick-place-v3", seed=0)  # sparse=True wraps it
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> reward, info["success"], info["dense_reward"] > 0
        (0.0, 0.0, True)
    """

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, dense, terminated, truncated, info = self.env.step(action)
        info = {**info, "dense_reward": float(dense)}
        reward = 1.0 if float(info.get("success", 0.0)) > 0.5 else 0.0
        return obs, reward, terminated, truncated, info


def _check_task(env_name: str) -> None:
    import metaworld

    if env_name not in metaworld.ALL_V3_ENVIRONMENTS:
        raise UnsupportedEnvError(f"unknown Meta-World task {env_name!r}: expected a v3 task "
                                  f"name such as {', '.join(METAWORLD_TASKS)}")


def make_metaworld(env_name: str, seed: int = 0, sparse: bool = True, **kwargs: Any) -> gym.Env:
    """One Meta-World v3 task as a gymnasium env (``Meta-World/MT1``: 500-step time limit,
    a goal drawn from the task's 50 train goals at each reset). ``sparse`` wraps it in
    :class:`SparseSuccessReward`; ``kwargs`` go to ``gym.make`` (e.g. ``max_episode_steps``,
    ``terminate_on_success``, ``reward_function_version``)."""
    _check_task(env_name)
    env = gym.make("Meta-World/MT1", env_name=env_name, seed=seed, disable_env_checker=True,
                   **kwargs)
    return SparseSuccessReward(env) if sparse else env


def scripted_policy(env_name: str):
    """Meta-World's scripted expert for ``env_name`` (e.g. ``SawyerPickPlaceV3Policy``): its
    ``get_action(obs)`` maps a 39-d observation to a 4-d action."""
    _check_task(env_name)
    from metaworld.policies import ENV_POLICY_MAP

    if env_name not in ENV_POLICY_MAP:
        raise ValueError(f"Meta-World task {env_name!r} has no scripted policy")
    return ENV_POLICY_MAP[env_name]()
