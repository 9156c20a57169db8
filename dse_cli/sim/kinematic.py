"""The kinematic physics, compiled: wheel motors, exact arcs and the stall rule of one control cycle.

Why Numba and not NumPy across robots: a cycle is 2 physics steps of a few scalar operations per
robot, with branches (motor ticks, stalls, contact queries) that differ from robot to robot; as
array operations over 4–8 robots every one of them would cost a NumPy call (~1 µs) for a few
nanoseconds of arithmetic, slower than the plain Python it replaces. Compiled scalar code runs a
robot's whole 60-s episode in about a millisecond. No ``fastmath``: every operation is the IEEE
operation the Python code did, in the same order, so the results are today's bit for bit (Numba
calls the same libm ``sin``/``cos``; ``hypot`` below is CPython's own algorithm, which differs from
libm's in the last bit of ~1 in 10^4 calls).

The state of a world's robots lives in arrays (one row per slot; columns below) that the World's
Python side (`Slot`, `Motor`) views, so PyBullet's contact queries, the lidar and the dynamic model
read and write the same numbers. A cycle that needs a contact query (the robot is within
CONTACT_TOL_M of what its clearance budget guarantees) pauses: `drive_run` returns NEED_Q1 or
NEED_Q2 with the pose to ask about, the World answers with PyBullet's ``getClosestPoints``, and
`drive_run` resumes where it stopped.
"""

from __future__ import annotations

import math
import sys

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic, overload

from .robot import BOUND_RADIUS_M, WHEEL_SEPARATION_M


def _numba_arrays_without_blas_probe() -> None:
    """Numba, when it loads its first compiled function, imports numba.np.arraymath, which imports
    scipy.linalg only to learn whether np.dot and the like may use BLAS (`_HAVE_BLAS`): ~0.17 s of CPU
    in every process that runs the core (a world's start-up is ~0.65 s), for functions the compiled
    core does not call. That one import is made here, where dse first imports Numba, with
    scipy.linalg.cython_blas blocked, so the probe fails at once; nothing else is blocked: scipy (and
    trimesh's use of it) imports as usual afterwards, in dse and in a plug-in. The same in every
    process (a world, test-eval's own, a ros2 target's): only a plug-in's own Numba code calling
    np.dot finds no BLAS, wherever it runs (unless scipy.linalg was imported before dse's core)."""
    name = "scipy.linalg.cython_blas"
    if name in sys.modules or "numba.np.arraymath" in sys.modules:
        return
    sys.modules[name] = None  # type: ignore[assignment]
    try:
        import numba.np.arraymath  # noqa: F401  (its BLAS probe runs now, and fails fast)
    finally:
        if name in sys.modules and sys.modules[name] is None:
            del sys.modules[name]


_numba_arrays_without_blas_probe()

CONTACT_TOL_M = 0.002  # a robot this close to an obstacle touches it
# a step that ends closer than this and closer than before is not taken: PyBullet's box-box
# distances near zero are good to a fraction of a millimetre, so this keeps bodies apart
KEEP_OUT_M = 0.001

# the widths of the world's arrays, each typed once: `range(N)` below checks that as many names unpack
NWF, NWI, NWM, NWP = 29, 7, 14, 5
# world float columns (WF[slot, ...])
X, Y, TH, OX, OY, OTH, BV, BW, BUDGET, ROBOT_D, NX, NY, NTH, QT, QD, QB, CL, CR, GL, GR, \
    SC_TH, S_TH, C_TH, SC_OTH, S_OTH, C_OTH, SC_NTH, S_NTH, C_NTH = range(NWF)
# SC_TH, S_TH, C_TH: a heading and its sine and cosine, kept by drive_run (so for OTH and NTH); NaN: none
SINE_CACHES = [SC_TH, SC_OTH, SC_NTH]
# world int columns (WI[slot, ...])
STEPS, SUB, QPH, STEADY, CONTACT, RCONTACT, PRESENT = range(NWI)
# motor state (WM[slot, ...]): actual and held rim speeds, physics steps since the reset, the motor
# clock's phase (ticks), the commands of this control cycle and the two before (H0 … H2), and when the
# last two arrived at the motor controller (A0, A1: in physics steps since the reset)
ML, MR, MTL, MTR, MSTEPS, MPHASE, H0L, H0R, H1L, H1R, H2L, H2R, A0, A1 = range(NWM)
# world parameters (WP[...])
P_DT, P_NSUB, P_APPROACH, P_DV, P_TPS = range(NWP)
# pause codes
NEED_Q1, NEED_Q2 = 1, 2

