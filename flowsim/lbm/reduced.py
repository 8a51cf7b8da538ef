"""The LBM-derived reduced residual model: a 100 Hz stand-in for the live flow.

:class:`ReducedLBMResidual` reads the data file written by
:mod:`flowsim.lbm.derive` (``flowsim/lbm/data/reduced-residual.npz`` ships
with flowsim) and gives, like every :class:`~flowsim.aero.base.ResidualModel`,
the residual force of one control tick:

- **static map**: per rotor, the ratio ``eta`` of the lift the vehicle feels
  (rotor thrust plus its share of the airframe's momentum-exchange force) to
  the same vehicle's free-air lift at equal rotor speed, tabulated by the LBM
  on a grid of inverse clearances ``(R/h, R/c, R/w)`` (floor, roof, side
  wall; 0 = no such surface) and interpolated multilinearly
  (:func:`multilinear`, checked against scipy's RegularGridInterpolator in
  the tests); clearances closer than the
  grid's nearest node are held at that node, farther ones go to free air.
  Static residual ``sum_i (eta_i - 1) T_i`` with ``T_i`` the commanded
  free-air thrusts;
- **dynamic response**: a thrust change is not felt at once as its
  quasi-static value: right after a step the inflow has not built up and the
  rotors over-deliver, then relax. Identified from LBM thrust steps as a
  first-order response: ``d = g (T_sum - T_lag)``, ``T_lag`` following
  ``T_sum`` with time constant ``tau``; ``g`` and ``tau`` are tabulated
  against ``R/h`` (nearest-floor clearance of the rotors, mean) and
  interpolated linearly;
- **flight terms** (when the file has them, from ``derive
  --identify-flight``): the static map is felt through a first-order lag
  ``flight_tau_s`` (the wake re-forms after a height change) and a climb
  rate adds ``flight_k_vz (v_z / v_i) T_sum``; identified from a
  live-coupled descent, scored on a held-out climb;
- **lateral force** (when the file has ``lat_r_over_w``/``lat_coef``): each
  rotor is pulled towards its nearest side wall with ``l(R/h, R/w) T_i``,
  ``l`` fitted to the LBM's single-wall hovers (``derive.fit_lateral``) and
  interpolated bilinearly; the wall's direction is the horizontal gradient
  of the scene's side clearance at the hub, so a vehicle centred between
  two walls feels none;
- **unsteady part**: a seeded Ornstein-Uhlenbeck process per axis (the
  first-order spectrum ``S(f) ~ 1 / (1 + (2 pi f tau_u)^2)`` fitted to the
  LBM's 100 Hz lift fluctuations) with standard deviation ``sigma_k T_sum``,
  ``sigma`` tabulated on the same grid as ``eta``.

Frames: world ENU; the static and dynamic parts act along z, the lateral
part in the horizontal plane.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .._kernels import (OUT_DYN, OUT_F, OUT_LAT, OUT_LEN, OUT_STATIC, OUT_TARGET, OUT_UNST, PAR_FLIGHT_K_VZ,
                        PAR_FLIGHT_TAU, PAR_LAT_MAX, PAR_LEN, PAR_R, PAR_TAU_U, PAR_V_I, PackedGrid, pack_scene,
                        reduced_residual_step, wall_direction_xy)
from ..aero.base import AeroInput, ResidualModel
from flightcore.scenes import Scene
from flowsim.vehicle.params import P600

FORMAT_VERSION = 1
DEFAULT_PATH = Path(__file__).with_name("data") / "reduced-residual.npz"
R_M = float(P600["rotor_radius_m"])

REQUIRED = {
    "format_version": (),
    "axis_r_over_h": None,
    "axis_r_over_c": None,
    "axis_r_over_w": None,
    "eta_lift": "grid",
    "eta_thrust": "grid",
    "sigma_xyz": "grid3",
    "tau_unsteady_s": (),
    "dyn_r_over_h": None,
    "dyn_tau_s": "dyn",
    "dyn_gain": "dyn",
    "kappa_free_air": (),
    "dx_m": (),
    "provenance_json": (),
}


def multilinear(axes, values: np.ndarray, q) -> np.ndarray:
    """Multilinear interpolation on a regular grid (what
    ``scipy.interpolate.RegularGridInterpolator(method="linear")`` does inside
    the grid, without its per-call overhead at 100 Hz); queries are clipped
    to the grid. ``values`` has the grid's shape plus any trailing shape;
    ``q`` is (n, d). An axis with a single node is constant."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n = len(q)
    idx, wts = [], []
    for a, ax in enumerate(axes):
        x = np.clip(q[:, a], ax[0], ax[-1])
        if len(ax) == 1:
            idx.append(np.zeros((n, 2), dtype=np.int64))
            wts.append(np.stack([np.ones(n), np.zeros(n)], axis=1))
            continue
        i = np.clip(np.searchsorted(ax, x, side="right") - 1, 0, len(ax) - 2)
        t = (x - ax[i]) / (ax[i + 1] - ax[i])
        idx.append(np.stack([i, i + 1], axis=1))
        wts.append(np.stack([1.0 - t, t], axis=1))
    out = np.zeros((n,) + values.shape[len(axes):])
    for corner in np.ndindex(*(2,) * len(axes)):
        w = np.ones(n)
        sel = []
        for a, c in enumerate(corner):
            w = w * wts[a][:, c]
            sel.append(idx[a][:, c])
        out += w.reshape((n,) + (1,) * (out.ndim - 1)) * values[tuple(sel)]
    return out


