"""Privileged state as a fixed-width vector: what the state oracle (model/reference.py) reads instead of pixels.

    names = state_names(["goal/put_red_cube_in_bowl", "goal/put_red_cube_on_plate"])
    # ('blue cube/pos', 'bowl/pos', 'cabinet/pos', 'green zone/pos', 'plate/pos', 'red cube/pos', 'drawer_open')
    vector = privileged_vector(env.privileged(), names)      # [3 x objects + scalars] float32
    states = demo_privileged(demo_file, "demo_0", names)     # [T, width], replayed from the demo's `states`

"<object>/pos" is an object's position (x, y, z); any other name is a scalar entry of `env.privileged()`
(`drawer_open`, a hinge's `<name>_angle`). Names are the sorted union over the tasks (objects first), so
tasks with different props share one layout; an entry a task's scene lacks reads 0. Object orientation, the
robot's own state and the whole MuJoCo state are left out: the robot's pose is the policies' proprio
already, and the full state (187 numbers on `goal`) drowns the few that matter (measured: 2% on goal,
against 74% with the positions alone).
"""
import numpy as np

ROBOT_KEYS = ("ee_pos", "ee_yaw", "gripper_opening", "grasped")   # in env.privileged(), but proprio or derived
POSITION = "/pos"   # suffix of an object's position entry


def state_names(tasks) -> tuple[str, ...]:
    """The vector layout for these tasks (names or Task objects): sorted object names, then sorted scalars."""
    from vlaos_core.sim import make_env  # here: the simulator adds 0.3 s to every import of the dataset
    objects, scalars = set(), set()
    for task in tasks:
        env = make_env(task)
        env.reset(seed=0)
        privileged = env.privileged()
        env.close()
        objects |= set(privileged["objects"])
        scalars |= {k for k in privileged if k not in ROBOT_KEYS and k != "objects"}
    return tuple(f"{name}{POSITION}" for name in sorted(objects)) + tuple(sorted(scalars))


def state_width(names) -> int:
    """Numbers in the vector of `names`: 3 per object position, 1 per scalar."""
    return sum(3 if name.endswith(POSITION) else 1 for name in names)


def privileged_vector(privileged: dict, names) -> np.ndarray:
    """env.privileged() -> float32 [state_width(names)]: the entries of `names` (state_names) in order; an entry
    this task's scene lacks (a prop, a hinge) reads 0."""
    parts = []
    for name in names:
        if name.endswith(POSITION):
            entry = privileged["objects"].get(name[:-len(POSITION)])
            parts.append(np.zeros(3, np.float32) if entry is None else np.asarray(entry["pos"], np.float32))
        else:
            parts.append(np.asarray([privileged.get(name, 0.0)], np.float32))
    return np.concatenate(parts) if parts else np.zeros(0, np.float32)


def demo_privileged(demos, name: str, names) -> np.ndarray:
    """[T, width] privileged vectors of one demo, replayed from its `states` in the demo's own task scene.
    `demos` is an open DemoFile; a demo without `states` (a LIBERO file may lack them) raises ValueError
    naming the key."""
    group = demos._group(name)
    if "states" not in group:
        raise ValueError(f"{demos.path}: data/{name} has no 'states', which the state oracle replays to read the "
                         "objects' positions; expected a demo file collected by the kit (`python -m vlaos_core "
                         "collect`), whose demos store the simulator state of every step")
    from vlaos_core.sim import get_task, make_env
    states = np.asarray(group["states"])
    env = make_env(get_task(demos.task(name)), demos.env_config)
    env.render_observations = False
    try:
        rows = []
        for state in states:
            env.set_state(state)
            rows.append(privileged_vector(env.privileged(), names))
    finally:
        env.close()
    return np.stack(rows)
