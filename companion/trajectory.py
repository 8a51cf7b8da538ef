"""The paper's altitude trajectories, as references (z, v_z, a_z), ENU up.

- :class:`Multisine`: ``z_d(t) = offset + sum A_i sin(2 pi f_i t + phi_i)``,
  f = [0.04, 0.10, 0.13, 0.17, 0.37] Hz, phi = [0, pi/4, pi/2, pi/3, pi/6],
  A = [2.0, 1.5, 0.97, 0.5, 0.33] m (high altitude) or [0.4, 0.3, 0.19, 0.1,
  0.06] m (ground regime).
- :class:`RandomWalk`: altitude waypoints each within +-1.5 m of the last,
  reflected at the bounds, smoothed by a velocity- and acceleration-limited
  tracker.

Both respect v_max = 3.4 m/s and a_max = 10.7 m/s^2 and fit a band
``[z_min, z_max]``: the multisine's offset puts its lowest point on z_min
over the trial, and its amplitudes shrink (all by one factor) where the
band or the limits demand it; the factor is reported.
"""
from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import numpy as np

from flightcore.vehicle import P600_LANDED_COM_HEIGHT_M

FREQS_HZ = (0.04, 0.10, 0.13, 0.17, 0.37)
PHASES_RAD = (0.0, math.pi / 4, math.pi / 2, math.pi / 3, math.pi / 6)
AMPS_HIGH_M = (2.0, 1.5, 0.97, 0.5, 0.33)
AMPS_GROUND_M = (0.4, 0.3, 0.19, 0.1, 0.06)
V_MAX_M_S = 3.4
A_MAX_M_S2 = 10.7
#: the length of a trajectory flown "until stopped" (a run, a daemon): a day
UNTIL_STOPPED_S = 24 * 3600.0


@dataclass(frozen=True)
class Reference:
    z_up_m: float
    vz_up_m_s: float
    az_up_m_s2: float


class Trajectory(abc.ABC):
    duration_s: float

    @abc.abstractmethod
    def at(self, t_s: float) -> Reference:
        """The reference at ``t_s`` seconds after the trajectory's start."""

    def start_z_m(self) -> float:
        return self.at(0.0).z_up_m


class Multisine(Trajectory):
    def __init__(
        self,
        amplitudes_m=AMPS_GROUND_M,
        z_min_m: float = 0.3,
        z_max_m: float = math.inf,
        duration_s: float = 200.0,
        freqs_hz=FREQS_HZ,
        phases_rad=PHASES_RAD,
        v_max: float = V_MAX_M_S,
        a_max: float = A_MAX_M_S2,
    ):
        if duration_s <= 0:
            raise ValueError("duration must be > 0 s")
        self.f = np.asarray(freqs_hz, dtype=float)
        self.phi = np.asarray(phases_rad, dtype=float)
        A = np.asarray(amplitudes_m, dtype=float)
        if not (len(self.f) == len(self.phi) == len(A)):
            raise ValueError("frequencies, phases and amplitudes must have the same length")
        self.duration_s = float(duration_s)
        w = 2 * np.pi * self.f
        t = np.arange(0.0, duration_s + 1e-9, 0.01)
        arg = np.outer(t, w) + self.phi
        z = np.sin(arg) @ A
        v = np.cos(arg) @ (A * w)
        a = -np.sin(arg) @ (A * w * w)
        scale = 1.0
        span = float(z.max() - z.min())
        if math.isfinite(z_max_m) and span > z_max_m - z_min_m:
            scale = min(scale, (z_max_m - z_min_m) / span)
        vmax = float(np.abs(v).max())
        if vmax > v_max:
            scale = min(scale, v_max / vmax)
        amax = float(np.abs(a).max())
        if amax > a_max:
            scale = min(scale, a_max / amax)
        self.scale = scale
        self.A = A * scale
        self.w = w
        self.offset_m = z_min_m - float(z.min()) * scale
        self._terms = tuple(zip(w.tolist(), self.phi.tolist(), self.A.tolist(), (self.A * w).tolist(),
                                (self.A * w * w).tolist()))

    def at(self, t_s: float) -> Reference:
        # Python floats, term by term (the 100 Hz loop's reference; numpy on
        # five-element arrays costs ten times more): the sums of
        # offset + A sin(w t + phi), its derivative and its second derivative
        z = dz = ddz = 0.0
        for w, phi, a, aw, aww in self._terms:
            arg = w * t_s + phi
            s = math.sin(arg)
            z += s * a
            dz += math.cos(arg) * aw
            ddz -= s * aww
        return Reference(self.offset_m + z, dz, ddz)


