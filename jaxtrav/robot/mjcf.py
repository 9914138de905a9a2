"""MJCF of the tracked robot and its terrain, generated from :class:`RobotConfig`.

MJX's JAX backend has no surface velocity, so a track is a row of driven sphere rollers: each roller sits on
its own hinge joint about the body's y axis and a velocity servo spins it at omega = v / r, so that every
roller's contact patch moves backwards at the track speed v and friction pushes the robot forwards. Spheres
because height fields collide with spheres (not cylinders) in both MJX and native MuJoCo.

Layout (body frame: x forward, y left, z up; metres)::

      rear flipper          main track (rollers)          front flipper
   o  o  O  ==========  O    O    O    O  ==========  O  o  o
            hinge x=-L/2                       hinge x=+L/2

The roller joints carry armature: without it the light rollers under velocity servos go unstable and the
tracks lose traction (track-prototype-facts.md). Robot geoms collide only with the terrain (contype 1,
conaffinity 0 against the terrain's contype 0, conaffinity 1), which keeps the contact pairs to
one per roller plus the chassis.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from jaxtrav.config import PhysicsConfig, RobotConfig, TerrainConfig

# Actuator order: the four flipper servos, then the roller velocity servos.
FLIPPERS = ("front_left", "front_right", "rear_left", "rear_right")
HFIELD_Z_MIN = -1.5   # lowest representable terrain height (m)
HFIELD_Z_RANGE = 3.0  # heights in [HFIELD_Z_MIN, HFIELD_Z_MIN + HFIELD_Z_RANGE]


@dataclasses.dataclass(frozen=True)
class RobotLayout:
    """Index bookkeeping of the generated model (numbers are MuJoCo indices)."""
    nq: int
    nv: int
    nu: int
    flipper_qpos: tuple          # qpos address of each flipper hinge, FLIPPERS order
    flipper_dof: tuple
    roller_radius: np.ndarray    # [n_rollers] radius of the roller each velocity actuator drives
    roller_side: np.ndarray      # [n_rollers] 0 = left, 1 = right
    roller_group: np.ndarray     # [n_rollers] 0 main left, 1 main right, 2..5 flipper FLIPPERS order
    n_rollers: int
    hfield_shape: tuple          # (MuJoCo nrow = along y, MuJoCo ncol = along x)
    flipper_roller_s: np.ndarray  # [flipper_rollers] distance of each flipper roller from its hinge (m)
    flipper_roller_r: np.ndarray  # [flipper_rollers] their radii (m)

    @staticmethod
    def track_bottom(robot: RobotConfig) -> float:
        """Height of the main tracks' roller surface below the body centre (m, negative)."""
        return robot.track_z - robot.main_roller_radius

    def lowest_point(self, robot: RobotConfig, front_angle, rear_angle):
        """Height of the robot's lowest roller surface below the body centre (m, negative) for a level body
        and flipper angles front_angle, rear_angle [...] (rad); numpy or jax arrays or scalars -> [...]."""
        import jax.numpy as jnp
        main = self.track_bottom(robot)
        s, r = self.flipper_roller_s, self.flipper_roller_r
        front = jnp.min(robot.track_z - s * jnp.sin(jnp.asarray(front_angle)[..., None]) - r, axis=-1)
        rear = jnp.min(robot.track_z + s * jnp.sin(jnp.asarray(rear_angle)[..., None]) - r, axis=-1)
        return jnp.minimum(main, jnp.minimum(front, rear))

    def lowest_contact(self, robot: RobotConfig) -> LowestContact:
        """The geometry :class:`LowestContact` reads, for this model's flipper rollers and ``robot``."""
        return LowestContact(tuple(float(v) for v in self.flipper_roller_s),
                             tuple(float(r - robot.main_roller_radius) for r in self.flipper_roller_r))

    def clearance(self, robot: RobotConfig, angles):
        """[...] m (positive): how high the body centre stands above the robot's lowest contact, its main
        tracks or its flippers where they reach lower, for a level body and flipper angles [..., 4] (rad,
        FLIPPERS order). What the robot knows from its joint encoders: 0.114 m in I and L, 0.249 m in U."""
        import jax.numpy as jnp
        a = jnp.asarray(angles)
        return -jnp.minimum(self.lowest_point(robot, a[..., 0], a[..., 2]),
                            self.lowest_point(robot, a[..., 1], a[..., 3]))


