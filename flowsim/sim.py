"""The simulated vehicle and its autopilot, one 100 Hz control tick at a time.

No sockets here: :class:`Simulation` is the physics plus the PX4-like
autopilot, driven by :mod:`flowsim.runner`, which adds the MAVLink face and
the clock. A tick is split in two so the MAVLink face can publish between
them, exactly as the data are meant:

1. :meth:`Simulation.control` at ``t_k``: commander, position controller
   and residual model run on the state at ``t_k``; the thrust command and
   the residual they produce are held over ``[t_k, t_k+1]``;
2. (telemetry of ``t_k`` goes out: state, the thrust command, the truth);
3. :meth:`Simulation.advance`: ten 1 kHz physics steps to ``t_k+1``.

Step 3 reads only what step 1 left (the held commands, the residual, the
armed flag) and the state, so the runner may compute it while it waits
for the companion (:meth:`Simulation.prepare_advance`): ``advance`` then
takes that result if nothing it read has changed since (a command that
armed or disarmed the vehicle in the wait, a new scene), and integrates
afresh if anything has; either way the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .aero.base import AeroInput, ResidualModel
from .autopilot.commander import Commander
from .autopilot.params import ParamStore
from .autopilot.position_control import ControlOutput, PositionController, Setpoint
from flightcore.scenes import Scene, get_scene
from .vehicle import dynamics as dyn
from flowsim.vehicle.params import G_M_S2, P600

CONTROL_DT_S = 0.01  # 100 Hz control loop (paper: PX4 emulated at 100 Hz)
PHYSICS_STEPS = 10  # 1 kHz physics
IDLE_THRUST = 0.05  # normalised thrust of armed motors on the ground


@dataclass
class SensorNoise:
    """Standard deviations of what the "EKF" reports (white, seeded)."""

    pos_m: float = 0.001
    vel_m_s: float = 0.001
    acc_m_s2: float = 0.03
    gyro_rad_s: float = 0.002

    def scaled(self, k: float) -> "SensorNoise":
        return SensorNoise(self.pos_m * k, self.vel_m_s * k, self.acc_m_s2 * k, self.gyro_rad_s * k)


@dataclass
class Snapshot:
    """What the vehicle reports at the start of a tick (world ENU, body FLU)."""

    t_s: float
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    q_enu_flu: np.ndarray
    omega_flu_rad_s: np.ndarray
    specific_force_flu_m_s2: np.ndarray  # accelerometer
    thrust_norm: float  # collective command held over [t_k, t_k+1]
    q_sp_enu_flu: np.ndarray
    setpoint: Setpoint
    residual_true_enu_N: np.ndarray  # residual model + drag over [t_k, t_k+1]
    armed: bool
    landed: bool
    mode_custom: int
    failsafe: bool
    hover_thrust: float
    floor_z_m: float
    scene: str
    rotor_thrust_N: np.ndarray = field(default_factory=lambda: np.zeros(4))


class Simulation:
    """P600 + PX4-like autopilot + residual model in a scene."""

    def __init__(
        self,
        scene: Scene | str = "confined",
        residual: ResidualModel | None = None,
        params: ParamStore | None = None,
        seed: int | None = 0,
        sensor_noise: SensorNoise | None = None,
        vehicle_params: dict = P600,
    ):
        self.scene = get_scene(scene) if isinstance(scene, str) else scene
        if residual is None:  # the library's default; the flowsim program defaults to the LBM-derived one
            from .aero.analytic import ProximityResidual

            residual = ProximityResidual(vehicle_params, seed=seed)
        self.residual = residual
        self.residual.reset(seed)
        self.params = params or ParamStore()
        self.model = dyn.VehicleModel(vehicle_params)
        self.rng = np.random.default_rng(None if seed is None else seed + 7919)
        self.noise = sensor_noise or SensorNoise()
        floor = self.scene.floor_z_m
        start = np.array(self.scene.start_enu_m, dtype=float)
        start[2] = floor + self.model.landed_h_m
        # PX4 SITL boots facing north: NED heading 0 is ENU yaw pi/2
        self.state = dyn.initial_state(start, yaw_rad=math.pi / 2)
        self.ctrl = np.zeros(dyn.CTRL_LEN)
        self.t_s = 0.0
        self.tick = 0
        self.commander = Commander(self.params, home_enu_m=start)
        self.pos_ctl = PositionController(self.params)
        self._acc_enu = np.zeros(3)
        self._contact = True
        self._out: ControlOutput | None = None
        self._thrust_norm = 0.0
        self._q_sp = self.state[dyn.IX_Q].copy()
        self._yawrate_ff = 0.0
        self._f_res = np.zeros(3)
        self._truth = np.zeros(3)
        self._setpoint = Setpoint.hold(start)
        self._scal = self.model.scalars()
        self._clear_key: tuple | None = None  # the position _clearances() last looked up, in _clear_scene
        self._clear_scene: Scene | None = None
        self._clear = (math.nan, math.nan, math.nan, math.nan)
        # prepare_advance's result: the next state, motor states and acceleration,
        # the contact flag, and what it read that a command or a scene change could
        # alter before advance (the armed flag, the scene); None when there is none
        self._next: tuple | None = None
        self._next_bufs = (np.empty_like(self.state), np.empty_like(self.ctrl), np.empty(3))

    # ----- scene switching (mid-flight allowed) -----
    def set_scene(self, scene: Scene | str) -> None:
        self.scene = get_scene(scene) if isinstance(scene, str) else scene
        self._next = None

    # ----- helpers -----
    @property
    def pos_enu_m(self) -> np.ndarray:
        return self.state[dyn.IX_POS]

    @property
    def vel_enu_m_s(self) -> np.ndarray:
        return self.state[dyn.IX_VEL]

    @property
    def R_body_to_enu(self) -> np.ndarray:
        # the compiled twin of flightcore.rotations.quat_to_rot (the same formula, entry by entry)
        return dyn.quat_to_rot(self.state[dyn.IX_Q])

    @property
    def yaw_enu_rad(self) -> float:
        w, x, y, z = self.state[dyn.IX_Q].tolist()  # Python floats: the same arithmetic, faster
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y ** 2 + z ** 2))

    def _clearances(self) -> tuple[float, float, float, float]:
        """(z, down, up, side) at the vehicle's position now: the scene's
        clearances, looked up once per position and scene (a tick's
        control and the physics after it ask at the same state)."""
        x, y, z = self.state[dyn.IX_POS].tolist()
        key = (x, y, z)
        if key != self._clear_key or self._clear_scene is not self.scene:  # (the scene held: its id stays its own)
            self._clear_key, self._clear_scene = key, self.scene
            self._clear = (z, *self.scene.clearances(x, y, z))
        return self._clear

    def _floor_roof_z_m(self) -> tuple[float, float]:
        """The floor's and the roof's heights at the vehicle (-inf, +inf: none)."""
        z, down, up, _ = self._clearances()
        return (z - down if math.isfinite(down) else -math.inf), (z + up if math.isfinite(up) else math.inf)

    def floor_z_m(self) -> float:
        return self._floor_roof_z_m()[0]

    def roof_z_m(self) -> float:
        return self._floor_roof_z_m()[1]

    def rotor_positions_enu(self) -> np.ndarray:
        return dyn.body_to_enu_points(self.pos_enu_m, self.R_body_to_enu, self.model.rotor_pos_body_m)

    # ----- the tick -----
    def control(self) -> Snapshot:
        """Run commander, position control and the residual model at t_k."""
        self._next = None  # (the commands it holds are about to change)
        cmd = self.commander
        pos = self.pos_enu_m.copy()
        vel = self.vel_enu_m_s.copy()
        yaw_now = self.yaw_enu_rad  # the state does not change within control(): one evaluation
        cmd.update(self.t_s, self._contact, pos, vel, yaw_now)
        sp = cmd.active_setpoint(pos, self.t_s)
        self._setpoint = sp
        R = self.R_body_to_enu
        if cmd.armed and not cmd.idle():
            # hover-thrust estimator on the last tick's measurement
            self.pos_ctl.update_hover_thrust(
                self._acc_enu[2], self._thrust_norm * R[2, 2], vel, CONTROL_DT_S
            )
            out = self.pos_ctl.update(sp, pos, vel, CONTROL_DT_S, landed=cmd.landed, yaw_rad=yaw_now)
            self._thrust_norm = out.thrust_norm
            self._q_sp = out.q_sp_wxyz
            self._yawrate_ff = out.yawrate_ff_rad_s
        else:
            self.pos_ctl.reset_integrators()
            if not cmd.armed:
                self.pos_ctl.reset_hover_thrust()
            self._thrust_norm = IDLE_THRUST if cmd.armed else 0.0
            self._q_sp = np.array([math.cos(yaw_now / 2), 0.0, 0.0, math.sin(yaw_now / 2)])
            self._yawrate_ff = 0.0

        rotor = self.state[dyn.IX_ROTOR].copy()
        if cmd.armed and not self._contact:
            inp = AeroInput(
                t_s=self.t_s,
                pos_enu_m=pos,
                vel_enu_m_s=vel,
                R_body_to_enu=R,
                rotor_pos_enu_m=dyn.body_to_enu_points(pos, R, self.model.rotor_pos_body_m),  # = rotor_positions_enu()
                rotor_thrust_N=rotor,
            )
            self._f_res = np.asarray(self.residual.step(inp, self.scene, CONTROL_DT_S), dtype=float)
        else:
            self._f_res = np.zeros(3)
        vx, vy, vz = vel.tolist()
        drag = -self.model.drag * math.sqrt(vx * vx + vy * vy + vz * vz) * vel
        self._truth = self._f_res + drag

        n = self.noise
        # one draw for the four sensors: Generator.normal(0, s) is 0 + s * standard_normal, in this order
        z = self.rng.standard_normal(12)
        f_spec_flu = dyn.specific_force_flu(R, self._acc_enu, G_M_S2)
        return Snapshot(
            t_s=self.t_s,
            pos_enu_m=pos + n.pos_m * z[0:3],
            vel_enu_m_s=vel + n.vel_m_s * z[3:6],
            q_enu_flu=self.state[dyn.IX_Q].copy(),
            omega_flu_rad_s=self.state[dyn.IX_OMEGA] + n.gyro_rad_s * z[6:9],
            specific_force_flu_m_s2=f_spec_flu + n.acc_m_s2 * z[9:12],
            thrust_norm=self._thrust_norm,
            q_sp_enu_flu=self._q_sp.copy(),
            setpoint=sp,
            residual_true_enu_N=self._truth.copy(),
            armed=cmd.armed,
            landed=cmd.landed,
            mode_custom=cmd.mode.custom_mode,
            failsafe=cmd.in_failsafe,
            hover_thrust=self.pos_ctl.hover_thrust,
            floor_z_m=self.floor_z_m(),
            scene=self.scene.name,
            rotor_thrust_N=rotor,
        )

    def _integrate(self, state: np.ndarray, ctrl: np.ndarray, acc_enu: np.ndarray) -> bool:
        """Ten 1 kHz physics steps from ``state`` and ``ctrl`` (both advanced
        in place; the last step's acceleration into ``acc_enu``) under the
        commands and residual :meth:`control` holds; True if in contact."""
        m = self.model
        floor_z, roof_z = self._floor_roof_z_m()
        return bool(dyn.integrate(
            state,
            ctrl,
            self._thrust_norm,
            self._q_sp,
            self._yawrate_ff,
            self.commander.armed,
            self._f_res,
            floor_z,
            roof_z,
            m.J,
            m.J_inv,
            m.mix,
            m.mix_inv,
            m.gains,
            self._scal,
            CONTROL_DT_S / PHYSICS_STEPS,
            PHYSICS_STEPS,
            acc_enu,
        ))

    def prepare_advance(self) -> None:
        """Compute :meth:`advance`'s physics now, into buffers of its own,
        without changing the simulation (its state, time and everything a
        command handler reads stay at ``t_k``): the runner calls this while
        it would otherwise wait for the companion's answer."""
        state, ctrl, acc = self._next_bufs
        np.copyto(state, self.state)
        np.copyto(ctrl, self.ctrl)
        contact = self._integrate(state, ctrl, acc)
        self._next = (self.commander.armed, self.scene, contact)

    def advance(self) -> None:
        """Integrate the physics over the tick (10 steps of 1 ms): what
        :meth:`prepare_advance` computed, if the armed flag and the scene it
        read are still the same, else now."""
        nxt, self._next = self._next, None
        if nxt is not None and nxt[0] == self.commander.armed and nxt[1] is self.scene:
            state, ctrl, acc = self._next_bufs
            np.copyto(self.state, state)
            np.copyto(self.ctrl, ctrl)
            np.copyto(self._acc_enu, acc)
            self._contact = nxt[2]
        else:
            self._contact = self._integrate(self.state, self.ctrl, self._acc_enu)
        self.tick += 1
        self.t_s = self.tick * CONTROL_DT_S
        if not np.isfinite(self.state).all():
            raise FloatingPointError(f"vehicle state diverged at t={self.t_s:.2f} s: {self.state}")

    def step(self) -> Snapshot:
        snap = self.control()
        self.advance()
        return snap
