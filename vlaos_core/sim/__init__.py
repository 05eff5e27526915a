"""MuJoCo tabletop benchmark: scene, tasks and suites, perturbations, dm_env environment, scripted expert,
point clouds from the cameras' depth (pointcloud.py).

May import: spec. Imports neither torch nor any later stage.
"""
from .render_backend import select_backend

select_backend()   # must run before mujoco / dm_control are imported

from .env import EnvConfig, TabletopEnv, make_env  # noqa: E402
from .expert import ScriptedExpert, make_expert  # noqa: E402
from .perturb import PERTURBATIONS, perturbation_sets  # noqa: E402
from .tasks import Subtask, Task, UnknownTaskError, get_suite, get_task, list_suites  # noqa: E402

__all__ = ["EnvConfig", "Task", "Subtask", "TabletopEnv", "ScriptedExpert", "make_expert", "UnknownTaskError",
           "make_env", "get_task", "get_suite", "list_suites", "PERTURBATIONS", "perturbation_sets"]
