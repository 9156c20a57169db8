"""The control cycle of every robot of a world, compiled: lidar, FSM guards, behaviours, the drive and
the built-in fitness terms (dse_cli/episodes/episode.py sets it up and serves its pauses).

One call of `advance` runs world steps (every active slot one control cycle, in the order the
episodes started, as the Python loop did) until an episode ends, `max_steps` steps are done, or a
slot needs Python: a contact query the compiled contact (sim/contact.py) cannot answer (meshes,
moving bodies, other robots: PyBullet), a scan the compiled caster cannot make (the
pybullet lidar, moving bodies, other robots, sparse worlds), the dynamic model's drive, or the
per-cycle work of a fitness plug-in, a trace, the GUI or a history sample. It then returns
(pause code, slot); served, the next call goes on exactly where it stopped, so a slot's arithmetic
and the order of everything that another slot could see are those of one cycle at a time.

Arrays (rows: slots): `ef`/`ei` episode state (columns below), `vars_` the guard variables, `raw` /
`ranges` the last scan before / after `finish`, `blocked` each behaviour's obstacle stop, `act`
(slot, cycle, [left wheel slip, right wheel slip, the command's delivery delay to the motor in s])
and `noise` (slot, scan, ray) drawn from the evaluation's seed at its start.
The genome: `beh_of` (state -> behaviour), `t_start` (state -> its first transition; CSR), `t_dst`,
`p_start` (transition -> its first guard instruction) and `prog` (op, variable, constant): a
guard is a postfix program of comparisons and not/and/or.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..limits import MOVE_SAMPLES_MAX
from ..sim import kinematic as K
from ..sim.contact import MARGIN_M, clearance
from ..sim.kinematic import bare, inline, jit
from ..sim.lidar import cast_dense, finish_into, ray_directions
from ..sim.robot import MAX_LINEAR_MPS, WHEEL_SEPARATION_M

# episode float columns
E_V, E_W, DIST, TCOL, TRCOL, FIT, GBONUS, TLAST, PREVX, PREVY, PREVS, \
    DIST_COLLISION, TC_FIT, VGB, TGB, GAX, GAY, GBX, GBY, GLEN, MIN_MOVE, CMD_V, CMD_W, RING = range(24)
MOVE_RING = MOVE_SAMPLES_MAX + 1  # the last distance samples (x, y, path up to it): ef[RING + 3 * (j % MOVE_RING)]
NEF = RING + 3 * MOVE_RING
# episode int columns (NEI of them: the unpacking checks that there are as many names)
NEI = 27
PH, KK, KENTER, STATE, BEH, FIT_EVERY, FKIND, STEPMODE, HIST, DONE, SCANNED, NSCAN, CACC, RCACC, LIDCOL, \
    NSAMP, GSIDE, GTHROUGH, HASPREV, GPASSES, SHARED, HASGATE, NOISE_POS, DIST_EVERY, COUNTED, MOVE_W, \
    CMD_B = range(NEI)
# (CMD_B: the behaviour whose command from the current scan ef[CMD_V], ef[CMD_W] hold; -1 none yet)
# world constants (c[...])
NC = 10
C_DT, C_RMIN, C_RMAX, C_LIDAR_X, C_SCAN_EVERY, C_PY_SCAN, C_KINEMATIC, C_NCYC, C_HYST, C_CONTACT = range(NC)
# fitness kinds
F_PLUGIN, F_DRIVER, F_GATE = 0, 1, 2
# guard instructions
OP_LT, OP_LE, OP_GT, OP_GE, OP_NOT, OP_AND, OP_OR = range(7)
# phases of a slot's cycle
PH_START, PH_SCANWAIT, PH_SCANNED, PH_DRIVEWAIT, PH_DRIVE, PH_DRIVEN, PH_POSTWAIT = range(7)
# pause codes (K.NEED_Q1, K.NEED_Q2 are 1 and 2)
STEP_END, NEED_SCAN, NEED_DRIVE, NEED_POST, NEED_NOISE = 0, 3, 4, 5, 6
TIME_STATE = 5


@inline
def guard(prog: np.ndarray, i: int, lo: int, hi: int, x: np.ndarray, stack: np.ndarray) -> bool:
    """Evaluate slot i's postfix guard prog[i, lo:hi] on its variables x[i] (elements read one by one:
    row views cost more than the arithmetic)."""
    top = 0
    for p in range(lo, hi):
        op = int(prog[i, p, 0])
        if op <= OP_GE:
            v, c = x[i, int(prog[i, p, 1])], prog[i, p, 2]
            stack[top] = (v < c) if op == OP_LT else (v <= c) if op == OP_LE else (v > c) if op == OP_GT else (v >= c)
            top += 1
        elif op == OP_NOT:
            stack[top - 1] = not stack[top - 1]
        else:
            top -= 1
            stack[top - 1] = (stack[top - 1] and stack[top]) if op == OP_AND else (stack[top - 1] or stack[top])
    return bool(stack[0])


@inline
def follow_command(v: float, w_max: float, side: float, dist: float, gain: float, r: np.ndarray, range_min: float,
                   range_max: float) -> tuple[float, float]:
    """The command of a follow behaviour (behaviours.Behaviour.follow) from the finished scan r (ray j at
    2πj/n counter-clockwise from ahead): keep the nearest wall on `side` (+1 left, -1 right) square to
    that side, `dist` m away. Its nearest return on that side (bearings 0 to ±180°) farther than 3 dist:
    straight on, until a wall comes near; else turn 4 rad/s per rad that return's bearing is off ±90°
    plus gain rad/s per m it is off dist, at most w_max: round a wall's end (a corner, a gate's post)
    that keeps the robot on an arc of about dist. Something within ±15° of ahead (one ray either side
    when the scan has fewer than 24): slower from 1.7 dist
    on, and nearer than 0.7 dist a turn away from that side on the spot. Slower too where the outer
    wheel would exceed the burger's wheel speed, so that the arc is the one asked for in either physics,
    not one the motors clip. The compiled cycle and the ros2 target both run this (behaviour_command)."""
    n = r.shape[0]
    cone = max(1, n // 24)
    front, near, bearing = range_max, range_max, 0.0
    for a in range(-cone, n // 2 + 1):  # from 15° past ahead round that side to straight behind
        j = (a if side > 0.0 else -a) % n
        d = r[j]
        d = range_min if d == 0.0 else (range_max if d > range_max else d)
        if a <= cone and d < front:
            front = d
        if a >= 0 and d < near:
            near, bearing = d, (2.0 * math.pi * j / n if j <= n // 2 else 2.0 * math.pi * j / n - 2.0 * math.pi)
    if front < 0.7 * dist:
        return 0.0, -side * w_max
    slow = (front - 0.7 * dist) / dist
    v = v * (slow if slow < 1.0 else 1.0)
    if near > 3.0 * dist:
        return v, 0.0
    err = bearing - side * 0.5 * math.pi
    err = err - 2.0 * math.pi if err > math.pi else (err + 2.0 * math.pi if err < -math.pi else err)
    w = 4.0 * err + side * gain * (near - dist)
    w = w_max if w > w_max else -w_max if w < -w_max else w
    room = MAX_LINEAR_MPS - abs(w) * 0.5 * WHEEL_SEPARATION_M
    return (v if v < room else (room if room > 0.0 else 0.0)), w


@inline
def behaviour_command(b_cmd: np.ndarray, b: int, blocked: bool, r: np.ndarray, range_min: float,
                      range_max: float) -> tuple[float, float]:
    """What behaviour b commands this cycle: (0, 0) while its obstacle stop sees something, a follow
    behaviour's command from the finished scan r, else its fixed (v, w). b_cmd rows: (v, w, side,
    dist_follow, gain_follow) (episode.Batch). The compiled cycle and the ros2 target both run this."""
    if blocked:
        return 0.0, 0.0
    if b_cmd[b, 2] != 0.0:
        return follow_command(b_cmd[b, 0], b_cmd[b, 1], b_cmd[b, 2], b_cmd[b, 3], b_cmd[b, 4], r, range_min,
                              range_max)
    return b_cmd[b, 0], b_cmd[b, 1]


@jit
def sector_minima(r: np.ndarray, range_min: float, range_max: float, out: np.ndarray) -> None:
    """out[:5] = [front, back, left, right, min] of a finished scan (a too-close 0.0 reads range_min,
    no return range_max): np.minimum.reduceat over the scan rolled by num_rays // 8."""
    n = r.shape[0]
    q = n // 8
    got = np.empty(4)
    for s in range(4):
        start = 2 * q * s
        end = 2 * q * (s + 1) if s < 3 else n
        if start >= end:
            end = start + 1
        m = math.inf
        for j in range(start, end):
            v = r[j - q if j >= q else j - q + n]  # (j - q) % n
            v = range_min if v == 0.0 else (range_max if v > range_max else v)
            if j == start or v < m:
                m = v
        got[s] = m
    front, left, back, right = got[0], got[1], got[2], got[3]
    out[0], out[1], out[2], out[3] = front, back, left, right
    out[4] = min(min(min(front, left), back), right)