@dataclasses.dataclass(frozen=True)
class LowestContact:
    """How far the robot's lowest contact lies below its main tracks' contact plane (the plane DEM heights are
    measured from), from the flipper encoders alone: for a level body, a flipper roller at distance s from its
    hinge, of radius r, reaches s * sin(angle) + r - r_main below it on a front flipper and -s * sin(angle) + r -
    r_main on a rear one (:meth:`RobotLayout.lowest_point`). With the default robot: 0 in V, 0.004 m in I and L, 0.139 m
    in U."""
    roller_s: tuple       # m: each flipper roller's distance from its hinge
    roller_excess: tuple  # m: each flipper roller's radius less the main rollers' radius
    SIGNS = (1.0, 1.0, -1.0, -1.0)  # FLIPPERS order: a front flipper's rollers go down as sin(angle) grows

    def depth(self, angles):
        """angles [..., 4] (rad, FLIPPERS order; numpy or jax) -> [...] m >= 0: the lowest contact's depth below
        the tracks' plane (:meth:`RobotLayout.clearance` plus :meth:`RobotLayout.track_bottom`)."""
        import jax.numpy as jnp
        down = (jnp.sin(jnp.asarray(angles, jnp.float32)) * jnp.asarray(self.SIGNS, jnp.float32))[..., None]
        reach = down * jnp.asarray(self.roller_s, jnp.float32) + jnp.asarray(self.roller_excess, jnp.float32)
        return jnp.maximum(jnp.max(reach, axis=(-2, -1)), 0.0)


def _roller_xml(name: str, pos, radius: float, cfg: RobotConfig) -> str:
    p = " ".join(f"{v:.5f}" for v in pos)
    return (f'<body name="{name}" pos="{p}">'
            f'<joint name="{name}_j" type="hinge" axis="0 1 0" armature="{cfg.roller_armature}" damping="0.01"/>'
            f'<geom name="{name}_g" type="sphere" size="{radius:.5f}" mass="{cfg.roller_mass}" class="robot"/>'
            f'</body>')


