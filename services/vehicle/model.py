"""Vehicle model of issue 4: one body with 5 DOF (paper §II.A), Pacejka tyres, powertrain with clutch and gearbox.

Degrees of freedom and states (all SI, vehicle frame ISO 8855: x forward, y left, z up; world: x east, y north)::

    body      x, y, yaw (world), vx, vy, yaw rate (road plane)                        planar, 3 DOF
    sprung    roll φ (right side down +), pitch θ (nose down +) and their rates     2 DOF on springs/dampers
    wheels    ω_FL, ω_FR, ω_RL, ω_RR                                                  spin, 4 DOF
    engine    ω_e, running/stalled, idle-governor integrator
    clutch    locked flag and last transmitted torque; automatic gear and shift timer

Body (planar "bicycle with four wheels")::

    m (v̇x − r vy) = Σ Fx_i − ½ρ c_d A vx|vx| − c_rr ΣFz sat(vx/v_rr) − m g sin γ
    m (v̇y + r vx) = Σ Fy_i
    I_zz ṙ         = Σ (x_i Fy_i − y_i Fx_i)                       (forces in the body frame, front rotated by δ)

Sprung mass on the suspension (pitch centre on the ground, roll axis at ``h_roll_centre``)::

    I_yy θ̈ = −m_s h_s f_x + m_s g h_s θ − K_θ θ − C_θ θ̇        f_x = a_x + g sin γ (longitudinal specific force)
    I_xx φ̈ =  m_s h_φ f_y + m_s g h_φ φ − K_φ φ − C_φ φ̇        f_y = a_y,  h_φ = h_s − h_rc

    static solution: θ = −m_s h_s f_x / (K_θ − m_s g h_s),   φ = m_s h_φ f_y / (K_φ − m_s g h_φ)

Wheel loads (dynamic load transfer through the suspension states; the roll-centre and unsprung parts act at once)::

    Fz_front axle = m g cos γ l_r/L + (K_θ θ + C_θ θ̇ − m_u f_x h_u)/L,     rear: the rest of m g cos γ
    ΔFz (right − left)/2 per axle = (s_ax m_s f_y h_rc + q_ax (K_φ φ + C_φ φ̇) + m_u/2 f_y h_u)/t_ax

with s_ax the axle's share of the sprung weight (l_r/L front) and q_ax its share of the roll stiffness.

Tyres (normalised combined-slip magic formula, after Pacejka, *Tire and Vehicle Dynamics*, 3rd ed., 2012,
§4.3.2 eq. 4.E1 with the "similarity" combination of §4.3.2/§3.3)::

    κ = (ω R − v_l)/max(|v_l|, v_low),   tan α = −v_t/max(|v_l|, v_low)
    λ_x = K_x κ/(μ F_z),   λ_y = K_y tan α/(μ F_z),   λ = √(λ_x² + λ_y²)
    f(λ) = sin(C atan(Bλ − E(Bλ − atan Bλ))),   B = 1/C   (slope 1 at the origin: linear range F = K·slip)
    F_x = μ F_z f(λ) λ_x/λ,   F_y = μ F_z f(λ) λ_y/λ       (|F| ≤ μ F_z: traction and braking are μ-limited)
    K_x = c_κ F_z,   K_y = p_Ky1 F_z0 sin(2 atan(F_z/(p_Ky2 F_z0)))   (Pacejka eq. 4.E25),
    μ = μ_road μ_0 (1 + p_Dy2 (F_z − F_z0)/F_z0)                          (Pacejka eq. 4.E23, load sensitivity)

Aligning moment of the front axle about the steering axes: M = −Σ_front (t_p(λ) + t_m) F_y with the brush-model
pneumatic trail t_p = t_0 (1 − s)³/(1 − s + s²/3), s = min(λ/3, 1) (Pacejka eq. 3.40: full sliding at λ = 3)
and the mechanical (caster) trail t_m. Sign: positive = counter-clockwise seen from above (steers to the
left), so it is negative (restoring) in a left turn.

Powertrain (front-wheel drive): engine map T(throttle, rpm) (bilinear table) with an idle PI governor, stall below
``stall_rpm`` and a soft rev limiter; dry friction clutch, capacity T_cap(pedal); gearbox 5 + R, final drive, open
differential (equal torque to both front wheels); brakes from the pedal with a front/rear split and an optional
ideal ABS (brake torque capped at ``abs_utilisation``·μ F_z R above ``abs_min_speed``).

Integration (fixed step, default dt = 1 ms), one step:

1. wheel loads and tyre forces at the current state;
2. engine + wheels: **linearly implicit Euler** in the spin speeds (the tyre force is linearised in ω, dF_x/dω ≥ 0,
   so the stiff wheel-slip mode at low speed is stable), with **exact stick-slip** (Karnopp 1985, "Computer
   simulation of stick-slip friction in mechanical dynamic systems", J. Dyn. Sys. Meas. Control 107) for the
   brakes, the stopped engine's friction and the clutch: a friction element holds its two sides at the same
   speed when the torque needed to do so is within its capacity, otherwise it transmits ±capacity. The clutch
   torque is the root of the (monotone, piecewise-linear) slip-speed-after-the-step function; there is no
   regularisation speed, hence no creep with the brake held and no chatter at lock-up;
3. body velocities (explicit Euler with the tyre forces at the new wheel speeds — F_x linearised in ω like the
   wheels see it, clipped to ±μ F_z so a wheel that stops within the step cannot give a force spike), then
   sprung-mass rates and positions (semi-implicit Euler: positions from the new velocities).

The body's tyre coupling stays explicit: with v_low = 0.5 m/s its fastest mode is ≈ 470 s⁻¹, dt·λ ≈ 0.5 < 1, so
it decays monotonically (no jitter at standstill).

Driver's head (vestibule) at ``head`` = (x, y, z) from the CG in the sprung body's axes. Outputs in those axes::

    f_head = R_x(φ)ᵀ R_y(θ)ᵀ (a_x + g sin γ, a_y, g cos γ) + α × r + ω × (ω × r)
    ω_head = (φ̇ − ψ̇ sin θ, θ̇ cos φ + ψ̇ cos θ sin φ, −θ̇ sin φ + ψ̇ cos θ cos φ)     (ZYX Euler-rate kinematics)

with α ≈ (φ̈, θ̈, ψ̈). At rest on level ground f_head = (0, 0, g); in a steady acceleration a the nose rises
(θ < 0) and f_x = a cos θ − g sin θ ≈ a + g|θ| (the "pitch correction": the accelerometer also sees gravity).

Automatic mode (documented simplification): an automated manual gearbox — the clutch pedal input is ignored, the
clutch capacity follows the engine speed (0 at ``auto_engage_rpm``, full at ``auto_full_rpm``, like a centrifugal
launch clutch: no creep at idle), shifts are instantaneous ratio changes (the clutch slips at capacity until the
speeds match) chosen by an rpm schedule that rises linearly with throttle, with a minimum interval between shifts.
There is no torque multiplication (no torque converter).

Engine start: a stalled engine cranks with ``starter_torque`` while ``Controls.start`` is held and (manual) the
clutch pedal is down (≥ 0.9) or the gear is neutral; it runs once it reaches ``start_rpm``. With
``auto_restart`` it also cranks without the button when (manual) the clutch pedal is fully down, or (automatic)
always. Known limitation: the body's tyre coupling is viscous below v_low, so on a grade a braked car creeps at
≈ m g sin γ v_low/ΣK_x (≈ 1 mm/s per % of grade); on level ground it does not move.

Implementation: the step is compiled (services/common/jit.py). Each part is a kernel on float64 vectors — the
parameters flattened once per VehicleParams, the state as CarState's fields in order — behind its typed Python
wrapper (:func:`gearing`, :func:`tyres`, ...), and :func:`advance` runs n steps with the controls held in one call
(the vehicle service's 4 steps per message). The kernels give the numbers of their Python source bit for bit
(tests/vehicle/test_kernels.py); where numba's arithmetic is not CPython's they carry CPython's own: math.hypot
(libm's differs in ≈ 1 case in 1000), x ** 2 (LLVM makes pow(x, 2.0) x·x) and math.remainder (absent in numba).
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from services.common.jit import kernel, per_object
from services.common.physics import G  # [m/s²] standard gravity
from services.vehicle.params import (
    AeroParams,
    BodyParams,
    BrakeParams,
    ClutchParams,
    EngineParams,
    GearboxParams,
    RoadParams,
    SteeringParams,
    TireParams,
    VehicleParams,
    load_vehicle_params,
)

__all__ = [
    "CLUTCH_STATES",
    "OUTPUT_COLUMNS",
    "AeroParams",
    "BodyParams",
    "BrakeParams",
    "CarState",
    "ClutchParams",
    "Controls",
    "EngineParams",
    "G",
    "GearboxParams",
    "Outputs",
    "RoadParams",
    "SteeringParams",
    "TireParams",
    "VehicleParams",
    "advance",
    "clutch_capacity",
    "engine_torque",
    "initial_state",
    "load_vehicle_params",
    "outputs_row",
    "run",
    "static_wheel_loads",
    "step",
    "suitable_gear",
    "tire_forces",
]

RPM = 30.0 / math.pi  # [rpm per rad/s]
CLUTCH_STATES = ("open", "slipping", "locked")  # index = the clutch column of run's output


# --- inputs, state, outputs ------------------------------------------------------------------------------------


class Controls(NamedTuple):
    throttle: float  # [-] 0–1
    brake: float  # [-] 0–1
    clutch: float  # [-] 0 released (engaged) … 1 fully down (open)
    gear: int  # −1 reverse, 0 neutral, 1..5 (automatic: ≥ 1 = drive)
    steer: float  # [rad] steering-wheel angle, positive left
    start: bool = False  # start button (cranks a stalled engine)


class CarState(NamedTuple):
    t: float  # [s] simulation time
    x: float  # [m] CG, world
    y: float  # [m]
    z_road: float  # [m] road elevation under the CG (grows on a grade)
    yaw: float  # [rad] heading, unwrapped
    vx: float  # [m/s] vehicle frame (along the road)
    vy: float  # [m/s]
    yaw_rate: float  # [rad/s]
    roll: float  # [rad] sprung mass, right side down +
    roll_rate: float  # [rad/s]
    pitch: float  # [rad] sprung mass relative to the road, nose down +
    pitch_rate: float  # [rad/s]
    wheel_speeds: tuple[float, float, float, float]  # [rad/s] FL, FR, RL, RR
    engine_speed: float  # [rad/s]
    stalled: bool  # engine not running
    clutch_locked: bool  # clutch sides turning together (always False when open)
    clutch_torque: float  # [N m] transmitted by the clutch in the last step (engine → gearbox positive)
    gear: int  # engaged gear (−1, 0, 1..5)
    auto_gear: int  # automatic mode: the drive gear the schedule selected (1..5)
    shift_timer: float  # [s] automatic: time left before another shift is allowed
    governor: float  # [-] idle-governor integrator (throttle)
    ax: float  # [m/s²] last CG acceleration, vehicle frame (for the load transfer)
    ay: float  # [m/s²]


class Outputs(NamedTuple):
    x: float
    y: float
    z: float
    yaw: float  # [rad] wrapped to [−π, π]
    pitch: float  # [rad] sprung-mass pitch relative to the horizontal (suspension pitch − grade), nose down +
    roll: float
    vx: float
    vy: float
    yaw_rate: float
    pitch_rate: float
    roll_rate: float
    ax: float
    ay: float
    speed: float  # [m/s] |(vx, vy)|
    head_specific_force: tuple[float, float, float]
    head_angular_velocity: tuple[float, float, float]
    engine_rpm: float
    gear: int
    clutch_state: str  # 'open' (no capacity), 'slipping', 'locked' (in neutral with capacity: 'locked')
    stalled: bool
    wheel_speeds: tuple[float, float, float, float]
    aligning_torque: float
    steer: float
    road_wheel_angle: float


OUTPUT_COLUMNS: tuple[str, ...] = (
    "x", "y", "yaw", "speed", "ax", "ay", "rpm", "gear",
    "z", "pitch", "roll", "vx", "vy", "yaw_rate", "pitch_rate", "roll_rate",
    "head_fx", "head_fy", "head_fz", "head_wx", "head_wy", "head_wz",
    "clutch", "stalled", "wheel_fl", "wheel_fr", "wheel_rl", "wheel_rr",
    "aligning_torque", "steer", "road_wheel_angle",
)
"""Columns of :func:`run`'s output (the CLI writes them after a leading ``t``). ``rpm`` = engine_rpm;
``clutch`` = index into CLUTCH_STATES (0 open, 1 slipping, 2 locked); ``stalled`` 0/1; head_* = head specific
force [m/s²] and angular velocity [rad/s] (x, y, z of the sprung body); wheel_* [rad/s]."""


def outputs_row(o: Outputs) -> tuple[float, ...]:
    """The flat row of :data:`OUTPUT_COLUMNS` for one step's outputs."""
    f = o.head_specific_force
    w = o.head_angular_velocity
    ws = o.wheel_speeds
    return (o.x, o.y, o.yaw, o.speed, o.ax, o.ay, o.engine_rpm, float(o.gear),
            o.z, o.pitch, o.roll, o.vx, o.vy, o.yaw_rate, o.pitch_rate, o.roll_rate,
            f[0], f[1], f[2], w[0], w[1], w[2],
            float(CLUTCH_STATES.index(o.clutch_state)), float(o.stalled), ws[0], ws[1], ws[2], ws[3],
            o.aligning_torque, o.steer, o.road_wheel_angle)