class RandomWalk(Trajectory):
    """Waypoints within +-step of the last, reflected into [z_min, z_max],
    tracked with |v| <= v_max and |a| <= a_max (precomputed at 100 Hz)."""

    def __init__(
        self,
        z_min_m: float = 0.0,
        z_max_m: float = 10.0,
        duration_s: float = 200.0,
        step_m: float = 1.5,
        hold_s: float = 2.0,
        seed: int | None = 0,
        v_max: float = V_MAX_M_S,
        a_max: float = A_MAX_M_S2,
        dt_s: float = 0.01,
    ):
        if z_max_m <= z_min_m:
            raise ValueError("z_max must be above z_min")
        rng = np.random.default_rng(seed)
        self.duration_s = float(duration_s)
        self.dt = dt_s
        n = int(round(duration_s / dt_s)) + 1
        z0 = 0.5 * (z_min_m + z_max_m)
        target = z0
        z, v = z0, 0.0
        zs = np.empty(n)
        vs = np.empty(n)
        acs = np.empty(n)
        steps_per_wp = max(1, int(round(hold_s / dt_s)))
        # a tracker with time constant tau and the limits: v_sp from the
        # position error, a from the velocity error, both saturated
        kp, kv = 1.2, 4.0
        for i in range(n):
            if i % steps_per_wp == 0 and i > 0:
                nxt = target + rng.uniform(-step_m, step_m)
                # reflect at the bounds
                if nxt > z_max_m:
                    nxt = 2 * z_max_m - nxt
                if nxt < z_min_m:
                    nxt = 2 * z_min_m - nxt
                target = min(max(nxt, z_min_m), z_max_m)
            v_sp = max(-v_max, min(v_max, kp * (target - z)))
            a = max(-a_max, min(a_max, kv * (v_sp - v)))
            zs[i], vs[i], acs[i] = z, v, a
            v += a * dt_s
            z += v * dt_s
        self._z, self._v, self._a = zs, vs, acs

    def at(self, t_s: float) -> Reference:
        x = t_s / self.dt
        i = int(min(max(math.floor(x), 0), len(self._z) - 2))
        f = min(max(x - i, 0.0), 1.0)
        lerp = lambda arr: float(arr[i] * (1 - f) + arr[i + 1] * f)  # noqa: E731
        return Reference(lerp(self._z), lerp(self._v), lerp(self._a))


class Ramp(Trajectory):
    """Smooth move from z0 to z1 (cosine profile) within the limits."""

    def __init__(self, z0_m: float, z1_m: float, v_max: float = 1.0):
        d = z1_m - z0_m
        self.z0, self.d = z0_m, d
        self.duration_s = max(abs(d) * math.pi / (2 * v_max), 0.5)

    def at(self, t_s: float) -> Reference:
        T = self.duration_s
        s = min(max(t_s / T, 0.0), 1.0)
        w = math.pi / T
        z = self.z0 + self.d * 0.5 * (1 - math.cos(math.pi * s))
        inside = 0.0 < t_s < T
        v = self.d * 0.5 * w * math.sin(math.pi * s) if inside else 0.0
        a = self.d * 0.5 * w * w * math.cos(math.pi * s) if inside else 0.0
        return Reference(z, v, a)