# no fastmath: bit-identical to the Python arithmetic; float division by zero gives inf or NaN, as NumPy
jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# the per-cycle functions are inlined into the loop that calls them: a call of a compiled function
# with array arguments costs their reference counting, more than the arithmetic of a cycle
inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
T27 = 134217729.0  # 2**27 + 1, Dekker's split


def bare(a: np.ndarray) -> np.ndarray:
    """In compiled code: a view of the C-contiguous array `a` that holds no reference to it (the caller
    keeps `a` alive). Numba counts references to an array it got from Python with atomic operations
    wherever the array is passed on or bound to a variable, and the inlined control cycle binds ~40
    of them every cycle: those counts were half an evaluation's CPU. On a view without an owner they
    are a null test."""
    raise TypeError("bare() is for compiled code only")


@intrinsic
def _address(typingctx, addr):  # the integer address as a void pointer
    def codegen(context, builder, sig, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)
    return types.voidptr(addr), codegen


@overload(bare, inline="always")
def _bare(a):
    if not isinstance(a, types.Array) or a.layout != "C":
        raise TypingError(f"bare() takes a C-contiguous array, not {a}")
    return lambda a: numba.carray(_address(a.ctypes.data), a.shape, a.dtype)  # type: ignore[call-arg]  # an intrinsic: typingctx is Numba's


@jit
def hypot(a: float, b: float) -> float:
    """math.hypot of CPython 3.11 (Modules/mathmodule.c, vector_norm), operation for operation."""
    a, b = abs(a), abs(b)
    mx = b if b > a else a
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if mx == 0.0:
        return mx
    _, e = math.frexp(mx)
    if e < -1023:  # subnormal: never a distance in metres here
        return math.sqrt(a * a + b * b)
    scale = math.ldexp(1.0, -e)
    csum, frac1, frac2, frac3 = 1.0, 0.0, 0.0, 0.0
    for x in (a, b):
        x *= scale
        t = x * T27
        hi = t - (t - x)
        lo = x - hi
        x = hi * hi
        old = csum
        csum += x
        frac1 += (old - csum) + x
        x = 2.0 * hi * lo
        old = csum
        csum += x
        frac2 += (old - csum) + x
        frac3 += lo * lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
    t = h * T27
    hi = t - (t - h)
    lo = h - hi
    x = -hi * hi
    old = csum
    csum += x
    frac1 += (old - csum) + x
    x = -2.0 * hi * lo
    old = csum
    csum += x
    frac2 += (old - csum) + x
    x = -lo * lo
    old = csum
    csum += x
    frac3 += (old - csum) + x
    x = csum - 1.0 + (frac1 + frac2 + frac3)
    return (h + x / (2.0 * h)) / scale


@jit
def arc(x: float, y: float, th: float, v: float, w: float, dt: float) -> tuple[float, float, float]:
    """The pose after driving (v, w) for dt seconds from (x, y, th): the exact arc."""
    if abs(w) < 1e-12:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    th2 = th + w * dt
    r = v / w
    return x + r * (math.sin(th2) - math.sin(th)), y - r * (math.cos(th2) - math.cos(th)), th2


@inline
def arc_sc(x: float, y: float, th: float, s: float, c: float, v: float, w: float,
           dt: float) -> tuple[float, float, float, float, float]:
    """arc() from a heading whose sine and cosine are known: the new pose, and its heading's sine and
    cosine (the next step's), operation for operation what arc() computes."""
    if abs(w) < 1e-12:
        return x + v * dt * c, y + v * dt * s, th, s, c
    th2 = th + w * dt
    r = v / w
    s2, c2 = math.sin(th2), math.cos(th2)
    return x + r * (s2 - s), y - r * (c2 - c), th2, s2, c2


@inline
def same(a: float, b: float) -> bool:
    """a and b are the same number, the sign of a zero included."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@inline
def sin_cos(f: np.ndarray, i: int, at: int, th: float) -> tuple[float, float]:
    """sin and cos of th, from f[i, at + 1], f[i, at + 2] when they belong to it (f[i, at] is th)."""
    if same(f[i, at], th):
        return f[i, at + 1], f[i, at + 2]
    return math.sin(th), math.cos(th)


@jit
def wheel_speeds(v: float, w: float) -> tuple[float, float]:
    half = WHEEL_SEPARATION_M / 2
    return v - w * half, v + w * half


@jit
def body_speeds(left: float, right: float) -> tuple[float, float]:
    return (left + right) / 2, (right - left) / WHEEL_SEPARATION_M


@jit
def _toward(speed: float, target: float, dv: float) -> float:
    """Python's min(speed + dv, target) if target > speed else max(speed - dv, target)."""
    if target > speed:
        a = speed + dv
        return target if target < a else a
    a = speed - dv
    return target if target > a else a


