"""Lattice-Boltzmann solver: generated stream-collide kernel plus boundaries.

Everything here is in lattice units (dx = dt = 1, reference density 1);
:mod:`flowsim.lbm.units` maps to SI. One step is

1. boundaries fill the slots that the next sweep reads from outside the
   fluid (the ghost layer and the solid cells): periodic copies, open faces
   (pressure outlet: equilibrium at rest density and the adjacent cell's
   velocity, taken every ``OUTLET_VELOCITY_EVERY`` steps and held between),
   then the wall links: halfway bounce-back on no-slip
   walls (domain faces and voxelised solids, with a wall velocity for
   moving lids), specular reflection on free-slip and wall-function faces
   and on the faces of wall-function solids (``wall_function_solid``),
   the latter with the log law's wall shear stress (Reichardt's profile at
   the first cell's tangential velocity, updated every
   ``WALL_STRESS_EVERY`` steps) carried by the reflected populations;
2. momentum exchange on the registered bodies (force the fluid puts on them);
3. the fused stream-collide kernel (BGK + Smagorinsky + Guo forcing, see
   :mod:`flowsim.lbm.kernels`). Where the force is declared zero outside a
   few boxes (:meth:`LBMSolver.limit_force_to`; the rotor disks do this) the
   whole box is swept by the kernel without the force terms and only those
   boxes again by the forced one. There, with the LES closure on, every
   ``SGS_EVERY``-th sweep of the whole box computes each cell's Smagorinsky
   relaxation rate and stores it, and the sweeps between relax at the
   stored rates (the closure is a third of the kernel's arithmetic); the
   force boxes compute theirs at every sweep, and so does a forced sweep of
   the whole box (a solver whose force is not limited: the small test and
   validation cases; every rotor rig limits it) and the 2-D lattice.

Both holds are short against the flow they follow: at 0.04 m (dt 0.1 ms)
the open faces' velocity is at most 0.9 ms old and a rate 0.3 ms, while
the rotors' 5.4 m/s inflow takes 7 ms to cross a cell. Held or taken at
every step, the 0.04 m ground-effect, ceiling and duct validations give
the same thrust ratios to the 3 decimals recorded before the holds, and
the duct's with its wall-function pipe (2026-12-18) to 0.0003
(tests/lbm/test_solver_3d.py compares a small hover both ways).

Streaming (``streaming=``): ``"aa"`` (the default) keeps one array and
alternates lbmpy's two in-place AA steps, a *push* step (from the state after
a local step, whose populations sit in the opposite slots of their own cell)
and a *local* step (from the state after a push, whose populations sit in the
cells they stream to). The boundaries are the same physics in three index
maps: before a pull sweep, before a push step (the slots the push reads), and
before a local step (the slots the push could not fill: those whose source is
a ghost or a solid). ``"pull"`` is the two-array scheme (read the neighbours
from ``src``, write ``dst``, swap), kept as the reference that the AA scheme is
tested against (tests/lbm/test_streaming.py: the same flow to float32
rounding). AA moves 2 instead of 3 arrays' worth of memory per step.

Cost (96^3 hover box, 2 threads, AVX2; see tools/bench_lbm.py; six rounds
on 2026-12-18, 32-43 GB/s of copy bandwidth): a whole step 5.2-6.5 ms
median (137-170 MLUPS, 1.00-1.11x lbmpy's bare two-array kernel in the same
runs; 7.6-9.7 ms with two arrays), the kernel timed alone 3.6-4.5 ms and the
boundaries 0.7-0.9 ms; with z fastest in memory (the rule before
:func:`default_fast_axis`), on 2026-12-17, 1.08-1.38x slower than x fastest.
The open faces' pressure outlets are swept row by
row in one parallel numba pass (:func:`_bc.outlet_faces`): rows along the
fastest axis are contiguous, a face across it (the x faces of a rotor rig)
touches one cache line per cell and population, 18 for reading a cell's
velocity and 5 for writing, which is why the velocity is held. Bounce-back
and the disks are compiled loops over their few links and cells. (Swept over
both threads, the floor's 46 000 wall links took 0.23 instead of 1.1 ms
timed alone with z fastest, but no less within a step, cold, with either
axis fastest; that was left out.) Within a step the boundaries cost 1.4-2.0
ms (the whole step less the kernel and the disks), more than timed alone:
the lines they touch are cold after a sweep of the whole lattice. The
small tasks are compiled too (the wall-function stress, the bodies'
momentum exchange, the force boxes' saved slots): in NumPy they cost
0.3 ms a step together.

Arrays: populations are stored zero-centred (``f_i - w_i``). :attr:`LBMSolver.f`
is the state after a step, post-collision, pre-streaming, in either scheme.
Axis order everywhere is ``[x, y(, z)]``; vector fields carry their component
last (``force[x, y, z, k]``).
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from . import _bc
from .kernels import StencilInfo, empty_field, spatial_order, stencil_for_dim, stream_collide_kernel

FACES = ("x-", "x+", "y-", "y+", "z-", "z+")
KINDS = ("wall", "slip", "wall-function", "open", "periodic")
SOLID_FACE = ("wall", "slip", "wall-function")  # kinds whose ghost layer is solid
SPECULAR = ("slip", "wall-function")  # kinds that reflect specularly
KAPPA = 0.41  # von Karman constant of the log law (reichardt_u_plus)
WALL_STRESS_EVERY = 20  # steps between updates of the wall-function stress (2 ms of flow at 0.04 m)
OUTLET_VELOCITY_EVERY = 10  # steps between updates of the open faces' velocity (1 ms of flow at 0.04 m)
SGS_EVERY = 4  # steps for which a cell's Smagorinsky relaxation rate is held (0.4 ms of flow at 0.04 m)
STREAMING = ("aa", "pull")
# boundary maps, by what the next sweep is: a pull sweep, an AA push step
# (from the state after a local step), an AA local step (after a push)
_PULL, _PRE_PUSH, _PRE_LOCAL = "pull", "pre-push", "pre-local"


class _Every:
    """A task held between runs: due every ``n`` steps, ``n`` being the
    module constant ``name`` (read at each step, so that a test can change
    it), and at the first step after :meth:`reset`."""

    def __init__(self, name: str):
        self.name = name
        self.since = None  # steps since it ran (None: due now)

    def due(self) -> bool:
        """Whether the task runs at this step, counting the step."""
        if self.since is None or self.since >= globals()[self.name]:
            self.since = 1
            return True
        self.since += 1
        return False

    def reset(self) -> None:
        """Due at the next step (a new state)."""
        self.since = None


def default_fast_axis(shape: tuple[int, ...], boundaries: Mapping[str, str]) -> int:
    """The spatial axis put fastest in memory: the one with the fewest solid
    faces (walls, free-slip and wall-function faces), then the longest, then
    the first.

    A face across the fastest axis touches a cache line per cell and
    population it reads or writes; one along it reads and writes whole rows.
    A solid face is swept as wall links, five per cell, each a read and a
    write; an open face writes five populations per cell (its velocity held
    between refreshes), so it is the cheaper one to cross (a periodic face,
    five populations copied per cell, counts with the open ones). A long
    fastest axis keeps the kernel's vector loops long, and it keeps the rotor
    disks' force boxes (a few cells thick in z) off the short axis. Measured
    side by side in one process (medians of 60-100 steps, 3-4 rounds, 2026-12-17):
    over a floor, x fastest against z fastest, 96x96x96 cells 5.1-6.6
    against 6.3-7.2 ms a step, 96x96x52 cells 3.9-4.1 against 4.8-6.4 ms;
    in the box culvert (walls on y and z, 96x96x64) x against y (the rule
    before) 4.5-5.1 against 5.0-6.1 ms.
    """
    d = len(shape)
    faces = FACES[: 2 * d]
    solid = [sum(boundaries[faces[2 * a + s]] in SOLID_FACE for s in (0, 1)) for a in range(d)]
    return min(range(d), key=lambda a: (solid[a], -shape[a], a))


def tau_from_nu(nu: float) -> float:
    """BGK relaxation time for a lattice kinematic viscosity (cs^2 = 1/3)."""
    return 3.0 * nu + 0.5


class LBMSolver:
    """D2Q9 (2-D shape) or D3Q19 (3-D shape) flow on a box of fluid cells.

    Parameters
    ----------
    shape : cells per axis (interior, without the ghost layer).
    nu : lattice kinematic viscosity (molecular); must be > 0.
    boundaries : face -> ``"wall"`` (no-slip, halfway bounce-back),
        ``"slip"`` (free slip: specular reflection), ``"wall-function"``
        (specular reflection plus the wall shear stress of the log law at
        the first cell's velocity: an equilibrium wall model for walls that
        the lattice cannot resolve), ``"open"`` (pressure outlet) or
        ``"periodic"``; faces not named are walls. Periodic faces come in pairs.
    moving_walls : face -> wall velocity (lattice units, one component per
        axis) for a face that is a wall (e.g. a cavity lid).
    solid : boolean mask of ``shape`` (solid cells inside the box: obstacles,
        voxelised scene surfaces) or of ``shape + 2`` (ghost layer included,
        so that e.g. a duct wall continues through an open face).
    wall_function_solid : boolean mask of ``shape``, solid cells (a subset
        of ``solid``) whose faces are wall-function walls instead of no-slip:
        a link from a fluid cell into one of them that crosses exactly one
        face (its fluid cell's neighbour across that face is solid, its
        neighbours along the link's other axes are not) reflects
        specularly and carries the log law's stress, as on a wall-function
        domain face; links across an edge or into a concave corner bounce
        back. For an axis-aligned body that the lattice cannot resolve (the
        airframe block of :mod:`.hover`).
    smagorinsky : Smagorinsky constant C_s of the LES closure (0: plain BGK).
    dtype : ``"float32"`` (default) or ``"float64"``.
    streaming : ``"aa"`` (default; one array, in place) or ``"pull"`` (two
        arrays); the same flow either way (see the module docstring).
    fast_axis : the spatial axis fastest in memory. ``None`` (default):
        :func:`default_fast_axis` (x in every rotor rig). The flow is the
        same either way.
    """

    def __init__(
        self,
        shape: tuple[int, ...],
        nu: float,
        *,
        boundaries: Mapping[str, str] | None = None,
        moving_walls: Mapping[str, tuple[float, ...]] | None = None,
        solid: np.ndarray | None = None,
        wall_function_solid: np.ndarray | None = None,
        smagorinsky: float = 0.0,
        dtype: str = "float32",
        streaming: str = "aa",
        fast_axis: int | None = None,
    ) -> None:
        shape = tuple(int(n) for n in shape)
        self.d = len(shape)
        self.st: StencilInfo = stencil_for_dim(self.d)
        if min(shape) < 2:
            raise ValueError(f"need at least 2 cells per axis, got shape {shape}")
        if not (nu > 0 and math.isfinite(nu)):
            raise ValueError(f"lattice viscosity must be positive and finite, got {nu}")
        if smagorinsky < 0:
            raise ValueError(f"Smagorinsky constant must be >= 0, got {smagorinsky}")
        if streaming not in STREAMING:
            raise ValueError(f"streaming must be one of {', '.join(STREAMING)}, not {streaming!r}")
        self.streaming = streaming
        self._aa = streaming == "aa"
        self.shape = shape
        self.nu = float(nu)
        self.tau = tau_from_nu(nu)
        self.omega = 1.0 / self.tau
        self.smagorinsky = float(smagorinsky)
        self.dtype = np.dtype(dtype)
        faces = FACES[: 2 * self.d]
        self.boundaries = {f: "wall" for f in faces}
        for face, kind in (boundaries or {}).items():
            if face not in faces:
                raise ValueError(f"unknown face {face!r} for a {self.d}-D box; faces: {', '.join(faces)}")
            if kind not in KINDS:
                raise ValueError(f"face {face}: kind must be one of {', '.join(KINDS)}, not {kind!r}")
            self.boundaries[face] = kind
        for a in range(self.d):
            lo, hi = self.boundaries[faces[2 * a]], self.boundaries[faces[2 * a + 1]]
            if (lo == "periodic") != (hi == "periodic"):
                raise ValueError(f"axis {'xyz'[a]}: periodic faces come in pairs ({lo}, {hi})")
        self.moving_walls = {}
        for face, u in (moving_walls or {}).items():
            if self.boundaries.get(face) != "wall":
                raise ValueError(f"moving wall on face {face!r}, which is not a wall (no-slip; "
                                 f"it is {self.boundaries.get(face)!r})")
            u = np.asarray(u, dtype=float)
            if u.shape != (self.d,):
                raise ValueError(f"wall velocity on {face} needs {self.d} components, got {u.shape}")
            self.moving_walls[face] = u

        if fast_axis is None:
            fast_axis = default_fast_axis(self.shape, self.boundaries)
        self.fast_axis = int(fast_axis)
        self._order = spatial_order(self.d, self.fast_axis)  # slowest .. fastest in memory
        # kernel of each parity: pull (buffer 0 -> 1, 1 -> 0); AA (push, local).
        # With the LES closure and the force limited to boxes, the whole
        # box's plain sweep comes in two kinds: one that computes the cells'
        # Smagorinsky rates and stores them, and one that relaxes at the
        # stored rates (every SGS_EVERY-th sweep stores); a forced sweep of
        # the whole box computes them every time. Built when first swept
        # (building one takes seconds)
        self._kinds = ("aa-push", "aa-local") if self._aa else ("pull", "pull")
        # (D3Q19 only: the 2-D lattice serves the validation cases alone)
        held = self.d == 3 and self.smagorinsky > 0 and SGS_EVERY > 1
        self._sgs_modes = ("store", "load") if held else ("compute",)  # of the plain sweep
        self._sgs_due = _Every("SGS_EVERY")  # the rates' store
        pshape = tuple(n + 2 for n in shape)
        self.pshape = pshape
        self.ncell_pad = int(np.prod(pshape))
        #: flat index stride of each spatial axis (padded grid)
        self._strides = np.zeros(self.d, dtype=np.int64)
        step = 1
        for a in reversed(self._order):
            self._strides[a] = step
            step *= pshape[a]
        nbuf = 1 if self._aa else 2
        self._buf = [None] * nbuf
        self._view = [None] * nbuf
        for k in range(nbuf):
            self._buf[k], self._view[k] = empty_field(pshape, self.st.q, self.dtype, self.fast_axis)
        self._fbuf, self._fview = empty_field(pshape, self.d, self.dtype, self.fast_axis)
        self._sgs_buf, sgs_view = empty_field(pshape, 1, self.dtype, self.fast_axis)
        #: each cell's relaxation rate as last stored (SGS_EVERY)
        self.sgs_rate = sgs_view[..., 0]
        self.sgs_rate[...] = self.omega
        self.interior = tuple(slice(1, n + 1) for n in shape)
        #: body force density (lattice units) on the fluid cells, ``[x, y(, z), k]``
        self.force = self._fview[self.interior]
        #: pull: the buffer holding the state; AA: 0 after a local step (next
        #: a push), 1 after a push (next a local step). Flips every step.
        self._parity = 0
        self.time_step = 0
        self._since_zeroed = 0

        solid_pad = np.zeros(pshape, dtype=bool)
        wall_u = np.zeros(pshape + (self.d,))
        for a in range(self.d):
            for side, face in ((0, faces[2 * a]), (1, faces[2 * a + 1])):
                if self.boundaries[face] in SOLID_FACE:
                    sl = [slice(None)] * self.d
                    sl[a] = 0 if side == 0 else pshape[a] - 1
                    solid_pad[tuple(sl)] = True
                    if face in self.moving_walls:
                        wall_u[tuple(sl)] = self.moving_walls[face]
        if solid is not None:
            solid = np.asarray(solid, dtype=bool)
            if solid.shape == shape:
                solid_pad[self.interior] |= solid
            elif solid.shape == pshape:  # ghost cells included (walls on open faces)
                solid_pad |= solid
            else:
                raise ValueError(f"solid mask has shape {solid.shape}; grid is {shape} ({pshape} with ghosts)")
        wf_pad = np.zeros(pshape, dtype=bool)  # wall-function solids
        if wall_function_solid is not None:
            wfs = np.asarray(wall_function_solid, dtype=bool)
            if wfs.shape != shape:
                raise ValueError(f"wall_function_solid has shape {wfs.shape}; grid is {shape}")
            if (wfs & ~solid_pad[self.interior]).any():
                raise ValueError("wall_function_solid covers fluid cells: they must be in the solid mask too")
            wf_pad[self.interior] = wfs
        for a in range(self.d):  # periodic images of solid cells are solid
            if self.boundaries[faces[2 * a]] == "periodic":
                n = shape[a]
                lo = [slice(None)] * self.d
                hi = [slice(None)] * self.d
                src_lo = [slice(None)] * self.d
                src_hi = [slice(None)] * self.d
                lo[a], src_lo[a], hi[a], src_hi[a] = 0, n, n + 1, 1
                for m in (solid_pad, wf_pad):
                    m[tuple(lo)] |= m[tuple(src_lo)]
                    m[tuple(hi)] |= m[tuple(src_hi)]
        self._wf_solid_pad = wf_pad
        self.solid_pad = solid_pad
        self.fluid = ~solid_pad[self.interior]  # (shape) fluid cells
        if not self.fluid.any():
            raise ValueError("the domain has no fluid cell")
        self._build_links(wall_u)
        self._build_faces()
        self._solid_flat = self._cell_flat(np.argwhere(solid_pad[self.interior]) + 1)
        self._bodies: dict[str, np.ndarray] = {}
        #: last momentum-exchange force on each registered body (lattice units)
        self.body_force: dict[str, np.ndarray] = {}
        self.set_equilibrium()
        self._kw = {m: [self._kernel_args(k, (slice(None),) * self.d, m) for k in range(2)]
                    for m in set(self._sgs_modes) | {"compute"}}
        #: None: the forced kernel sweeps the whole box; else (lo, hi) boxes
        #: of interior cells outside which the force is zero (limit_force_to)
        self.force_boxes: list[tuple[tuple[int, ...], tuple[int, ...]]] | None = None
        self._sweeps = None  # the whole box, forced: built at the first sweep

    # ---- set-up helpers -------------------------------------------------
    def _cell_flat(self, coords: np.ndarray) -> np.ndarray:
        """Flat cell index (without the population offset) of padded coords (n, d)."""
        if len(coords) == 0:
            return np.zeros(0, dtype=np.int64)
        return (np.asarray(coords, dtype=np.int64) @ self._strides).astype(np.int64)

    def _build_links(self, wall_u: np.ndarray) -> None:
        """Wall links: fluid cell xf pulls population i from a solid cell xs =
        xf - c_i, whose slot i is filled with the collided population j of a
        fluid cell p. Halfway bounce-back: j = opposite(i), p = xf. On a
        ``"slip"`` face (specular reflection): j = i with its normal component
        flipped, p = the fluid cell next to xs across the face, so only the
        normal momentum is reflected; links whose p is not an interior fluid
        cell (edges, corners) bounce back."""
        st, d = self.st, self.d
        faces = FACES[: 2 * self.d]
        fluid_cells = np.argwhere(self.fluid) + 1  # padded coords
        interior_fluid = np.zeros(self.pshape, dtype=bool)
        interior_fluid[self.interior] = self.fluid
        reflect = [np.array([int(np.flatnonzero((st.c == st.c[i] * np.where(np.arange(d) == a, -1, 1)).all(axis=1))[0])
                             for i in range(st.q)]) for a in range(d)]
        slip = [(a, 0 if s == 0 else self.shape[a] + 1, 1 if s == 0 else self.shape[a],
                 self.boundaries[faces[2 * a + s]] == "wall-function")
                for a in range(d) for s in (0, 1) if self.boundaries[faces[2 * a + s]] in SPECULAR]
        periodic = [a for a in range(d) if self.boundaries[faces[2 * a]] == "periodic"]

        def mirror_of(xs: np.ndarray, a: int, value) -> np.ndarray:
            """The cells xs moved to ``value`` along axis a (across a face),
            a periodic ghost standing for its image."""
            m = xs.copy()
            m[:, a] = value
            for b in periodic:
                m[:, b] = (m[:, b] - 1) % self.shape[b] + 1
            return m

        dst, src_q, src_cell, const, solid_cell, qs, wf = [], [], [], [], [], [], []
        for i in range(1, st.q):
            nb = fluid_cells - st.c[i]  # fluid cell pulls f_i from x - c_i
            hit = self.solid_pad[tuple(nb.T)]
            if not hit.any():
                continue
            xf, xs = fluid_cells[hit], nb[hit]
            j = np.full(len(xs), st.opposite[i])
            p = xf.copy()
            on_wf = np.full(len(xs), -1)  # the wall-function face's axis, -1 if none
            for a, g, inner, wall_fn in slip:
                mirror = mirror_of(xs, a, inner)
                use = (xs[:, a] == g) & interior_fluid[tuple(mirror.T)]
                j[use] = reflect[a][i]
                p[use] = mirror[use]
                if wall_fn:
                    on_wf[use] = a
            # faces of wall-function solids inside the box: the face crossed is
            # along the one axis a of c_i whose neighbour xf - c_ia e_a is solid
            body = self._wf_solid_pad[tuple(xs.T)] & (on_wf < 0) & (j == st.opposite[i])
            if body.any():
                axes = np.flatnonzero(st.c[i])
                across = np.stack([self.solid_pad[tuple((xf - st.c[i, a] * np.eye(d, dtype=np.int64)[a]).T)]
                                   for a in axes], axis=1)
                one = body & (across.sum(axis=1) == 1)
                for col, a in enumerate(axes):
                    mirror = mirror_of(xs, a, xf[:, a])
                    use = one & across[:, col] & interior_fluid[tuple(mirror.T)]
                    j[use] = reflect[a][i]
                    p[use] = mirror[use]
                    on_wf[use] = a
            dst.append(i * self.ncell_pad + self._cell_flat(xs))
            src_q.append(j)
            src_cell.append(p)
            uw = wall_u[tuple(xs.T)]  # (n, d)
            const.append(6.0 * st.w[i] * (uw @ st.c[i]))
            solid_cell.append(xs)
            qs.append(np.full(len(xs), i))
            wf.append(on_wf)
        cat = lambda a, dt: np.concatenate(a).astype(dt) if a else np.zeros(0, dt)  # noqa: E731
        self._link_dst = cat(dst, np.int64)
        self._link_q = cat(qs, np.int64)
        n = self.ncell_pad
        q_in, q_src = self._link_q, cat(src_q, np.int64)
        self._link_src_q = q_src  # the population each link reflects (opposite(i) on a no-slip link)
        p = np.concatenate(src_cell) if src_cell else np.zeros((0, d), np.int64)
        shift = self._flat_shift()
        cell_s, cell_p = self._link_dst - q_in * n, self._cell_flat(p)
        cell_f = cell_s + shift[q_in]
        # the same links for the AA steps: before a push, the solid slot the
        # push reads (opposite of i) takes p's collided population j, which the
        # local step left in p's slot opposite(j); before a local step, xf's
        # slot i takes what the push left in slot j of p + c_j
        opp = st.opposite
        self._links = {_PULL: (self._link_dst, q_src * n + cell_p),
                       _PRE_PUSH: (opp[q_in] * n + cell_s, opp[q_src] * n + cell_p),
                       _PRE_LOCAL: (q_in * n + cell_f, q_src * n + cell_p + shift[q_src])}
        self._link_const_walls = cat(const, np.float64)  # moving walls
        self._link_const = self._link_const_walls.astype(self.dtype)
        self._link_moving = bool(np.any(self._link_const != 0))
        # wall-function links: tangential part of c_i, and the fluid cell
        # whose velocity sets the stress (unique cells, each link's row in it)
        on_wf = cat(wf, np.int64)
        self._wf_links = np.flatnonzero(on_wf >= 0)
        c_t = st.c[self._link_q[self._wf_links]].astype(float)
        c_t[np.arange(len(c_t)), on_wf[self._wf_links]] = 0.0
        # one row per (cell, face): a cell in a corner of two wall-function
        # faces feels each wall's stress from its velocity along that wall
        key, self._wf_row = np.unique(cell_f[self._wf_links] * d + on_wf[self._wf_links], return_inverse=True)
        # a link carries its share of the stress only beside its partner (the
        # same row, the opposite tangential direction), which carries the
        # opposite share: the cell's mass stays put. At a face's edge (a body's
        # edge, an open face) the partner streams in from the fluid or bounces
        # back, and that tangential direction goes without stress
        digits = 3 ** np.arange(d)  # c_t's components (-1, 0, 1) as base-3 digits
        code = lambda ct: self._wf_row.astype(np.int64) * 3**d + ((ct + 1).astype(np.int64) @ digits)  # noqa: E731
        c_t[~np.isin(code(-c_t), code(c_t))] = 0.0
        self._wf_ct = c_t
        self._wf_cells = key // d
        self._wf_axis = (key % d).astype(np.int64)  # the axis of each row's face normal
        self._wf_u = np.empty((len(key), d))  # scratch: each row's velocity, then its wall stress
        self._c_f64 = st.c.astype(np.float64)
        #: mean wall shear stress on the wall-function faces (lattice units), for diagnostics
        self.wall_stress_mean = 0.0
        self._stress_due = _Every("WALL_STRESS_EVERY")
        if len(self._wf_links):
            self._link_moving = True
        self._link_solid = np.concatenate(solid_cell) if solid_cell else np.zeros((0, d), np.int64)
        for dst_k, _ in self._links.values():
            assert len(np.unique(dst_k)) == len(dst_k)

    def _build_faces(self) -> None:
        faces = FACES[: 2 * self.d]
        self._periodic = []  # (axis, n, populations out through the high face, through the low face)
        ghost, adj, face_id, inward, face_axis, face_sign = [], [], [], [], [], []  # open faces
        for a in range(self.d):
            lo, hi = faces[2 * a], faces[2 * a + 1]
            n = self.shape[a]
            if self.boundaries[lo] == "periodic":
                # with the populations that leave through the high and the low face
                self._periodic.append((a, n, np.flatnonzero(self.st.c[:, a] == 1),
                                       np.flatnonzero(self.st.c[:, a] == -1)))
            for face, g, j, sign in ((lo, 0, 1, +1), (hi, n + 1, n, -1)):
                if self.boundaries[face] != "open":
                    continue
                grids = [np.arange(m) for m in self.pshape]
                grids[a] = np.array([g])
                cg = np.stack(np.meshgrid(*grids, indexing="ij"), axis=-1).reshape(-1, self.d)
                cg = cg[~self.solid_pad[tuple(cg.T)]]  # solid ghosts stay walls
                ca = cg.copy()
                ca[:, a] = j
                # adjacent cell clipped into the interior (edges of the face)
                ca = np.clip(ca, 1, np.array(self.shape))
                ghost.append(self._cell_flat(cg))
                adj.append(self._cell_flat(ca))
                face_id.append(np.full(len(cg), len(inward)))
                inward.append(self.st.c[:, a] == sign)
                face_axis.append(a)
                face_sign.append(sign)
        cat = lambda v: np.concatenate(v) if v else np.zeros(0, np.int64)  # noqa: E731
        order = np.argsort(cat(ghost), kind="stable")
        self._open_ghost = cat(ghost)[order]
        self._open_adj = cat(adj)[order]
        self._open_face = cat(face_id)[order]
        self._open_inward = np.array(inward, dtype=np.bool_).reshape(-1, self.st.q)
        self._open_axis = np.array(face_axis, dtype=np.int64)
        self._open_sign = np.array(face_sign, dtype=np.float64)
        # the same faces for the row-by-row sweep (_bc.outlet_faces): a face
        # on axis a is swept in rows along b1, the faster in memory of the two
        # other axes, row after row along b2 (2-D: b2 is a dummy axis 2)
        dims = np.ones(3, dtype=np.int64)
        dims[: self.d] = self.pshape
        strides = np.zeros(3, dtype=np.int64)
        strides[: self.d] = self._strides
        planes = []  # (axis, ghost layer, adjacent layer, sign, inward pops, b1, b2)
        for a in range(self.d):
            others = sorted((b for b in range(self.d) if b != a), key=lambda b: strides[b])
            b1, b2 = (others[0], 2) if self.d == 2 else tuple(others)
            for face, g, j, sign in ((faces[2 * a], 0, 1, +1), (faces[2 * a + 1], self.shape[a] + 1, self.shape[a], -1)):
                if self.boundaries[face] == "open":
                    planes.append((a, g, j, sign, np.flatnonzero(self.st.c[:, a] == sign), b1, b2))
        nf = len(planes)
        n1max = max([1] + [int(dims[p[5]]) for p in planes])
        n2max = max([1] + [int(dims[p[6]]) for p in planes])
        pmax = max([1] + [len(p[4]) for p in planes])
        write = np.zeros((max(nf, 1), pmax, n2max, n1max), dtype=np.bool_)
        inward = np.full((max(nf, 1), pmax), -1, dtype=np.int64)
        rows = [0]
        coords = np.stack(np.meshgrid(*[np.arange(m) for m in self.pshape], indexing="ij"), axis=-1)
        for f, (a, g, j, sign, inw, b1, b2) in enumerate(planes):
            inward[f, : len(inw)] = inw
            cg = np.take(coords, g, axis=a)  # padded coords of the face's ghost cells, other axes in order
            fluid = ~np.take(self.solid_pad, g, axis=a)
            for p, i in enumerate(inw):
                wr = fluid.copy()
                for a2, g2, _, s2, inw2, *_ in planes[f + 1:]:  # a later face also writing (cell, i) wins
                    if a2 != a and i in inw2:
                        wr &= cg[..., a2] != g2
                if self.d == 2:
                    wr = wr[None, :]
                elif b1 < b2:  # np.take kept the other axes in order: (b1, b2) -> (o2, o1)
                    wr = wr.T
                write[f, p, : wr.shape[0], : wr.shape[1]] = wr
            rows.append(rows[-1] + int(dims[b2]))
        # the faces' rows interleaved: each thread's share holds some of each face
        order = sorted(range(rows[-1]), key=lambda r: (r - rows[int(np.searchsorted(rows, r, "right")) - 1], r))
        col = lambda k, dt: np.array([p[k] for p in planes], dt)  # noqa: E731
        self._outlet = (dims, strides, col(0, np.int64), col(5, np.int64), col(6, np.int64),
                        col(1, np.int64), col(2, np.int64), col(3, np.float64), np.array(rows, np.int64),
                        np.array(order, np.int64))
        self._outlet_inward = inward
        #: the values the open faces write (equilibria at their adjacent
        #: cells' velocity), refreshed every OUTLET_VELOCITY_EVERY steps
        self._outlet_cache = np.zeros(write.shape, dtype=np.float32)
        self._outlet_due = _Every("OUTLET_VELOCITY_EVERY")  # the refresh
        self._c_f = self.st.c.astype(self.dtype)  # (q, d)
        self._w1 = self.st.w.astype(self.dtype)  # (q,)
        # where each map reads population j of a cell x (slot, flat offset
        # from x) and where it puts the value the pull sweep would read from
        # ghost g (slot, offset from g): the pull sweep and the push step read
        # the ghost itself; before a local step the value goes straight to the
        # cell the push would have streamed it to, g + c_i, which must then
        # lie inside the box
        q = self.st.q
        ident, opp = np.arange(q, dtype=np.int64), self.st.opposite.astype(np.int64)
        shift = self._flat_shift()
        none = np.zeros(q, dtype=np.int64)
        inside = write.copy()
        for f, (a, g, j, sign, inw, b1, b2) in enumerate(planes):
            for p, i in enumerate(inw):
                ok1 = np.arange(n1max) + self.st.c[i, b1]
                ok1 = (ok1 >= 1) & (ok1 <= dims[b1] - 2) if dims[b1] > 1 else np.ones(n1max, bool)
                if self.d == 3:
                    ok2 = np.arange(n2max) + self.st.c[i, b2]
                    ok2 = (ok2 >= 1) & (ok2 <= dims[b2] - 2)
                else:
                    ok2 = np.ones(n2max, bool)
                inside[f, p] &= ok2[:, None] & ok1[None, :]
        self._outlet_maps = {_PULL: (write, ident, none, ident, none),
                             _PRE_PUSH: (write, opp, none, opp, none),
                             _PRE_LOCAL: (inside, ident, shift, ident, shift)}
        #: where the collided population i of cell x lies in the buffer, by
        #: what the last sweep was: (slot, flat offset from x)
        self._state_maps = {_PULL: (ident, none), _PRE_PUSH: (opp, none), _PRE_LOCAL: (ident, shift)}

    def _flat_shift(self) -> np.ndarray:
        """Flat index offset of the cell x + c_i from cell x, per population."""
        return (self.st.c.astype(np.int64) @ self._strides).astype(np.int64)

    # ---- state ----------------------------------------------------------
    @property
    def _next(self) -> str:
        """Which boundary map the next step applies (what its sweep reads)."""
        if not self._aa:
            return _PULL
        return _PRE_PUSH if self._parity == 0 else _PRE_LOCAL

    def _flat(self) -> np.ndarray:
        """The buffer that holds the state, flat (``[i * ncell_pad + cell]``)."""
        return self._buf[0 if self._aa else self._parity].reshape(-1)

    def state_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(flat, slot, offset)``: the collided population i of padded flat
        cell index x is ``flat[slot[i] * ncell_pad + x + offset[i]]`` (for
        compiled readers of a few cells, such as the rotor disks)."""
        slot, off = self._state_maps[self._next]
        return self._flat(), slot, off

    @property
    def f(self) -> np.ndarray:
        """Current populations (zero-centred, post-collision), ``[x, y(, z), i]``
        with the ghost layer. With two arrays this is the state itself; with
        AA streaming it is a copy, gathered from where the populations lie
        (ghost cells zero): read it, set the state with :meth:`set_populations`."""
        if not self._aa:
            return self._view[self._parity]
        view = self._view[0]
        out = np.zeros_like(view)
        slot, _ = self._state_maps[self._next]
        push = self._next == _PRE_LOCAL
        for i in range(self.st.q):
            ci = self.st.c[i] if push else np.zeros(self.d, np.int64)
            src = tuple(slice(1 + int(o), n + 1 + int(o)) for o, n in zip(ci, self.shape))
            out[self.interior + (i,)] = view[src + (int(slot[i]),)]
        return out

    def set_populations(self, f: np.ndarray) -> None:
        """Set the state to post-collision populations ``f`` (``[x, y(, z), i]``
        with the ghost layer, as :attr:`f` gives them; ghost values are
        ignored). Solid cells are zeroed."""
        f = np.asarray(f)
        if f.shape != self._view[0].shape:
            raise ValueError(f"populations must have shape {self._view[0].shape}, got {f.shape}")
        for v in self._view:
            v[...] = 0.0
        self._parity = 0
        if self._aa:  # as after a local step: population i in slot opposite(i)
            self._view[0][self.interior] = f[self.interior][..., self.st.opposite]
        else:
            self._view[0][self.interior] = f[self.interior]
        self._zero_solids()
        # a new state: its wall stress, its open faces' velocity and its
        # cells' Smagorinsky rates are due at the next step
        for task in (self._stress_due, self._outlet_due, self._sgs_due):
            task.reset()

    def set_equilibrium(self, rho: np.ndarray | float = 1.0, u: np.ndarray | None = None) -> None:
        """Initialise every cell to the equilibrium of density ``rho`` and
        velocity ``u`` (``[x, y(, z), k]`` on the interior)."""
        drho = np.broadcast_to(np.asarray(rho, dtype=float) - 1.0, self.shape)
        uu = np.zeros(self.shape + (self.d,)) if u is None else np.asarray(u, dtype=float)
        if uu.shape != self.shape + (self.d,):
            raise ValueError(f"velocity must have shape {self.shape + (self.d,)}, got {uu.shape}")
        f = np.zeros(self._view[0].shape, dtype=self.dtype)
        f[self.interior] = self.equilibrium(drho, uu)
        self.set_populations(f)
        if not self._aa:  # both buffers, as the pull sweep's ghost ring reads
            self._view[1][...] = self._view[0]
        self.time_step = 0

    def equilibrium(self, drho: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Zero-centred incompressible equilibrium ``f_eq - w``, ``[..., i]``."""
        cu = u @ self.st.c.T.astype(float)  # (..., q)
        usq = (u * u).sum(axis=-1)[..., None]
        return (self.st.w * (drho[..., None] + 3.0 * cu + 4.5 * cu * cu - 1.5 * usq)).astype(self.dtype)

    def _zero_solids(self) -> None:
        for buf in self._buf:
            flat = buf.reshape(-1)
            for i in range(self.st.q):
                flat[i * self.ncell_pad + self._solid_flat] = 0.0

    def density(self) -> np.ndarray:
        """Density on the interior (1 in solid cells)."""
        f = self.f[self.interior]
        rho = 1.0 + f.sum(axis=-1, dtype=np.float64)
        return np.where(self.fluid, rho, 1.0)

    def velocity(self) -> np.ndarray:
        """Fluid velocity ``[x, y(, z), k]`` on the interior (0 in solids).

        Incompressible model with Guo forcing: u = sum_i c_i f_i - F/2 from the
        post-collision populations (= the velocity the collision used)."""
        f = self.f[self.interior].astype(np.float64)
        u = f @ self.st.c.astype(float) - 0.5 * self.force.astype(np.float64)
        u[~self.fluid] = 0.0
        return u

    def mass(self) -> float:
        """Total mass deviation sum(rho - 1) over the fluid cells."""
        f = self.f[self.interior]
        return float(f.sum(axis=-1, dtype=np.float64)[self.fluid].sum())

    def add_body(self, name: str, mask: np.ndarray) -> int:
        """Register solid cells (mask of ``shape``) whose momentum-exchange force
        is computed every step into ``body_force[name]``; returns its link count."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.shape:
            raise ValueError(f"body mask has shape {mask.shape}, grid is {self.shape}")
        if (mask & self.fluid).any():
            raise ValueError(f"body {name!r} covers fluid cells: add it to the solid mask")
        xs = self._link_solid - 1  # solid end of each link, interior coordinates
        faces = FACES[: 2 * self.d]
        for a in range(self.d):  # a periodic ghost stands for its image
            if self.boundaries[faces[2 * a]] == "periodic":
                xs[:, a] %= self.shape[a]
        on_interior = ((xs >= 0) & (xs < np.array(self.shape))).all(axis=1)
        inside = mask[tuple(xs.clip(0, np.array(self.shape) - 1).T)]
        sel = np.flatnonzero(inside & on_interior)
        self._bodies[name] = sel
        self.body_force[name] = np.zeros(self.d)
        return len(sel)

    def limit_force_to(self, boxes) -> None:
        """Declare the body force zero outside ``boxes`` (a list of ``(lo, hi)``
        interior cell index ranges, ``lo`` inclusive, ``hi`` exclusive; ``[]``:
        no force anywhere; ``None``: anywhere, the default).

        The whole box is then swept by the kernel without the force terms
        (Guo forcing nearly doubles the kernel's arithmetic, and with the
        Smagorinsky terms made the sweep 1.5x slower) and only the boxes
        again by a single-threaded forced kernel, which overwrites their
        cells with the forced update (in place, with AA streaming: the slots
        a box's cells read are saved before the whole-box sweep and put back
        for the forced one; overlapping boxes are merged). Boxes that nearly
        fill their hull are swept as the hull. Force written
        outside the boxes afterwards is ignored by the collision (it still
        enters :meth:`velocity`), so the force must be zero there now; that
        is checked.
        """
        if boxes is None:
            self.force_boxes = None
            self._sweeps = None
            return
        norm = []
        outside = np.ones(self.shape, dtype=bool)
        for lo, hi in boxes:
            lo = tuple(max(0, int(v)) for v in lo)
            hi = tuple(min(n, int(v)) for v, n in zip(hi, self.shape))
            if len(lo) != self.d or len(hi) != self.d:
                raise ValueError(f"force box {lo}, {hi} needs {self.d} indices per corner")
            if any(h <= l for l, h in zip(lo, hi)):
                continue
            norm.append((lo, hi))
            outside[tuple(slice(l, h) for l, h in zip(lo, hi))] = False
        if np.any(self.force[outside] != 0):
            raise ValueError("the body force is not zero outside the given force boxes")
        if self._aa:
            norm = _merge_overlapping(norm)
        norm = _hull_if_compact(norm)
        self.force_boxes = norm
        self._sweeps = {m: [] for m in self._sgs_modes}
        for m in self._sgs_modes:
            for k in range(2):
                kind = self._kinds[k]
                plain = stream_collide_kernel(self.st.name, self.dtype.name, False, True, streaming=kind,
                                              fast_axis=self.fast_axis, sgs_rate=m)
                # the boxes' cells compute their rates every step (they are few)
                forced = stream_collide_kernel(self.st.name, self.dtype.name, True, True, openmp=False,
                                               streaming=kind, fast_axis=self.fast_axis)
                kw = {key: v for key, v in self._kw[m][k].items() if key != "F"}
                boxes_k = [(forced.fn, self._kernel_args(k, tuple(slice(l, h + 2) for l, h in zip(lo, hi)),
                                                         "compute"))  # with the ghost ring
                           for lo, hi in norm]
                saves = self._box_slots(norm, kind) if kind != "pull" else np.zeros(0, np.int64)
                self._sweeps[m].append(((plain.fn, kw), saves, boxes_k))
        #: room for the saved slots (the larger parity's)
        self._saved = np.empty(max(len(sw[1]) for sw in self._sweeps[self._sgs_modes[0]]), self.dtype)

    def _box_slots(self, boxes: list, kind: str) -> np.ndarray:
        """Flat indices, sorted, of the slots that an AA step of ``kind``
        reads (and writes) for the cells of ``boxes`` (interior ranges): a
        local step its cells' own slots, a push slot j of the cells x + c_j."""
        idx = []
        for lo, hi in boxes:
            cells = np.stack(np.meshgrid(*[np.arange(l + 1, h + 1) for l, h in zip(lo, hi)], indexing="ij"),
                             axis=-1).reshape(-1, self.d)
            for j in range(self.st.q):
                shift = self.st.c[j] if kind == "aa-push" else 0
                idx.append(j * self.ncell_pad + self._cell_flat(cells + shift))
        return np.sort(np.concatenate(idx)) if idx else np.zeros(0, np.int64)

    def _whole_box_kernel(self, mode: str, k: int):
        """The forced kernel of parity k and Smagorinsky-rate mode ``mode``
        (the whole box's sweep when the force is not limited to boxes)."""
        return stream_collide_kernel(self.st.name, self.dtype.name, True, True, streaming=self._kinds[k],
                                     fast_axis=self.fast_axis, sgs_rate=mode)

    def _kernel_args(self, k: int, sl: tuple, mode: str) -> dict:
        """Keyword arguments of the kernel of parity k and Smagorinsky-rate
        mode ``mode`` on the sub-box ``sl`` (slices of the padded grid,
        ghost ring included)."""
        kw = dict(F=self._fview[sl])
        if mode != "load":
            kw.update(omega=self.dtype.type(self.omega), c_smag=self.dtype.type(self.smagorinsky))
        if mode != "compute":
            kw.update(w_sgs=self.sgs_rate[sl])
        if self._aa:
            kw.update(f=self._view[0][sl])
        else:
            kw.update(src=self._view[k][sl], dst=self._view[1 - k][sl])
        return kw

    def _take_sgs_mode(self) -> str:
        """Which kernel kind this sweep runs (see ``SGS_EVERY``), counted as swept."""
        if self.force_boxes is None or len(self._sgs_modes) == 1:
            self._sgs_due.reset()  # nothing stored: the next held sweep stores
            return "compute"
        return "store" if self._sgs_due.due() else "load"

    def collide_stream(self) -> None:
        """The kernel sweep(s) of this step (no boundaries, no flip of the
        parity): what :meth:`step` does after the boundaries."""
        if self._sweeps is None:
            self._sweeps = {"compute": [((self._whole_box_kernel("compute", k).fn, self._kw["compute"][k]),
                                         np.zeros(0, np.int64), []) for k in range(2)]}
        (fn, kw), saves, boxes = self._sweeps[self._take_sgs_mode()][self._parity]
        if len(saves):
            flat = self._flat()
            kept = self._saved[: len(saves)]
            _bc.gather(flat, saves, kept)
            fn(**kw)
            _bc.scatter(flat, saves, kept)
        else:
            fn(**kw)
        for fn_b, kw_b in boxes:
            fn_b(**kw_b)

    # ---- stepping -------------------------------------------------------
    def _update_wall_stress(self) -> None:
        """Wall-function faces: the log-law wall shear stress at each first
        fluid cell's tangential velocity, put into the wall's reflected
        populations. Over one step a cell next to the wall loses momentum
        tau_w (per unit area, lattice units, rho = 1) against its velocity:
        of the four populations that the wall reflects into the cell with a
        tangential component, the two along each tangential axis carry
        -/+ tau/2, so mass and normal momentum are unchanged."""
        flat, slot, shift = self.state_map()
        self.wall_stress_mean = _bc.wall_function_stress(
            flat, self.ncell_pad, self._wf_cells, self._wf_axis, self._c_f64, slot, shift, 0.5 / self.nu,
            self.nu / 0.5, _LOG_RE, _LOG_Y_PLUS, _LOG_RE_START, self._wf_u, self._link_const, self._link_const_walls,
            self._wf_links, self._wf_row, self._wf_ct)

    def _apply_boundaries(self, refresh_outlets: bool | None = None) -> None:
        """Fill what the next sweep reads from outside the fluid (see the
        module docstring). ``refresh_outlets``: whether the open faces take
        their adjacent cells' velocity now (True) or write the values of
        their last refresh again (False); None: every
        ``OUTLET_VELOCITY_EVERY`` calls, as :meth:`step` does."""
        if refresh_outlets is None:
            refresh_outlets = self._outlet_due.due()
        which = self._next
        view = self._view[0 if self._aa else self._parity]
        if which == _PRE_LOCAL:  # what the push sent across a periodic face comes back in
            for a, n, up, down in self._periodic:
                for g, s, leaving in ((n + 1, 1, up), (0, n, down)):
                    for i in leaving:
                        gi = [slice(None)] * self.d + [i]
                        si = [slice(None)] * self.d + [i]
                        gi[a], si[a] = g, s
                        view[tuple(si)] = view[tuple(gi)]
        else:
            for a, n, _, _ in self._periodic:
                for g, s in ((0, n), (n + 1, 1)):
                    gi = [slice(None)] * self.d
                    si = [slice(None)] * self.d
                    gi[a], si[a] = g, s
                    view[tuple(gi)] = view[tuple(si)]
        flat = self._flat()
        self._outlet_sweep(flat, which, refresh_outlets)
        dst, src = self._links[which]
        _bc.bounce_back(flat, dst, src, self._link_const, self._link_moving)
        for name, sel in self._bodies.items():
            force = np.empty(self.d)  # a new array: callers may keep the last one
            _bc.momentum_exchange(flat, dst, src, sel, self._link_q, self._link_src_q, self.st.w, self._c_f64,
                                  force)
            self.body_force[name] = force

    def _outlet_sweep(self, flat: np.ndarray, which: str, refresh: bool = True) -> None:
        """The open faces' pressure outlets with the index map ``which``
        (``refresh``: at the adjacent cells' velocity now, else at that of
        the last refresh)."""
        if len(self._outlet[2]):  # any open face (the faces' axes)
            write, rslot, rshift, wslot, wshift = self._outlet_maps[which]
            _bc.outlet_faces(flat, self.ncell_pad, *self._outlet, write, self._outlet_inward,
                             self._c_f, self._w1, rslot, rshift, wslot, wshift, self._outlet_cache,
                             bool(refresh))

    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            if self._stress_due.due() and len(self._wf_links):
                self._update_wall_stress()
            self._apply_boundaries()
            self.collide_stream()
            self._parity = 1 - self._parity
            self.time_step += 1
            self._since_zeroed += 1
            # solid cells carry no flow; keep their slots from growing. With
            # AA streaming only after a local step: after a push they hold
            # what the walls bounce back
            if self._since_zeroed >= 200 and len(self._solid_flat) and self._next != _PRE_LOCAL:
                self._zero_solid_current()
                self._since_zeroed = 0

    def _zero_solid_current(self) -> None:
        flat = self._flat()
        for i in range(self.st.q):
            flat[i * self.ncell_pad + self._solid_flat] = 0.0

    def is_finite(self) -> bool:
        """True while every fluid population is finite."""
        f = self.f[self.interior]
        return bool(np.isfinite(f[self.fluid]).all())


def reichardt_u_plus(y_plus: np.ndarray) -> np.ndarray:
    """Reichardt's (1951) mean-velocity profile u+ (y+), from the viscous
    sublayer (u+ = y+) through the buffer layer into the log law
    (u+ = ln(y+) / kappa + 5.6)."""
    y_plus = np.asarray(y_plus, dtype=float)
    return (np.log1p(KAPPA * y_plus) / KAPPA
            + 7.8 * (1.0 - np.exp(-y_plus / 11.0) - y_plus / 11.0 * np.exp(-y_plus / 3.0)))


def _law_of_the_wall_table(n: int = 4001) -> tuple[np.ndarray, np.ndarray]:
    """log(y+ u+) against log(y+) on Reichardt's profile, y+ from 1e-4 to 1e7."""
    y_plus = np.logspace(-4.0, 7.0, n)
    return np.log(y_plus * reichardt_u_plus(y_plus)), np.log(y_plus)


_LOG_RE, _LOG_Y_PLUS = _law_of_the_wall_table()
_LOG_RE_START = _bc.bucket_index(_LOG_RE, 4096)  # the compiled lookup's index into it


def friction_velocity(speed: np.ndarray, y: float, nu: float) -> np.ndarray:
    """Friction velocity u_tau such that a wall-parallel ``speed`` at
    distance ``y`` from the wall lies on Reichardt's profile
    (``speed / u_tau = u+(y u_tau / nu)``), any consistent units.

    ``speed y / nu = y+ u+(y+)`` grows monotonically with y+, so y+ is read
    off a table of it (log-log, 4001 points over 11 decades: relative error
    under 1e-5); beyond the table's ends the viscous (u+ = y+) and the
    largest tabulated value hold."""
    speed = np.abs(np.asarray(speed, dtype=float))
    with np.errstate(divide="ignore"):
        log_re = np.log(speed * (y / nu))
    y_plus = np.exp(np.interp(log_re, _LOG_RE, _LOG_Y_PLUS))
    y_plus = np.where(log_re < _LOG_RE[0], np.sqrt(speed * (y / nu)), y_plus)  # viscous sublayer
    return y_plus * nu / y


def _hull_if_compact(boxes: list, slack: float = 1.5) -> list:
    """One box, the hull of ``boxes``, where it holds at most ``slack`` times
    their cells (the P600's four rotor disks tile theirs): one forced sweep
    and one set of saved slots instead of four."""
    if len(boxes) < 2:
        return boxes
    lo = tuple(map(min, *(b[0] for b in boxes)))
    hi = tuple(map(max, *(b[1] for b in boxes)))
    vol = lambda l, h: int(np.prod([b - a for a, b in zip(l, h)]))  # noqa: E731
    return [(lo, hi)] if vol(lo, hi) <= slack * sum(vol(*b) for b in boxes) else boxes


def _merge_overlapping(boxes: list) -> list:
    """Boxes ``(lo, hi)`` with every overlapping pair replaced by its hull."""
    boxes = list(boxes)
    merged = True
    while merged:
        merged = False
        for a in range(len(boxes)):
            for b in range(a + 1, len(boxes)):
                (lo1, hi1), (lo2, hi2) = boxes[a], boxes[b]
                if all(l1 < h2 and l2 < h1 for l1, h1, l2, h2 in zip(lo1, hi1, lo2, hi2)):
                    boxes[a] = (tuple(map(min, lo1, lo2)), tuple(map(max, hi1, hi2)))
                    del boxes[b]
                    merged = True
                    break
            if merged:
                break
    return boxes
