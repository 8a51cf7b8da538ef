"""Generated stream-collide kernels (lbmpy / pystencils), built once and cached.

One kernel per (stencil, dtype, streaming): a fused stream-collide sweep over
the interior of arrays that carry one ghost layer, BGK (SRT) collision with a
Smagorinsky subgrid-scale closure and Guo forcing from a force field. Both the
relaxation rate ``omega`` and the Smagorinsky constant ``c_smag`` are run-time
parameters (``c_smag = 0`` is plain BGK), and a zero force field is no force,
so a single compiled kernel serves every case of a stencil. Two variants
split the closure off (``sgs_rate``): one stores each cell's Smagorinsky
rate into a field as it relaxes, the other relaxes at the rates found there,
at the bare BGK kernel's cost; the solver alternates them (``SGS_EVERY``).

Streaming: ``"pull"`` reads the neighbours' populations from one array and
writes the collided ones to a second (two arrays, 3 x 76 bytes of memory
traffic per D3Q19 f32 cell with the write-allocate); ``"aa-local"`` and
``"aa-push"`` are the two alternating steps of Bailey et al.'s AA pattern on a
single array, in place (2 x 76 bytes per cell): the local step reads cell
x's populations and writes them back collided into the opposite slots of x;
the push step reads them from the opposite slots of the neighbours and writes
them collided into the neighbours. lbmpy calls them ``Timestep.EVEN`` and
``ODD``. On this 2-core machine (AMD EPYC, AVX2) lbmpy's bare D3Q19 sweep
ran at 125 MLUPS (median) with two arrays against a roofline of 138, and at
204 with the AA pair against 207, in one run of tools/bench_lbm.py that
measured 31 GB/s of copy bandwidth counting the write-allocate (the
bandwidth, shared with other machines, ranged 31-43 GB/s over the day).

Storage: incompressible equilibrium (He & Luo), *zero-centred* populations
(``f_i - w_i`` is stored, so that float32 keeps the small deviations that carry
the flow), structure-of-arrays layout: the population index is the slowest
in memory; of the spatial axes any one may be the fastest (``fast_axis``;
``fzyx``, x fastest, by default). The solver puts the axis with the fewest
solid faces there (:func:`flowsim.lbm.solver.default_fast_axis`): a face
across the fastest axis touches one cache line per cell and population, a
face along it reads whole contiguous rows.

Cost of generation: lbmpy's symbolic derivation (~3-7 s per kernel on this
machine) is cached on disk by lbmpy (joblib, ``~/.cache/pystencils/joblib``)
and the C++ build (~2 s) by pystencils (``~/.cache/pystencils/cpujit``); a
process additionally keeps every kernel it built in memory. A warm build of
both kernels takes about a second.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from flightcore.extras import install_hint, require

#: the one line a missing code generator is refused with (the ``lbm`` extra)
_INSTALL_HINT = install_hint("lbmpy")


def _import_lbmpy():
    """lbmpy, pystencils and sympy, or :class:`flightcore.extras.MissingExtraError`
    (an ImportError) naming the ``lbm`` extra."""
    for module in ("lbmpy", "pystencils", "sympy"):
        require(module)


@dataclass(frozen=True)
class StencilInfo:
    """Lattice constants in the population order of lbmpy's stencil."""

    name: str
    d: int
    q: int
    c: np.ndarray  # (q, d) int, lattice velocities in (x, y[, z]) order
    w: np.ndarray  # (q,) float64 weights
    opposite: np.ndarray  # (q,) index of -c_i


def _stencil_info(name: str, vecs: list[tuple[int, ...]]) -> StencilInfo:
    c = np.array(vecs, dtype=np.int64)
    d = c.shape[1]
    norm2 = (c * c).sum(axis=1)
    if d == 2:
        w = np.select([norm2 == 0, norm2 == 1, norm2 == 2], [4 / 9, 1 / 9, 1 / 36])
    else:
        w = np.select([norm2 == 0, norm2 == 1, norm2 == 2], [1 / 3, 1 / 18, 1 / 36])
    opp = np.array([int(np.flatnonzero((c == -ci).all(axis=1))[0]) for ci in c])
    return StencilInfo(name, d, len(vecs), c, w.astype(np.float64), opp)