class LeadIn(Trajectory):
    """Blend in from rest: ``r(t) = z0 + e(t) (x(t) - z0)`` with ``e`` a
    quintic smoothstep over ``lead_in_s`` (e, e', e'' zero at both ends), so
    the reference starts at rest at ``x(0)`` and is exactly ``x`` after the
    lead-in: no velocity step when the vehicle, hovering at the start,
    begins to track."""

    def __init__(self, inner: Trajectory, lead_in_s: float = 3.0):
        if lead_in_s <= 0:
            raise ValueError("lead-in must be > 0 s")
        self.inner = inner
        self.T = lead_in_s
        self.duration_s = inner.duration_s
        self.z0 = inner.at(0.0).z_up_m

    def at(self, t_s: float) -> Reference:
        x = self.inner.at(t_s)
        if t_s >= self.T:
            return x
        s = max(t_s, 0.0) / self.T
        e = s**3 * (10 - 15 * s + 6 * s * s)
        de = 30 * s * s * (1 - s) ** 2 / self.T
        dde = 60 * s * (1 - s) * (1 - 2 * s) / self.T**2
        d = x.z_up_m - self.z0
        return Reference(
            self.z0 + e * d,
            de * d + e * x.vz_up_m_s,
            dde * d + 2 * de * x.vz_up_m_s + e * x.az_up_m_s2,
        )


def multisine_phases(seed: int | None) -> tuple[float, ...]:
    """The multisine's phases for a seed: seed 0 (or None) the paper's
    :data:`PHASES_RAD`, any other seed five phases drawn uniformly in
    [0, 2 pi), so that another seed flies another trajectory."""
    if not seed:
        return PHASES_RAD
    rng = np.random.default_rng([0x6D75_6C74, int(seed)])  # its own stream: not the random walk's
    return tuple(float(x) for x in rng.uniform(0.0, 2.0 * math.pi, size=len(FREQS_HZ)))


def make_trajectory(name: str, z_min_m: float, z_max_m: float, duration_s: float, seed: int | None = 0,
                    amplitudes: str = "auto") -> Trajectory:
    """``multisine`` or ``random`` within a scene's band; ``seed`` picks the
    random walk's waypoints and the multisine's phases
    (:func:`multisine_phases`: seed 0 keeps the paper's).

    ``amplitudes``: ``high``, ``ground`` or ``auto`` (ground amplitudes if the
    band is narrower than the high-altitude multisine needs).
    """
    if name == "multisine":
        if amplitudes == "auto":
            amplitudes = "high" if z_max_m - z_min_m >= 10.0 else "ground"
        if amplitudes not in ("high", "ground"):
            raise ValueError(f"amplitudes must be high, ground or auto, not {amplitudes!r}")
        A = AMPS_HIGH_M if amplitudes == "high" else AMPS_GROUND_M
        return LeadIn(Multisine(A, z_min_m, z_max_m, duration_s, phases_rad=multisine_phases(seed)))
    if name == "random":
        return LeadIn(RandomWalk(z_min_m, z_max_m, duration_s, seed=seed))
    raise ValueError(f"unknown trajectory {name!r}; choose multisine or random")


# Height of the P600's centre of mass above the floor when landed: PX4's home
# (and the companion's altitude zero) sits there.
LANDED_COM_HEIGHT_M = P600_LANDED_COM_HEIGHT_M


def band_above_home(scene: str, landed_com_height_m: float = LANDED_COM_HEIGHT_M) -> tuple[float, float]:
    """A flowsim scene's altitude band (centre of mass above the floor),
    expressed as altitude above home, which is what the companion flies."""
    from flightcore.scenes import get_scene

    sc = get_scene(scene)
    return sc.z_min_m - landed_com_height_m, sc.z_max_m - landed_com_height_m
