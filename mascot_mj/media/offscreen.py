"""Offscreen rendering of a MuJoCo model into RGB frames, in an OpenGL context of our choosing.

``mujoco.Renderer`` creates its context from the backend mujoco picked at its first import
(whoever imported it, whatever ``MUJOCO_GL`` said then). :class:`Offscreen` makes the same
public rendering calls (``MjvScene``, ``MjrContext`` on the offscreen buffer, ``mjv_updateScene``,
``mjr_render``, ``mjr_readPixels``, the same vertical flip and freeing order) in a context of the
class it is given, so the pixels are those of ``mujoco.Renderer`` with that backend.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from mascot_mj.media.glbackend import import_mujoco

# Not `import mujoco`: a MUJOCO_GL that mujoco refuses must not stop this import (physics too).
mujoco = import_mujoco()

#: Font scale of the context's text, as ``mujoco.Renderer`` uses by default.
FONT_SCALE = mujoco.mjtFontScale.mjFONTSCALE_150


@lru_cache(maxsize=8)
def _owned(context_class: type) -> type:
    """``context_class`` without its own ``__del__``, so that only :meth:`Offscreen.close` frees it.

    Garbage collection of a cycle may finalise the context before the renderer; freeing it then
    would leave the MjrContext to be freed without its context current (mujoco.Renderer does
    the same).
    """
    return type(f"_Owned{context_class.__name__}", (context_class,), {"__del__": lambda self: None})


def _check_size(model: mujoco.MjModel, width: int, height: int) -> None:
    """Raise ValueError when a ``width`` x ``height`` frame exceeds the model's offscreen buffer."""
    for name, size, attribute in (("width", width, "offwidth"), ("height", height, "offheight")):
        buffer = getattr(model.vis.global_, attribute)
        if size > buffer:
            raise ValueError(f"Image {name} {size} > framebuffer {name} {buffer}. Either reduce "
                             f"the image {name} or specify a larger offscreen framebuffer in the "
                             f'model XML using the clause: <visual> <global {attribute}="my_{name}"'
                             "/> </visual>")


class Offscreen:
    """Renders scenes of ``model`` into (height, width, 3) uint8 RGB frames, offscreen.

    Parameters
    ----------
    model : mujoco.MjModel
        The model drawn; its ``vis.global_.offwidth`` x ``offheight`` bounds the frame.
    context_class : type
        A mujoco GLContext class (``mujoco.egl.GLContext``, ...), called with (width, height).
    width, height : int
        Frame size in pixels.
    max_geom : int
        Geoms the scene holds (the model's and any added to ``scene``).

    Raises
    ------
    ValueError
        When the frame is larger than the model's offscreen buffer (before any context exists).

    Notes
    -----
    Shadows and reflections are off: they multiply the frame time in software rendering and
    show nothing in these scenes (agents float just above a plain floor). Use as a context
    manager, or call :meth:`close`.
    """

    def __init__(self, model: mujoco.MjModel, context_class: type, *, width: int, height: int,
                 max_geom: int) -> None:
        # Set first, so that close() (and __del__) work whatever raises below.
        self._gl_context = None
        self._mjr_context = None
        _check_size(model, width, height)
        self._model = model
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._shape = (height, width, 3)
        self._option = mujoco.MjvOption()
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._gl_context = _owned(context_class)(width, height)
        self._gl_context.make_current()
        self._mjr_context = mujoco.MjrContext(model, FONT_SCALE.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)

    def _camera(self, camera: int | str) -> mujoco.MjvCamera:
        """The model's fixed camera ``camera`` (name or id), or the free camera for id -1."""
        camera_id = camera
        if isinstance(camera, str):
            camera_id = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_CAMERA.value, camera)
            if camera_id == -1:
                raise ValueError(f'The camera "{camera}" does not exist.')
        if not -1 <= camera_id < self._model.ncam:
            raise ValueError(f"The camera id {camera_id} is out of range [-1, {self._model.ncam}).")
        view = mujoco.MjvCamera()
        view.fixedcamid = camera_id
        if camera_id == -1:
            view.type = mujoco.mjtCamera.mjCAMERA_FREE
            mujoco.mjv_defaultFreeCamera(self._model, view)
        else:
            view.type = mujoco.mjtCamera.mjCAMERA_FIXED
        return view

    def update_scene(self, data: mujoco.MjData, camera: int | str = -1) -> None:
        """Fill ``scene`` with the model's geoms as placed in ``data``, seen from ``camera``."""
        mujoco.mjv_updateScene(self._model, data, self._option, None, self._camera(camera),
                               mujoco.mjtCatBit.mjCAT_ALL.value, self.scene)

    def render(self) -> np.ndarray:
        """The scene drawn: an RGB frame (height, width, 3) uint8, top row first."""
        if self._mjr_context is None:
            raise RuntimeError("render cannot be called after close.")
        self._gl_context.make_current()
        mujoco.mjr_render(self._rect, self.scene, self._mjr_context)
        pixels = np.empty(self._shape, dtype=np.uint8)
        mujoco.mjr_readPixels(pixels, None, self._rect, self._mjr_context)
        # OpenGL's rows run bottom to top.
        return np.ascontiguousarray(pixels[::-1])

    def close(self) -> None:
        """Free the MuJoCo context (with its GL context current), then the GL context."""
        if self._mjr_context is not None:
            with self._gl_context.as_current():
                self._mjr_context.free()
        self._mjr_context = None
        if self._gl_context is not None:
            self._gl_context.free()
        self._gl_context = None

    def __enter__(self) -> Offscreen:
        return self

    def __exit__(self, *exception) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()