# The population orders below are lbmpy's (LBStencil(Stencil.D2Q9 / D3Q19));
# tests/lbm/test_kernels.py checks them against lbmpy itself.
D2Q9 = _stencil_info(
    "D2Q9",
    [(0, 0), (0, 1), (0, -1), (-1, 0), (1, 0), (-1, 1), (1, 1), (-1, -1), (1, -1)],
)
D3Q19 = _stencil_info(
    "D3Q19",
    [
        (0, 0, 0), (0, 1, 0), (0, -1, 0), (-1, 0, 0), (1, 0, 0), (0, 0, 1), (0, 0, -1),
        (-1, 1, 0), (1, 1, 0), (-1, -1, 0), (1, -1, 0), (0, 1, 1), (0, -1, 1),
        (-1, 0, 1), (1, 0, 1), (0, 1, -1), (0, -1, -1), (-1, 0, -1), (1, 0, -1),
    ],
)
STENCILS = {"D2Q9": D2Q9, "D3Q19": D3Q19}
STREAMING = ("pull", "aa-local", "aa-push")
#: how a kernel gets each cell's Smagorinsky relaxation rate: computed from
#: its populations ("compute"), computed and stored into the field ``w_sgs``
#: ("store"), or read from that field with no closure arithmetic ("load")
SGS_RATE = ("compute", "store", "load")


def stencil_for_dim(d: int) -> StencilInfo:
    if d == 2:
        return D2Q9
    if d == 3:
        return D3Q19
    raise ValueError(f"only 2-D (D2Q9) and 3-D (D3Q19) lattices are supported, not {d}-D")


@dataclass
class KernelBuild:
    """A compiled kernel and what building it cost (for the benchmark)."""

    fn: Callable[..., None]
    stencil: str
    dtype: str
    force: bool
    smagorinsky: bool
    streaming: str
    vectorised: bool
    build_s: float
    #: the vector instruction set the kernel was built for ("avx512", "avx2", or "" for scalar)
    isa: str = ""
    #: where the Smagorinsky relaxation rate comes from (:data:`SGS_RATE`)
    sgs_rate: str = "compute"


@functools.lru_cache(maxsize=None)
def stream_collide_kernel(
    stencil: str = "D3Q19",
    dtype: str = "float32",
    force: bool = True,
    smagorinsky: bool = True,
    openmp: bool = True,
    streaming: str = "pull",
    fast_axis: int = 0,
    sgs_rate: str = "compute",
) -> KernelBuild:
    """Build (or fetch from the caches) the fused stream-collide kernel.

    Call the returned ``fn(src=..., dst=..., omega=..., [c_smag=...], [F=...])``
    (``streaming="pull"``) or ``fn(f=..., omega=..., ...)`` (the in-place
    ``"aa-local"`` / ``"aa-push"`` steps) with arrays laid out as
    :func:`empty_field` makes them (with the same ``fast_axis``). ``openmp=False``
    gives a single-threaded build, for sweeps of a few hundred cells (the
    rotor disks) where waking a thread team costs more than the work.

    ``sgs_rate`` (see :data:`SGS_RATE`): ``"store"`` also writes each cell's
    relaxation rate, Smagorinsky's, into the scalar field ``w_sgs``
    (``fn(..., w_sgs=...)``), and ``"load"`` relaxes each cell at the rate
    found there (no ``omega``, no ``c_smag``): the closure's arithmetic (a
    third more operations per cell, two square roots and a division) is then
    done on the steps that store only.
    """
    _import_lbmpy()
    import pystencils as ps
    import sympy as sp
    from lbmpy import (
        ForceModel,
        LBMConfig,
        LBMOptimisation,
        LBStencil,
        Method,
        Stencil,
        SubgridScaleModel,
        create_lb_update_rule,
    )
    from pystencils import CreateKernelConfig, Target

    if stencil not in STENCILS:
        raise ValueError(f"unknown stencil {stencil!r}; choose one of {', '.join(STENCILS)}")
    if dtype not in ("float32", "float64"):
        raise ValueError(f"dtype must be float32 or float64, not {dtype!r}")
    if streaming not in STREAMING:
        raise ValueError(f"streaming must be one of {', '.join(STREAMING)}, not {streaming!r}")
    if sgs_rate not in SGS_RATE:
        raise ValueError(f"sgs_rate must be one of {', '.join(SGS_RATE)}, not {sgs_rate!r}")
    if sgs_rate == "store" and not smagorinsky:
        raise ValueError("sgs_rate='store' stores the Smagorinsky rate: it needs smagorinsky=True")
    info = STENCILS[stencil]
    layout = spatial_order(info.d, fast_axis)  # spatial axes, slowest first; the populations slowest of all
    t0 = time.perf_counter()
    lb_stencil = LBStencil(Stencil.D2Q9 if stencil == "D2Q9" else Stencil.D3Q19)
    d, q = info.d, info.q
    kwargs = {}
    if streaming == "pull":
        src, dst = ps.fields(f"src({q}), dst({q}): {dtype}[{d}D]", layout=layout)
        opt = LBMOptimisation(symbolic_field=src, symbolic_temporary_field=dst, cse_global=True)
    else:
        from lbmpy.advanced_streaming.utility import Timestep

        src = ps.fields(f"f({q}): {dtype}[{d}D]", layout=layout)
        opt = LBMOptimisation(symbolic_field=src, cse_global=True)
        kwargs.update(streaming_pattern="aa",
                      timestep=Timestep.EVEN if streaming == "aa-local" else Timestep.ODD)
    if force:
        force_field = ps.fields(f"F({d}): {dtype}[{d}D]", layout=layout)
        kwargs.update(force=force_field.center_vector, force_model=ForceModel.GUO)
    rate = sp.Symbol("omega")
    w_sgs = ps.fields(f"w_sgs: {dtype}[{d}D]", layout=layout)
    if sgs_rate == "load":
        rate = w_sgs.center
    elif smagorinsky:
        kwargs.update(subgrid_scale_model=(SubgridScaleModel.SMAGORINSKY, sp.Symbol("c_smag")))
    cfg = LBMConfig(
        stencil=lb_stencil,
        method=Method.SRT,
        relaxation_rate=rate,
        compressible=False,
        zero_centered=True,
        **kwargs,
    )
    update = create_lb_update_rule(lbm_config=cfg, lbm_optimisation=opt)
    if sgs_rate == "store":  # lbmpy names the closure's relaxation rate sgs_omega
        rate_sym = [a.lhs for a in update.subexpressions if a.lhs.name == "sgs_omega"]
        if len(rate_sym) != 1:
            raise RuntimeError("lbmpy's Smagorinsky update has no single sgs_omega to store; "
                               "this lbmpy version is not the one flowsim was built against")
        update = ps.AssignmentCollection(list(update.main_assignments) + [ps.Assignment(w_sgs.center, rate_sym[0])],
                                         list(update.subexpressions))

    isa = cpu_vector_isa()
    target = {"avx512": Target.X86_AVX512, "avx2": Target.X86_AVX}.get(isa, Target.CurrentCPU)
    vectorised = bool(isa)
    # one ghost layer, also for the AA local step, which reads only its own
    # cell (left to itself pystencils would sweep the ghost ring too)
    kc = CreateKernelConfig(target=target, default_dtype=dtype, ghost_layers=1)
    kc.cpu.openmp.enable = bool(openmp)
    if vectorised:
        kc.cpu.vectorize.enable = True
        kc.cpu.vectorize.assume_inner_stride_one = True
    kernel = ps.create_kernel(update, config=kc)
    fn = kernel.compile()
    return KernelBuild(fn, stencil, dtype, force, smagorinsky, streaming, vectorised,
                       time.perf_counter() - t0, isa, sgs_rate)