@jit
def median_below(r: np.ndarray, idx: np.ndarray, count: int, dist: float) -> bool:
    """np.median(r[idx[:count]]) < dist (Behaviour.sees_obstacle)."""
    buf = np.empty(count)
    for a in range(count):
        v = r[idx[a]]
        b = a
        while b > 0 and buf[b - 1] > v:
            buf[b] = buf[b - 1]
            b -= 1
        buf[b] = v
    mid = count // 2
    med = buf[mid] if count % 2 else (buf[mid - 1] + buf[mid]) / 2
    return med < dist


@inline
def _scan_done(i, c, ef, ei, vars_, raw, ranges, blocked, noise, b_dist, b_idx, b_nmed) -> None:
    """finish the raw scan, then the guard variables, the obstacle stops and the lidar collision."""
    r = ranges[i]
    if noise.shape[1]:
        finish_into(raw[i], noise[i, ei[i, NOISE_POS]], c[C_RMIN], c[C_RMAX], r)
        ei[i, NOISE_POS] += 1
    else:
        finish_into(raw[i], raw[i, :0], c[C_RMIN], c[C_RMAX], r)
    ei[i, NSCAN] += 1
    ei[i, SCANNED] = 1
    ei[i, CMD_B] = -1  # a new scan: each behaviour's command is computed anew
    sector_minima(r, c[C_RMIN], c[C_RMAX], vars_[i])
    for b in range(b_dist.shape[0]):
        blocked[i, b] = b_dist[b] > 0 and median_below(r, b_idx[b], b_nmed[b], b_dist[b])
    if ei[i, FKIND] != F_PLUGIN:
        hit = False
        for j in range(r.shape[0]):
            if r[j] > 0.0 and r[j] <= ef[i, DIST_COLLISION]:
                hit = True
                break
        ei[i, LIDCOL] = hit


