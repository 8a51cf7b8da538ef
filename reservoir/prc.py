"""The paper's deep photonic reservoir computer (deep PRC), emulated.

Architecture (paper, Sec. "Deep PRC module"; Shen et al., Optica 10:1745, 2023)
---------------------------------------------------------------------------
Three inputs ``u = [vz_up_m_s, thrust_up_N, z_up_m]`` (world ENU, z up, SI),
each modulated onto its own master laser (wavelength-division multiplexing,
one input mask per channel), are combined and injected into slave laser 1;
slave lasers 1 -> 2 -> 3 -> 4 are cascaded by unidirectional injection
locking. Every slave laser has an optical feedback loop of delay
``tau = theta * N`` that makes ``N`` virtual nodes (``theta`` the node time).
The features are the intensities of all virtual nodes of all layers
(4 x 50 = 200 by default); a linear readout (:class:`reservoir.Ridge`) maps
them to the prediction.

Time compression
----------------
A photonic delay of about 1 ns forgets everything between two 10 ms control
samples. The emulation therefore feeds the control samples back to back, one
sample per delay period: the reservoir's memory spans samples (ticks), not
wall-clock time, and the emulated optical time between two ticks is one
delay ``tau`` (1 ns by default), whatever the control rate. The hardware
would do the same with a sample-and-hold modulator clocked at 1/tau.

Two modes
---------
``mode="laser"``
    Lang–Kobayashi rate equations for each slave laser (complex field E in
    sqrt(photons), carrier number N)::

        dE/dt = ½(1+iα)(G − 1/τ_p) E + κ_fb e^{iφ} E(t−τ) + κ_inj E_inj(t)
        dN/dt = J/q − N/τ_s − G|E|²,     G = g_n (N − N_0) / (1 + s|E|²)

    ``κ_fb = 10^(feedback_db/20) / τ_in`` and ``κ_inj = 10^(injection_db/20)
    / τ_in`` (field ratios, τ_in the internal round trip). Layer 1 is injected
    by the masters, ``E_inj = E_ref (1 + μ Σ_c m_c,i u_c / n_inputs)`` with
    ``E_ref`` the free-running slave amplitude, ``m_c`` channel c's mask and
    ``u_c`` the input scaled to [-1, 1]; layer l+1 by the field of layer l.
    By default (``wdm_detuning_GHz=None``) the channels are one coherent
    injected field whose amplitude carries the sum of the masked channels,
    at zero detuning (injection locked): the masks alone tell the channels
    apart. With ``wdm_detuning_GHz`` (e.g. :data:`WDM_DETUNING_GHZ`) each
    channel rides its own master carrier, Lang–Kobayashi with several
    injected fields (the injection term of Lang & Kobayashi, IEEE JQE 16:347,
    1980, ``κ_inj E_inj(t) e^{−iΔω t}`` as in /work/shared/reference, summed
    over the masters of the paper's Fig. 2: "each master laser operating at a
    distinct wavelength ... combined by an optical coupler")::

        κ_inj Σ_c (E_ref / √n_inputs) (1 + μ m_c,i u_c) e^{−iΔω_c t}

    (the injected power split equally; at zero detuning this is the summed
    field 10 log10(n_inputs) dB stronger). The beat notes between the
    carriers are resolved by the integration (dt = 5 ps against a 40 ps beat
    at 25 GHz). Integration: Heun's method on
    a grid of step ``dt`` (θ/dt integer); the delay and the cascade fall on
    grid points, so no interpolation. Optional spontaneous-emission noise
    (``noise_beta > 0``, Euler–Maruyama increment after each Heun step, drawn
    from the reservoir's seeded generator). Node features are ``|E|² / P_ref``
    at the end of each node's slot (P_ref the free-running photon number).

``mode="map"``
    A reduced discrete-time model of the same cascade, one update per node::

        x_i(n) = A x_{i−1}(n) + (1 − A) F(GAIN d_i(n) + ETA x_i(n−1)
                                            + CARRY x_i(n−2) + BIAS)

    with ring closure ``x_{−1}(n) = x_{N−1}(n−1)``, ``d_i`` the master drive
    (layer 1) or ``sqrt(x_i)`` of the layer above (the upstream field
    amplitude), and F a clamped cubic. ``A`` is the laser's node-to-node
    inertia ``exp(−θ/T)``, ``ETA`` the delayed feedback, ``CARRY`` the slow
    carrier memory. :func:`reservoir.calibration.calibrate_map` fits these
    per layer to the laser mode's node intensities (teacher-forced least
    squares, then checked free-running); the defaults in
    :data:`CALIBRATED_MAP` came from it, and the docstring there says how
    close the map is to the laser.

Input scaling is part of the model: :meth:`DeepPRC.fit_scaling` sets per
channel the range that maps to [-1, 1] (clipped beyond); it is in the
configuration, in :meth:`DeepPRC.config_hash` and in saved files.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import _kernels as K
from .predictor import check_series as _check_series

_F64 = np.dtype(np.float64)  # a native float64 array's dtype is this very object

__all__ = [
    "DeepPRC",
    "LAYER_KEYS",
    "OPERATING_POINTS",
    "WDM_DETUNING_GHZ",
    "LaserParams",
    "db_to_power_ratio",
    "db_to_field_ratio",
    "CALIBRATED_MAP",
    "ReservoirStateError",
]

MODES = ("laser", "map")
CALIBRATIONS = ("paper", "grid")
#: the map calibrated over an injection x feedback grid
#: (``python -m reservoir.calibration --grid``; provenance and fidelity inside)
MAP_GRID_FILE = Path(__file__).with_name("data") / "map_calibration_grid.json"
#: a grid point whose map strays further from the laser than this (held-out
#: NRMSE of any layer's node states) is outside the calibrated range: the map
#: refuses to fly between it and its neighbours (the paper's point, the one
#: CALIBRATED_MAP is fitted at, reaches 0.53 in layer 4)
GRID_MAX_NRMSE = 0.6
Q_E = 1.602176634e-19  # elementary charge (C)


def db_to_power_ratio(db: float) -> float:
    """Power ratio of a level in dB: ``10**(db/10)`` (−5 dB -> 0.316)."""
    return 10.0 ** (float(db) / 10.0)


def db_to_field_ratio(db: float) -> float:
    """Field (amplitude) ratio of a level in dB: ``10**(db/20)``.

    −30 dB feedback -> 0.0316, −5 dB injection -> 0.562.
    """
    return 10.0 ** (float(db) / 20.0)


class ReservoirStateError(ValueError):
    """A state given to :meth:`DeepPRC.set_state` does not fit this reservoir."""


@dataclass(frozen=True)
class LaserParams:
    """Slave-laser parameters (SI), after Estébanez et al. 2021's emulation code.

    They act as hyper-parameters; the paper did not tune them.

    Integration accuracy (node intensities over 300 random input samples,
    NRMSE against RK4 at dt = 0.25 ps, layers 1..4): the default RK4 at
    dt = 5 ps (theta / 4) 0.1 %, 1.0 %, 1.6 %, 2.1 %; RK4 at 6.7 ps (theta / 3,
    about 1.3x faster) 0.3 %, 2.1 %, 3.5 %, 4.9 %; Heun at 4 ps 4.6 %, 13 %,
    20 %, 27 %; Heun at 2 ps 1.1 %, 3.1 %, 5.1 %, 6.7 %.
    """

    alpha: float = 3.0  # linewidth enhancement factor (1)
    g_n: float = 1.2e4  # differential gain (1/s)
    n0: float = 1.5e8  # carrier number at transparency (1)
    s: float = 5e-7  # gain compression (1)
    tau_s: float = 2e-9  # carrier lifetime (s)
    tau_p: float = 2e-12  # photon lifetime (s)
    tau_in: float = 10e-12  # internal round-trip time (s)
    pump: float = 1.5  # bias current J / J_th (1); J_th about 15.4 mA
    theta: float = 20e-12  # node time (s); delay tau = theta * n_nodes
    dt: float = 5e-12  # integration step (s); theta / dt must be an integer
    input_depth: float = 0.5  # modulation depth mu of the masters (1)
    feedback_phase: float = 0.0  # feedback phase phi (rad)
    noise_beta: float = 0.0  # spontaneous-emission factor beta_sp (1); 0: off
    scheme: str = "rk4"  # integrator: "heun" (2 stages) or "rk4" (4 stages)

    @property
    def n_th(self) -> float:
        """Threshold carrier number N_0 + 1/(g_n tau_p)."""
        return self.n0 + 1.0 / (self.g_n * self.tau_p)

    @property
    def j_th_A(self) -> float:
        """Threshold current (A)."""
        return Q_E * self.n_th / self.tau_s

    def free_running(self) -> tuple[float, float]:
        """Free-running steady state (photon number P, carrier number N)."""
        jq = self.pump * self.n_th / self.tau_s
        # G(N, P) = 1/tau_p and J/q - N/tau_s = P/tau_p, solved by fixed point
        p = max((jq - self.n_th / self.tau_s) * self.tau_p, 1.0)
        for _ in range(200):
            n = self.n0 + (1.0 + self.s * p) / (self.g_n * self.tau_p)
            p_new = max((jq - n / self.tau_s) * self.tau_p, 1e-9)
            if abs(p_new - p) <= 1e-12 * p:
                break
            p = 0.5 * (p + p_new)
        return p, n


def _map_row(a1=0.0, a2=0.0, b1=0.0, b2=0.0, eta=0.0, carry=0.0, gain=1.0, bias=0.0,
             c=(0.0, 1.0, 0.0, 0.0), fmax=10.0, mu=0.5, clip=1.0, xmax=10.0) -> np.ndarray:
    """One layer's row of map parameters (see reservoir/_kernels.py, M_*)."""
    r = np.zeros(K.N_MAP_PARAMS)
    r[K.M_A1], r[K.M_A2], r[K.M_B1], r[K.M_B2] = a1, a2, b1, b2
    r[K.M_ETA], r[K.M_CARRY], r[K.M_GAIN], r[K.M_BIAS] = eta, carry, gain, bias
    r[K.M_C0 : K.M_C3 + 1] = c
    r[K.M_FMAX], r[K.M_MU], r[K.M_CLIP], r[K.M_XMAX] = fmax, mu, clip, xmax
    return r


