"""`physics = "dynamic"`: the TurtleBot3 burger as a PyBullet multibody with motor-driven wheels.

The robot is built in code from ROBOTIS' published model (turtlebot3_simulations,
turtlebot3_gazebo/models/turtlebot3_burger/model.sdf): a base box of 0.140 x 0.140 x 0.143 m whose
centre lies 0.032 m behind the wheel axle and 0.080 m above the floor, two wheels of radius 0.033 m
and width 0.018 m at y = ±0.080 m (0.0285 kg each), and a 5 mm caster sphere at x = −0.081 m that
touches the floor without friction (a passive ball caster). The base's mass is the model's
base_link with the lidar lumped in (0.826 + 0.114 kg). The wheel joints are velocity motors with
the servo's torque limit; their set-points come from the same `kinematic.Motor` (command delivery
delay, motor clock phase and rate, acceleration limit) as the kinematic model's wheel speeds, times
the seeded wheel-speed noise.
Collisions are real contacts: a robot pushes, slides along and bounces off walls, moving bodies and
(in a shared arena) other robots. Odometry integrates the wheel joints' measured speeds (encoders),
so a wheel that slips still counts, as on the real robot.

Determinism (../shared/reference/pybullet_measurements.md): a slot's world is rebuilt from scratch
(``resetSimulation``) for every episode, never reset by hand, and every arena sits at the same
coordinates. In the isolated layout each slot has a PyBullet client of its own, so its result is
bit-identical to a lone robot's whatever the other slots do; in the shared layout all robots are
bodies of one client and are stepped together once every present robot has set its command (a
robot then senses the pose at the end of the previous control cycle until the last one has).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..errors import ConfigError
from . import kinematic, quiet_stdout, robot
from .contact import shape_rows
from .lidar import AnalyticCaster, pybullet_cast
from .world import CONTACT_TOL_M, MAX_RAY_SLOTS, QUERY_MARGIN_M, State, World
from .worldspec import WorldSpec

with quiet_stdout():
    import pybullet as p
    from pybullet_utils.bullet_client import BulletClient

GRAVITY_MPS2 = 9.81
SOLVER_ITERATIONS = 20  # measured: within 0.5 % of commanded motion (1 m straight, 2 rad turns); 10 drift 1 %
BASE_MASS_KG = 0.826 + 0.114  # base_link + base_scan (lidar) of model.sdf
BASE_BOX_HALF_M = (0.070, 0.070, 0.0715)
BASE_BOX_CENTRE_M = (-0.032, 0.0, 0.080 - robot.WHEEL_RADIUS_M)  # in the axle frame (0.033 m above the floor)
WHEEL_MASS_KG = 0.0285
WHEEL_WIDTH_M = 0.018
CASTER_RADIUS_M = 0.005
CASTER_MASS_KG = 0.005
CASTER_AT_M = (-0.081, 0.0, CASTER_RADIUS_M - robot.WHEEL_RADIUS_M)  # touching the floor
# rubber on a lab floor; the model file's own mu = 1e5 "don't contain reliable data"
WHEEL_FRICTION = 0.8
BODY_FRICTION = 0.0  # the body (and its caster ball) slides along walls and the floor
GROUND_GROUP, ARENA_GROUP = 1 << 30, 1  # collision-filter groups; robot of slot i: 1 << (1 + i)


def _quat(roll: float = 0.0, yaw: float = 0.0) -> list[float]:
    cr, sr, cy, sy = math.cos(roll / 2), math.sin(roll / 2), math.cos(yaw / 2), math.sin(yaw / 2)
    return [sr * cy, sr * sy, cr * sy, cr * cy]


def _axle_pose(com: tuple[float, float, float], q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(x, y, yaw) of the axle centre from PyBullet's base pose, which is that of the centre of mass."""
    qx, qy, qz, qw = q
    ox, oy, oz = BASE_BOX_CENTRE_M  # the centre of mass in the axle frame; rotate it into the world
    tx, ty, tz = 2 * (qy * oz - qz * oy), 2 * (qz * ox - qx * oz), 2 * (qx * oy - qy * ox)
    rx = ox + qw * tx + (qy * tz - qz * ty)
    ry = oy + qw * ty + (qz * tx - qx * tz)
    return com[0] - rx, com[1] - ry, math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


