"""Offscreen multi-camera rendering with per-camera sphere visibility and in-place texture updates."""

from __future__ import annotations

import atexit
import weakref
from collections.abc import Sequence

import mujoco
import numpy as np

from lerobot_uao.envs.scene import DISTRACTOR_GROUP, SPHERE_GROUP

QUALITIES = ("faithful", "fast")

# Live renderers, closed at exit *before* MuJoCo's EGL display is terminated (its atexit hook is
# registered when the first context is made; ours is registered after it, so it runs first).
_LIVE: weakref.WeakSet[MultiCameraRenderer] = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def mip_level_count(height: int, width: int) -> int:
    """Mipmap levels of a `height` x `width` texture down to 1x1 (what `glGenerateMipmap` makes)."""
    return int(max(int(height), int(width))).bit_length()


def _close_all() -> None:
    for renderer in list(_LIVE):
        renderer.close()


class MultiCameraRenderer:
    """Renders a set of fixed cameras of one model into uint8 arrays.

    `faithful` keeps the scene's own visual settings (shadows, 4x multisampling: what gym-aloha
    renders and its checkpoints were trained on); `fast` turns shadows and multisampling off, which is
    several times cheaper on a software GL.

    The sphere texture and mesh live on the GL context: `upload_texture` / `upload_mesh` push an edited
    `model.tex_data` / `model.mesh_vert` (about 1 ms) instead of rebuilding the model.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Sequence[str],
        height: int,
        width: int,
        quality: str = "faithful",
    ):
        if quality not in QUALITIES:
            raise ValueError(f"`quality` must be one of {list(QUALITIES)}, got {quality!r}.")
        buf_h, buf_w = model.vis.global_.offheight, model.vis.global_.offwidth
        if height > buf_h or width > buf_w:
            raise ValueError(
                f"Render size {height}x{width} exceeds the offscreen buffer {buf_h}x{buf_w}; "
                "build the scene with a larger `offscreen_hw`."
            )
        self.model = model
        self.height, self.width = int(height), int(width)
        self.quality = quality
        self.camera_ids = []
        for name in cameras:
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if cid < 0:
                raise ValueError(f"Camera {name!r} is not in the scene.")
            self.camera_ids.append(cid)
        self.cameras = tuple(cameras)

        # Multisampling is a property of the offscreen buffer, fixed when the context is made.
        saved_samples = model.vis.quality.offsamples
        if quality == "fast":
            model.vis.quality.offsamples = 0
        self._gl = mujoco.GLContext(buf_w, buf_h)
        self._gl.make_current()
        try:
            self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        finally:
            model.vis.quality.offsamples = saved_samples
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        global _ATEXIT_REGISTERED
        if not _ATEXIT_REGISTERED:
            atexit.register(_close_all)
            _ATEXIT_REGISTERED = True
        _LIVE.add(self)

        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        if quality == "fast":
            self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._buf = np.empty((self.height, self.width, 3), dtype=np.uint8)

    def upload_texture(self, texture_id: int) -> None:
        """Push `model.tex_data` of one texture to the GPU."""
        self._gl.make_current()
        mujoco.mjr_uploadTexture(self.model, self._ctx, texture_id)

    def upload_mesh(self, mesh_id: int) -> None:
        """Push `model.mesh_vert` of one mesh to the GPU."""
        self._gl.make_current()
        mujoco.mjr_uploadMesh(self.model, self._ctx, mesh_id)

    def render(
        self,
        data: mujoco.MjData,
        sphere_cameras: Sequence[str] = (),
        show_distractors: bool = False,
        out: dict[str, np.ndarray] | None = None,
    ) -> dict[str, np.ndarray]:
        """Render every camera.

        Args:
            data: State to render (kinematics must be current: after `mj_forward` / `mj_step1`).
            sphere_cameras: Cameras in which the UAO is drawn; it is hidden from the others.
            show_distractors: Draw the Hard-mode distractor objects.
            out: Optional preallocated (H, W, 3) uint8 arrays per camera, written in place.

        Returns:
            Camera name -> (H, W, 3) uint8 image, row 0 at the top.
        """
        self._gl.make_current()
        self._opt.geomgroup[DISTRACTOR_GROUP] = int(show_distractors)
        images = {} if out is None else out
        for name, cid in zip(self.cameras, self.camera_ids, strict=True):
            self._opt.geomgroup[SPHERE_GROUP] = int(name in sphere_cameras)
            self._cam.fixedcamid = cid
            mujoco.mjv_updateScene(
                self.model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
            )
            mujoco.mjr_render(self._rect, self._scene, self._ctx)
            mujoco.mjr_readPixels(self._buf, None, self._rect, self._ctx)
            img = images.get(name)
            if img is None:
                img = images[name] = np.empty_like(self._buf)
            np.copyto(img, self._buf[::-1])  # OpenGL's row 0 is the bottom
        return images

    # ----------------------------------------------------------------------------------------------
    # Probing, for the differentiable compositor (`lerobot_uao.attack.compositor`): one camera at a
    # time, the scene left in `self.scene` for reading the camera and geom poses MuJoCo drew with.
    @property
    def scene(self) -> mujoco.MjvScene:
        """The `MjvScene` of the last render (its `camera` and `geoms` are what was drawn)."""
        return self._scene

    def render_camera(
        self,
        data: mujoco.MjData,
        camera: str,
        show_sphere: bool,
        show_distractors: bool = False,
        segmentation: bool = False,
    ) -> np.ndarray:
        """Render one camera, as `render` draws it, or its segmentation.

        Args:
            data: State to render (kinematics current).
            camera: One of this renderer's cameras.
            show_sphere: Draw the UAO.
            show_distractors: Draw the Hard-mode distractor objects.
            segmentation: Return geom ids instead of colours (MuJoCo's segmentation render, which
                turns multisampling off: one geom per pixel, the one whose fragment is nearest).

        Returns:
            `(H, W, 3)` uint8 colours, or `(H, W)` int32 geom ids (-1: background or not a geom),
            row 0 at the top.
        """
        if camera not in self.cameras:
            raise ValueError(f"Camera {camera!r} is not rendered here. Available: {list(self.cameras)}")
        self._gl.make_current()
        self._opt.geomgroup[DISTRACTOR_GROUP] = int(show_distractors)
        self._opt.geomgroup[SPHERE_GROUP] = int(show_sphere)
        self._cam.fixedcamid = self.camera_ids[self.cameras.index(camera)]
        flags = self._scene.flags
        saved = (flags[mujoco.mjtRndFlag.mjRND_SEGMENT], flags[mujoco.mjtRndFlag.mjRND_IDCOLOR])
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = int(segmentation)
        try:
            mujoco.mjv_updateScene(
                self.model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
            )
            mujoco.mjr_render(self._rect, self._scene, self._ctx)
            mujoco.mjr_readPixels(self._buf, None, self._rect, self._ctx)
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT], flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = saved
        image = self._buf[::-1].copy()
        if not segmentation:
            return image
        # MuJoCo's IDCOLOR encodes segid + 1 in 24 bits (0: background), as mujoco.Renderer decodes it.
        seg = image.astype(np.int64)
        segid = seg[..., 0] + (seg[..., 1] << 8) + (seg[..., 2] << 16)
        lookup = np.full(self._scene.ngeom + 2, -1, np.int32)
        for g in self._scene.geoms[: self._scene.ngeom]:
            if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                lookup[g.segid + 1] = g.objid
        return lookup[np.clip(segid, 0, len(lookup) - 1)]

    def sample_positions(self) -> list[tuple[float, float]]:
        """Where the offscreen buffer samples each pixel, `(x, y)` from its lower-left corner, y up.

        `[(0.5, 0.5)]` without multisampling (`fast`); the GL's pattern (`GL_SAMPLE_POSITION`) with it.
        """
        from OpenGL import GL

        if int(self._ctx.offSamples) == 0:
            return [(0.5, 0.5)]
        self._gl.make_current()
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, int(self._ctx.offFBO))
        n = int(GL.glGetIntegerv(GL.GL_SAMPLES))
        positions = [
            tuple(float(x) for x in GL.glGetMultisamplefv(GL.GL_SAMPLE_POSITION, i)) for i in range(n)
        ]
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        return positions or [(0.5, 0.5)]

    def upload_texture_levels(self, texture_id: int, levels: Sequence[np.ndarray]) -> None:
        """Upload every mipmap level of a 2D texture explicitly, bypassing `glGenerateMipmap`.

        A probe, not a texture: with a chosen colour per level, a render shows how much each level
        contributes to each pixel. `upload_texture` puts `model.tex_data` (and its generated levels)
        back.

        Args:
            texture_id: A 2D texture of the model.
            levels: `(h_l, w_l, 3)` uint8 arrays, one per level, `h_l = max(1, height >> l)`.
        """
        from OpenGL import GL

        width, height = int(self.model.tex_width[texture_id]), int(self.model.tex_height[texture_id])
        if len(levels) != mip_level_count(height, width):
            raise ValueError(
                f"`levels` must hold {mip_level_count(height, width)} mipmap levels of a "
                f"{height}x{width} texture, got {len(levels)}."
            )
        internal = (
            GL.GL_SRGB8
            if self.model.tex_colorspace[texture_id] == mujoco.mjtColorSpace.mjCOLORSPACE_SRGB
            else GL.GL_RGB
        )
        self._gl.make_current()
        GL.glBindTexture(GL.GL_TEXTURE_2D, int(self._ctx.texture[texture_id]))
        alignment = GL.glGetIntegerv(GL.GL_UNPACK_ALIGNMENT)
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        try:
            for level, image in enumerate(levels):
                h, w = max(1, height >> level), max(1, width >> level)
                arr = np.ascontiguousarray(image, dtype=np.uint8)
                if arr.shape != (h, w, 3):
                    raise ValueError(f"Mipmap level {level} must have shape {(h, w, 3)}, got {arr.shape}.")
                GL.glTexImage2D(
                    GL.GL_TEXTURE_2D, level, internal, w, h, 0, GL.GL_RGB, GL.GL_UNSIGNED_BYTE, arr
                )
        finally:
            GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, int(alignment))

    def upload_texture_image(self, texture_id: int, image: np.ndarray) -> None:
        """Upload level 0 of a 2D texture and let the GL generate the rest, as `mjr_uploadTexture` does.

        Unlike `upload_texture` it reads `image`, not `model.tex_data`.

        Args:
            texture_id: A 2D texture of the model.
            image: `(height, width, 3)` uint8.
        """
        from OpenGL import GL

        width, height = int(self.model.tex_width[texture_id]), int(self.model.tex_height[texture_id])
        blank = [
            np.zeros((max(1, height >> lv), max(1, width >> lv), 3), np.uint8)
            for lv in range(1, mip_level_count(height, width))
        ]
        self.upload_texture_levels(texture_id, [image, *blank])
        GL.glBindTexture(GL.GL_TEXTURE_2D, int(self._ctx.texture[texture_id]))
        GL.glGenerateMipmap(GL.GL_TEXTURE_2D)

    def read_texture_levels(self, texture_id: int) -> list[np.ndarray]:
        """Read back every mipmap level of a 2D texture as the GL holds it (`glGetTexImage`).

        Returns:
            `(h_l, w_l, 3)` uint8 arrays, level 0 first.
        """
        from OpenGL import GL

        width, height = int(self.model.tex_width[texture_id]), int(self.model.tex_height[texture_id])
        self._gl.make_current()
        GL.glBindTexture(GL.GL_TEXTURE_2D, int(self._ctx.texture[texture_id]))
        alignment = GL.glGetIntegerv(GL.GL_PACK_ALIGNMENT)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        try:
            out = []
            for level in range(mip_level_count(height, width)):
                h, w = max(1, height >> level), max(1, width >> level)
                raw = GL.glGetTexImage(GL.GL_TEXTURE_2D, level, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
                out.append(np.frombuffer(raw, np.uint8).reshape(h, w, 3).copy())
        finally:
            GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, int(alignment))
        return out

    def close(self) -> None:
        """Free the GL resources (safe to call twice)."""
        if getattr(self, "_ctx", None) is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
            self._gl.free()
        _LIVE.discard(self)

    def __del__(self):
        # At interpreter shutdown GL (and even the contextlib module) may already be gone.
        try:  # noqa: SIM105
            self.close()
        except Exception:  # noqa: BLE001
            pass