@jit
def motor_command(m: np.ndarray, left: float, right: float, delay_steps: float) -> None:
    """A control cycle's commanded rim speeds reach the motor controller of row `m` (ML … A1) `delay_steps`
    physics steps after the cycle starts (kinematic.Motor.command)."""
    m[H2L], m[H2R], m[H1L], m[H1R] = m[H1L], m[H1R], m[H0L], m[H0R]
    m[H0L], m[H0R] = left, right
    m[A1], m[A0] = m[A0], m[MSTEPS] + delay_steps


@jit
def motor_step(m: np.ndarray, dv: float, tps: float) -> tuple[float, float]:
    """One physics step of the motors in row `m`: the wheels' speeds during it (kinematic.Motor.step).

    The motor clock ticks `tps` times per physics step from its phase (ticks at steps (j - phase) /
    tps); at a tick the controller takes the command that arrived last before it, which is this
    cycle's, the one before (always there by then: delays are at most a control cycle) or, for a tick
    in the previous cycle's last step, the one before that."""
    n = m[MSTEPS]
    ph = m[MPHASE]
    tick = math.floor(n * tps + ph)
    if tick > math.floor((n - 1.0) * tps + ph):
        t = (tick - ph) / tps  # when the (last) tick of this step came, in steps
        if t >= m[A0]:
            m[MTL], m[MTR] = m[H0L], m[H0R]
        elif t >= m[A1]:
            m[MTL], m[MTR] = m[H1L], m[H1R]
        else:
            m[MTL], m[MTR] = m[H2L], m[H2R]
    m[MSTEPS] = n + 1
    m[ML] = _toward(m[ML], m[MTL], dv)
    m[MR] = _toward(m[MR], m[MTR], dv)
    return m[ML], m[MR]


def motor_reset(m: np.ndarray, phase: float) -> None:
    """At rest, nothing commanded yet (the history holds zeros that arrived long ago)."""
    m[:] = 0.0
    m[MPHASE] = phase
    m[A0] = m[A1] = -math.inf


@inline
def drive_begin(wf: np.ndarray, wi: np.ndarray, wm: np.ndarray, wp: np.ndarray, i: int, v: float, w: float,
                gain_left: float, gain_right: float, delay_s: float) -> None:
    """Start slot i's cycle with the command (v m/s, w rad/s), wheel gains 1 + slip, and the command's
    delivery delay (s)."""
    cl, cr = wheel_speeds(v, w)
    wf[i, CL], wf[i, CR], wf[i, GL], wf[i, GR] = cl, cr, gain_left, gain_right
    wi[i, CONTACT] = wi[i, RCONTACT] = wi[i, SUB] = wi[i, QPH] = 0
    m = wm[i]
    motor_command(m, cl, cr, delay_s / wp[P_DT])
    # the common case, wheels at the speed of every command a tick could take: the motor has nothing to do
    steady = (m[ML] == m[MTL] and m[MTL] == cl and m[H1L] == cl and m[H2L] == cl
              and m[MR] == m[MTR] and m[MTR] == cr and m[H1R] == cr and m[H2R] == cr)
    wi[i, STEADY] = steady
    if steady:
        m[MSTEPS] += wp[P_NSUB]
        wf[i, BV], wf[i, BW] = body_speeds(cl * gain_left, cr * gain_right)
    else:
        wf[i, BV], wf[i, BW] = 0.0, 0.0