@inline
def _distance_sample(e, n, ox, oy) -> None:
    """The distance in moves (fitness.Driver.odom_handler, operation for operation): the path up to this
    sample counts from the earliest of the last MOVE_W samples the robot is now dist_min_move from."""
    j, w = n[NSAMP], n[MOVE_W]
    ring = (e.shape[0] - RING) // 3  # MOVE_RING, read from the array: the cached compiled code keeps no copy
    path = 0.0
    if j > 0:
        q = RING + 3 * ((j - 1) % ring)
        path = e[q + 2] + K.hypot(ox - e[q], oy - e[q + 1])
    r = RING + 3 * (j % ring)
    e[r], e[r + 1], e[r + 2] = ox, oy, path
    n[NSAMP] = j + 1
    for i in range(max(0, j - w), j):
        q = RING + 3 * (i % ring)
        if K.hypot(ox - e[q], oy - e[q + 1]) >= e[MIN_MOVE]:
            e[DIST] += path - e[RING + 3 * (max(i, n[COUNTED]) % ring) + 2]
            n[COUNTED] = j
            break


@inline
# complexity over 10: compiled (Numba, inlined into the cycle): one branch per fitness kind and sample rule
def _fitness(i, c, ef, ei, wf, wi, k) -> None:  # noqa: C901
    """The built-in fitnesses' odom_handler and fitness_updater (fitness.Driver, fitness.Gate)."""
    e, n = ef[i], ei[i]
    time_s = k * c[C_DT]
    n[CACC] = n[CACC] or wi[i, K.CONTACT]
    if n[SHARED]:
        n[RCACC] = n[RCACC] or wi[i, K.RCONTACT]
    if k == 1 or k % n[DIST_EVERY] == 0:  # a distance sample (fitness.Driver.odom_handler)
        _distance_sample(e, n, wf[i, K.OX], wf[i, K.OY])
    if n[FKIND] == F_GATE and n[HASGATE]:
        ax, ay, bx, by, length = e[GAX], e[GAY], e[GBX], e[GBY], e[GLEN]
        x, y = wf[i, K.X], wf[i, K.Y]
        s = ((bx - ax) * (y - ay) - (by - ay) * (x - ax)) / length  # signed distance to the gate line
        if n[HASPREV] and (s > 0) != (e[PREVS] > 0):  # crossed the line: where?
            px, py, ps = e[PREVX], e[PREVY], e[PREVS]
            f = ps / (ps - s) if ps != s else 0.0
            cx, cy = px + (x - px) * f, py + (y - py) * f
            u = ((cx - ax) * (bx - ax) + (cy - ay) * (by - ay)) / (length * length)
            n[GTHROUGH] = 0.0 <= u and u <= 1.0
        e[PREVX], e[PREVY], e[PREVS], n[HASPREV] = x, y, s, 1
        if abs(s) > c[C_HYST]:
            side = 1 if s > 0 else -1
            if n[GSIDE] != 0 and side != n[GSIDE] and n[GTHROUGH]:
                left = 1.0 - (time_s - e[TLAST]) / e[TGB]
                e[GBONUS] += e[VGB] * (left if left > 0.0 else 0.0)
                n[GPASSES] += 1
                e[TLAST] = time_s
            n[GSIDE] = side
    if k % n[FIT_EVERY] == 0:
        if n[LIDCOL] or n[CACC]:
            e[TCOL] += e[TC_FIT]
        if n[RCACC]:
            e[TRCOL] += e[TC_FIT]
        e[FIT] = e[DIST] - e[TCOL]
        if n[FKIND] == F_GATE:
            e[FIT] += e[GBONUS]
        n[CACC] = n[RCACC] = 0


