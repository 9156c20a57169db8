"""One PyBullet DIRECT client holding one world with `num_bots` robot slots.

Layouts:
- ``isolated``: every slot has the arena to itself. Contact queries pair a robot only with the
  arena and that slot's own moving bodies, and the lidar sees only those, so a slot's result is the
  same as a lone robot's, bit for bit, whatever the other slots do (each slot also keeps its own
  episode clock for the moving bodies).
- ``shared``: all robots are in one arena and one episode: they see each other and can collide.

All coordinates are the arena frame for every slot, so no slot's arithmetic differs from another's.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..errors import ConfigError
from . import contact, quiet_stdout, robot
from . import kinematic as K
from .bodies import quat as _quat
from .bodies import static_body
from .kinematic import CONTACT_TOL_M, KEEP_OUT_M  # noqa: F401  (part of this module's interface)
from .lidar import AnalyticCaster, Box, Circle, finish, pybullet_cast
from .worldspec import Mesh, Shape, WorldSpec

with quiet_stdout():  # pybullet prints its build time on import
    import pybullet as p
    from pybullet_utils.bullet_client import BulletClient

QUERY_MARGIN_M = contact.MARGIN_M  # contact queries look this far; beyond it a robot is "clear by at least this"
ROBOT_GROUP = 1 << 30  # collision-filter group of isolated robots (rays never look for it)
# PyBullet reports distances to triangle meshes this much short of the true ones (their collision
# margin; measured, tests/test_imported_worlds.py): added back, a mesh wall stops a robot where a box does
MESH_MARGIN_M = 0.001
MAX_RAY_SLOTS = 29  # slot i's bodies carry group bit 1 + i for the pybullet lidar


def _column(table: str, col: int, kind: type):
    return property(lambda s: kind(getattr(s, table)[col]),
                    lambda s, value: getattr(s, table).__setitem__(col, value))



def _create_body(client, collision_group: int, mask: int, rgba=(0.2, 0.2, 0.2, 1.0)) -> int:
    """A PyBullet body of the burger's outline (a box of its footprint and height), massless (here,
    not in sim/robot.py, whose dimensions the fitness reads below the physics layer)."""
    half = [robot.HALF[0], robot.HALF[1], robot.HEIGHT_M / 2]
    frame = [robot.BODY_OFFSET_X_M, 0.0, robot.HEIGHT_M / 2]
    col = client.createCollisionShape(p.GEOM_BOX, halfExtents=half, collisionFramePosition=frame)
    vis = client.createVisualShape(p.GEOM_BOX, halfExtents=half, visualFramePosition=frame, rgbaColor=rgba)
    body = client.createMultiBody(0, col, vis, basePosition=[0, 0, 0])
    client.setCollisionFilterGroupMask(body, -1, collision_group, mask)
    return body


class Slot:
    """The kinematic state of one robot slot: a view of row i of its world's state arrays (kinematic.py's
    columns), so the compiled drive, the contact queries and the lidar share the same numbers."""

    x, y, th = (_column("f", c, float) for c in (K.X, K.Y, K.TH))
    budget = _column("f", K.BUDGET, float)  # lower bound of the distance to the nearest obstacle (m)
    robot_d = _column("f", K.ROBOT_D, float)  # distance to the nearest other robot at the last query
    steps = _column("n", K.STEPS, int)  # physics steps since the slot's episode started
    present = _column("n", K.PRESENT, bool)  # in the arena (between reset_slot and remove)
    robot_contact = _column("n", K.RCONTACT, bool)  # touched another robot during the last drive

    def __init__(self, body: int, movers: list[int], motor: K.Motor, f: np.ndarray, n: np.ndarray):
        self.body, self.movers, self.motor, self.f, self.n = body, movers, motor, f, n
        self.queries: list[int] = []
        self.robots: frozenset[int] = frozenset()  # the bodies among the queries that are other robots
        self.robot_d = QUERY_MARGIN_M

    @property
    def odom(self) -> tuple[float, float, float]:
        """Wheel-encoder odometry, from (0, 0, 0) at reset."""
        return float(self.f[K.OX]), float(self.f[K.OY]), float(self.f[K.OTH])

    @odom.setter
    def odom(self, value: tuple[float, float, float]) -> None:
        self.f[K.OX], self.f[K.OY], self.f[K.OTH] = value

    @property
    def speeds(self) -> tuple[float, float]:
        """Body speeds (m/s, rad/s) the wheels turned at last."""
        return float(self.f[K.BV]), float(self.f[K.BW])

    @speeds.setter
    def speeds(self, value: tuple[float, float]) -> None:
        self.f[K.BV], self.f[K.BW] = value


class State:
    """The state arrays of a world's slots (rows) and its parameters, as the compiled code takes them."""

    def __init__(self, num_bots: int, spec: WorldSpec, dt: float, n_sub: int):
        self.f = np.zeros((num_bots, K.NWF))
        self.f[:, K.SINE_CACHES] = np.nan  # no sines known yet
        self.n = np.zeros((num_bots, K.NWI), dtype=np.int64)
        self.m = np.zeros((num_bots, K.NWM))
        self.p = np.zeros(K.NWP)
        self.p[K.P_DT], self.p[K.P_NSUB] = dt, n_sub
        self.p[K.P_DV], self.p[K.P_TPS] = spec.motor.accel_mps2 * dt, spec.motor.rate_hz * dt

    def slot(self, i: int, body: int, movers: list[int], spec: WorldSpec, dt: float) -> Slot:
        motor = K.Motor(spec.motor.accel_mps2, spec.motor.rate_hz, dt, self.m[i])
        return Slot(body, movers, motor, self.f[i], self.n[i])


