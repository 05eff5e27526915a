"""Scripted expert: a closed-loop waypoint machine per primitive.

Each step it picks the current waypoint (an absolute TCP pose + gripper command) from the privileged state
and moves the controller target towards it with a proportional step (gain 0.3, floor 4 mm, cap 0.7 of the
action range), so the deltas shrink as the gripper nears its goal: a policy can read "how far" from them.
Failed grasps (the object not between both pads while lifting or carrying) restart the subtask.

ScriptedExpert turns a subtask's primitive into waypoints and composes the machine and shared grasps
(WaypointExpert, expert_base.py) with the skills of each family (expert_skills.py); DualArmExpert runs one
on each arm's view of a two-arm task.
"""
import dataclasses

import numpy as np

from .env import TabletopEnv
from .expert_base import DRAWER_YAW, HOLD_LID_ANGLE, Z_TRAVEL, WaypointExpert
from .expert_skills import ArticulatedSkills, DeformableSkills, TwoArmSkills
from .queries import FLEX_GRASP_VERTEX


class ScriptedExpert(ArticulatedSkills, DeformableSkills, TwoArmSkills, WaypointExpert):
    """One gripper's expert: each subtask's primitive turned into waypoints (`_plan`), followed by
    WaypointExpert's machine."""

    def _plan(self, sub):
        here = self._ee_pose().copy()
        rise = (lambda: np.array([here[0], here[1], max(Z_TRAVEL, here[2]), here[3]]), self._grip_now(), 0.03, 0,
                None)
        if sub.primitive == "pick_place" and isinstance(self.env, ArmView) and self.env.receives(sub.obj):
            return [rise] + self._take(sub.obj) + self._place(sub)
        if sub.primitive in ("pick_place", "stack", "put_in_drawer"):
            return [rise] + self._pick(sub.obj) + self._place(sub)
        if sub.primitive == "hand_over":
            return [rise] + self._hand_over(sub.obj)
        if sub.primitive == "twist":
            return [rise] + self._twist(sub.obj, sub.target)
        if sub.primitive in ("turn_faucet", "close_door"):
            return [rise] + self._push_round(sub.obj, "part" if sub.primitive == "turn_faucet" else "panel",
                                             delta=1.0 if sub.primitive == "turn_faucet" else -1.0)
        if sub.primitive == "open_door":
            return [rise] + self._pull_door(sub.obj)
        if sub.primitive == "turn_valve":
            return [rise] + self._turn_valve(sub.obj)
        if sub.primitive == "open_lid":   # the lid's tab by its sides, 5 mm in front (the pads clear the base)
            return [rise] + self._lift_round_x(sub.obj, 1.4, DRAWER_YAW, np.array([0.0, -0.005, 0.0]))
        if sub.primitive == "hold_lid":   # as open_lid, then held open until the task is done (DualArmExpert)
            return [rise] + self._lift_round_x(sub.obj, HOLD_LID_ANGLE, DRAWER_YAW, np.array([0.0, -0.005, 0.0]),
                                               hold=True)
        if sub.primitive == "hold_dustpan":   # its handle pinched across x, then held until the task is done
            at = lambda: np.array([*self.env.handle(sub.obj), DRAWER_YAW])
            return [rise] + self._close_on(at) + self._hold(sub.obj)
        if sub.primitive == "sweep":
            return [rise] + self._push(sub.obj, sub.target)
        if sub.primitive == "lift_handle":   # the bail's grip bar across its length
            return [rise] + self._lift_round_x(sub.obj, 1.45, 0.0, np.zeros(3))
        if sub.primitive == "push":
            return [rise] + self._push(sub.obj, sub.target)
        if sub.primitive == "lift_tray":
            return [rise] + self._lift_tray(sub.obj)
        if sub.primitive in FLEX_GRASP_VERTEX:
            return [rise] + self._flex(sub)
        if sub.primitive == "open_drawer":
            return [rise] + self._open_drawer()
        return [rise] + self._close_drawer()