# --- the kernels' vectors --------------------------------------------------------------------------------------
# The step is compiled (services/common/jit.py): its kernels read the parameters from one float64 vector built
# once per VehicleParams (cached with _Derived), the state from a float64 vector of the CarState fields in order
# (wheel_speeds as 4 entries, bools and ints as 0/1 and whole numbers) and write the outputs in OUTPUT_COLUMNS'
# order. Each part keeps its typed Python wrapper below (gearing, engine_drive, wheel_loads, ...).

# tyre block, first in the vehicle's vector: the one-tyre kernel reads it there or in a tyre's own vector
# (tire_forces). T_TWO, T_THREE are the exponents of (lx/λ)² and (1 − s)³ as data: LLVM turns pow(x, 2.0) with a
# constant 2.0 into x·x, which differs from the C library's pow (CPython's x ** 2) in about 1 case in 1000.
(T_RADIUS, T_INERTIA, T_FZ0, T_MU0, T_MU_LOAD, T_SLIP, T_CORNER, T_CORNER_LOAD, T_SHAPE, T_CURVATURE, T_TRAIL,
 T_MECH_TRAIL, T_LOW_SPEED, T_TWO, T_THREE, _NT) = range(16)
# vehicle: derived constants (_Derived), then the parameters of the step in the order of VehicleParams
(K_M, K_MS, K_MU, K_LR, K_L, K_HS, K_HPHI, K_HU, K_SIN_G, K_COS_G, K_AERO, K_INV_ETA, K_N_GEARS, K_RATIOS_AT,
 K_CLUTCH_AT,
 K_PITCH_K, K_PITCH_C, K_LF, K_ROLL_K, K_ROLL_C, K_H_RC, K_ROLL_FRONT, K_TRACK_F, K_TRACK_R, K_IZZ, K_IYY, K_IXX,
 K_CRR, K_V_RR, K_MU_ROAD, K_GRADE,
 K_E_INERTIA, K_IDLE, K_STALL, K_START, K_STARTER, K_AUTO_RESTART, K_REV_LIMIT, K_REV_BAND, K_GOV_KP, K_GOV_KI,
 K_GOV_MAX,
 K_AUTO_ENGAGE, K_AUTO_FULL,
 K_ETA, K_UP_MIN, K_UP_MAX, K_DN_MIN, K_DN_MAX, K_SHIFT_INTERVAL,
 K_BRAKE_MAX, K_BRAKE_FRONT, K_ABS, K_ABS_UTIL, K_ABS_MIN,
 K_STEER_RATIO, K_MAX_RWA, K_WX) = range(_NT, _NT + 58)
K_WY = K_WX + 4  # wheel positions from the CG, FL FR RL RR
K_HEAD = K_WY + 4  # x, y, z
K_ENGINE_MAP = K_HEAD + 3  # the engine map's block (_engine_block), then the clutch's and the ratios (offsets above)

# state: CarState's fields in order
(S_T, S_X, S_Y, S_Z_ROAD, S_YAW, S_VX, S_VY, S_YAW_RATE, S_ROLL, S_ROLL_RATE, S_PITCH, S_PITCH_RATE, S_WHEELS) = (
    range(13))
(S_ENGINE, S_STALLED, S_LOCKED, S_CLUTCH_TORQUE, S_GEAR, S_AUTO_GEAR, S_SHIFT_TIMER, S_GOVERNOR, S_AX, S_AY,
 N_STATE) = range(S_WHEELS + 4, S_WHEELS + 15)
assert len(CarState._fields) + 3 == N_STATE  # wheel_speeds: 4 entries

# outputs: OUTPUT_COLUMNS
(O_X, O_Y, O_YAW, O_SPEED, O_AX, O_AY, O_RPM, O_GEAR, O_Z, O_PITCH, O_ROLL, O_VX, O_VY, O_YAW_RATE, O_PITCH_RATE,
 O_ROLL_RATE, O_HEAD_F) = range(17)