#: Map parameters calibrated against the laser mode (default LaserParams,
#: -5 dB injection, -30 dB feedback, 4 x 50 nodes, 3 inputs, seed 0) by
#: ``python -m reservoir.calibration`` (see :mod:`reservoir.calibration`).
#: Row l is layer l: A1, A2, B1, B2, ETA, CARRY, GAIN, BIAS, C0..C3, FMAX, MU,
#: CLIP, XMAX (reservoir/_kernels.py, M_*).
#: Measured closeness, free-running map vs laser on a fresh 400-sample random
#: input (node intensities, per layer 1..4): NRMSE 0.17, 0.26, 0.34, 0.53;
#: correlation 0.986, 0.966, 0.940, 0.849. Teacher-forced one-step
#: NRMSE 0.16, 0.16, 0.14, 0.29.
CALIBRATED_MAP: dict = {
    "source": "reservoir.calibration.calibrate_map(), defaults, seed 0",
    "free_run_nrmse": [0.168, 0.258, 0.34, 0.529],
    "free_run_corr": [0.986, 0.966, 0.94, 0.849],
    "params": [
        [0.211228, -0.27011, -0.209459, -0.389928, 0.061025, 0.00055, 1.0, 0.0, 2.488589, -0.40398, 1.046937, -0.267803, 12.519031, 0.5, 1.0, 3.129758],
        [-0.049808, -0.505632, 20.0, -4.812864, 0.001345, -0.000759, 1.0, 0.0, -0.141494, 0.461466, -0.306249, 0.087627, 14.886033, 0.5, 1.0, 3.721508],
        [-0.18631, -0.386049, 5.249938, 0.292361, 0.005754, -0.001221, 1.0, 0.0, 1.038324, -3.097887, 3.193935, -0.902012, 22.575126, 0.5, 1.0, 5.643782],
        [-0.225777, -0.450242, 2.180807, 0.619377, 0.00395, 0.000594, 1.0, 0.0, 1.556378, -4.372726, 4.30959, -1.077548, 26.610591, 0.5, 1.0, 6.652648],
    ],
}