@inline
def drive_run(wf: np.ndarray, wi: np.ndarray, wm: np.ndarray, wp: np.ndarray, i: int) -> int:
    """The physics steps of slot i's cycle (World.drive's rule): 0 when done, or NEED_Q1 / NEED_Q2 when
    a contact query must be answered first (wf[i, QD] with the clearance of (NX, NY, NTH) at time
    QT, or wf[i, QB] with that of (X, Y, TH)); called again, it goes on from there. The state is
    kept in local variables between pauses (the compiler cannot keep array elements in registers)."""
    f, n = wf[i], wi[i]
    dt, n_sub, approach = wp[P_DT], int(wp[P_NSUB]), wp[P_APPROACH]
    x, y, th, ox, oy, oth = f[X], f[Y], f[TH], f[OX], f[OY], f[OTH]
    bv, bw, budget, nx, ny, nth = f[BV], f[BW], f[BUDGET], f[NX], f[NY], f[NTH]
    sub, qph, steps, steady = n[SUB], n[QPH], n[STEPS], n[STEADY]
    # the sines and cosines of the headings, carried from step to step (each is computed once)
    sth, cth = sin_cos(wf, i, SC_TH, th)
    soth, coth = sin_cos(wf, i, SC_OTH, oth)
    snth, cnth = sin_cos(wf, i, SC_NTH, nth) if qph else (sth, cth)
    code = 0
    while sub < n_sub:
        if qph == 0:
            steps += 1
            if not steady:
                left, right = motor_step(wm[i], wp[P_DV], wp[P_TPS])
                bv, bw = body_speeds(left * f[GL], right * f[GR])
            moving = bv != 0.0 or bw != 0.0
            if moving:
                nx, ny, nth, snth, cnth = arc_sc(x, y, th, sth, cth, bv, bw, dt)
                ox, oy, oth, soth, coth = arc_sc(ox, oy, oth, soth, coth, bv, bw, dt)
            else:
                nx, ny, nth, snth, cnth = x, y, th, sth, cth
            travel = ((abs(bv) + abs(bw) * BOUND_RADIUS_M) + approach) * dt
            budget -= travel
            if budget <= CONTACT_TOL_M:
                f[QT] = steps * dt
                qph = 1
                code = NEED_Q1
                break
        elif qph == 1:  # answered: f[QD] is the clearance of the new pose
            d = f[QD]
            if d <= CONTACT_TOL_M:
                n[CONTACT] = 1
                n[RCONTACT] = n[RCONTACT] or f[ROBOT_D] <= CONTACT_TOL_M
                if d < KEEP_OUT_M:
                    qph = 2
                    code = NEED_Q2
                    break
            budget = d
        else:  # answered: f[QB] is the clearance where the robot stands
            if f[QD] < f[QB]:  # closer still: the wheels slip, the base stalls
                budget = f[QB]
                qph = 0
                sub += 1
                continue
            budget = f[QD]
        x, y, th, sth, cth = nx, ny, nth, snth, cnth
        qph = 0
        sub += 1
    f[X], f[Y], f[TH], f[OX], f[OY], f[OTH] = x, y, th, ox, oy, oth
    f[SC_TH], f[S_TH], f[C_TH] = th, sth, cth
    f[SC_OTH], f[S_OTH], f[C_OTH] = oth, soth, coth
    f[SC_NTH], f[S_NTH], f[C_NTH] = nth, snth, cnth
    f[BV], f[BW], f[BUDGET], f[NX], f[NY], f[NTH] = bv, bw, budget, nx, ny, nth
    n[SUB], n[QPH], n[STEPS] = sub, qph, steps
    return code


class Motor:
    """The two wheel motors: actual rim speeds (m/s) that follow the commanded ones.

    Every control cycle's command reaches the motor controller after its delivery delay (`command`).
    The controller's clock ticks at rate_hz from its phase (a fraction of a tick, drawn per
    evaluation); at every tick it takes the command that arrived last and holds it until the next
    tick; each physics step every wheel's speed moves towards the held command by at most accel_mps2
    × dt. A command that reverses every control cycle thus mostly cancels out, as on a real
    TurtleBot3, instead of moving the robot at full speed on the spot.

    Its state is a row of a world's motor array (`state`, columns ML … A1), which the compiled drive
    updates in place; the steps themselves are motor_command and motor_step."""

    __slots__ = ("dv", "ticks_per_step", "dt", "state")

    def __init__(self, accel_mps2: float, rate_hz: float, dt: float, state: np.ndarray | None = None):
        self.dv = accel_mps2 * dt
        self.ticks_per_step = rate_hz * dt
        self.dt = dt
        self.state = np.zeros(NWM) if state is None else state
        self.reset()

    def reset(self, phase: float = 0.0) -> None:
        """At rest; the motor clock's first tick comes (1 - phase) / rate_hz s after the start (phase
        in [0, 1); 0: at the start)."""
        motor_reset(self.state, phase)

    left = property(lambda self: float(self.state[ML]))
    right = property(lambda self: float(self.state[MR]))
    target_left = property(lambda self: float(self.state[MTL]))
    target_right = property(lambda self: float(self.state[MTR]))
    steps = property(lambda self: int(self.state[MSTEPS]))

    def command(self, left: float, right: float, delay_s: float = 0.0) -> None:
        """A control cycle's commanded rim speeds, arriving delay_s after the cycle's start (at most
        one control cycle later)."""
        motor_command(self.state, left, right, delay_s / self.dt)

    def step(self) -> tuple[float, float]:
        """One physics step: the wheels' speeds during it."""
        return motor_step(self.state, self.dv, self.ticks_per_step)