def wall_direction(scene: Scene, p_enu_m, eps_m: float = 1e-3) -> np.ndarray:
    """Unit horizontal (x, y) vector from ``p`` towards its nearest side wall:
    minus the central-difference gradient of the scene's side clearance;
    zero where that gradient vanishes (midway between two walls)."""
    x, y, z = (float(v) for v in p_enu_m)
    return np.array(wall_direction_xy(pack_scene(scene), x, y, z, eps_m))


class ReducedModelFileError(ValueError):
    """The reduced-model file is missing, corrupt or of another format."""


def derivation_box(tables) -> tuple[float, float, float]:
    """The lattice box (half width, above and below the rotor plane; m) that a
    reduced-model file's map was derived on (``tables`` as :func:`load_tables`
    returns them, the provenance parsed). Files from before 2026-12-18
    hold only the half width among their arrays; their provenance names the
    whole box (and without one: the derivation's 1.0 / 0.8 / 1.2 m of then)."""
    if all(k in tables for k in ("box_half_width_m", "box_above_m", "box_below_m")):
        return tuple(float(tables[k]) for k in ("box_half_width_m", "box_above_m", "box_below_m"))
    prov = tables.get("provenance")  # parsed by load_tables
    box = prov.get("box") if isinstance(prov, dict) else None
    if isinstance(box, dict) and all(k in box for k in ("half_width_m", "above_m", "below_m")):
        return float(box["half_width_m"]), float(box["above_m"]), float(box["below_m"])
    hw = float(tables["box_half_width_m"]) if "box_half_width_m" in tables else 1.0
    return hw, 0.8, 1.2


def derivation_airframe_wall(tables) -> str:
    """The airframe block's faces in a file's derivation (a file without the
    key was derived with a no-slip block)."""
    return str(tables["airframe_wall"]) if "airframe_wall" in tables else "wall"


def derivation_rotor_inflow(tables) -> str:
    """The inflow the rotor disks' blades saw in a file's derivation
    (:data:`.rotor.INFLOWS`; a file without the key: each disk's mean)."""
    return str(tables["rotor_inflow"]) if "rotor_inflow" in tables else "disk"