O_HEAD_W = O_HEAD_F + 3
(O_CLUTCH, O_STALLED, O_WHEELS) = range(O_HEAD_W + 3, O_HEAD_W + 6)
(O_ALIGNING, O_STEER, O_ROAD_WHEEL_ANGLE, N_OUT) = range(O_WHEELS + 4, O_WHEELS + 8)
assert len(OUTPUT_COLUMNS) == N_OUT

# the tyres' forces of a step (TyreForces' fields in order)
Y_FX, Y_FY, Y_FMAX, Y_JACOBIAN = 0, 4, 8, 12
Y_TRAIL = 16  # front only
Y_BRAKE_CAP = 18
Y_COS_DELTA, Y_SIN_DELTA, N_TYRE = 22, 23, 24

# --- derived constants (cached per parameter object) -----------------------------------------------------------


class _Derived(NamedTuple):
    m: float
    ms: float
    mu_: float
    lr: float
    L: float
    hs: float
    hphi: float
    hu: float
    wx: tuple[float, float, float, float]  # wheel positions from the CG
    wy: tuple[float, float, float, float]
    sin_g: float
    cos_g: float
    k_aero: float  # ½ ρ c_d A
    ratios: tuple[float, ...]  # overall signed ratio by gear index + 1 (index 0 = reverse, 1 = neutral)
    n_gears: int
    inv_eta: float
    k: NDArray[np.float64]  # the kernels' parameter vector (K_*, T_* above)


def _tire_block(t: TireParams) -> NDArray[np.float64]:
    return np.array([t.radius, t.wheel_inertia, t.fz0, t.mu0, t.mu_load, t.slip_stiffness, t.cornering_stiffness,
                     t.cornering_stiffness_load, t.shape, t.curvature, t.trail, t.mechanical_trail, t.low_speed,
                     2.0, 3.0], dtype=np.float64)


def _engine_block(e: EngineParams) -> NDArray[np.float64]:
    """[n_throttle, n_rpm, throttle points, rpm points, torque map by rows]."""
    return np.array([len(e.throttle_points), len(e.rpm_points), *e.throttle_points, *e.rpm_points,
                     *itertools.chain.from_iterable(e.torque_map)], dtype=np.float64)


def _clutch_block(c: ClutchParams) -> NDArray[np.float64]:
    """[max_torque, n, pedal points, capacity shares]."""
    return np.array([c.max_torque, len(c.pedal_points), *c.pedal_points, *c.capacity], dtype=np.float64)


def _build_derived(p: VehicleParams) -> _Derived:
    b = p.body
    gb = p.gearbox
    ratios = (-gb.reverse * gb.final_drive, 0.0, *(r * gb.final_drive for r in gb.ratios))
    d = _Derived(
        m=b.mass, ms=b.mass - b.unsprung_mass, mu_=b.unsprung_mass, lr=b.wheelbase - b.lf, L=b.wheelbase,
        hs=b.h_sprung, hphi=b.h_sprung - b.h_roll_centre, hu=p.tire.radius,
        wx=(b.lf, b.lf, b.lf - b.wheelbase, b.lf - b.wheelbase),
        wy=(0.5 * b.track_front, -0.5 * b.track_front, 0.5 * b.track_rear, -0.5 * b.track_rear),
        sin_g=math.sin(p.road.grade), cos_g=math.cos(p.road.grade),
        k_aero=0.5 * p.aero.air_density * p.aero.drag_coefficient * p.aero.frontal_area,
        ratios=ratios, n_gears=len(gb.ratios), inv_eta=1.0 / gb.efficiency, k=np.empty(0),
    )
    engine = _engine_block(p.engine)
    clutch = _clutch_block(p.clutch)
    clutch_at = K_ENGINE_MAP + len(engine)
    e, c, a, r, st = p.engine, p.clutch, p.aero, p.brakes, p.steering
    fixed = [
        d.m, d.ms, d.mu_, d.lr, d.L, d.hs, d.hphi, d.hu, d.sin_g, d.cos_g, d.k_aero, d.inv_eta, d.n_gears,
        clutch_at + len(clutch), clutch_at,
        b.pitch_stiffness, b.pitch_damping, b.lf, b.roll_stiffness, b.roll_damping, b.h_roll_centre,
        b.roll_stiffness_front, b.track_front, b.track_rear, b.izz, b.iyy, b.ixx,
        a.rolling_resistance, a.rolling_resistance_speed, p.road.mu, p.road.grade,
        e.inertia, e.idle_rpm, e.stall_rpm, e.start_rpm, e.starter_torque, e.auto_restart, e.rev_limit_rpm,
        e.rev_limit_band, e.governor_kp, e.governor_ki, e.governor_max,
        c.auto_engage_rpm, c.auto_full_rpm,
        gb.efficiency, gb.upshift_rpm_min, gb.upshift_rpm_max, gb.downshift_rpm_min, gb.downshift_rpm_max,
        gb.min_shift_interval,
        r.max_torque, r.front_share, r.abs, r.abs_utilisation, r.abs_min_speed,
        st.ratio, st.max_road_wheel_angle, *d.wx, *d.wy, *b.head,
    ]
    assert len(fixed) == K_ENGINE_MAP - _NT
    k = np.concatenate([_tire_block(p.tire), np.array(fixed, dtype=np.float64), engine, clutch,
                        np.array(ratios, dtype=np.float64)])
    return d._replace(k=k)


def _derived(p: VehicleParams) -> _Derived:
    return per_object(p, _build_derived)


# --- CPython's arithmetic where libm's or LLVM's differs -------------------------------------------------------


@kernel("float64(float64, float64)")
def _hypot(x: float, y: float) -> float:
    """CPython 3.11's ``math.hypot(x, y)`` (Modules/mathmodule.c vector_norm: scaling, Veltkamp split, compensated
    sum, one correction of the square root); libm's hypot differs from it in about 1 case in 1000."""
    x = abs(x)
    y = abs(y)
    mx = y if y > x else x
    if math.isinf(x) or math.isinf(y):
        return math.inf
    if math.isnan(x) or math.isnan(y):
        return math.nan
    if mx == 0.0:
        return mx
    t27 = 134217729.0  # 2**27 + 1
    max_e = math.frexp(mx)[1]
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    frac3 = 0.0
    if max_e >= -1023:
        scale = math.ldexp(1.0, -max_e)
        for v in (x, y):
            v *= scale
            t = v * t27
            hi = t - (t - v)
            lo = v - hi
            v = hi * hi
            old = csum
            csum += v
            frac1 += (old - csum) + v
            v = 2.0 * hi * lo
            old = csum
            csum += v
            frac2 += (old - csum) + v
            frac3 += lo * lo
        h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
        t = h * t27
        hi = t - (t - h)
        lo = h - hi
        v = -hi * hi
        old = csum
        csum += v
        frac1 += (old - csum) + v
        v = -2.0 * hi * lo
        old = csum
        csum += v
        frac2 += (old - csum) + v
        v = -lo * lo
        old = csum
        csum += v
        frac3 += (old - csum) + v
        v = csum - 1.0 + (frac1 + frac2 + frac3)
        return (h + v / (2.0 * h)) / scale
    for v in (x, y):  # subnormal maximum: divide by it instead of scaling
        v /= mx
        v = v * v
        old = csum
        csum += v
        frac1 += (old - csum) + v
    return mx * math.sqrt(csum - 1.0 + frac1)


@kernel("float64(float64, float64)")
def _remainder(x: float, y: float) -> float:
    """CPython's ``math.remainder`` (m_remainder) for finite x and y ≠ 0 (NaN otherwise), which numba lacks."""
    if not (math.isfinite(x) and math.isfinite(y)) or y == 0.0:
        return math.nan
    absx = abs(x)
    absy = abs(y)
    m = absx % absy  # = fmod for operands >= 0 (numba has no math.fmod)
    c = absy - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:  # half way: the even multiple
        r = m - 2.0 * ((0.5 * (absx - m)) % absy)
    return math.copysign(1.0, x) * r


# --- component models ------------------------------------------------------------------------------------------