# at most 30 arguments: CPython passes more as *args, which Numba cannot inline
@inline
# complexity over 10, over 60 statements: the compiled control cycle, one flat function so Numba inlines it into
# one loop (a call per cycle costs)
def cycle(i, c, wf, wi, wm, wp, ef, ei, vars_, raw, ranges, blocked, act, noise, beh_of, t_start, t_dst,  # noqa: C901, PLR0915
          p_start, prog, b_cmd, b_dist, b_idx, b_nmed, ca, sa, s_box, s_circ, shapes, dxy, stack) -> int:
    """Slot i's control cycle (episode.py's order: scan, guards, drive, fitness): 0 when done, else a
    pause code; called again after the pause is served, it goes on."""
    ph = ei[i, PH]
    k = ei[i, KK]
    if ph == PH_POSTWAIT:
        ei[i, PH] = PH_START
        return STEP_END
    if ph == PH_START:
        ei[i, SCANNED] = 0
        if k % int(c[C_SCAN_EVERY]) == 0:
            if c[C_PY_SCAN]:
                ei[i, PH] = PH_SCANWAIT
                return NEED_SCAN
            th = wf[i, K.TH]
            ox, oy = wf[i, K.X] + c[C_LIDAR_X] * math.cos(th), wf[i, K.Y] + c[C_LIDAR_X] * math.sin(th)
            best = raw[i]
            best[:] = math.inf
            ray_directions(ca, sa, th, dxy[0], dxy[1])
            cast_dense(ox, oy, dxy[0], dxy[1], s_box, s_circ, best)
            for j in range(best.shape[0]):
                if best[j] > c[C_RMAX]:
                    best[j] = math.inf
            ph = PH_SCANNED
    if ph == PH_SCANNED:
        if noise.shape[1] and ei[i, NOISE_POS] == noise.shape[1]:  # the next rows of noise, from the seed
            ei[i, PH] = PH_SCANNED
            return NEED_NOISE
        _scan_done(i, c, ef, ei, vars_, raw, ranges, blocked, noise, b_dist, b_idx, b_nmed)
    if ph <= PH_SCANNED:  # the guards of the current state, in order; the first true one fires
        vars_[i, TIME_STATE] = (k - ei[i, KENTER]) * c[C_DT]
        st = ei[i, STATE]
        for t in range(t_start[i, st], t_start[i, st + 1]):
            if guard(prog, i, p_start[i, t], p_start[i, t + 1], vars_, stack):
                ei[i, STATE], ei[i, KENTER], vars_[i, TIME_STATE] = t_dst[i, t], k, 0.0
                break
        b = beh_of[i, ei[i, STATE]]
        ei[i, BEH] = b
        if ei[i, CMD_B] != b:  # once per scan and behaviour, not every cycle: a follower's reads the whole scan
            ef[i, CMD_V], ef[i, CMD_W] = behaviour_command(b_cmd, b, blocked[i, b], ranges[i], c[C_RMIN], c[C_RMAX])
            ei[i, CMD_B] = b
        v, w = ef[i, CMD_V], ef[i, CMD_W]
        ef[i, E_V], ef[i, E_W] = v, w
        gl, gr, dl = (1.0 + act[i, k, 0], 1.0 + act[i, k, 1], act[i, k, 2]) if act.shape[1] else (1.0, 1.0, 0.0)
        if not c[C_KINEMATIC]:
            ei[i, PH] = PH_DRIVEWAIT
            return NEED_DRIVE
        K.drive_begin(wf, wi, wm, wp, i, v, w, gl, gr, dl)
        ph = PH_DRIVE
    if ph == PH_DRIVE:
        while True:
            code = K.drive_run(wf, wi, wm, wp, i)
            if code == 0 or not c[C_CONTACT]:
                break
            if code == K.NEED_Q1:  # contact with the world's primitives: answered here (sim/contact.py)
                wf[i, K.QD] = clearance(shapes, wf[i, K.NX], wf[i, K.NY], wf[i, K.NTH], MARGIN_M)
            else:
                wf[i, K.QB] = clearance(shapes, wf[i, K.X], wf[i, K.Y], wf[i, K.TH], MARGIN_M)
        if code:
            ei[i, PH] = PH_DRIVE
            return code
    k += 1
    ei[i, KK] = k
    if ei[i, FKIND] != F_PLUGIN:
        _fitness(i, c, ef, ei, wf, wi, k)
    if k >= int(c[C_NCYC]):
        ei[i, DONE] = 1
    if ei[i, STEPMODE] or (ei[i, HIST] and k % ei[i, HIST] == 0):
        ei[i, PH] = PH_POSTWAIT
        return NEED_POST
    ei[i, PH] = PH_START
    return STEP_END