#: Detunings of the three WDM master carriers from the slave's free-running
#: frequency (GHz): the middle channel at the slave's frequency, the outer two
#: 25 GHz away on either side (whole multiples of the 1 GHz clock, so the beat
#: pattern repeats every sample). Chosen by the channels' separability with a
#: shared input mask (laser, 1 x 20 nodes, memory capacity of each channel
#: over delays 0..3, of 4): at the memory point summed 1.2/1.6/1.2, carriers
#: ±25 GHz 2.9/3.7/3.9, ±50 and ±100 GHz ~0 (the slave loses the lock); at
#: the paper's point summed 1.2/1.5/1.2, ±25 GHz 1.4/2.1/2.2.
WDM_DETUNING_GHZ = (-25.0, 0.0, 25.0)

#: What :class:`DeepPRC`'s ``layers`` may set per layer.
LAYER_KEYS = ("injection_db", "feedback_db", "feedback_phase", "delay_offset_nodes")

#: Named operating points: the keywords of :class:`DeepPRC` (and the
#: :class:`LaserParams` fields under "laser") that each sets. The caller's
#: explicit keywords win.
#:
#: ``"paper"``: the reference paper's point (−5 dB injection, −30 dB
#: feedback, a synchronous ring, modulation depth 0.5): the default.
#:
#: ``"memory"``: chosen with ``python -m tools.bench_memory`` sweeps of the
#: laser emulation (memory capacity and NARMA10, 4 x 50 nodes, seed 0; the
#: sweep and its findings are in tools/bench_memory.py's docstring). The
#: paper's point forgets within ~4 samples because (1) the modulation depth
#: 0.5 drives the injection-locked intensity response far into its nonlinear
#: range (linear memory capacity 10 at depth 0.5, 19 at 0.05, 23 at 0.01,
#: at −5/−15 dB), (2) the feedback 25 dB below the injection gives a
#: delay-loop gain of about κ_fb/κ_inj = 0.056 per sample, so a sample's
#: trace is gone after one or two round trips, and (3) a synchronous ring
#: (delay = clock cycle) keeps every node its own short memory. Here the
#: feedback is 6 dB below an equal-power injection (loop gain 0.5; stronger
#: feedback than about 5 dB below the injection loses the injection lock
#: and the memory with it), its phase 3π/8 makes it add to the locked
#: field's response instead of against it, and a delay two node times
#: longer than the clock cycle (``delay_offset_nodes=2``) turns the 50
#: nodes into a ring that passes each sample on to its neighbours.
#:
#: On the UAV residual the memory point does worse, so "paper" stays the
#: default (validation seeds 21 and 22, ``python -m harness demo --predictor
#: prc-laser --seed S`` in the confined scene: altitude RMSE cut by 73.5 /
#: 74.3 % at "paper", 63.6 / 65.1 % at "memory"; the map 75.3 / 74.8 %): the
#: residual wants the inputs' nonlinear, nearly instantaneous effect, which
#: the 0.01 modulation depth all but linearises (offline prediction NRMSE
#: 0.244 / 0.220 at "paper", 0.260 / 0.239 at "memory", 0.244 / 0.220 at
#: "memory" with depth 0.1).
OPERATING_POINTS: dict[str, dict] = {
    "paper": {"injection_db": -5.0, "feedback_db": -30.0, "delay_offset_nodes": 0,
              "laser": {"input_depth": 0.5, "feedback_phase": 0.0}},
    "memory": {"injection_db": 0.0, "feedback_db": -6.0, "delay_offset_nodes": 2,
               "laser": {"input_depth": 0.01, "feedback_phase": 3.0 * math.pi / 8.0}},
}