@kernel("int64(float64[::1], int64, int64, float64)")
def _bisect_right(k: NDArray[np.float64], at: int, n: int, x: float) -> int:
    """``bisect.bisect_right`` on the n sorted values k[at:at + n]."""
    lo = 0
    hi = n
    while lo < hi:
        mid = (lo + hi) // 2
        if x < k[at + mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@kernel("float64(float64[::1], int64, float64, float64)")
def _engine_torque(k: NDArray[np.float64], at: int, throttle: float, rpm: float) -> float:
    """Net engine torque from the map block k[at:] (:func:`_engine_block`), bilinear, clamped at the edges."""
    nt = int(k[at])
    nr = int(k[at + 1])
    tp = at + 2
    rp = tp + nt
    th = min(max(throttle, 0.0), 1.0)
    i = min(max(_bisect_right(k, tp, nt, th) - 1, 0), nt - 2)
    u = (th - k[tp + i]) / (k[tp + i + 1] - k[tp + i])
    n = min(max(rpm, k[rp]), k[rp + nr - 1])
    j = min(max(_bisect_right(k, rp, nr, n) - 1, 0), nr - 2)
    v = (n - k[rp + j]) / (k[rp + j + 1] - k[rp + j])
    r0 = rp + nr + i * nr
    r1 = r0 + nr
    a = k[r0 + j] + (k[r0 + j + 1] - k[r0 + j]) * v
    c = k[r1 + j] + (k[r1 + j + 1] - k[r1 + j]) * v
    return float(a + (c - a) * u)


@kernel("float64(float64[::1], int64, float64)")
def _clutch_capacity(k: NDArray[np.float64], at: int, pedal: float) -> float:
    """Clutch capacity from the block k[at:] (:func:`_clutch_block`): max torque × the share interpolated."""
    n = int(k[at + 1])
    xs = at + 2
    ys = xs + n
    if pedal <= k[xs]:
        share = k[ys]
    elif pedal >= k[xs + n - 1]:
        share = k[ys + n - 1]
    else:
        i = _bisect_right(k, xs, n, pedal) - 1
        x0 = k[xs + i]
        share = k[ys + i] + (k[ys + i + 1] - k[ys + i]) * (pedal - x0) / (k[xs + i + 1] - x0)
    return float(k[at] * share)


def engine_torque(e: EngineParams, throttle: float, rpm: float) -> float:
    """Net engine torque [N m] from the map, bilinear in (throttle, rpm), clamped at the table edges."""
    return float(_engine_torque(per_object(e, _engine_block), 0, float(throttle), float(rpm)))


def clutch_capacity(c: ClutchParams, pedal: float) -> float:
    """Torque capacity [N m] of the clutch at a pedal travel (0 released … 1 fully down)."""
    return float(_clutch_capacity(per_object(c, _clutch_block), 0, float(pedal)))


def static_wheel_loads(p: VehicleParams) -> tuple[float, float]:
    """(front, rear) static load per wheel [N] on the level."""
    b = p.body
    w = b.mass * G
    lr = b.wheelbase - b.lf
    return 0.5 * w * lr / b.wheelbase, 0.5 * w * b.lf / b.wheelbase


@kernel("UniTuple(float64, 5)(float64[::1], float64, float64, float64, float64, float64)")
def _tire(k: NDArray[np.float64], mu_road: float, fz: float, v_long: float, v_lat: float, omega: float
          ) -> tuple[float, float, float, float, float]:
    """:func:`tire_forces` with the tyre's parameters in k[:_NT] (T_*)."""
    if fz <= 0.0:
        return 0.0, 0.0, 0.0, 0.0, 0.0
    fz0 = k[T_FZ0]
    mu = mu_road * k[T_MU0] * max(1.0 + k[T_MU_LOAD] * (fz - fz0) / fz0, 0.1)
    kx = k[T_SLIP] * fz
    ky = k[T_CORNER] * fz0 * math.sin(2.0 * math.atan(fz / (k[T_CORNER_LOAD] * fz0)))
    vden = max(abs(v_long), k[T_LOW_SPEED])
    r = k[T_RADIUS]
    kappa = (omega * r - v_long) / vden
    tan_a = -v_lat / vden
    mfz = mu * fz
    if mfz == 0.0:          # a load so small (subnormal) that μ·F_z underflows: no load
        return 0.0, 0.0, 0.0, 0.0, 0.0
    lx = kx * kappa / mfz
    ly = ky * tan_a / mfz
    lam = _hypot(lx, ly)
    if lam < 1e-9:
        return kx * kappa, ky * tan_a, kx * r / vden, k[T_TRAIL], mu
    c = k[T_SHAPE]
    e = k[T_CURVATURE]
    bb = 1.0 / c
    bl = bb * lam
    ph = bl - e * (bl - math.atan(bl))
    at = c * math.atan(ph)
    f = math.sin(at)
    df = math.cos(at) * c / (1.0 + ph * ph) * (bb - e * (bb - bb / (1.0 + bl * bl)))
    g = f / lam
    cx2 = (lx / lam) ** k[T_TWO]
    dfx = mfz * (max(df, 0.0) * cx2 + g * (1.0 - cx2))  # ∂F_x/∂λ_x, the falling branch past the peak left out
    s = lam / 3.0
    tp = k[T_TRAIL] * (1.0 - s) ** k[T_THREE] / (1.0 - s + s * s / 3.0) if s < 1.0 else 0.0
    return mfz * g * lx, mfz * g * ly, dfx * kx / mfz * r / vden, tp, mu


def tire_forces(t: TireParams, mu_road: float, fz: float, v_long: float, v_lat: float, omega: float
                ) -> tuple[float, float, float, float, float]:
    """(F_x, F_y, dF_x/dω ≥ 0, pneumatic trail, μ) of one tyre, wheel frame (see the module docstring)."""
    f = _tire(per_object(t, _tire_block), float(mu_road), float(fz), float(v_long), float(v_lat), float(omega))
    return float(f[0]), float(f[1]), float(f[2]), float(f[3]), float(f[4])


@kernel("float64(float64, float64, float64)")
def _stick(q: float, m: float, cap: float) -> float:
    """Speed after one implicit step of m·ω' = q (m = I/dt, q = m ω + torques) with Coulomb friction of capacity cap.

    Karnopp: held at 0 when |q| ≤ cap (the friction can stop it within the step), otherwise slides.
    """
    if q > cap:
        return (q - cap) / m
    if q < -cap:
        return (q + cap) / m
    return 0.0


def suitable_gear(p: VehicleParams, speed: float) -> int:
    """The highest forward gear with the engine at ≥ 1500 rpm at this speed; 1 if none but 1st ≥ idle, else 0."""
    gb = p.gearbox
    w = abs(speed) / p.tire.radius
    for g in range(len(gb.ratios), 0, -1):
        if w * gb.ratios[g - 1] * gb.final_drive * RPM >= 1500.0:
            return g
    return 1 if w * gb.ratios[0] * gb.final_drive * RPM >= p.engine.idle_rpm else 0


def initial_state(p: VehicleParams, *, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, speed: float = 0.0,
                  gear: int | None = None, automatic: bool = False, engine_running: bool = True) -> CarState:
    """At rest (engine idling, neutral) or rolling straight at ``speed`` in a suitable gear, clutch locked."""
    d = _derived(p)
    w = speed / p.tire.radius
    g = suitable_gear(p, speed) if gear is None else max(-1, min(int(gear), d.n_gears))
    rolling = g != 0 and speed != 0.0
    we = abs(d.ratios[g + 1] * w) if rolling else (p.engine.idle_rpm / RPM if engine_running else 0.0)
    return CarState(
        t=0.0, x=x, y=y, z_road=0.0, yaw=yaw, vx=speed, vy=0.0, yaw_rate=0.0, roll=0.0, roll_rate=0.0, pitch=0.0,
        pitch_rate=0.0, wheel_speeds=(w, w, w, w), engine_speed=we, stalled=not engine_running,
        clutch_locked=rolling, clutch_torque=0.0, gear=g, auto_gear=max(g, 1), shift_timer=0.0,
        governor=0.0, ax=0.0, ay=0.0,
    )


# --- the step --------------------------------------------------------------------------------------------------


class Gearing(NamedTuple):
    """The gear engaged and the clutch's torque capacity this step (powertrain)."""

    gear: int
    auto_gear: int
    shift_timer: float
    capacity: float  # [N·m] clutch torque capacity
    ratio: float  # [-] overall ratio of the gear (0 in neutral)


class EngineDrive(NamedTuple):
    """The engine's torque this step: combustion with the idle governor, or the starter (powertrain)."""

    torque: float  # [N·m]
    governor: float  # integral state of the idle governor
    friction_capacity: float  # [N·m] drag of a stalled engine (Karnopp stick)
    cranking: bool


class TyreForces(NamedTuple):
    """Tyre forces at the current state, per wheel FL, FR, RL, RR (tyres)."""

    fx: list[float]
    fy: list[float]
    fmax: list[float]  # [N] μ F_z
    jacobian: list[float]  # ∂F_x/∂ω
    trail: list[float]  # pneumatic trail of the front tyres [m]
    brake_capacity: list[float]  # [N·m]
    cos_delta: float
    sin_delta: float


def _state_vector(s: CarState) -> NDArray[np.float64]:
    return np.array((*s[:S_WHEELS], *s.wheel_speeds, *s[S_WHEELS + 1:]), dtype=np.float64)


def _car_state(x: NDArray[np.float64]) -> CarState:
    v = x.tolist()
    return CarState(v[S_T], v[S_X], v[S_Y], v[S_Z_ROAD], v[S_YAW], v[S_VX], v[S_VY], v[S_YAW_RATE], v[S_ROLL],
                    v[S_ROLL_RATE], v[S_PITCH], v[S_PITCH_RATE],
                    (v[S_WHEELS], v[S_WHEELS + 1], v[S_WHEELS + 2], v[S_WHEELS + 3]), v[S_ENGINE],
                    v[S_STALLED] != 0.0, v[S_LOCKED] != 0.0, v[S_CLUTCH_TORQUE], int(v[S_GEAR]),
                    int(v[S_AUTO_GEAR]), v[S_SHIFT_TIMER], v[S_GOVERNOR], v[S_AX], v[S_AY])


def _outputs(row: NDArray[np.float64]) -> Outputs:
    o = row.tolist()
    return Outputs(  # positional (Outputs' fields in order): half the time of keywords
        o[O_X], o[O_Y], o[O_Z], o[O_YAW], o[O_PITCH], o[O_ROLL], o[O_VX], o[O_VY], o[O_YAW_RATE], o[O_PITCH_RATE],
        o[O_ROLL_RATE], o[O_AX], o[O_AY], o[O_SPEED], (o[O_HEAD_F], o[O_HEAD_F + 1], o[O_HEAD_F + 2]),
        (o[O_HEAD_W], o[O_HEAD_W + 1], o[O_HEAD_W + 2]), o[O_RPM], int(o[O_GEAR]), CLUTCH_STATES[int(o[O_CLUTCH])],
        o[O_STALLED] != 0.0, (o[O_WHEELS], o[O_WHEELS + 1], o[O_WHEELS + 2], o[O_WHEELS + 3]), o[O_ALIGNING],
        o[O_STEER], o[O_ROAD_WHEEL_ANGLE],
    )


def _tyre_vector(ty: TyreForces) -> NDArray[np.float64]:
    return np.array((*ty.fx, *ty.fy, *ty.fmax, *ty.jacobian, *ty.trail, *ty.brake_capacity, ty.cos_delta,
                     ty.sin_delta), dtype=np.float64)


@kernel("UniTuple(float64, 5)(float64[::1], float64[::1], float64, float64, float64, float64, boolean)")
def _gearing(x: NDArray[np.float64], k: NDArray[np.float64], thr: float, clu: float, sel: float, dt: float,
             automatic: bool) -> tuple[float, float, float, float, float]:
    """:func:`gearing`: (gear, auto_gear, shift_timer, capacity, ratio)."""
    rpm = x[S_ENGINE] * RPM
    w0, w1 = x[S_WHEELS], x[S_WHEELS + 1]
    wm = 0.5 * (w0 + w1)
    ra = int(k[K_RATIOS_AT]) + 1  # k[ra + g]: overall ratio of gear g
    n_gears = k[K_N_GEARS]
    auto_gear = x[S_AUTO_GEAR]
    shift_timer = max(x[S_SHIFT_TIMER] - dt, 0.0)
    if automatic:
        if sel >= 1:
            n_wheel = abs(k[ra + int(auto_gear)] * wm) * RPM
            n_up = k[K_UP_MIN] + (k[K_UP_MAX] - k[K_UP_MIN]) * thr
            n_dn = k[K_DN_MIN] + (k[K_DN_MAX] - k[K_DN_MIN]) * thr
            if shift_timer <= 0.0:
                if n_wheel > n_up and auto_gear < n_gears:
                    auto_gear += 1.0
                    shift_timer = k[K_SHIFT_INTERVAL]
                elif (n_wheel < n_dn and auto_gear > 1
                      and n_wheel * k[ra + int(auto_gear) - 1] / k[ra + int(auto_gear)] < n_up):  # never over-rev
                    auto_gear -= 1.0
                    shift_timer = k[K_SHIFT_INTERVAL]
            gear = auto_gear
        else:
            gear = sel
            auto_gear = 1.0
        cap = k[int(k[K_CLUTCH_AT])] * min(max((rpm - k[K_AUTO_ENGAGE]) / (k[K_AUTO_FULL] - k[K_AUTO_ENGAGE]), 0.0),
                                           1.0) if gear != 0 else 0.0
    else:
        gear = sel
        cap = _clutch_capacity(k, int(k[K_CLUTCH_AT]), clu)
    return gear, auto_gear, shift_timer, cap, k[ra + int(gear)]


def gearing(s: CarState, p: VehicleParams, d: _Derived, thr: float, clu: float, sel: int, dt: float,
            automatic: bool) -> Gearing:
    """Powertrain: the automatic's shift schedule (or the driver's gear) and the clutch capacity."""
    g = _gearing(_state_vector(s), d.k, float(thr), float(clu), float(sel), float(dt), bool(automatic))
    return Gearing(int(g[0]), int(g[1]), float(g[2]), float(g[3]), float(g[4]))


@kernel("UniTuple(float64, 4)(float64[::1], float64[::1], float64, float64, float64, boolean, float64, boolean)")
def _engine_drive(x: NDArray[np.float64], k: NDArray[np.float64], thr: float, clu: float, gear: float, start: bool,
                  dt: float, automatic: bool) -> tuple[float, float, float, float]:
    """:func:`engine_drive`: (torque, governor, friction capacity, cranking 0/1)."""
    rpm = x[S_ENGINE] * RPM
    gov_i = x[S_GOVERNOR]
    fric_cap = 0.0
    cranking = False
    if x[S_STALLED] == 0.0:
        err = k[K_IDLE] - rpm
        gov_i = min(max(gov_i + k[K_GOV_KI] * err * dt, 0.0), k[K_GOV_MAX])
        gov = min(max(k[K_GOV_KP] * err + gov_i, 0.0), k[K_GOV_MAX])
        th_eff = max(thr, gov) * min(max((k[K_REV_LIMIT] - rpm) / k[K_REV_BAND], 0.0), 1.0)
        t_eng = _engine_torque(k, K_ENGINE_MAP, th_eff, rpm)
    else:
        gov_i = 0.0
        auto_restart = k[K_AUTO_RESTART] != 0.0
        if automatic:
            allowed = True
            wants = start or auto_restart
        else:
            allowed = clu >= 0.9 or gear == 0
            wants = start or (auto_restart and clu >= 0.9)
        cranking = allowed and wants
        t_eng = k[K_STARTER] if cranking else 0.0
        fric_cap = -_engine_torque(k, K_ENGINE_MAP, 0.0, max(rpm, 0.0))
    return t_eng, gov_i, fric_cap, 1.0 if cranking else 0.0


def engine_drive(s: CarState, p: VehicleParams, thr: float, clu: float, gear: int, start: bool, dt: float,
                 automatic: bool) -> EngineDrive:
    """Powertrain: engine torque with the idle governor and rev limiter; a stalled engine's starter and drag."""
    e = _engine_drive(_state_vector(s), _derived(p).k, float(thr), float(clu), float(gear), bool(start), float(dt),
                      bool(automatic))
    return EngineDrive(float(e[0]), float(e[1]), float(e[2]), e[3] != 0.0)


@kernel("UniTuple(float64, 5)(float64[::1], float64[::1])")
def _wheel_loads(x: NDArray[np.float64], k: NDArray[np.float64]) -> tuple[float, float, float, float, float]:
    """:func:`wheel_loads`: (F_z FL, FR, RL, RR, normal weight)."""
    m = k[K_M]
    L = k[K_L]
    mu_ = k[K_MU]
    hu = k[K_HU]
    lf = k[K_LF]
    fxs = x[S_AX] + G * k[K_SIN_G]
    fys = x[S_AY]
    w_n = m * G * k[K_COS_G]
    dfp = (k[K_PITCH_K] * x[S_PITCH] + k[K_PITCH_C] * x[S_PITCH_RATE] - mu_ * fxs * hu) / L
    fzf = 0.5 * (w_n * k[K_LR] / L + dfp)
    fzr = 0.5 * (w_n * lf / L - dfp)
    mroll = k[K_ROLL_K] * x[S_ROLL] + k[K_ROLL_C] * x[S_ROLL_RATE]
    h_rc = k[K_H_RC]
    dlf = (k[K_LR] / L * k[K_MS] * fys * h_rc + k[K_ROLL_FRONT] * mroll + 0.5 * mu_ * fys * hu) / k[K_TRACK_F]
    dlr = (lf / L * k[K_MS] * fys * h_rc + (1.0 - k[K_ROLL_FRONT]) * mroll + 0.5 * mu_ * fys * hu) / k[K_TRACK_R]
    return max(fzf - dlf, 0.0), max(fzf + dlf, 0.0), max(fzr - dlr, 0.0), max(fzr + dlr, 0.0), w_n


def wheel_loads(s: CarState, p: VehicleParams, d: _Derived) -> tuple[tuple[float, float, float, float], float]:
    """Body: vertical wheel loads with the dynamic load transfer of the suspension states; the normal weight."""
    f = [float(v) for v in _wheel_loads(_state_vector(s), d.k)]
    return (f[0], f[1], f[2], f[3]), f[4]


@kernel("void(float64[::1], float64[::1], float64, float64, UniTuple(float64, 4), float64[::1])")
def _tyres(x: NDArray[np.float64], k: NDArray[np.float64], delta: float, brk: float,
           fz: tuple[float, float, float, float], ty: NDArray[np.float64]) -> None:
    """:func:`tyres` into ``ty`` (Y_*: TyreForces' fields in order)."""
    vx = x[S_VX]
    vy = x[S_VY]
    r = x[S_YAW_RATE]
    cd = math.cos(delta)
    sd = math.sin(delta)
    mu_road = k[K_MU_ROAD]
    tb_f = 0.5 * k[K_BRAKE_MAX] * k[K_BRAKE_FRONT] * brk
    tb_r = 0.5 * k[K_BRAKE_MAX] * (1.0 - k[K_BRAKE_FRONT]) * brk
    rad = k[T_RADIUS]
    for i in range(4):
        vwx = vx - r * k[K_WY + i]
        vwy = vy + r * k[K_WX + i]
        if i < 2:
            vl = vwx * cd + vwy * sd
            vt = -vwx * sd + vwy * cd
        else:
            vl = vwx
            vt = vwy
        fzi = fz[i]
        fxi, fyi, ji, tpi, mui = _tire(k, mu_road, fzi, vl, vt, x[S_WHEELS + i])
        ty[Y_FX + i] = fxi
        ty[Y_FY + i] = fyi
        ty[Y_FMAX + i] = mui * fzi
        ty[Y_JACOBIAN + i] = ji
        if i < 2:
            ty[Y_TRAIL + i] = tpi
        cap_b = tb_f if i < 2 else tb_r
        if k[K_ABS] != 0.0 and abs(vl) > k[K_ABS_MIN]:
            cap_b = min(cap_b, k[K_ABS_UTIL] * mui * fzi * rad)
        ty[Y_BRAKE_CAP + i] = cap_b
    ty[Y_COS_DELTA] = cd
    ty[Y_SIN_DELTA] = sd


def tyres(s: CarState, p: VehicleParams, d: _Derived, delta: float, brk: float,
          fz: tuple[float, float, float, float]) -> TyreForces:
    """Tyres: slip velocities at each contact patch, Pacejka forces, brake capacities (with ABS)."""
    ty = np.zeros(N_TYRE)
    _tyres(_state_vector(s), d.k, float(delta), float(brk), (float(fz[0]), float(fz[1]), float(fz[2]), float(fz[3])),
           ty)
    v = ty.tolist()
    return TyreForces(v[Y_FX:Y_FX + 4], v[Y_FY:Y_FY + 4], v[Y_FMAX:Y_FMAX + 4], v[Y_JACOBIAN:Y_JACOBIAN + 4],
                      v[Y_TRAIL:Y_TRAIL + 2], v[Y_BRAKE_CAP:Y_BRAKE_CAP + 4], v[Y_COS_DELTA], v[Y_SIN_DELTA])


@kernel("float64(float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, "
        "float64, float64, float64)")
def _lock_torque(t0: float, lo: float, hi: float, qe: float, me: float, fe: float,
                 q0: float, m0: float, c0: float, q1: float, m1: float, c1: float, a: float, hr: float) -> float:
    """Clutch torque in (lo, hi) that makes the slip after the step zero (slip(lo) > 0 > slip(hi)).

    slip(T) is continuous, piecewise linear and non-increasing: Newton on the current piece (exact in one step
    once on the right piece), kept inside the bracket, bisection when it would leave it.
    """
    t = min(max(t0, lo), hi)
    if t in (lo, hi):
        t = 0.5 * (lo + hi)
    for _ in range(60):
        pe = qe - t
        p0 = q0 + a * t
        p1 = q1 + a * t
        ve = (pe - fe) / me if pe > fe else ((pe + fe) / me if pe < -fe else 0.0)
        v0 = (p0 - c0) / m0 if p0 > c0 else ((p0 + c0) / m0 if p0 < -c0 else 0.0)
        v1 = (p1 - c1) / m1 if p1 > c1 else ((p1 + c1) / m1 if p1 < -c1 else 0.0)
        sl = ve - hr * (v0 + v1)
        if sl == 0.0:
            return t
        slope = ((-1.0 / me) if abs(pe) > fe else 0.0) - hr * a * (
            (1.0 / m0 if abs(p0) > c0 else 0.0) + (1.0 / m1 if abs(p1) > c1 else 0.0))
        if sl > 0.0:
            lo = t
        else:
            hi = t
        tn = t - sl / slope if slope < 0.0 else 0.5 * (lo + hi)
        if not lo < tn < hi:
            tn = 0.5 * (lo + hi)
        if abs(tn - t) <= 1e-12 * (1.0 + abs(t)) or hi - lo <= 1e-12 * (1.0 + abs(t)):
            return tn
        t = tn
    return t


@kernel("float64(float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, float64, "
        "float64)")
def _slip(tc: float, qe: float, me: float, fe: float, q0: float, m0: float, c0: float, q1: float, m1: float,
          c1: float, a: float, hr: float) -> float:
    """Clutch slip speed (engine − gearbox input) after the step with the clutch torque tc."""
    return _stick(qe - tc, me, fe) - hr * (_stick(q0 + a * tc, m0, c0) + _stick(q1 + a * tc, m1, c1))


@kernel("UniTuple(float64, 7)(float64[::1], float64[::1], float64, float64, float64, float64, float64, "
        "float64[::1])")
def _driveline(x: NDArray[np.float64], k: NDArray[np.float64], dt: float, ratio: float, cap: float, t_eng: float,
               fric_cap: float, ty: NDArray[np.float64]) -> tuple[float, float, float, float, float, float, float]:
    """:func:`driveline`: (engine speed, wheel speeds FL FR RL RR, clutch torque, locked 0/1)."""
    rad = k[T_RADIUS]
    we = x[S_ENGINE]
    iw_dt = k[T_INERTIA] / dt
    m0 = iw_dt + rad * ty[Y_JACOBIAN]
    m1 = iw_dt + rad * ty[Y_JACOBIAN + 1]
    m2 = iw_dt + rad * ty[Y_JACOBIAN + 2]
    m3 = iw_dt + rad * ty[Y_JACOBIAN + 3]
    q0 = m0 * x[S_WHEELS] - rad * ty[Y_FX]
    q1 = m1 * x[S_WHEELS + 1] - rad * ty[Y_FX + 1]
    q2 = m2 * x[S_WHEELS + 2] - rad * ty[Y_FX + 2]
    q3 = m3 * x[S_WHEELS + 3] - rad * ty[Y_FX + 3]
    c0, c1, c2, c3 = ty[Y_BRAKE_CAP], ty[Y_BRAKE_CAP + 1], ty[Y_BRAKE_CAP + 2], ty[Y_BRAKE_CAP + 3]
    me = k[K_E_INERTIA] / dt
    qe = me * we + t_eng
    t_c = 0.0
    locked = False
    a = 0.0
    if ratio != 0.0 and cap > 0.0:
        a = 0.5 * ratio * (k[K_ETA] if x[S_CLUTCH_TORQUE] >= 0.0 else k[K_INV_ETA])
        half_ratio = 0.5 * ratio
        s_hi = _slip(cap, qe, me, fric_cap, q0, m0, c0, q1, m1, c1, a, half_ratio)
        if s_hi >= 0.0:
            t_c = cap
            locked = s_hi == 0.0
        else:
            s_lo = _slip(-cap, qe, me, fric_cap, q0, m0, c0, q1, m1, c1, a, half_ratio)
            if s_lo <= 0.0:
                t_c = -cap
                locked = s_lo == 0.0
            else:
                t_c = _lock_torque(x[S_CLUTCH_TORQUE], -cap, cap, qe, me, fric_cap, q0, m0, c0, q1, m1, c1, a,
                                   half_ratio)
                locked = True
    we_n = _stick(qe - t_c, me, fric_cap)
    wd = a * t_c
    wn0 = _stick(q0 + wd, m0, c0)
    wn1 = _stick(q1 + wd, m1, c1)
    wn2 = _stick(q2, m2, c2)
    wn3 = _stick(q3, m3, c3)
    if locked:  # slip(T) = 0 to rounding: make the engine follow the gearbox exactly
        we_n = ratio * 0.5 * (wn0 + wn1)
    return we_n, wn0, wn1, wn2, wn3, t_c, 1.0 if locked else 0.0


def driveline(s: CarState, p: VehicleParams, d: _Derived, dt: float, g: Gearing, e: EngineDrive, ty: TyreForces
              ) -> tuple[float, tuple[float, float, float, float], float, bool]:
    """Powertrain: engine + wheels linearly implicit, Karnopp stick-slip for the brakes, the engine's friction and
    the clutch; returns the new engine speed, wheel speeds, clutch torque and whether the clutch is locked."""
    r = [float(v) for v in _driveline(_state_vector(s), d.k, float(dt), float(g.ratio), float(g.capacity),
                                      float(e.torque), float(e.friction_capacity), _tyre_vector(ty))]
    return r[0], (r[1], r[2], r[3], r[4]), r[5], r[6] != 0.0


class Planar(NamedTuple):
    """Body: the planar motion after the step (accelerations of this step, velocities after it)."""

    ax: float
    ay: float
    yaw_accel: float
    vx: float
    vy: float
    yaw_rate: float


class Sprung(NamedTuple):
    """Body: pitch and roll of the sprung mass (accelerations of this step, rates and angles after it)."""

    pitch_accel: float
    roll_accel: float
    pitch_rate: float
    roll_rate: float
    pitch: float
    roll: float


@kernel("UniTuple(float64, 6)(float64[::1], float64[::1], float64, float64[::1], UniTuple(float64, 4), float64)")
def _planar(x: NDArray[np.float64], k: NDArray[np.float64], dt: float, ty: NDArray[np.float64],
            wn: tuple[float, float, float, float], w_n: float) -> tuple[float, float, float, float, float, float]:
    """:func:`planar`: Planar's fields in order."""
    vx, vy, r = x[S_VX], x[S_VY], x[S_YAW_RATE]
    cd, sd = ty[Y_COS_DELTA], ty[Y_SIN_DELTA]
    sfx = 0.0
    sfy = 0.0
    mz = 0.0
    for i in range(4):
        fmax = ty[Y_FMAX + i]
        fxi = min(max(ty[Y_FX + i] + ty[Y_JACOBIAN + i] * (wn[i] - x[S_WHEELS + i]), -fmax), fmax)  # never above μ F_z
        fyi = ty[Y_FY + i]
        if i < 2:
            fbx = fxi * cd - fyi * sd
            fby = fxi * sd + fyi * cd
        else:
            fbx = fxi
            fby = fyi
        sfx += fbx
        sfy += fby
        mz += k[K_WX + i] * fby - k[K_WY + i] * fbx
    m = k[K_M]
    f_res = k[K_AERO] * vx * abs(vx) + k[K_CRR] * w_n * min(max(vx / k[K_V_RR], -1.0), 1.0)
    ax = (sfx - f_res) / m - G * k[K_SIN_G]
    ay = sfy / m
    rdot = mz / k[K_IZZ]
    return ax, ay, rdot, vx + dt * (ax + r * vy), vy + dt * (ay - r * vx), r + dt * rdot


def planar(s: CarState, p: VehicleParams, d: _Derived, dt: float, ty: TyreForces,
           wn: tuple[float, float, float, float], w_n: float) -> Planar:
    """Body: tyre forces at the new wheel speeds (linearised), aerodynamic and rolling resistance, explicit
    Euler of the planar motion."""
    w = (float(wn[0]), float(wn[1]), float(wn[2]), float(wn[3]))
    return Planar(*(float(v) for v in _planar(_state_vector(s), d.k, float(dt), _tyre_vector(ty), w, float(w_n))))


@kernel("UniTuple(float64, 6)(float64[::1], float64[::1], float64, float64, float64)")
def _sprung(x: NDArray[np.float64], k: NDArray[np.float64], dt: float, ax: float, ay: float
            ) -> tuple[float, float, float, float, float, float]:
    """:func:`sprung`: Sprung's fields in order."""
    ms = k[K_MS]
    hs = k[K_HS]
    hphi = k[K_HPHI]
    fx_sp = ax + G * k[K_SIN_G]
    th = x[S_PITCH]
    ph = x[S_ROLL]
    thdd = (-ms * hs * fx_sp + ms * G * hs * th - k[K_PITCH_K] * th - k[K_PITCH_C] * x[S_PITCH_RATE]) / k[K_IYY]
    phdd = (ms * hphi * ay + ms * G * hphi * ph - k[K_ROLL_K] * ph - k[K_ROLL_C] * x[S_ROLL_RATE]) / k[K_IXX]
    thd_n = x[S_PITCH_RATE] + dt * thdd
    phd_n = x[S_ROLL_RATE] + dt * phdd
    return thdd, phdd, thd_n, phd_n, th + dt * thd_n, ph + dt * phd_n


def sprung(s: CarState, p: VehicleParams, d: _Derived, dt: float, ax: float, ay: float) -> Sprung:
    """Body: pitch and roll of the sprung mass (semi-implicit Euler)."""
    return Sprung(*(float(v) for v in _sprung(_state_vector(s), d.k, float(dt), float(ax), float(ay))))


@kernel("UniTuple(float64, 6)(float64[::1], float64, float64, float64, float64, float64, float64, float64, float64, "
        "float64, float64)")
def _head_motion(k: NDArray[np.float64], ax: float, ay: float, rdot: float, r_n: float, thdd: float, phdd: float,
                 thd_n: float, phd_n: float, th_n: float, ph_n: float
                 ) -> tuple[float, float, float, float, float, float]:
    """:func:`head_motion`: (specific force x, y, z, angular velocity x, y, z)."""
    cth = math.cos(th_n)
    sth = math.sin(th_n)
    cph = math.cos(ph_n)
    sph = math.sin(ph_n)
    fvx = ax + G * k[K_SIN_G]
    fvz = G * k[K_COS_G]
    f1x = cth * fvx - sth * fvz  # R_y(θ)ᵀ
    f1z = sth * fvx + cth * fvz
    fcx = f1x  # R_x(φ)ᵀ
    fcy = cph * ay + sph * f1z
    fcz = -sph * ay + cph * f1z
    ox = phd_n - r_n * sth
    oy = thd_n * cph + r_n * cth * sph
    oz = -thd_n * sph + r_n * cth * cph
    hx, hy, hz = k[K_HEAD], k[K_HEAD + 1], k[K_HEAD + 2]
    # α × r + ω × (ω × r)
    ox2 = oy * hz - oz * hy
    oy2 = oz * hx - ox * hz
    oz2 = ox * hy - oy * hx
    fcx += thdd * hz - rdot * hy + (oy * oz2 - oz * oy2)
    fcy += rdot * hx - phdd * hz + (oz * ox2 - ox * oz2)
    fcz += phdd * hy - thdd * hx + (ox * oy2 - oy * ox2)
    return fcx, fcy, fcz, ox, oy, oz


def head_motion(p: VehicleParams, d: _Derived, pl: Planar, sp: Sprung
                ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Body: specific force and angular velocity at the driver's head, in the sprung body's axes."""
    h = [float(v) for v in _head_motion(d.k, float(pl.ax), float(pl.ay), float(pl.yaw_accel), float(pl.yaw_rate),
                                        float(sp.pitch_accel), float(sp.roll_accel), float(sp.pitch_rate),
                                        float(sp.roll_rate), float(sp.pitch), float(sp.roll))]
    return (h[0], h[1], h[2]), (h[3], h[4], h[5])


@kernel("void(float64[::1], float64[::1], float64, float64, float64, float64, float64, boolean, float64, boolean, "
        "float64[::1], float64[::1])")
def _step(x: NDArray[np.float64], k: NDArray[np.float64], throttle: float, brake: float, clutch: float, gear: float,
          steer: float, start: bool, dt: float, automatic: bool, ty: NDArray[np.float64], out: NDArray[np.float64]
          ) -> None:
    """One step (:func:`step`): the state ``x`` in place, the outputs into ``out``; ``ty`` is scratch (N_TYRE)."""
    thr = min(max(throttle, 0.0), 1.0)
    brk = min(max(brake, 0.0), 1.0)
    clu = min(max(clutch, 0.0), 1.0)
    sw_max = k[K_MAX_RWA] * k[K_STEER_RATIO]
    steer = min(max(steer, -sw_max), sw_max)
    delta = steer / k[K_STEER_RATIO]
    sel = max(-1.0, min(gear, k[K_N_GEARS]))

    gear_n, auto_gear, shift_timer, cap, ratio = _gearing(x, k, thr, clu, sel, dt, automatic)
    t_eng, gov_i, fric_cap, cranking = _engine_drive(x, k, thr, clu, gear_n, start, dt, automatic)
    fz0, fz1, fz2, fz3, w_n = _wheel_loads(x, k)
    _tyres(x, k, delta, brk, (fz0, fz1, fz2, fz3), ty)
    we_n, wn0, wn1, wn2, wn3, t_c, locked = _driveline(x, k, dt, ratio, cap, t_eng, fric_cap, ty)
    ax, ay, rdot, vx_n, vy_n, r_n = _planar(x, k, dt, ty, (wn0, wn1, wn2, wn3), w_n)
    thdd, phdd, thd_n, phd_n, th_n, ph_n = _sprung(x, k, dt, ax, ay)

    # --- pose
    psi = x[S_YAW]
    cpsi = math.cos(psi)
    spsi = math.sin(psi)
    cg = k[K_COS_G]
    x_n = x[S_X] + dt * (vx_n * cpsi - vy_n * spsi) * cg
    y_n = x[S_Y] + dt * (vx_n * spsi + vy_n * cpsi) * cg
    z_n = x[S_Z_ROAD] + dt * vx_n * k[K_SIN_G]
    psi_n = psi + dt * r_n

    # --- engine run/stall
    stalled = x[S_STALLED] != 0.0
    rpm_n = we_n * RPM
    if not stalled and rpm_n < k[K_STALL]:
        stalled = True
    elif stalled and cranking != 0.0 and rpm_n >= k[K_START]:
        stalled = False
        gov_i = 0.0

    hfx, hfy, hfz, hwx, hwy, hwz = _head_motion(k, ax, ay, rdot, r_n, thdd, phdd, thd_n, phd_n, th_n, ph_n)
    if cap <= 0.0:
        cstate = 0.0  # CLUTCH_STATES: open
    elif ratio == 0.0 or locked != 0.0:
        cstate = 2.0  # locked
    else:
        cstate = 1.0  # slipping
    mt = k[T_MECH_TRAIL]
    m_al = -((ty[Y_TRAIL] + mt) * ty[Y_FY] + (ty[Y_TRAIL + 1] + mt) * ty[Y_FY + 1])
    st = 1.0 if stalled else 0.0

    x[S_T] = x[S_T] + dt
    x[S_X] = x_n
    x[S_Y] = y_n
    x[S_Z_ROAD] = z_n
    x[S_YAW] = psi_n
    x[S_VX] = vx_n
    x[S_VY] = vy_n
    x[S_YAW_RATE] = r_n
    x[S_ROLL] = ph_n
    x[S_ROLL_RATE] = phd_n
    x[S_PITCH] = th_n
    x[S_PITCH_RATE] = thd_n
    x[S_WHEELS] = wn0
    x[S_WHEELS + 1] = wn1
    x[S_WHEELS + 2] = wn2
    x[S_WHEELS + 3] = wn3
    x[S_ENGINE] = we_n
    x[S_STALLED] = st
    x[S_LOCKED] = locked
    x[S_CLUTCH_TORQUE] = t_c
    x[S_GEAR] = gear_n
    x[S_AUTO_GEAR] = auto_gear
    x[S_SHIFT_TIMER] = shift_timer
    x[S_GOVERNOR] = gov_i
    x[S_AX] = ax
    x[S_AY] = ay

    out[O_X] = x_n
    out[O_Y] = y_n
    out[O_YAW] = _remainder(psi_n, 2.0 * math.pi)
    out[O_SPEED] = _hypot(vx_n, vy_n)
    out[O_AX] = ax
    out[O_AY] = ay
    out[O_RPM] = max(rpm_n, 0.0)
    out[O_GEAR] = gear_n
    out[O_Z] = z_n + k[K_HS]
    out[O_PITCH] = th_n - k[K_GRADE]
    out[O_ROLL] = ph_n
    out[O_VX] = vx_n
    out[O_VY] = vy_n
    out[O_YAW_RATE] = r_n
    out[O_PITCH_RATE] = thd_n
    out[O_ROLL_RATE] = phd_n
    out[O_HEAD_F] = hfx
    out[O_HEAD_F + 1] = hfy
    out[O_HEAD_F + 2] = hfz
    out[O_HEAD_W] = hwx
    out[O_HEAD_W + 1] = hwy
    out[O_HEAD_W + 2] = hwz
    out[O_CLUTCH] = cstate
    out[O_STALLED] = st
    out[O_WHEELS] = wn0
    out[O_WHEELS + 1] = wn1
    out[O_WHEELS + 2] = wn2
    out[O_WHEELS + 3] = wn3
    out[O_ALIGNING] = m_al
    out[O_STEER] = steer
    out[O_ROAD_WHEEL_ANGLE] = delta


@kernel("void(float64[::1], float64[::1], float64, float64, float64, float64, float64, boolean, float64, boolean, "
        "int64, float64[::1])")
def _steps(x: NDArray[np.float64], k: NDArray[np.float64], throttle: float, brake: float, clutch: float,
           gear: float, steer: float, start: bool, dt: float, automatic: bool, n: int, out: NDArray[np.float64]
           ) -> None:
    """n steps with the controls held: the state ``x`` in place, the last step's outputs into ``out``."""
    ty = np.zeros(N_TYRE)
    for _ in range(n):
        _step(x, k, throttle, brake, clutch, gear, steer, start, dt, automatic, ty, out)


@kernel("void(float64[::1], float64[::1], float64[:, ::1], float64, boolean, float64[:, ::1])")
def _run(x: NDArray[np.float64], k: NDArray[np.float64], inputs: NDArray[np.float64], dt: float, automatic: bool,
         out: NDArray[np.float64]) -> None:
    """One step per row of ``inputs`` (throttle, brake, clutch, gear, steer, start), the outputs row by row."""
    ty = np.zeros(N_TYRE)
    for i in range(inputs.shape[0]):
        _step(x, k, inputs[i, 0], inputs[i, 1], inputs[i, 2], inputs[i, 3], inputs[i, 4], inputs[i, 5] != 0.0, dt,
              automatic, ty, out[i])


def advance(s: CarState, u: Controls, p: VehicleParams, dt: float = 0.001, n: int = 1, *, automatic: bool = False
            ) -> tuple[CarState, Outputs]:
    """``n`` steps of ``dt`` with the controls ``u`` held: the state after them and the last step's outputs (the
    same numbers as ``n`` calls of :func:`step`)."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n!r}")
    x = _state_vector(s)
    out = np.empty(N_OUT)
    _steps(x, _derived(p).k, float(u.throttle), float(u.brake), float(u.clutch), float(int(u.gear)), float(u.steer),
           bool(u.start), float(dt), bool(automatic), int(n), out)
    return _car_state(x), _outputs(out)


def step(s: CarState, u: Controls, p: VehicleParams, dt: float = 0.001, *, automatic: bool = False
         ) -> tuple[CarState, Outputs]:
    """Advance the car by ``dt`` under the controls ``u``; see the module docstring for the equations.

    In order: the powertrain's gear and clutch (:func:`gearing`) and engine torque (:func:`engine_drive`), the
    wheel loads (:func:`wheel_loads`), the tyres (:func:`tyres`), the driveline's implicit wheel and engine speeds
    (:func:`driveline`), the body's planar motion (:func:`planar`), pitch and roll (:func:`sprung`), the pose and
    the head's motion (:func:`head_motion`) — compiled, as :func:`_step`."""
    return advance(s, u, p, dt, 1, automatic=automatic)


def run(inputs: NDArray[np.float64], p: VehicleParams, dt: float = 0.001, s: CarState | None = None, *,
        automatic: bool = False) -> tuple[NDArray[np.float64], CarState]:
    """Step through ``inputs`` (N, 5: throttle, brake, clutch, gear, steer; optional 6th column start 0/1).

    Returns the (N, len(OUTPUT_COLUMNS)) outputs and the final state; identical to a loop of :func:`step`.
    """
    u = np.asarray(inputs, dtype=float)
    if u.ndim != 2 or u.shape[1] not in (5, 6):
        raise ValueError(f"inputs must have shape (N, 5) or (N, 6), got {u.shape}")
    state = initial_state(p) if s is None else s
    out = np.empty((len(u), N_OUT))
    if len(u) == 0:
        return out, state
    c = np.zeros((len(u), 6))
    c[:, :u.shape[1]] = u
    c[:, 3] = [round(g) for g in u[:, 3].tolist()]  # Controls' gear as step rounds it
    x = _state_vector(state)
    _run(x, _derived(p).k, c, float(dt), bool(automatic), out)
    return out, _car_state(x)
