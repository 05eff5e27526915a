"""Pick a headless OpenGL backend for MuJoCo before mujoco/dm_control are imported.

MuJoCo reads MUJOCO_GL once, at import time, so this must run first. A user-set MUJOCO_GL is respected.
Otherwise EGL (GPU or Mesa) is preferred, OSMesa (pure software) is the fallback, and when neither library
loads the error names the Debian/Ubuntu packages that provide them.
"""
import ctypes.util
import os

# MUJOCO_GL value -> (shared library MuJoCo loads for it, Debian/Ubuntu packages that provide it)
_BACKENDS = {
    "egl": ("EGL", "libegl1 libgl1-mesa-dri"),
    "osmesa": ("OSMesa", "libosmesa6"),
}


class RenderBackendError(RuntimeError):
    pass


def _loadable(library: str) -> bool:
    return ctypes.util.find_library(library) is not None


def select_backend() -> str:
    """Set MUJOCO_GL (unless the user did) and return the backend that will be used."""
    user_choice = os.environ.get("MUJOCO_GL")
    if user_choice:
        return user_choice
    for backend, (library, _) in _BACKENDS.items():
        if _loadable(library):
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            return backend
    packages = " ".join(pkg for _, pkg in _BACKENDS.values())
    raise RenderBackendError(
        "no headless OpenGL library found for MuJoCo rendering: neither libEGL (MUJOCO_GL=egl) nor "
        f"libOSMesa (MUJOCO_GL=osmesa) could be loaded. On Debian/Ubuntu install them with: "
        f"sudo apt-get install {packages}")