# ---------------------------------------------------------------------- two arms
class ArmView:
    """One gripper of a dual-arm env, seen as the single-arm env ScriptedExpert drives: its own subtasks (those
    naming its arm, done in order), its controller target, gripper command, joints and pads. Everything else
    (props, hinges, flexes, the physics data) is the env's own."""

    def __init__(self, env: TabletopEnv, arm: int):
        self._env, self.arm = env, arm
        self.task = dataclasses.replace(env.task, plan=tuple(s for s in env.task.plan if s.arm == arm))
        self._done = 0

    def __getattr__(self, name):   # only for what this view does not override
        return getattr(self._env, name)

    def subtasks_completed(self) -> int:
        plan = self.task.plan
        while self._done < len(plan) and self._env.subtask_done(plan[self._done]):
            self._done += 1
        return self._done

    def reset(self):
        self._done = 0

    def receives(self, name: str) -> bool:
        """Whether another arm is still to hand `name` over to this one (once it has, a dropped bar is picked up
        from where it fell)."""
        plan, done = self._env.task.plan, self._env.subtasks_completed()
        return any(s.primitive == "hand_over" and s.obj == name and s.arm != self.arm and k >= done
                   for k, s in enumerate(plan))

    def ee_pose(self, arm: int | None = None) -> np.ndarray:
        """The TCP pose of this arm (`arm`: another arm's)."""
        return self._env.ee_pose(self.arm if arm is None else arm)

    @property
    def controller_target(self) -> np.ndarray:
        return self._env.arm_target(self.arm)

    @property
    def gripper_command(self) -> float:
        return self._env.arm_gripper(self.arm)

    def touching_both_pads(self, name: str, arm: int | None = None) -> bool:
        """Between this arm's pads (`arm`: another arm's)."""
        return self._env.touching_both_pads(name, self.arm if arm is None else arm)


HOLDING = ("hold_lid", "hold_dustpan")   # primitives whose arm holds on, once done, until the whole task is done


class DualArmExpert:
    """Both grippers of a dual-arm task, each a ScriptedExpert on its ArmView working through its own subtasks
    at the same time; an arm with nothing left to do holds still, open. Where the arms work together they
    coordinate through the scene alone: lifting a tray, each rises only as far as the lower one (_lift_tray);
    handing a bar over, each waits for the other's grasp or release (_hand_over, _take); one holds a chest's lid
    open or a dustpan still (HOLDING) while the other waits for it and puts the can in (_place) or pushes the
    cube in (_push). act() is the two 5-D actions, the first arm's first."""

    def __init__(self, env: TabletopEnv):
        self.env = env
        self.views = [ArmView(env, arm) for arm in range(env.n_arms)]
        self.experts = [ScriptedExpert(view) for view in self.views]
        self.abs_target = np.zeros(5 * env.n_arms, np.float32)

    def reset(self):
        for view, expert in zip(self.views, self.experts):
            view.reset()
            expert.reset()

    def act(self, ts=None) -> np.ndarray:
        actions, targets = [], []
        task_left = self.env.subtasks_completed() < len(self.env.task.plan)
        for arm, (view, expert) in enumerate(zip(self.views, self.experts)):
            plan = view.task.plan
            holding = bool(plan) and plan[-1].primitive in HOLDING and task_left   # holds on while the other works
            if plan and (view.subtasks_completed() < len(plan) or holding):
                actions.append(expert.act())
                targets.append(expert.abs_target)
            else:
                actions.append(np.array([0, 0, 0, 0, -1], np.float32))
                targets.append(np.array([*self.env.arm_target(arm), -1.0], np.float32))
        self.abs_target = np.concatenate(targets).astype(np.float32)
        return np.concatenate(actions)


def make_expert(env: TabletopEnv):
    """The scripted expert for the env's task: one arm's or both arms'."""
    return DualArmExpert(env) if env.n_arms > 1 else ScriptedExpert(env)