@dataclass
class Group:
    """One PyBullet client and the slots whose robots live in it (one slot when isolated)."""

    client: BulletClient
    slots: list[int]
    walls: int = -1
    movers: list[int] = field(default_factory=list)
    steps: int = 0  # physics steps since the client was rebuilt (the moving bodies' clock)
    pending: set[int] = field(default_factory=set)  # slots that set their command this cycle


class DynamicWorld(World):
    """The World interface (reset_slot, drive, pose, odometry, scan, remove) over PyBullet dynamics."""

    compiled_drive = False  # the control cycle pauses for drive() every cycle

    def __init__(self, spec: WorldSpec, num_bots: int = 1, layout: str = "isolated", time_cycle: float = 0.01,
                 lidar: str = "analytic", gui: bool = False):
        from .worldspec import check_physics, check_rates

        check_physics(spec, "dynamic")
        self.spec, self.num_bots, self.layout, self.lidar_kind, self.gui = spec, num_bots, layout, lidar, gui
        self.n_sub, self.scan_every = check_rates(spec, time_cycle)
        self.dt = time_cycle / self.n_sub
        if num_bots > MAX_RAY_SLOTS and (lidar == "pybullet" or layout == "shared"):
            raise ConfigError(f"num_bots: the dynamic physics supports at most {MAX_RAY_SLOTS} bots in one arena")
        shared = layout == "shared"
        with quiet_stdout():
            n_clients = 1 if shared else num_bots
            clients = [BulletClient(p.GUI if gui and k == 0 else p.DIRECT) for k in range(n_clients)]
        self.groups = [Group(c, list(range(num_bots)) if shared else [k]) for k, c in enumerate(clients)]
        self.group_of = [self.groups[0 if shared else i] for i in range(num_bots)]
        self.client = clients[0]
        self.state = State(num_bots, spec, self.dt, self.n_sub)
        self.slots = [self.state.slot(i, -1, [], spec, self.dt) for i in range(num_bots)]
        self.commands = [(1.0, 1.0)] * num_bots  # each wheel's gain 1 + slip this cycle
        self.contacts = [False] * num_bots
        self.sent: list[tuple[float, float] | None] = [None] * num_bots  # wheel set-points last sent (rad/s)
        self.approach, self.sync_bodies = 0.0, False
        self._mesh_link: dict[int, int] = {}  # World._compound records an imported world's mesh link
        self.lidar_z = robot.LIDAR_OFFSET_M[2]
        self.caster = AnalyticCaster(spec.static, spec.lidar, self.lidar_z, spec.meshes)
        self.contact_shapes, self.analytic_contact = shape_rows(()), False  # PyBullet's own contacts
        for g in self.groups:
            self._rebuild(g)
        kinematic.arc(0.0, 0.0, 0.0, 0.0, 0.0, self.dt), kinematic.body_speeds(0.0, 0.0)  # load the compiled code now
        motor = kinematic.Motor(1.0, 1.0, self.dt)
        motor.command(0.0, 0.0)
        motor.step()

    # --- building ------------------------------------------------------------------------------
    def _rebuild(self, g: Group) -> None:
        """A fresh client state: floor, arena, moving bodies; no robots."""
        c = g.client
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -GRAVITY_MPS2)
        c.setTimeStep(self.dt)
        c.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS, deterministicOverlappingPairs=1)
        ground = c.createMultiBody(0, c.createCollisionShape(p.GEOM_PLANE), -1, [0.0, 0.0, 0.0])
        c.setCollisionFilterGroupMask(ground, -1, GROUND_GROUP, -1)
        c.changeDynamics(ground, -1, lateralFriction=1.0)
        g.walls = self._compound(self.spec.static, (0.6, 0.6, 0.65, 1.0), c, self.spec.meshes)
        g.movers = [self._compound([m.shape], (0.8, 0.4, 0.2, 1.0), c) for m in self.spec.moving]
        for body in [g.walls, *g.movers]:
            for link in range(-1, c.getNumJoints(body)):  # an imported world's walls have links (bodies.py)
                c.setCollisionFilterGroupMask(body, link, ARENA_GROUP, -1)
                c.changeDynamics(body, link, lateralFriction=BODY_FRICTION)
        g.steps = 0
        g.pending.clear()
        for i in g.slots:
            self.slots[i].movers = g.movers
        self._move_arena(g)

    def _robot(self, c: BulletClient, i: int, x: float, y: float, th: float) -> int:
        # the caster ball is part of the base's collision shape, frictionless like the base's box: one
        # link fewer to simulate than a ball on a fixed joint
        base = c.createCollisionShapeArray([p.GEOM_BOX, p.GEOM_SPHERE], halfExtents=[list(BASE_BOX_HALF_M), [0, 0, 0]],
                                           radii=[0.0, CASTER_RADIUS_M],
                                           collisionFramePositions=[list(BASE_BOX_CENTRE_M), list(CASTER_AT_M)])
        wheel = c.createCollisionShape(p.GEOM_CYLINDER, radius=robot.WHEEL_RADIUS_M, height=WHEEL_WIDTH_M)
        vis = [-1, -1, -1, -1]
        if self.gui:
            vis = [c.createVisualShape(p.GEOM_BOX, halfExtents=list(BASE_BOX_HALF_M),
                                       visualFramePosition=list(BASE_BOX_CENTRE_M), rgbaColor=[0.2, 0.2, 0.2, 1]),
                   *[c.createVisualShape(p.GEOM_CYLINDER, radius=robot.WHEEL_RADIUS_M, length=WHEEL_WIDTH_M,
                                         rgbaColor=[0.1, 0.1, 0.1, 1])] * 2, -1]
        half = robot.WHEEL_SEPARATION_M / 2
        # the wheels' frames are turned so that their cylinder axis (z) is the robot's y axis: a
        # positive joint speed rolls the robot forward
        body = c.createMultiBody(
            BASE_MASS_KG + CASTER_MASS_KG, base, vis[0], [x, y, robot.WHEEL_RADIUS_M], _quat(yaw=th),
            baseInertialFramePosition=list(BASE_BOX_CENTRE_M),
            linkMasses=[WHEEL_MASS_KG, WHEEL_MASS_KG],
            linkCollisionShapeIndices=[wheel, wheel], linkVisualShapeIndices=vis[1:3],
            linkPositions=[[0.0, half, 0.0], [0.0, -half, 0.0]],
            linkOrientations=[_quat(roll=-math.pi / 2)] * 2,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * 2,
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * 2,
            linkParentIndices=[0, 0], linkJointTypes=[p.JOINT_REVOLUTE, p.JOINT_REVOLUTE],
            linkJointAxis=[[0.0, 0.0, 1.0]] * 2)
        group = 1 << (1 + i) if self.layout == "shared" else 1 << 1
        # damping is the body's, set once: given with a link index, PyBullet also overwrites the base's friction
        c.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0)
        for link, friction in ((-1, BODY_FRICTION), (0, WHEEL_FRICTION), (1, WHEEL_FRICTION)):
            c.setCollisionFilterGroupMask(body, link, group, -1)
            c.changeDynamics(body, link, lateralFriction=friction, rollingFriction=0.0, spinningFriction=0.0)
        return body

    # --- episode control -------------------------------------------------------------------------
    def reset_slot(self, i: int, x: float, y: float, th: float, motor_phase: float = 0.0) -> None:
        g, s = self.group_of[i], self.slots[i]
        if s.present:
            self.remove(i)
        if not any(self.slots[j].present for j in g.slots):
            self._rebuild(g)
        s.body = self._robot(g.client, i, x, y, th)
        s.x, s.y, s.th, s.steps, s.budget = x, y, th, 0, 0.0
        s.odom, s.speeds, s.present, s.robot_contact = (0.0, 0.0, 0.0), (0.0, 0.0), True, False
        s.motor.reset(motor_phase)
        self.contacts[i], self.sent[i] = False, None

    def remove(self, i: int) -> None:
        s, g = self.slots[i], self.group_of[i]
        if not s.present:
            return
        s.present = False
        g.client.removeBody(s.body)
        s.body = -1
        g.pending.discard(i)
        if g.pending and g.pending >= self._present(g):  # the others have all set their commands
            self._step(g)

    def _present(self, g: Group) -> set[int]:
        return {j for j in g.slots if self.slots[j].present}

    def _move_arena(self, g: Group) -> None:
        t = g.steps * self.dt
        for body, m in zip(g.movers, self.spec.moving):
            mx, my = m.pose_at(t)
            g.client.resetBasePositionAndOrientation(body, (mx - m.shape.x, my - m.shape.y, 0.0), (0.0, 0.0, 0.0, 1.0))

    # --- stepping --------------------------------------------------------------------------------
    def drive(self, i: int, v: float, w: float, slip: tuple[float, float] | None = None, delay_s: float = 0.0) -> bool:
        """Set slot i's command for this control cycle (it reaches the motor controller delay_s after
        the cycle's start); the group's physics runs once all its present robots have set theirs.
        Returns contact (within CONTACT_TOL_M at the cycle's end)."""
        g = self.group_of[i]
        left, right = kinematic.wheel_speeds(v, w)
        self.slots[i].motor.command(left, right, delay_s)
        self.commands[i] = (1.0 + slip[0], 1.0 + slip[1]) if slip else (1.0, 1.0)
        g.pending.add(i)
        if g.pending >= self._present(g):
            self._step(g)
        return self.contacts[i]

    # complexity over 10: one physics step of every slot; branches are the motor/contact cases
    def _step(self, g: Group) -> None:  # noqa: C901
        c, dt, r = g.client, self.dt, robot.WHEEL_RADIUS_M
        present = sorted(self._present(g))
        g.pending.clear()
        slots = [self.slots[i] for i in present]
        for _ in range(self.n_sub):
            for i, s in zip(present, slots):
                gl, gr = self.commands[i]
                left, right = s.motor.step()
                target = (left * gl / r, right * gr / r)
                if target != self.sent[i]:  # a motor keeps its set-point: send only changes
                    self.sent[i] = target
                    c.setJointMotorControlArray(s.body, [0, 1], p.VELOCITY_CONTROL, targetVelocities=list(target),
                                                forces=[self.spec.motor.max_torque_nm] * 2)
            g.steps += 1
            if g.movers:
                self._move_arena(g)
            c.stepSimulation()
            for s in slots:  # the encoders: the wheels' measured speeds over the step
                (_, wl, _, _), (_, wr, _, _) = c.getJointStates(s.body, [0, 1])
                s.speeds = kinematic.body_speeds(wl * r, wr * r)
                if s.speeds != (0.0, 0.0):
                    s.odom = kinematic.arc(*s.odom, *s.speeds, dt)
                s.steps += 1
        for i, s in zip(present, slots):
            s.x, s.y, s.th = _axle_pose(*c.getBasePositionAndOrientation(s.body))
            self.contacts[i] = any(c.getClosestPoints(s.body, body, CONTACT_TOL_M) for body in [g.walls, *g.movers])
            s.robot_d, s.robot_contact = QUERY_MARGIN_M, False
            for j in present:
                if j != i:
                    pts = c.getClosestPoints(s.body, self.slots[j].body, CONTACT_TOL_M)
                    if pts:
                        s.robot_contact = self.contacts[i] = True
                        s.robot_d = min(s.robot_d, min(pt[8] for pt in pts))

    def sync_others(self, i: int) -> None:
        """Nothing to do: the robots' bodies are where the physics put them."""

    # --- sensing ---------------------------------------------------------------------------------
    def scan_raw(self, i: int, kind: str | None = None):
        if (kind or self.lidar_kind) != "pybullet":
            return super().scan_raw(i, "analytic")
        g = self.group_of[i]
        ox, oy, th = self.lidar_origin(i)
        others = sum(1 << (1 + j) for j in g.slots if j != i and self.slots[j].present)
        return pybullet_cast(g.client, ox, oy, self.lidar_z, th, self.spec.lidar, ARENA_GROUP | others)

    def close(self) -> None:
        for g in self.groups:
            try:
                with quiet_stdout():
                    g.client.disconnect()
            except Exception:  # already gone (e.g. the GUI window was closed)
                pass