def load_tables(path: str | Path) -> dict:
    """Read and check a reduced-model file; returns its arrays (and provenance)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.array(z[k]) for k in z.files}
    except FileNotFoundError:
        raise ReducedModelFileError(f"reduced residual file {path} does not exist "
                                    "(regenerate it: python -m flowsim.lbm.derive --out PATH)") from None
    except Exception as exc:  # zipfile.BadZipFile, ValueError (pickled object), EOFError, ...
        raise ReducedModelFileError(f"reduced residual file {path} is corrupt or not an .npz "
                                    f"({type(exc).__name__}: {exc})") from None
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise ReducedModelFileError(f"reduced residual file {path} lacks {', '.join(missing)}")
    if int(data["format_version"]) != FORMAT_VERSION:
        raise ReducedModelFileError(f"reduced residual file {path} has format {int(data['format_version'])}, "
                                    f"this flowsim reads {FORMAT_VERSION}")
    axes = [data[k].astype(float) for k in ("axis_r_over_h", "axis_r_over_c", "axis_r_over_w")]
    grid = tuple(len(a) for a in axes)
    for name, a in zip(("axis_r_over_h", "axis_r_over_c", "axis_r_over_w"), axes):
        if a.ndim != 1 or len(a) < 1 or a[0] != 0.0 or (len(a) > 1 and not (np.diff(a) > 0).all()):
            raise ReducedModelFileError(f"{path}: {name} must start at 0 (free air) and increase, got {a}")
    nd = len(data["dyn_r_over_h"])
    shapes = {"grid": grid, "grid3": grid + (3,), "dyn": (nd,)}
    for k, want in REQUIRED.items():
        if want is None or k == "provenance_json":
            continue
        want = shapes.get(want, want)
        if data[k].shape != want:
            raise ReducedModelFileError(f"{path}: {k} has shape {data[k].shape}, expected {want}")
        if data[k].dtype.kind in "fiu" and not np.isfinite(data[k]).all():
            raise ReducedModelFileError(f"{path}: {k} holds non-finite values")
    if (data["dyn_tau_s"] <= 0).any() or float(data["tau_unsteady_s"]) <= 0:
        raise ReducedModelFileError(f"{path}: time constants must be positive")
    for k in ("flight_tau_s", "flight_k_vz"):  # optional flight terms
        if k in data and (data[k].shape != () or not np.isfinite(data[k])):
            raise ReducedModelFileError(f"{path}: {k} must be a finite scalar")
    if "flight_tau_s" in data and float(data["flight_tau_s"]) < 0:
        raise ReducedModelFileError(f"{path}: time constants must be positive")
    if ("lat_r_over_w" in data) != ("lat_coef" in data):
        raise ReducedModelFileError(f"{path}: lat_r_over_w and lat_coef come together")
    if "lat_r_over_w" in data:
        al = data["lat_r_over_w"].astype(float)
        if al.ndim != 1 or len(al) < 2 or al[0] != 0.0 or not (np.diff(al) > 0).all():
            raise ReducedModelFileError(f"{path}: lat_r_over_w must start at 0 and increase, got {al}")
        if data["lat_coef"].shape != (grid[0], len(al)) or not np.isfinite(data["lat_coef"]).all():
            raise ReducedModelFileError(f"{path}: lat_coef must be finite with shape {(grid[0], len(al))}")
    if (data["eta_lift"] <= 0).any() or (data["sigma_xyz"] < 0).any():
        raise ReducedModelFileError(f"{path}: eta must be > 0 and sigma >= 0")
    try:
        data["provenance"] = json.loads(str(data["provenance_json"]))
    except json.JSONDecodeError as exc:
        raise ReducedModelFileError(f"{path}: provenance_json is not JSON ({exc})") from None
    return data


class ReducedLBMResidual(ResidualModel):
    """Static map + first-order dynamic response + OU unsteady part, from the LBM."""

    name = "reduced-lbm"

    def __init__(self, tables: dict, seed: int | None = 0, unsteady: bool = True):
        self.tables = tables
        self.axes = tuple(tables[k].astype(float) for k in ("axis_r_over_h", "axis_r_over_c", "axis_r_over_w"))
        self.R = R_M
        # the tables packed for the compiled multilinear (the same arithmetic as multilinear())
        self._eta = PackedGrid(self.axes, tables["eta_lift"].astype(float))
        self._eta_thrust = PackedGrid(self.axes, tables["eta_thrust"].astype(float))
        self._sigma = PackedGrid(self.axes, tables["sigma_xyz"].astype(float))
        self._ax_max = np.array([ax[-1] for ax in self.axes])
        self.dyn_x = tables["dyn_r_over_h"].astype(float)
        self.dyn_tau = tables["dyn_tau_s"].astype(float)
        self.dyn_gain = tables["dyn_gain"].astype(float)
        self.tau_u = float(tables["tau_unsteady_s"])
        # lateral (optional): per-rotor pull towards the nearest side wall
        if "lat_coef" in tables:
            lat_axes = (self.axes[0], tables["lat_r_over_w"].astype(float))
            self._lat = PackedGrid(lat_axes, tables["lat_coef"].astype(float))
            self._lat_max = float(lat_axes[1][-1])
        else:
            self._lat = None
        # flight terms (optional; 0 = off): static map lag, climb-rate gain
        self.flight_tau = float(tables["flight_tau_s"]) if "flight_tau_s" in tables else 0.0
        self.flight_k_vz = float(tables["flight_k_vz"]) if "flight_k_vz" in tables else 0.0
        from flowsim.vehicle.params import induced_velocity_hover_m_s

        self.v_i = induced_velocity_hover_m_s()
        self.unsteady = unsteady
        # what the compiled step reads (flowsim._kernels.reduced_residual_step)
        self._par = np.zeros(PAR_LEN)
        self._par[PAR_R], self._par[PAR_FLIGHT_TAU], self._par[PAR_FLIGHT_K_VZ] = self.R, self.flight_tau, self.flight_k_vz
        self._par[PAR_V_I], self._par[PAR_TAU_U] = self.v_i, self.tau_u
        self._par[PAR_LAT_MAX] = self._lat_max if self._lat is not None else 0.0
        self._lat_packed = self._lat.packed if self._lat is not None else self._eta.packed  # unread without a table
        self._geometry_of: Scene | None = None
        self._geometry = np.zeros(0)
        self._out = np.zeros(OUT_LEN)
        self._eta_out = np.zeros(0)
        self._no_draw = np.zeros(3)
        self.provenance = tables.get("provenance", {})
        self.path: Path | None = None  # the file it was read from (from_file)
        self.reset(seed)

    @classmethod
    def from_file(cls, path: str | Path = DEFAULT_PATH, seed: int | None = 0, **kw) -> "ReducedLBMResidual":
        model = cls(load_tables(path), seed=seed, **kw)
        model.path = Path(path)
        return model

    # ---- pieces (public so tests and the derivation can check them) -------
    def coords(self, h_m, c_m, w_m) -> np.ndarray:
        """Inverse clearances (R/h, R/c, R/w), clipped to the grid."""
        out = []
        for d, ax in zip((h_m, c_m, w_m), self.axes):
            d = np.asarray(d, dtype=float)
            with np.errstate(divide="ignore"):
                s = np.where(np.isfinite(d) & (d > 0), self.R / np.maximum(d, 1e-9), np.where(d > 0, 0.0, ax[-1]))
            out.append(np.clip(s, 0.0, ax[-1]))
        return np.stack(np.broadcast_arrays(*out), axis=-1)

    def eta(self, h_m, c_m=math.inf, w_m=math.inf) -> np.ndarray:
        """Static lift ratio at clearances (m); arrays broadcast."""
        q = self.coords(h_m, c_m, w_m)
        return np.asarray(self._eta(q.reshape(-1, 3))).reshape(q.shape[:-1])

    def eta_thrust(self, h_m, c_m=math.inf, w_m=math.inf) -> np.ndarray:
        q = self.coords(h_m, c_m, w_m)
        return np.asarray(self._eta_thrust(q.reshape(-1, 3))).reshape(q.shape[:-1])

    def dynamics_at(self, r_over_h: float) -> tuple[float, float]:
        """(tau_s, gain) of the thrust-step response at R/h."""
        return (float(np.interp(r_over_h, self.dyn_x, self.dyn_tau)),
                float(np.interp(r_over_h, self.dyn_x, self.dyn_gain)))

    # ---- interface ----------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self._lag = np.full(2, np.nan)  # the static map's and the thrust's first-order lags; NaN: not started
        self.ou = np.zeros(3)
        self._stepped = False

    @property
    def last(self) -> dict:
        """The last step's parts (N): static lift, its target, the dynamic and
        unsteady parts, the rotors' lift ratios, the lateral force; empty
        before the first step. Read from the step's output when asked (the
        100 Hz loop never does)."""
        if not self._stepped:
            return {}
        out = self._out
        return {"static_N": float(out[OUT_STATIC]), "static_target_N": float(out[OUT_TARGET]),
                "dynamic_N": float(out[OUT_DYN]), "unsteady_N": out[OUT_UNST:OUT_UNST + 3].copy(),
                "eta": self._eta_out.copy(), "lateral_N": out[OUT_LAT:OUT_LAT + 2].copy()}

    def step(self, inp: AeroInput, scene: Scene, dt_s: float) -> np.ndarray:
        if scene is not self._geometry_of:  # packed once per scene (a flight may switch scenes)
            self._geometry = pack_scene(scene)
            self._geometry_of = scene
        T = np.asarray(inp.rotor_thrust_N, dtype=float)
        if len(self._eta_out) != len(T):
            self._eta_out = np.empty(len(T))
        normals = self.rng.standard_normal(3) if self.unsteady else self._no_draw
        out = self._out
        reduced_residual_step(T, np.ascontiguousarray(inp.rotor_pos_enu_m, dtype=float), float(inp.vel_enu_m_s[2]),
                              self._geometry, dt_s, self._par, self._ax_max, self._eta.packed, self._sigma.packed,
                              self._lat_packed, self._lat is not None, self.dyn_x, self.dyn_tau, self.dyn_gain,
                              self.unsteady, normals, self._lag, self.ou, out, self._eta_out)
        self._stepped = True
        return out[OUT_F:OUT_F + 3].copy()


def load_default(seed: int | None = 0) -> ReducedLBMResidual:
    """The shipped reduced model (what a ``--residual reduced`` choice would call)."""
    return ReducedLBMResidual.from_file(DEFAULT_PATH, seed=seed)