def build_mjcf(robot: RobotConfig, physics: PhysicsConfig, terrain: TerrainConfig) -> tuple[str, RobotLayout]:
    """Return the MJCF string and its index layout. The height field starts flat; terrains are written into
    ``hfield_data`` later (so one compiled model serves every terrain of a batch)."""
    nx, ny = terrain.shape
    half_x = (nx - 1) * terrain.cell_size / 2
    half_y = (ny - 1) * terrain.cell_size / 2
    bx, by, bz = (s / 2 for s in robot.body_size)
    rollers, radii, sides, groups, actuators = [], [], [], [], []

    main_x = np.linspace(-robot.track_length / 2, robot.track_length / 2, robot.main_rollers)
    for side, sgn in (("left", 1), ("right", -1)):
        for i, x in enumerate(main_x):
            name = f"main_{side}_{i}"
            rollers.append(_roller_xml(name, (x, sgn * robot.track_y, robot.track_z), robot.main_roller_radius, robot))
            radii.append(robot.main_roller_radius)
            sides.append(0 if sgn > 0 else 1)
            groups.append(0 if sgn > 0 else 1)
            actuators.append(name)

    flippers_xml = []
    s_along = np.linspace(0.0, robot.flipper_length - robot.flipper_radius_tip, robot.flipper_rollers + 1)[1:]
    if robot.flipper_rollers == 1:
        s_along = np.array([robot.flipper_length - robot.flipper_radius_tip])
    r_along = np.interp(s_along, [0.0, robot.flipper_length], [robot.flipper_radius_root, robot.flipper_radius_tip])
    for k, fl in enumerate(FLIPPERS):
        front = fl.startswith("front")
        sgn_y = 1 if fl.endswith("left") else -1
        sgn_x = 1 if front else -1
        hinge = (sgn_x * robot.track_length / 2, sgn_y * robot.flipper_y, robot.track_z)
        inner = []
        for i, (s, r) in enumerate(zip(s_along, r_along)):
            name = f"flip_{fl}_{i}"
            inner.append(_roller_xml(name, (sgn_x * s, 0.0, 0.0), float(r), robot))
            radii.append(float(r))
            sides.append(0 if sgn_y > 0 else 1)
            groups.append(2 + k)
            actuators.append(name)
        hx = " ".join(f"{v:.5f}" for v in hinge)
        # A thin capsule shows the flipper arm; it has no collision (the rollers carry the contacts).
        arm_end = sgn_x * robot.flipper_length
        flippers_xml.append(
            f'<body name="flipper_{fl}" pos="{hx}">'
            f'<joint name="flipper_{fl}_j" type="hinge" axis="0 1 0" damping="{robot.flipper_damping}" '
            f'armature="{robot.flipper_armature}" range="-2.8 2.8"/>'
            f'<geom type="capsule" fromto="0 0 0 {arm_end:.4f} 0 0" size="0.015" mass="{robot.flipper_mass}" '
            f'contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1"/>'
            + "".join(inner) + "</body>")

    flip_act = []
    for fl in FLIPPERS:
        lim = max(c.front_torque if fl.startswith("front") else c.rear_torque for c in robot.configs.values())
        flip_act.append(f'<position name="servo_{fl}" joint="flipper_{fl}_j" kp="{robot.flipper_kp}" '
                        f'kv="{robot.flipper_kp * 0.02:.3f}" forcerange="{-lim} {lim}" ctrlrange="-2.8 2.8"/>')
    roll_act = [f'<velocity name="drive_{a}" joint="{a}_j" kv="{robot.track_kv}" '
                f'forcerange="{-robot.track_torque} {robot.track_torque}"/>' for a in actuators]
    sensors = [f'<actuatorfrc actuator="servo_{fl}"/>' for fl in FLIPPERS]
    sensors += [f'<actuatorfrc actuator="drive_{a}"/>' for a in actuators]

    # Chassis collision: the box itself, or (default) a row of spheres filling its height along the
    # centre line. A box on a height field costs MJX a 13 x 13-cell collision grid; a sphere of the
    # chassis's half-height costs 4 x 4, and the spheres still catch a step edge under the belly.
    if robot.chassis_collision == "box":
        box_col, belly = 'class="robot"', ""
    else:
        box_col = 'contype="0" conaffinity="0"'
        xs = np.linspace(-bx + bz, bx - bz, robot.chassis_spheres)
        belly = "".join(f'<geom name="belly_{i}" type="sphere" size="{bz}" pos="{x:.4f} 0 0" mass="0" class="robot"/>'
                        for i, x in enumerate(xs))
    custom = (f'<custom><numeric name="max_contact_points" data="{physics.mjx_max_contacts}"/></custom>'
              if physics.mjx_max_contacts > 0 else "")
    body_z0 = 0.5  # initial height; the env places the robot on the terrain at reset
    xml = f"""<mujoco model="jaxtrav_niftibot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{physics.timestep}" iterations="{physics.iterations}" ls_iterations="{physics.ls_iterations}"
          solver="{physics.solver}" cone="{physics.cone}" integrator="implicitfast">
    <flag eulerdamp="disable"/>
  </option>
  {custom}
  <default>
    <default class="robot"><geom contype="1" conaffinity="0" friction="{robot.friction} 0.01 0.001" condim="3"/></default>
  </default>
  <asset>
    <hfield name="terrain" nrow="{ny}" ncol="{nx}" size="{half_x:.5f} {half_y:.5f} {HFIELD_Z_RANGE} 0.2"/>
  </asset>
  <worldbody>
    <light pos="2 0 4" dir="0 0 -1" directional="true"/>
    <geom name="terrain" type="hfield" hfield="terrain" pos="{half_x:.5f} 0 {HFIELD_Z_MIN}" contype="0" conaffinity="1"
          friction="{robot.friction} 0.01 0.001" rgba="0.6 0.55 0.45 1"/>
    <body name="chassis" pos="1 0 {body_z0}">
      <freejoint name="root"/>
      <geom name="chassis_g" type="box" size="{bx} {by} {bz}" mass="{robot.body_mass}" {box_col} rgba="0.8 0.4 0.1 1"/>
      {belly}
      <site name="scanner" pos="0 0 0.45"/>
      {''.join(rollers)}
      {''.join(flippers_xml)}
    </body>
  </worldbody>
  <actuator>
    {''.join(flip_act)}
    {''.join(roll_act)}
  </actuator>
  <sensor>
    {''.join(sensors)}
  </sensor>
</mujoco>"""
    import mujoco
    m = mujoco.MjModel.from_xml_string(xml)
    fq = tuple(int(m.jnt_qposadr[m.joint(f"flipper_{fl}_j").id]) for fl in FLIPPERS)
    fd = tuple(int(m.jnt_dofadr[m.joint(f"flipper_{fl}_j").id]) for fl in FLIPPERS)
    layout = RobotLayout(nq=m.nq, nv=m.nv, nu=m.nu, flipper_qpos=fq, flipper_dof=fd,
                         roller_radius=np.asarray(radii, np.float32), roller_side=np.asarray(sides, np.int32),
                         roller_group=np.asarray(groups, np.int32), n_rollers=len(radii),
                         hfield_shape=(ny, nx), flipper_roller_s=np.asarray(s_along, np.float32),
                         flipper_roller_r=np.asarray(r_along, np.float32))
    return xml, layout


def heights_to_hfield(heights: np.ndarray) -> np.ndarray:
    """Terrain heights [nx, ny] (metres, row along +x) -> normalised MuJoCo hfield_data [ny * nx].

    MuJoCo's height-field rows run along y and columns along x, and data are scaled by the z size.
    """
    h = np.clip(np.asarray(heights, np.float64), HFIELD_Z_MIN, HFIELD_Z_MIN + HFIELD_Z_RANGE)
    return ((h - HFIELD_Z_MIN) / HFIELD_Z_RANGE).T.reshape(-1).astype(np.float32)