class WorldArrays(NamedTuple):
    """A world's robot state (sim/world.State): per bot its floats, ints, motor and the world's parameters."""

    f: np.ndarray  # (bots, K.NWF)
    n: np.ndarray  # (bots, K.NWI) int64
    m: np.ndarray  # (bots, K.NWM)
    p: np.ndarray  # (K.NWP,)


class SlotArrays(NamedTuple):
    """Per slot (bot) of a world: its episode's columns, scan, noise and genome tables."""

    ef: np.ndarray  # (bots, NEF) episode floats
    ei: np.ndarray  # (bots, NEI) int64 episode ints
    vars: np.ndarray  # (bots, 6) the guard variables
    raw: np.ndarray  # (bots, rays) the last scan as cast
    ranges: np.ndarray  # (bots, rays) the last scan as the robot reads it
    blocked: np.ndarray  # (bots, behaviours) bool: a behaviour's obstacle stop holds
    act: np.ndarray  # (bots, cycles or 0, 3) each cycle's wheel slips and command delay
    noise: np.ndarray  # (bots, scans, rays) lidar noise drawn ahead
    beh_of: np.ndarray  # (bots, states) int64: each state's behaviour
    t_start: np.ndarray  # (bots, states + 1) int64: a state's first transition (CSR)
    t_dst: np.ndarray  # (bots, transitions) int64: a transition's destination
    p_start: np.ndarray  # (bots, transitions + 1) int64: a transition's first guard instruction (CSR)
    prog: np.ndarray  # (bots, instructions, 3): the guards as instructions


