"""Headless GIFs of evaluated episodes with MuJoCo's offscreen renderer (OpenGL through EGL or OSMesa).

An episode is replayed decision by decision with MuJoCo's C engine: each decision starts from the logged
state (qpos, qvel before the step), with the terrain's height field, the configuration's flipper torque
limits and the controls the env computed (flipper targets slewing at the servo rate, roller speeds with
the heading hold), so the replay shows the episode's own physics between the 2 Hz decisions and never
drifts from the log. A probe halts the robot for ``probe_time`` (1 s); the replay shows its 0.5 s of
physics. Frames carry the time, the action and the configuration.

Needs a headless OpenGL: EGL (Debian: ``libegl1``, ``libgl1-mesa-dri``; Mesa renders in software without
a GPU) or OSMesa (``libosmesa6``), plus PyOpenGL (a mujoco dependency) and Pillow (matplotlib's). Nothing
has to be set: :func:`gl_backend` tries EGL, then OSMesa (or the one ``MUJOCO_GL`` names), and raises
:class:`RenderError` saying what is missing.
"""
from __future__ import annotations

import importlib
import os
import sys
import types
from pathlib import Path

import numpy as np

from jaxtrav.config import CONFIG_NAMES

HINT = ("headless rendering needs OpenGL through EGL (Debian: `apt-get install libegl1 libgl1-mesa-dri`; Mesa "
        "renders in software without a GPU) or OSMesa (`libosmesa6`); PyOpenGL and Pillow come with mujoco and "
        "matplotlib. MUJOCO_GL, if set, must be egl or osmesa and PYOPENGL_PLATFORM unset or the same")


class RenderError(RuntimeError):
    """Rendering is not possible on this machine; the message says why and what to install."""


_BACKEND: dict = {}


def gl_backend() -> tuple[str, type]:
    """(name, GLContext class) of the first headless OpenGL that creates a context here: the one named by
    MUJOCO_GL if it is egl or osmesa, else EGL then OSMesa. Raises RenderError naming each failure."""
    if "ok" in _BACKEND:
        return _BACKEND["ok"]
    if "error" in _BACKEND:
        raise RenderError(_BACKEND["error"])
    want = os.environ.get("MUJOCO_GL", "").lower().strip()
    names = [want] if want in ("egl", "osmesa") else ["egl", "osmesa"]
    errors = []
    for name in names:
        plat = os.environ.get("PYOPENGL_PLATFORM")
        if "OpenGL" in sys.modules and plat and plat.lower() != name:
            errors.append(f"{name}: PyOpenGL was already loaded for {plat!r}")
            continue
        try:
            mod = importlib.import_module(f"mujoco.{name}")
            ctx = mod.GLContext(16, 16)
            ctx.make_current()
            ctx.free()
            _BACKEND["ok"] = (name, mod.GLContext)
            return _BACKEND["ok"]
        except Exception as e:  # noqa: BLE001 - any failure means this backend is unusable here
            errors.append(f"{name}: {type(e).__name__}: {str(e)[:160] or repr(e)}")
    _BACKEND["error"] = "no headless OpenGL (" + "; ".join(errors) + "). " + HINT
    raise RenderError(_BACKEND["error"])


def _label(action: int, config: int, t: float, family: str, method: str) -> str:
    from jaxtrav.env.traverse import FIRST_PROBE, N_CONFIGS, STOP
    if action < N_CONFIGS:
        what = f"drive {CONFIG_NAMES[action]}"
    elif action == STOP:
        what = f"STOP ({CONFIG_NAMES[config]})"
    else:
        what = f"PROBE {action - FIRST_PROBE} ({CONFIG_NAMES[config]})"
    return f"{method} | {family} | t {t:5.1f} s | {what}"


def render_model(env, tid: int):
    """The env's MJCF dressed for the eye (sky, a checker texture on the ground, the reflective patch as a
    thin silver sheet without collision), with terrain ``tid``'s height field. Same joints and actuators as
    the physics model, so logged states and controls apply unchanged."""
    import mujoco
    spec = mujoco.MjSpec.from_string(env.physics.xml)
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.55, 0.7, 0.9], rgb2=[0.95, 0.95, 1.0], width=64, height=64)
    spec.add_texture(name="ground", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.62, 0.57, 0.47], rgb2=[0.5, 0.46, 0.38], width=64, height=64)
    mat = spec.add_material(name="ground")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "ground"
    t = env.cfg.terrain
    mat.texrepeat = [t.length / 0.2, t.width / 0.2]
    spec.geom("terrain").material = "ground"
    refl = np.asarray(env.bank.reflective[tid], bool)
    if refl.any():
        h = np.asarray(env.bank.heights[tid])
        cell = env.bank.cell_size
        ii, jj = np.nonzero(refl)
        x0, x1 = ii.min() * cell, ii.max() * cell
        y0, y1 = jj.min() * cell - t.width / 2, jj.max() * cell - t.width / 2
        # a foil lies flat over what it covers (a pit included), at the height of its edge
        z = float(np.max(h[refl])) if not np.asarray(env.bank.hazard[tid]).any() else float(h[ii.min(), jj].max())
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[(x1 - x0) / 2 + cell / 2, (y1 - y0) / 2 + cell / 2, 0.002],
                                pos=[(x0 + x1) / 2, (y0 + y1) / 2, z + 0.004], rgba=[0.85, 0.88, 0.95, 0.75],
                                contype=0, conaffinity=0)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    model = spec.compile()
    model.hfield_data[:] = env.physics.hfield_bank[tid]
    return model