@functools.lru_cache(maxsize=None)
def cpu_vector_isa() -> str:
    """The widest x86 vector instruction set pystencils can target here:
    ``"avx512"``, ``"avx2"`` (with FMA), or ``""`` (scalar code, left to the
    C compiler). Read from /proc/cpuinfo, because pystencils' own detection
    needs py-cpuinfo. Vectorising matters: on a 2-core AMD EPYC with AVX2
    only, lbmpy's bare D3Q19 sweep ran at 60 MLUPS scalar and 142 with AVX2.
    """
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    flags = set(line.split())
                    if "avx512f" in flags:
                        return "avx512"
                    if {"avx2", "fma"} <= flags:
                        return "avx2"
                    return ""
    except OSError:
        pass
    return ""


def spatial_order(d: int, fast_axis: int = 0) -> tuple[int, ...]:
    """The spatial axes from the slowest in memory to the fastest: the others
    in descending order, then ``fast_axis`` (``(2, 1, 0)``: ``fzyx``)."""
    if not 0 <= fast_axis < d:
        raise ValueError(f"fast_axis must be one of 0..{d - 1}, not {fast_axis}")
    return tuple(a for a in range(d - 1, -1, -1) if a != fast_axis) + (fast_axis,)


def empty_field(shape: tuple[int, ...], q: int, dtype, fast_axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A zeroed field, ``(buffer, view)``, populations slowest in memory and
    ``fast_axis`` fastest (the default, x: ``fzyx``).

    ``buffer`` is C-contiguous with shape ``(q, *(shape[a] for a in order))``,
    ``order`` = :func:`spatial_order` (flat indices for boundary links are
    taken in it); ``view`` has shape ``(*shape, q)``, is indexed
    ``view[x, y, (z,) i]`` and is what the kernel is given.
    """
    d = len(shape)
    order = spatial_order(d, fast_axis)
    buf = np.zeros((q,) + tuple(shape[a] for a in order), dtype=dtype)
    view = buf.transpose(tuple(1 + order.index(a) for a in range(d)) + (0,))
    return buf, view