class World:
    compiled_drive = True  # the control cycle drives it in compiled code (kinematic.drive_run)

    def __init__(self, spec: WorldSpec, num_bots: int = 1, layout: str = "isolated", time_cycle: float = 0.01,
                 lidar: str = "analytic", gui: bool = False):
        from .worldspec import check_rates

        self.spec, self.num_bots, self.layout, self.lidar_kind = spec, num_bots, layout, lidar
        self.n_sub, self.scan_every = check_rates(spec, time_cycle)
        self.dt = time_cycle / self.n_sub
        if lidar == "pybullet" and num_bots > MAX_RAY_SLOTS:
            raise ConfigError(f"num_bots: the pybullet lidar supports at most {MAX_RAY_SLOTS} bots per world")
        with quiet_stdout():
            self.client = BulletClient(p.GUI if gui else p.DIRECT)
        self.gui = gui
        c = self.client
        # the client's methods bound once: BulletClient makes a new partial at every attribute access,
        # and a robot pushing a wall asks for its clearance every physics step
        self._reset_pose, self._closest_points = c.resetBasePositionAndOrientation, c.getClosestPoints
        shared = layout == "shared"
        self._mesh_link: dict[int, int] = {}  # body -> its triangle-mesh link
        self.walls = self._compound(spec.static, (0.6, 0.6, 0.65, 1.0), meshes=spec.meshes)
        c.setCollisionFilterGroupMask(self.walls, -1, 1, -1)
        shared_movers = [self._compound([m.shape], (0.8, 0.4, 0.2, 1.0)) for m in spec.moving] if shared else []
        self.state = State(num_bots, spec, self.dt, self.n_sub)
        self.slots: list[Slot] = []
        for i in range(num_bots):
            group = (1 << (1 + i)) if shared else ROBOT_GROUP
            movers = shared_movers or [self._compound([m.shape], (0.8, 0.4, 0.2, 1.0)) for m in spec.moving]
            for m in movers:
                c.setCollisionFilterGroupMask(m, -1, 1 if shared else 1 << (1 + i), -1)
            self.slots.append(self.state.slot(i, _create_body(c, group, -1), movers, spec, self.dt))
        self._update_queries()
        # how fast an obstacle may approach a standing robot: moving bodies, and other robots
        self.approach = max([m.speed_mps for m in spec.moving] + ([robot.MAX_POINT_SPEED_MPS]
                                                                 if shared and num_bots > 1 else [0.0]))
        self.state.p[K.P_APPROACH] = self.approach
        self.sync_bodies = gui or (shared and num_bots > 1)
        self.lidar_z = robot.LIDAR_OFFSET_M[2]
        self.caster = AnalyticCaster(spec.static, spec.lidar, self.lidar_z, spec.meshes)
        # contact with static boxes, cylinders and spheres is exact and compiled (contact.py); meshes,
        # moving bodies and other robots are PyBullet's to answer
        self.contact_shapes = contact.shape_rows(spec.static)
        self.analytic_contact = not spec.meshes and not spec.moving and not (shared and num_bots > 1)

    def _compound(self, shapes: Sequence[Shape], rgba: tuple[float, ...], client=None,
                  meshes: Sequence[Mesh] = ()) -> int:
        """One static body of boxes, cylinders, spheres and meshes, its frame the arena's (bodies.py), in
        `client` (by default the world's own); every link is in collision group 1 (what robots and the
        pybullet lidar look for; the base's group is the caller's)."""
        c = client or self.client
        body, mesh_link = static_body(c, shapes, rgba, meshes, self.gui)
        for link in range(c.getNumJoints(body)):
            c.setCollisionFilterGroupMask(body, link, 1, -1)
        if mesh_link is not None:
            self._mesh_link[body] = mesh_link
        return body

    def _update_queries(self) -> None:
        """What each robot's contact queries pair it with: the arena, its moving bodies, and in a
        shared world the other robots that are in the arena."""
        for i, s in enumerate(self.slots):
            others = [o.body for j, o in enumerate(self.slots) if j != i and o.present] \
                if self.layout == "shared" else []
            s.queries = [self.walls] + s.movers + others
            s.robots = frozenset(others)

    # --- episode control ---------------------------------------------------------------------
    def reset_slot(self, i: int, x: float, y: float, th: float, motor_phase: float = 0.0) -> None:
        """Slot i's robot at rest at (x, y, th); its motor clock at `motor_phase` (kinematic.Motor.reset)."""
        s = self.slots[i]
        s.x, s.y, s.th, s.steps, s.budget = x, y, th, 0, 0.0
        s.odom, s.speeds = (0.0, 0.0, 0.0), (0.0, 0.0)
        s.motor.reset(motor_phase)
        self._place(s, x, y, th)
        if not s.present:
            s.present = True
            self._update_queries()

    def remove(self, i: int) -> None:
        """Take slot i's robot out of the arena (its episode ended): nobody sees or hits it."""
        s = self.slots[i]
        if s.present:
            s.present = False
            self.client.resetBasePositionAndOrientation(s.body, (0.0, 0.0, -100.0), (0.0, 0.0, 0.0, 1.0))
            self._update_queries()

    def time_of(self, i: int) -> float:
        return self.slots[i].steps * self.dt

    def pose(self, i: int) -> tuple[float, float, float]:
        s = self.slots[i]
        return s.x, s.y, s.th

    def odometry(self, i: int) -> tuple[float, float, float, float, float]:
        """(x, y, yaw) integrated from the wheel encoders since the reset, and the body speeds."""
        s = self.slots[i]
        return (*s.odom, *s.speeds)

    def _place(self, s: Slot, x: float, y: float, th: float) -> None:
        self._reset_pose(s.body, (x, y, 0.0), _quat(th))

    def _place_movers(self, s: Slot, t: float) -> None:
        for body, m in zip(s.movers, self.spec.moving):
            mx, my = m.pose_at(t)
            self._reset_pose(body, (mx - m.shape.x, my - m.shape.y, 0.0), (0.0, 0.0, 0.0, 1.0))

    def clearance(self, i: int, x: float, y: float, th: float, t: float, kind: str | None = None) -> float:
        """Distance from the robot at (x, y, th) to the nearest obstacle at time t, capped at
        QUERY_MARGIN_M; negative when they overlap. Compiled and exact where the world allows it
        (analytic_contact), else, or with kind "pybullet", PyBullet's getClosestPoints."""
        if self.analytic_contact and kind != "pybullet":
            return contact.clearance(self.contact_shapes, x, y, th, QUERY_MARGIN_M)
        s = self.slots[i]
        self._place(s, x, y, th)
        if s.movers:
            self._place_movers(s, t)
        d = robot_d = QUERY_MARGIN_M
        for body in s.queries:
            mesh = self._mesh_link.get(body)
            for pt in self._closest_points(s.body, body, QUERY_MARGIN_M):
                d = min(d, pt[8] + (MESH_MARGIN_M if pt[4] == mesh else 0.0))
                if body in s.robots:
                    robot_d = min(robot_d, pt[8])
        s.robot_d = robot_d
        return d

    def drive(self, i: int, v: float, w: float, slip: tuple[float, float] | None = None,
              delay_s: float = 0.0) -> bool:
        """Drive slot i with the command (v m/s, w rad/s) for one control cycle.

        The wheels follow the command, which reaches the motor controller delay_s after the cycle's
        start, through the slot's Motor, each with its relative speed error `slip` (noise); the
        base moves along the exact arc of their actual speeds in every physics step, and the
        encoders integrate them. A step that would bring the robot within KEEP_OUT_M
        of an obstacle, and closer than it was, is not executed: the base stalls while its wheels
        slip and keep turning, as a real robot's do against a wall, so odometry still counts them.
        Returns contact: True when the robot came within CONTACT_TOL_M of anything.

        The steps are kinematic.drive_run (compiled); this method answers its contact queries. An
        episode runs the same code for all slots at once (dse_cli/episodes/cycle.py)."""
        st = self.state
        gains = (1.0 + slip[0], 1.0 + slip[1]) if slip else (1.0, 1.0)
        K.drive_begin(st.f, st.n, st.m, st.p, i, v, w, *gains, delay_s)
        while code := K.drive_run(st.f, st.n, st.m, st.p, i):
            self.serve(i, code)
        self.end_drive(i)
        return bool(st.n[i, K.CONTACT])

    def end_drive(self, i: int) -> None:
        if self.sync_bodies:  # other robots query this body, or the GUI shows it
            s = self.slots[i]
            self._place(s, s.x, s.y, s.th)

    def sync_others(self, i: int) -> None:
        """The other robots' bodies where they are now (a shared arena's queries and pybullet scans)."""
        for j, o in enumerate(self.slots):
            if j != i and o.present:
                self._place(o, o.x, o.y, o.th)

    def serve(self, i: int, code: int) -> None:
        """Answer slot i's contact query (kinematic.NEED_Q1 / NEED_Q2) with PyBullet."""
        f = self.state.f[i]
        if self.layout == "shared":
            self.sync_others(i)
        if code == K.NEED_Q1:
            f[K.QD] = self.clearance(i, f[K.NX], f[K.NY], f[K.NTH], f[K.QT])
        else:
            f[K.QB] = self.clearance(i, f[K.X], f[K.Y], f[K.TH], f[K.QT])

    def nearest_robot(self, i: int) -> float:
        """Distance (m, axle to axle) to the nearest other robot in a shared arena; inf when alone."""
        if self.layout != "shared":
            return math.inf
        s = self.slots[i]
        return min((math.hypot(o.x - s.x, o.y - s.y) for j, o in enumerate(self.slots) if j != i and o.present),
                   default=math.inf)

    # --- sensing -------------------------------------------------------------------------------
    def lidar_origin(self, i: int) -> tuple[float, float, float]:
        s = self.slots[i]
        ox = robot.LIDAR_OFFSET_M[0]
        return s.x + ox * math.cos(s.th), s.y + ox * math.sin(s.th), s.th

    def scan_raw(self, i: int, kind: str | None = None) -> np.ndarray:
        """True distances along every ray (inf: nothing within range_max), before noise."""
        s = self.slots[i]
        ox, oy, th = self.lidar_origin(i)
        t = s.steps * self.dt
        if (kind or self.lidar_kind) == "pybullet":
            if s.movers:
                self._place_movers(s, t)
            self._place(s, s.x, s.y, s.th)
            own = (1 << (1 + i)) if self.layout == "shared" else 0
            mask = 1 | (((1 << 30) - 2) & ~own if self.layout == "shared" else 1 << (1 + i))
            return pybullet_cast(self.client, ox, oy, self.lidar_z, th, self.spec.lidar, mask)
        boxes: list[Box] = []
        circles: list[Circle] = []
        for m in self.spec.moving:
            mx, my = m.pose_at(t)
            sh = m.shape
            if sh.z0 <= self.lidar_z <= sh.z1:
                if sh.kind == "box":
                    boxes.append((mx, my, sh.yaw, sh.hx, sh.hy))
                else:
                    circles.append((mx, my, sh.r))
        if self.layout == "shared":
            boxes += [robot.footprint_box(o.x, o.y, o.th) for j, o in enumerate(self.slots) if j != i and o.present]
        return self.caster.cast(ox, oy, th, boxes, circles)

    def scan(self, i: int, sigma: float, rng: np.random.Generator | None) -> np.ndarray:
        return finish(self.scan_raw(i), self.spec.lidar, sigma, rng)

    def close(self) -> None:
        try:
            with quiet_stdout():
                self.client.disconnect()
        except Exception:  # already gone (e.g. the GUI window was closed)
            pass