class EpisodeRenderer:
    """Renders episodes of one env to frames; one GL context, a render model per terrain; ``close()``
    frees it."""

    def __init__(self, env, width: int = 320, height: int = 240, frames_per_decision: int = 3):
        import mujoco
        self.mj = mujoco
        self.env = env
        self.width, self.height = width, height
        self.every = max(1, env.physics.substeps // max(1, frames_per_decision))
        name, ctx_cls = gl_backend()
        self.backend = name
        self.ctx = ctx_cls(width, height)
        self.ctx.make_current()
        self.con = None
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.distance, self.cam.azimuth, self.cam.elevation = 2.8, 115.0, -20.0
        self.opt = mujoco.MjvOption()
        self.pert = mujoco.MjvPerturb()
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.timestep = env.cfg.physics.timestep

    def close(self):
        if self.ctx is not None:
            if self.con is not None:
                self.con.free()
                self.con = None
            self.ctx.free()
            self.ctx = None

    def _load(self, tid: int):
        mj = self.mj
        self.model = render_model(self.env, tid)
        self.model.vis.global_.offwidth = max(self.width, self.model.vis.global_.offwidth)
        self.model.vis.global_.offheight = max(self.height, self.model.vis.global_.offheight)
        self.data = mj.MjData(self.model)
        self.scene = mj.MjvScene(self.model, maxgeom=3000)
        self.scene.flags[mj.mjtRndFlag.mjRND_SHADOW] = 0
        if self.con is not None:
            self.con.free()
        self.con = mj.MjrContext(self.model, mj.mjtFontScale.mjFONTSCALE_100)
        mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN, self.con)

    def _frame(self) -> np.ndarray:
        mj = self.mj
        self.cam.lookat[:] = [self.data.qpos[0], self.data.qpos[1], self.data.qpos[2] - 0.1]
        mj.mjv_updateScene(self.model, self.data, self.opt, self.pert, self.cam, mj.mjtCatBit.mjCAT_ALL, self.scene)
        mj.mjr_render(self.rect, self.scene, self.con)
        img = np.zeros((self.height, self.width, 3), np.uint8)
        mj.mjr_readPixels(img, None, self.rect, self.con)
        return img[::-1]

    def episode_frames(self, log: dict, slot: int, tid: int, label=lambda t, a, c: "") -> list:
        """Frames (PIL images) of episode ``slot`` of a logged run (``report.run_logged`` keys qpos0,
        qvel0, servo0, config0, speed, time0, action, alive)."""
        import jax.numpy as jnp
        from PIL import Image, ImageDraw

        from jaxtrav.env.traverse import N_CONFIGS
        mj, env = self.mj, self.env
        self._load(tid)
        frames = []
        alive = np.asarray(log["alive"][:, slot], bool)
        for t in np.nonzero(alive)[0]:
            a = int(log["action"][t, slot])
            conf0 = int(log["config0"][t, slot])
            drive = a < N_CONFIGS
            conf = a if drive else conf0
            sim = types.SimpleNamespace(servo=jnp.asarray(log["servo0"][t, slot]), qpos=jnp.asarray(log["qpos0"][t, slot]))
            v = float(log["speed"][t, slot]) if drive else 0.0
            # the env's own controls for this decision (flipper slew, roller speeds, heading hold)
            ctrl = np.asarray(env._controls(sim, env.config_angles[conf], jnp.float32(v)), np.float64)
            lim = np.asarray(env.config_torque[conf], np.float64)
            self.model.actuator_forcerange[:4, 0] = -lim
            self.model.actuator_forcerange[:4, 1] = lim
            mj.mj_resetData(self.model, self.data)
            self.data.qpos[:] = log["qpos0"][t, slot]
            self.data.qvel[:] = log["qvel0"][t, slot]
            mj.mj_forward(self.model, self.data)
            t0 = float(log["time0"][t, slot])
            for k in range(ctrl.shape[0]):
                self.data.ctrl[:] = ctrl[k]
                mj.mj_step(self.model, self.data)
                if (k + 1) % self.every == 0:
                    img = Image.fromarray(self._frame())
                    ImageDraw.Draw(img).text((4, 4), label(t0 + (k + 1) * self.timestep, a, conf0), fill=(0, 0, 0))
                    frames.append(img)
        return frames


def save_gif(frames: list, path: Path, fps: float) -> Path:
    if not frames:
        raise RenderError(f"{path}: no frames to save")
    from PIL import Image
    # One shared palette without dithering: a GIF of flat-shaded frames stays small (dithering noise
    # defeats the GIF's LZW compression).
    pal = frames[len(frames) // 2].quantize(colors=96, method=Image.Quantize.MEDIANCUT)
    frames = [f.quantize(palette=pal, dither=Image.Dither.NONE) for f in frames]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=round(1000 / fps), loop=0,
                   optimize=False)
    return path


def render_episodes(env, log: dict, picks: list[tuple[str, int]], out_dir: Path, method: str,
                    width: int = 320, height: int = 240, frames_per_decision: int = 3) -> dict:
    """One GIF per (family, slot) in ``picks`` of the logged run ``log`` of ``method``; returns
    {family: path}. Raises RenderError when no headless OpenGL works."""
    out_dir.mkdir(parents=True, exist_ok=True)
    r = EpisodeRenderer(env, width, height, frames_per_decision)
    tids = np.asarray(log["terrain_id"])
    dt_frame = r.every * r.timestep
    paths = {}
    try:
        for family, slot in picks:
            frames = r.episode_frames(log, slot, int(tids[slot]),
                                      lambda t, a, c, f=family: _label(a, c, t, f, method))
            safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in family)
            paths[family] = save_gif(frames, out_dir / f"episode_{safe}.gif", 1.0 / dt_frame)
    finally:
        r.close()
    return paths