class DeepPRC:
    """Deep photonic reservoir: ``n_layers`` cascaded delay lasers, WDM input.

    Parameters
    ----------
    n_layers, n_nodes, n_inputs:
        Cascade depth, virtual nodes per layer (delay tau = theta * n_nodes),
        input channels (one master laser each). Defaults 4, 50, 3.
    injection_db, feedback_db:
        Injection and feedback ratios in dB (field ratio 10^(dB/20)); default
        the operating point's.
    point:
        Name of an operating point in :data:`OPERATING_POINTS` ("paper", the
        default, or "memory"): the injection, feedback, delay offset and the
        laser's modulation depth and feedback phase, unless given explicitly.
    mode:
        ``"map"`` (reduced model, fast) or ``"laser"`` (Lang–Kobayashi).
    seed:
        int, ``np.random.Generator`` or None: draws the input masks (and the
        spontaneous-emission noise in laser mode).
    laser:
        :class:`LaserParams` or a dict of its fields.
    map_params:
        (n_layers, N_MAP_PARAMS) array for the map mode; default the
        calibration in :data:`CALIBRATED_MAP` (its last layer repeated when
        ``n_layers`` is larger), which is fitted at the "paper" point: the
        map refuses another injection, feedback or delay offset without
        ``map_params`` (a ValueError naming the calibrated point).
    clip:
        Scaled inputs are clipped to [-clip, clip] (the modulator saturates).
    delay_offset_nodes:
        Delay ``tau = theta * (n_nodes + delay_offset_nodes)`` (laser mode),
        0 by default as in the paper (the operating point's); 1 makes a
        desynchronised ring.
    wdm_detuning_GHz:
        None (default): the channels are summed into one coherent injected
        field (the masks carry them apart). A sequence of ``n_inputs``
        detunings (GHz, from the slave's free-running frequency, whole
        multiples of the clock rate 1/(n_nodes theta), 1 GHz by default),
        e.g. :data:`WDM_DETUNING_GHZ`: each channel rides its own master
        carrier (laser mode only; see the module docstring).
    layers:
        Laser mode: None (default: every layer at the reservoir-wide
        injection, feedback, feedback phase and delay offset) or one dict per
        layer overriding any of ``injection_db`` (layer 0: the masters'
        injection; layer l: layer l - 1's into layer l), ``feedback_db``,
        ``feedback_phase`` (rad) and ``delay_offset_nodes`` for that layer's
        own laser and feedback loop (the paper's Fig. 2 gives each layer its
        own delay, tau_1..tau_4). See :meth:`layer_points`.
    calibration:
        Map mode: ``"paper"`` (default, :data:`CALIBRATED_MAP`, fitted at the
        paper's point only) or ``"grid"`` (:data:`MAP_GRID_FILE`: the map
        fitted at every point of an injection x feedback grid and
        interpolated bilinearly between them; refused outside the grid,
        with the range in the error). ``calibration_fidelity`` then holds
        the nearest grid point's measured closeness to the laser.
    """

    def __init__(
        self,
        n_layers: int = 4,
        n_nodes: int = 50,
        n_inputs: int = 3,
        injection_db: float | None = None,
        feedback_db: float | None = None,
        mode: str = "map",
        seed: int | np.random.Generator | None = 0,
        laser: LaserParams | dict | None = None,
        map_params: np.ndarray | None = None,
        clip: float = 1.0,
        delay_offset_nodes: int | None = None,
        point: str = "paper",
        wdm_detuning_GHz=None,
        calibration: str = "paper",
        layers=None,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if point not in OPERATING_POINTS:
            raise ValueError(f"point must be one of {tuple(OPERATING_POINTS)}, got {point!r}")
        op = OPERATING_POINTS[point]
        injection_db = op["injection_db"] if injection_db is None else injection_db
        feedback_db = op["feedback_db"] if feedback_db is None else feedback_db
        delay_offset_nodes = op["delay_offset_nodes"] if delay_offset_nodes is None else delay_offset_nodes
        if laser is None:
            laser = dict(op["laser"])
        elif isinstance(laser, dict):
            laser = {**op["laser"], **laser}
        for name, v in (("n_layers", n_layers), ("n_nodes", n_nodes), ("n_inputs", n_inputs)):
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not (math.isfinite(injection_db) and math.isfinite(feedback_db)):
            raise ValueError("injection_db and feedback_db must be finite")
        if delay_offset_nodes < 0 or int(delay_offset_nodes) != delay_offset_nodes:
            raise ValueError("delay_offset_nodes must be a non-negative integer")
        if not clip > 0:
            raise ValueError("clip must be > 0")
        self.n_layers = int(n_layers)
        self.n_nodes = int(n_nodes)
        self.n_inputs = int(n_inputs)
        self.injection_db = float(injection_db)
        self.feedback_db = float(feedback_db)
        self.mode = mode
        # what step() checks on every call, computed once
        self._is_map = mode == "map"
        self._u_shape = (self.n_inputs,)
        self._n_out = self.n_layers * self.n_nodes
        self.clip = float(clip)
        self.delay_offset_nodes = int(delay_offset_nodes)
        self.point = point
        if calibration not in CALIBRATIONS:
            raise ValueError(f"calibration must be one of {CALIBRATIONS}, got {calibration!r}")
        if calibration != "paper" and mode != "map":
            raise ValueError("calibration= chooses the reduced map's parameters: mode='map' only")
        self.calibration = calibration
        self.calibration_fidelity = None
        if wdm_detuning_GHz is not None:
            if mode != "laser":
                raise ValueError("WDM carriers are emulated in laser mode only (the map sums the channels)")
            det = np.asarray(wdm_detuning_GHz, dtype=np.float64).reshape(-1)
            if det.shape != (self.n_inputs,) or not np.all(np.isfinite(det)):
                raise ValueError(f"wdm_detuning_GHz needs {self.n_inputs} finite values, got {wdm_detuning_GHz!r}")
            self.wdm_detuning_GHz = tuple(float(x) for x in det)
        else:
            self.wdm_detuning_GHz = None
        if isinstance(laser, dict):
            unknown = set(laser) - {f.name for f in fields(LaserParams)}
            if unknown:
                raise ValueError(f"unknown laser parameter(s) {sorted(unknown)}")
            laser = LaserParams(**laser)
        self.laser = laser
        self.layers = None if layers is None else self._check_layers(layers)
        self.seed_repr = seed if isinstance(seed, (int, np.integer)) or seed is None else "generator"
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        # one mask per WDM channel, uniform in [-1, 1]
        self.masks = rng.uniform(-1.0, 1.0, size=(self.n_inputs, self.n_nodes))
        self._noise_rng = np.random.default_rng(rng.integers(0, 2**63 - 1))
        self._lo = np.full(self.n_inputs, -1.0)
        self._inv_half = np.ones(self.n_inputs)
        self.scaling_fitted = False
        self._drive = np.empty(self.n_nodes)
        if mode == "laser":
            self._setup_laser()
        else:
            if map_params is None and calibration == "grid":
                map_params, self.calibration_fidelity = self._grid_params()
            elif map_params is None:
                self._check_map_calibrated(point)
            self._setup_map(map_params)
        self._rest = self._compute_rest_state()
        self.reset()

    # ------------------------------------------------------------ set-up
    def _check_layers(self, layers) -> tuple:
        if self.mode != "laser":
            raise ValueError("layers= sets each laser's own injection and feedback: mode='laser' only "
                             "(the map is calibrated for one operating point)")
        try:
            layers = list(layers)
        except TypeError:
            raise ValueError(f"layers must be a sequence of {self.n_layers} dicts, got {layers!r}") from None
        if len(layers) != self.n_layers:
            raise ValueError(f"layers needs one dict per layer ({self.n_layers}), got {len(layers)}")
        out = []
        for i, d in enumerate(layers):
            if not isinstance(d, dict):
                raise ValueError(f"layers[{i}] must be a dict, got {d!r}")
            unknown = set(d) - set(LAYER_KEYS)
            if unknown:
                raise ValueError(f"layers[{i}]: unknown key(s) {sorted(unknown)}; known: {', '.join(LAYER_KEYS)}")
            row = {**self._uniform_layer(), **d}
            for k in ("injection_db", "feedback_db", "feedback_phase"):
                v = row[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"layers[{i}].{k} must be a finite number, got {v!r}")
                row[k] = float(v)
            off = row["delay_offset_nodes"]
            if isinstance(off, bool) or not isinstance(off, (int, np.integer)) or off < 0:
                raise ValueError(f"layers[{i}].delay_offset_nodes must be a non-negative integer, got {off!r}")
            row["delay_offset_nodes"] = int(off)
            out.append(row)
        return tuple(out)

    def _uniform_layer(self) -> dict:
        return {"injection_db": self.injection_db, "feedback_db": self.feedback_db,
                "feedback_phase": float(self.laser.feedback_phase), "delay_offset_nodes": self.delay_offset_nodes}

    def layer_points(self) -> list[dict]:
        """Each layer's ``injection_db``, ``feedback_db``, ``feedback_phase``
        and ``delay_offset_nodes`` (laser mode): ``layers`` where given, else
        the reservoir-wide values for every layer."""
        if self.layers is not None:
            return [dict(row) for row in self.layers]
        return [self._uniform_layer() for _ in range(self.n_layers)]

    def _check_map_calibrated(self, point: str) -> None:
        """The map's parameters are a fit at one operating point: refuse another
        (it would ignore the injection, feedback and delay offset asked for)."""
        cal = OPERATING_POINTS["paper"]
        got = (self.injection_db, self.feedback_db, self.delay_offset_nodes)
        want = (cal["injection_db"], cal["feedback_db"], cal["delay_offset_nodes"])
        if point != "paper" or got != want:
            raise ValueError(
                f"the reduced map is calibrated at operating point 'paper' only (injection {want[0]:g} dB, "
                f"feedback {want[1]:g} dB, delay offset {want[2]} nodes: CALIBRATED_MAP), got point {point!r}, "
                f"injection {got[0]:g} dB, feedback {got[1]:g} dB, delay offset {got[2]}; "
                "use mode='laser' there, or give map_params")

    def _grid_params(self) -> tuple[np.ndarray, dict]:
        """Map parameters at this reservoir's injection and feedback, bilinear
        between the four surrounding points of the grid calibration."""
        g = _map_grid()
        grid = g["grid"]
        inj_ax = np.asarray(grid["injection_db"])
        fb_ax = np.asarray(grid["feedback_db"])
        where = (f"the grid calibration covers injection {inj_ax[0]:g}..{inj_ax[-1]:g} dB, feedback "
                 f"{fb_ax[0]:g}..{fb_ax[-1]:g} dB, {grid['n_nodes']} nodes, up to {grid['n_layers']} layers, "
                 f"{grid['n_inputs']} inputs, delay offset {grid['delay_offset_nodes']}, the default laser")
        ok = (inj_ax[0] <= self.injection_db <= inj_ax[-1] and fb_ax[0] <= self.feedback_db <= fb_ax[-1]
              and self.n_nodes == grid["n_nodes"] and self.n_layers <= grid["n_layers"]
              and self.n_inputs == grid["n_inputs"] and self.delay_offset_nodes == grid["delay_offset_nodes"]
              and asdict(self.laser) == grid["laser"] and self.clip == grid["clip"])
        if not ok:
            raise ValueError(f"{where}; got injection {self.injection_db:g} dB, feedback {self.feedback_db:g} dB, "
                             f"{self.n_nodes} nodes, {self.n_layers} layers, {self.n_inputs} inputs, delay offset "
                             f"{self.delay_offset_nodes}{'' if asdict(self.laser) == grid['laser'] else ', other laser parameters'}")
        pts = {(p["injection_db"], p["feedback_db"]): p for p in g["points"]}

        def bracket(ax, v):
            j = int(np.clip(np.searchsorted(ax, v, side="right") - 1, 0, len(ax) - 2)) if len(ax) > 1 else 0
            if len(ax) == 1:
                return 0, 0, 0.0
            return j, j + 1, (v - ax[j]) / (ax[j + 1] - ax[j])

        i0, i1, wi = bracket(inj_ax, self.injection_db)
        f0, f1, wf = bracket(fb_ax, self.feedback_db)
        mp = np.zeros((self.n_layers, K.N_MAP_PARAMS))
        for ii, a in ((i0, 1.0 - wi), (i1, wi)):
            for ff, b in ((f0, 1.0 - wf), (f1, wf)):
                if a * b:
                    pt = pts[(inj_ax[ii], fb_ax[ff])]
                    worst = max(pt["held_out_nrmse"][: self.n_layers])
                    if not worst <= GRID_MAX_NRMSE:  # (NaN fails too)
                        raise ValueError(
                            f"the reduced map does not follow the laser near injection {self.injection_db:g} dB, "
                            f"feedback {self.feedback_db:g} dB: at the grid point {pt['injection_db']:g} / "
                            f"{pt['feedback_db']:g} dB its node states stray from the laser's by NRMSE {worst:.3g} "
                            f"(> {GRID_MAX_NRMSE}); use mode='laser' there")
                    mp += a * b * np.asarray(pt["params"])[: self.n_layers]
        for l in range(self.n_layers):
            if np.max(np.abs(np.roots([1.0, -mp[l, K.M_A1], -mp[l, K.M_A2]]))) >= 1.0:
                raise ValueError(f"the interpolated map is unstable at layer {l + 1} here ({where})")
        near = pts[(inj_ax[i0 if wi < 0.5 else i1], fb_ax[f0 if wf < 0.5 else f1])]
        fid = {k: near[k] for k in ("injection_db", "feedback_db", "held_out_nrmse", "held_out_corr",
                                    "narma10_nrmse")}
        return mp, fid

    def _setup_laser(self) -> None:
        lp = self.laser
        masks = self.masks
        if lp.scheme not in ("heun", "rk4"):
            raise ValueError(f"laser scheme must be 'heun' or 'rk4', got {lp.scheme!r}")
        sub = lp.theta / lp.dt
        if abs(sub - round(sub)) > 1e-6 or round(sub) < 1:
            raise ValueError(f"theta / dt must be a positive integer, got {sub:.4g}")
        sub = int(round(sub))
        pref, nss = lp.free_running()
        p = np.zeros(K.N_LASER_PARAMS)
        p[K.P_ALPHA] = lp.alpha
        p[K.P_GN] = lp.g_n
        p[K.P_N0] = lp.n0
        p[K.P_S] = lp.s
        p[K.P_INV_TAU_S] = 1.0 / lp.tau_s
        p[K.P_INV_TAU_P] = 1.0 / lp.tau_p
        p[K.P_J_Q] = lp.pump * lp.n_th / lp.tau_s
        p[K.P_EREF] = math.sqrt(pref)
        p[K.P_MU] = lp.input_depth
        p[K.P_DT] = lp.dt
        p[K.P_NOISE] = lp.noise_beta
        p[K.P_SUB] = sub
        p[K.P_PREF] = pref
        p[K.P_CLIP] = self.clip
        p[K.P_SCHEME] = {"heun": 0, "rk4": 1}[lp.scheme]
        nw = self.n_inputs if self.wdm_detuning_GHz is not None else 0
        p[K.P_WDM] = 1.0 if nw else 0.0
        self._sub = sub
        self._K = self.n_nodes * sub
        lay = np.zeros((self.n_layers, K.N_LAYER_PARAMS))
        for l, row in enumerate(self.layer_points()):
            kfb = db_to_field_ratio(row["feedback_db"]) / lp.tau_in
            lay[l, K.Y_KFR] = kfb * math.cos(row["feedback_phase"])
            lay[l, K.Y_KFI] = kfb * math.sin(row["feedback_phase"])
            lay[l, K.Y_KINJ] = db_to_field_ratio(row["injection_db"]) / lp.tau_in
            lay[l, K.Y_DELAY] = (self.n_nodes + row["delay_offset_nodes"]) * sub
        # the history holds the longest layer's delay line
        self._D = int(lay[:, K.Y_DELAY].max())
        width = self._D + self._K + 1
        L, n, n_in = self.n_layers, self.n_nodes, self.n_inputs
        blob, views = _pack(K.LHDR, [(n_in,), (n_in,), (n_in, n), (K.N_LASER_PARAMS,), (L, K.N_LAYER_PARAMS),
                                     (L, width), (L, width), (L,), (n,), (nw, n), (4, nw, self._K + 1)])
        blob[:4] = (n_in, L, n, width)
        self._blob = blob
        # numpy views into the blob: the packed kernel sees the same memory
        (self._lo, self._inv_half, self.masks, self._p, self._lay, self._tre, self._tim, self._car,
         self._drive, _, trig) = views
        self._lay[:] = lay
        if nw:
            clock_hz = 1.0 / (self.n_nodes * lp.theta)
            det = np.asarray(self.wdm_detuning_GHz) * 1e9
            whole = det / clock_hz
            if np.any(np.abs(whole - np.round(whole)) > 1e-6):
                raise ValueError(f"wdm_detuning_GHz must be whole multiples of the clock rate "
                                 f"{clock_hz / 1e9:.6g} GHz, got {list(self.wdm_detuning_GHz)}")
            tk = np.arange(self._K + 1) * lp.dt
            ph = 2.0 * np.pi * det[:, None] * tk[None, :]
            phm = ph + np.pi * det[:, None] * lp.dt
            # e^{-i dw t}: cos and -sin at the grid points and the midpoints
            trig[0], trig[1], trig[2], trig[3] = np.cos(ph), -np.sin(ph), np.cos(phm), -np.sin(phm)
        self._lo[:] = -1.0
        self._inv_half[:] = 1.0
        self.masks[:] = masks
        self._p[:] = p
        self._carriers_free = nss
        self._to_free_running()
        if lp.noise_beta > 0:
            self._noise = np.empty((self.n_layers, self._K, 2))
        else:
            self._noise = np.zeros((1, 1, 2))
        self._out = np.empty(self.n_features)

    def _setup_map(self, map_params) -> None:
        if map_params is None:
            base = CALIBRATED_MAP["params"]
            if base is None:
                base = default_map_params(1)
            base = np.asarray(base, dtype=np.float64)
            rows = [base[min(l, len(base) - 1)] for l in range(self.n_layers)]
            mp = np.array(rows)
        else:
            mp = np.array(map_params, dtype=np.float64)
            if mp.shape != (self.n_layers, K.N_MAP_PARAMS):
                raise ValueError(
                    f"map_params must have shape ({self.n_layers}, {K.N_MAP_PARAMS}), got {mp.shape}"
                )
            if not np.all(np.isfinite(mp)):
                raise ValueError("map_params contains NaN or inf")
        mp[:, K.M_CLIP] = self.clip
        L, n, n_in = self.n_layers, self.n_nodes, self.n_inputs
        blob, views = _pack(K.HDR, [(n_in,), (n_in,), (n_in, n), (L, K.N_MAP_PARAMS), (L, n), (L, n + 2), (n,)])
        blob[:3] = (n_in, L, n)
        self._blob = blob
        # numpy views into the blob: the packed kernel sees the same memory
        self._lo, self._inv_half, masks, self._mp, self._x, self._aux, self._drive = views
        self._lo[:] = -1.0
        self._inv_half[:] = 1.0
        masks[:] = self.masks
        self.masks = masks
        self._mp[:] = mp
        self._out = np.empty(self.n_features)

    def _to_free_running(self) -> None:
        """Every layer's field and carriers at the free-running slave's (laser mode)."""
        self._tre[:] = self._p[K.P_EREF]
        self._tim[:] = 0.0
        self._car[:] = self._carriers_free

    def _compute_rest_state(self) -> dict:
        """State after driving with mid-range inputs long enough to settle."""
        lo, ih = self._lo.copy(), self._inv_half.copy()
        self._lo[:] = -1.0
        self._inv_half[:] = 1.0
        try:
            if self.mode == "map":
                self._x[:] = 1.0
                self._aux[:] = 1.0
            else:
                # from the free-running state each time, so that a reservoir
                # rebuilt from its config rests where the original did (a
                # layer outside the injection lock does not settle)
                self._to_free_running()
            zero = np.zeros((60 if self.mode == "laser" else 100, self.n_inputs))
            self._run_raw(zero, noise=False)
            return self._snapshot(with_rng=False)
        finally:
            self._lo[:] = lo
            self._inv_half[:] = ih

    # ------------------------------------------------------------ properties
    @property
    def n_features(self) -> int:
        """Node states per step, ``n_layers * n_nodes``."""
        return self.n_layers * self.n_nodes

    @property
    def input_scaling(self) -> dict:
        """Per-channel ranges ``lo``/``hi`` that map to [-1, 1] (input units)."""
        lo = self._lo.copy()
        return {"lo": lo.tolist(), "hi": (lo + 2.0 / self._inv_half).tolist()}

    @property
    def delay_s(self) -> float:
        """Emulated optical delay, one control sample (s); with ``layers``, the
        reservoir-wide one (:meth:`layer_points` has each layer's offset)."""
        return self.laser.theta * (self.n_nodes + self.delay_offset_nodes)

    # ------------------------------------------------------------ scaling
    def fit_scaling(self, U, margin: float = 0.05) -> "DeepPRC":
        """Set the input ranges from data ``U`` (T, n_inputs): [min, max] ± margin·range.

        A constant channel gets a unit half-range around its value.
        """
        U = _check_series(U, self.n_inputs)
        if len(U) == 0:
            raise ValueError("fit_scaling needs at least one sample")
        lo = U.min(axis=0)
        hi = U.max(axis=0)
        span = hi - lo
        const = span <= 1e-12 * np.maximum(1.0, np.abs(lo))
        span = np.where(const, 2.0, span)
        lo = np.where(const, lo - 1.0, lo - margin * span)
        hi = np.where(const, hi + 1.0, hi + margin * span)
        return self.set_scaling(lo, hi)

    def set_scaling(self, lo, hi) -> "DeepPRC":
        """Map ``lo`` -> -1 and ``hi`` -> +1 per channel (input units)."""
        lo = np.asarray(lo, dtype=np.float64).reshape(-1)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1)
        if lo.shape != (self.n_inputs,) or hi.shape != (self.n_inputs,):
            raise ValueError(f"scaling needs {self.n_inputs} lo and hi values")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
            raise ValueError(f"scaling must be finite with hi > lo, got lo={lo}, hi={hi}")
        self._lo[:] = lo
        self._inv_half[:] = 2.0 / (hi - lo)
        self.scaling_fitted = True
        return self

    # ------------------------------------------------------------ stepping
    def step(self, u, out: np.ndarray | None = None) -> np.ndarray:
        """Feed one sample ``u`` (n_inputs,), e.g. [vz_up_m_s, thrust_up_N, z_up_m].

        Returns the node features (n_features,), a new array (or ``out``
        when given, a float64 array of that shape, filled in place).
        Raises ValueError on a wrong shape or a NaN/inf sample (the state is
        then unchanged).
        """
        if type(u) is not np.ndarray or u.dtype is not _F64:
            u = np.asarray(u, dtype=np.float64)
        if u.shape != self._u_shape:
            raise ValueError(f"expected one sample of shape ({self.n_inputs},), got {u.shape}")
        if out is None:
            out = np.empty(self._n_out)
        elif out.shape != (self._n_out,) or out.dtype is not _F64:
            raise ValueError(f"out must be a float64 array of shape ({self.n_features},)")
        if self._is_map:
            rc = K.map_step_packed(u, self._blob, out)
        else:
            if self._p[K.P_NOISE] > 0:
                self._noise_rng.standard_normal(out=self._noise)
            rc = K.laser_step_packed(u, self._blob, self._noise, out)
        if rc:
            raise ValueError(f"input sample contains NaN or inf: {u.tolist()}")
        return out

    def step_readout(self, u, w: np.ndarray, b: float) -> float:
        """Feed one sample and return ``w @ features + b`` in one kernel call (map mode).

        ``w`` a float64 (n_features,) array. The features are not returned
        (use :meth:`step` for those). ValueError on a bad sample.
        """
        if type(u) is not np.ndarray or u.dtype is not _F64:
            u = np.asarray(u, dtype=np.float64)
        if u.shape != self._u_shape:
            raise ValueError(f"expected one sample of shape ({self.n_inputs},), got {u.shape}")
        if self._is_map:
            v = K.map_step_readout_packed(u, self._blob, self._out, w, b)
            if v != v:
                raise ValueError(f"input sample contains NaN or inf: {u.tolist()}")
            return v
        return float(w @ self.step(u, out=self._out)) + b

    def run(self, U) -> np.ndarray:
        """Feed every row of ``U`` (T, n_inputs) in order; features (T, n_features).

        Raises ValueError, before touching the state, if any row is NaN/inf.
        """
        U = _check_series(U, self.n_inputs)
        return self._run_raw(U, noise=True)

    def _run_raw(self, U, noise: bool) -> np.ndarray:
        U = np.ascontiguousarray(U, dtype=np.float64)
        out = np.empty((len(U), self.n_features))
        if self.mode == "map":
            rc = K.map_run(U, self._lo, self._inv_half, self.masks, self._mp, self._x, self._aux, self._drive, out)
        elif self._p[K.P_NOISE] > 0:
            # noise for a chunk of rows at a time (12.8 kB per row at 4 x 50)
            rc = 0
            for a in range(0, len(U), 512):
                b = min(a + 512, len(U))
                if noise:
                    nz = self._noise_rng.standard_normal((b - a,) + self._noise.shape)
                else:
                    nz = np.zeros((b - a,) + self._noise.shape)
                rc = K.laser_run_packed(U[a:b], self._blob, nz, out[a:b])
                if rc:
                    rc += a
                    break
        else:
            nz = np.zeros((1,) + self._noise.shape)
            rc = K.laser_run_packed(U, self._blob, nz, out)
        if rc:
            raise ValueError(f"input series contains NaN or inf (row {rc - 1})")
        return out

    # ------------------------------------------------------------ state
    def reset(self) -> None:
        """Return to the rest state (settled under mid-range input)."""
        self._restore(self._rest)

    def _snapshot(self, with_rng: bool = True) -> dict:
        if self.mode == "map":
            st = {"mode": "map", "x": self._x.copy(), "aux": self._aux.copy()}
        else:
            st = {"mode": "laser", "field_re": self._tre.copy(), "field_im": self._tim.copy(),
                  "carriers": self._car.copy()}
            if with_rng and self._p[K.P_NOISE] > 0:
                st["rng"] = json.dumps(self._noise_rng.bit_generator.state, default=int)
        return st

    def _restore(self, st: dict) -> None:
        if self.mode == "map":
            self._x[:] = st["x"]
            self._aux[:] = st["aux"]
        else:
            self._tre[:] = st["field_re"]
            self._tim[:] = st["field_im"]
            self._car[:] = st["carriers"]
            if "rng" in st:
                self._noise_rng.bit_generator.state = json.loads(st["rng"])

    def get_state(self) -> dict:
        """Snapshot of the dynamic state (copies; arrays and strings only)."""
        return self._snapshot()

    def set_state(self, state: dict) -> None:
        """Restore a snapshot from :meth:`get_state` of a reservoir like this one."""
        if not isinstance(state, dict) or state.get("mode") != self.mode:
            raise ReservoirStateError(f"not a {self.mode}-mode reservoir state")
        ref = self._snapshot(with_rng=False)
        for k, v in ref.items():
            if k == "mode":
                continue
            if k not in state:
                raise ReservoirStateError(f"state lacks {k!r}")
            a = np.asarray(state[k])
            if a.shape != v.shape:
                raise ReservoirStateError(f"state {k!r} has shape {a.shape}, this reservoir {v.shape}")
            if not np.all(np.isfinite(a)):
                raise ReservoirStateError(f"state {k!r} contains NaN or inf")
        self._restore(state)

    # ------------------------------------------------------------ config
    def config(self) -> dict:
        """Everything that defines the features, as plain JSON-able data.

        (The masks are arrays, saved beside it; :meth:`config_hash` covers them.)
        """
        cfg = {
            "kind": "DeepPRC",
            "mode": self.mode,
            "n_layers": self.n_layers,
            "n_nodes": self.n_nodes,
            "n_inputs": self.n_inputs,
            "injection_db": self.injection_db,
            "feedback_db": self.feedback_db,
            "clip": self.clip,
            "delay_offset_nodes": self.delay_offset_nodes,
            "seed": self.seed_repr if not isinstance(self.seed_repr, np.integer) else int(self.seed_repr),
            "input_scaling": self.input_scaling,
        }
        if self.calibration != "paper":
            cfg["calibration"] = self.calibration  # (absent: CALIBRATED_MAP, as before the grid existed)
        if self.mode == "laser":
            cfg["laser"] = asdict(self.laser)
            if self.wdm_detuning_GHz is not None:  # (absent: the summed field, as before WDM existed)
                cfg["wdm_detuning_GHz"] = list(self.wdm_detuning_GHz)
            if self.layers is not None:  # (absent: every layer alike, as before per-layer points existed)
                cfg["layers"] = [dict(row) for row in self.layers]
        else:
            cfg["map_params"] = self._mp.tolist()
        return cfg

    def config_hash(self) -> str:
        """SHA-256 over the configuration, the masks and the input scaling.

        The configuration is fixed at construction; the digest is kept until
        the input scaling or the masks change (every readout swap in flight
        checks it; computing it costs ~0.15 ms)."""
        key = (self._lo.tobytes(), self._inv_half.tobytes(), np.ascontiguousarray(self.masks).tobytes())
        memo = getattr(self, "_hash_memo", None)
        if memo is not None and memo[0] == key:
            return memo[1]
        h = hashlib.sha256()
        h.update(json.dumps(self.config(), sort_keys=True).encode())
        h.update(np.ascontiguousarray(self.masks).tobytes())
        digest = h.hexdigest()
        self._hash_memo = (key, digest)
        return digest

    @classmethod
    def from_config(cls, cfg: dict, masks: np.ndarray) -> "DeepPRC":
        """Rebuild from :meth:`config` and the saved masks."""
        try:
            kw = dict(
                n_layers=cfg["n_layers"], n_nodes=cfg["n_nodes"], n_inputs=cfg["n_inputs"],
                injection_db=cfg["injection_db"], feedback_db=cfg["feedback_db"], mode=cfg["mode"],
                clip=cfg["clip"], delay_offset_nodes=cfg["delay_offset_nodes"],
            )
            if cfg["mode"] == "laser":
                kw["laser"] = dict(cfg["laser"])
                kw["wdm_detuning_GHz"] = cfg.get("wdm_detuning_GHz")
                kw["layers"] = cfg.get("layers")
            else:
                kw["map_params"] = np.asarray(cfg["map_params"], dtype=np.float64)
                kw["calibration"] = cfg.get("calibration", "paper")
            sc = cfg["input_scaling"]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"reservoir configuration is incomplete: {exc!r}") from None
        masks = np.asarray(masks, dtype=np.float64)
        if masks.shape != (kw["n_inputs"], kw["n_nodes"]) or not np.all(np.isfinite(masks)):
            raise ValueError(f"masks have shape {masks.shape}, expected ({kw['n_inputs']}, {kw['n_nodes']})")
        res = cls(seed=0, **kw)
        res.masks[:] = masks
        res.seed_repr = cfg.get("seed")
        res.set_scaling(sc["lo"], sc["hi"])
        res.scaling_fitted = True
        res._rest = res._compute_rest_state()
        res.reset()
        return res

    def emulation_flops_per_step(self) -> int:
        """Rough floating-point operations of one emulated step (digital cost)."""
        if self.mode == "map":
            return self.n_inputs * self.n_nodes * 2 + self.n_features * 14
        return self.n_layers * self._K * 75

    def __repr__(self) -> str:
        return (
            f"DeepPRC(mode={self.mode!r}, n_layers={self.n_layers}, n_nodes={self.n_nodes}, "
            f"n_inputs={self.n_inputs}, injection_db={self.injection_db}, feedback_db={self.feedback_db})"
        )