class FixedArrays(NamedTuple):
    """What stays for a world's life: the behaviour set's table and the lidar's and contact's geometry."""

    b_cmd: np.ndarray  # (behaviours, 5): v, w (clamped), follow side, dist_follow, gain_follow
    b_dist: np.ndarray  # (behaviours,) dist_obstacle
    b_idx: np.ndarray  # (behaviours, num_obstacle_med) int64: the obstacle stop's ray indices
    b_nmed: np.ndarray  # (behaviours,) int64: how many of them
    ca: np.ndarray  # (rays,) the rays' cosines
    sa: np.ndarray  # (rays,) and sines
    s_box: np.ndarray  # the static boxes (lidar)
    s_circ: np.ndarray  # the static circles (lidar)
    shapes: np.ndarray  # the contact shapes
    dxy: np.ndarray  # (2, rays) scratch


@jit
def advance(order, cur, max_steps, c, world, slots, fixed, stack):
    """World steps of the slots in `order` from cursor cur[0] (see the module's docstring):
    (pause code, slot), or (STEP_END, -1) after a whole step in which an episode ended, or after
    max_steps steps. `world`, `slots`, `fixed`: a WorldArrays, SlotArrays, FixedArrays."""
    # every array as a view without an owner (kinematic.bare): no atomic reference counts in the loop
    order, cur, c, stack = bare(order), bare(cur), bare(c), bare(stack)
    wf, wi, wm, wp = bare(world.f), bare(world.n), bare(world.m), bare(world.p)
    ef, ei, vars_, raw, ranges = bare(slots.ef), bare(slots.ei), bare(slots.vars), bare(slots.raw), bare(slots.ranges)
    blocked, act, noise, beh_of = bare(slots.blocked), bare(slots.act), bare(slots.noise), bare(slots.beh_of)
    t_start, t_dst, p_start, prog = bare(slots.t_start), bare(slots.t_dst), bare(slots.p_start), bare(slots.prog)
    b_cmd, b_dist, b_idx, b_nmed = bare(fixed.b_cmd), bare(fixed.b_dist), bare(fixed.b_idx), bare(fixed.b_nmed)
    ca, sa, s_box, s_circ = bare(fixed.ca), bare(fixed.sa), bare(fixed.s_box), bare(fixed.s_circ)
    shapes, dxy = bare(fixed.shapes), bare(fixed.dxy)
    steps = 0
    while True:
        while cur[0] < order.shape[0]:
            i = order[cur[0]]
            code = cycle(i, c, wf, wi, wm, wp, ef, ei, vars_, raw, ranges, blocked, act, noise, beh_of, t_start,
                         t_dst, p_start, prog, b_cmd, b_dist, b_idx, b_nmed, ca, sa, s_box, s_circ, shapes, dxy, stack)
            if code != STEP_END:
                return code, i
            cur[0] += 1
        cur[0] = 0
        steps += 1
        ended = False
        for a in range(order.shape[0]):
            ended = ended or ei[order[a], DONE] != 0
        if ended or steps >= max_steps:
            return STEP_END, -1


def guard_variables(ranges: np.ndarray, range_min: float, range_max: float) -> list[float]:
    """[front, back, left, right, min] of a finished scan, for Python callers (a ros2 robot's scan):
    the compiled cycle's own sector_minima."""
    out = np.empty(6)
    sector_minima(np.asarray(ranges, dtype=float), range_min, range_max, out)
    return out[:5].tolist()