@lru_cache(maxsize=1)
def _map_grid() -> dict:
    """The grid calibration shipped in :data:`MAP_GRID_FILE` (read once)."""
    try:
        g = json.loads(MAP_GRID_FILE.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{MAP_GRID_FILE}: no readable grid calibration ({exc}); make it with "
                         "python -m reservoir.calibration --grid") from None
    if g.get("format") != "prc-companion/map-calibration-grid" or g.get("version") != 1:
        raise ValueError(f"{MAP_GRID_FILE}: not a version-1 map grid calibration")
    return g


def _pack(header: int, shapes: list) -> tuple[np.ndarray, list]:
    """One float64 blob of ``header`` floats then arrays of ``shapes``; the
    offsets are written into the header after its first ``header - len(shapes)``
    slots. Returns the blob and numpy views of each array into it."""
    sizes = [int(np.prod(sh)) for sh in shapes]
    offs = np.cumsum([header] + sizes[:-1])
    blob = np.zeros(header + sum(sizes))
    blob[header - len(shapes) : header] = offs
    return blob, [blob[o : o + z].reshape(sh) for o, z, sh in zip(offs, sizes, shapes)]


def default_map_params(n_layers: int) -> np.ndarray:
    """Uncalibrated map parameters (a plausible starting point)."""
    return np.tile(_map_row(a1=0.4, eta=0.3, c=(0.0, 0.6, 0.0, 0.0)), (n_layers, 1))
