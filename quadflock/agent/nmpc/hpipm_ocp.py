"""HPIPM's OCP QP solver called directly (ctypes), on the ``libhpipm`` CasADi ships.

CasADi's ``conic("hpipm")`` (3.8) builds HPIPM's dimension, QP, solution, argument and workspace
structures on every call, boxes every variable of every stage and keeps every input of every stage.
``HpipmOcp`` builds those structures once for one stage structure (``HpipmLayout``) and declares
only the boxes there are (here x_0, fixed, and the inputs, the force boxes). One ``solve`` copies
the stage data from one flat buffer (setter pointers made once), sets the primal warm start, solves
and copies the primal solution into another flat buffer. ``reduce`` makes a smaller copy of a
layout (per stage, the inputs and general rows kept) and the gather indices that fill it from the
full layout's buffers: the RTI keeps only the stance legs' forces of each stage (a swing leg's are
boxed to 0 anyway) and drops the rows that then read nothing (their cones), so the Riccati
recursion runs over 6 inputs a trot stage instead of 12 (docs/notes/nmpc.md). Each such structure
holds ~0.35 MB of HPIPM memory and ~0.15 MB of data and gather.

The QP (HPIPM's form, stage k = 0 .. N)::

    min  sum_k 1/2 [u_k; x_k]' [R_k S_k; S_k' Q_k] [u_k; x_k] + r_k' u_k + q_k' x_k
    s.t. x_k+1 = A_k x_k + B_k u_k + b_k,   lbx_k <= x_k[idxbx_k] <= ubx_k,
         lbu_k <= u_k <= ubu_k,              lg_k <= C_k x_k + D_k u_k <= ug_k

All matrices are column-major and dense per block (``HpipmLayout``: offsets into the data buffer).
A row side that is not there is given the finite stand-in ``nmpc.hpipm_inf`` as through CasADi:
HPIPM's own masks (``d_ocp_qp_set_lg_mask``) were measured to double the iterations here.
"""
from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass

import numpy as np

MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}  # hpipm_common.h enum hpipm_mode
STATUS = {0: "SUCCESS", 1: "MAX_ITER", 2: "MIN_STEP", 3: "NAN_SOL", 4: "INCONS_EQ"}  # enum hpipm_status
_ALIGN = 64  # HPIPM's structures want cache-line aligned memory

_c_int_p = ctypes.POINTER(ctypes.c_int)
_c_dbl_p = ctypes.POINTER(ctypes.c_double)
_PP = ctypes.POINTER(ctypes.c_void_p)


def library_path() -> str:
    """The ``libhpipm.so`` in CasADi's package directory (the one ``conic("hpipm")`` loads)."""
    import casadi
    path = os.path.join(os.path.dirname(casadi.__file__), "libhpipm.so")
    if not os.path.exists(path):
        raise FileNotFoundError(f"nmpc: no libhpipm.so beside casadi ({path}); run with nmpc.hpipm_interface=casadi")
    return path


_LIB: ctypes.CDLL | None = None
# the per-stage data setters used each solve (HPIPM's stable per-field API: the all-at-once
# d_ocp_qp_dim_set_all / d_ocp_qp_set_all changed their argument lists between versions)
_STAGE_FIELDS = ("A", "B", "b", "Q", "S", "R", "q", "r", "lbx", "ubx", "lbu", "ubu", "C", "D", "lg", "ug")


def _lib() -> ctypes.CDLL:
    """Load HPIPM once and declare the signatures used (HPIPM >= 0.1.3's API, as CasADi 3.8's)."""
    global _LIB
    if _LIB is not None:
        return _LIB
    lib = ctypes.CDLL(library_path())
    I, P = ctypes.c_int, ctypes.c_void_p
    stage_set = ([I, P, P], None)  # void d_ocp_qp_set_<field>(int stage, double *value, struct d_ocp_qp *qp)
    sig = {
        "d_ocp_qp_dim_strsize": ([], I), "d_ocp_qp_dim_memsize": ([I], I),
        "d_ocp_qp_dim_create": ([I, P, P], None),
        **{f"d_ocp_qp_dim_set_{f}": ([I, I, P], None) for f in ("nx", "nu", "nbx", "nbu", "ng")},
        "d_ocp_qp_strsize": ([], I), "d_ocp_qp_memsize": ([P], I), "d_ocp_qp_create": ([P, P, P], None),
        **{f"d_ocp_qp_set_{f}": stage_set for f in _STAGE_FIELDS + ("idxbx", "idxbu")},
        "d_ocp_qp_sol_strsize": ([], I), "d_ocp_qp_sol_memsize": ([P], I), "d_ocp_qp_sol_create": ([P, P, P], None),
        "d_ocp_qp_sol_set_u": stage_set, "d_ocp_qp_sol_set_x": stage_set,
        "d_ocp_qp_sol_get_u": stage_set, "d_ocp_qp_sol_get_x": stage_set,
        "d_ocp_qp_ipm_arg_strsize": ([], I), "d_ocp_qp_ipm_arg_memsize": ([P], I),
        "d_ocp_qp_ipm_arg_create": ([P, P, P], None), "d_ocp_qp_ipm_arg_set_default": ([I, P], None),
        **{f"d_ocp_qp_ipm_arg_set_{f}": ([P, P], None) for f in ("iter_max", "mu0", "tol_stat", "tol_eq", "tol_ineq",
                                                                 "tol_comp", "warm_start")},
        "d_ocp_qp_ipm_ws_strsize": ([], I), "d_ocp_qp_ipm_ws_memsize": ([P, P], I),
        "d_ocp_qp_ipm_ws_create": ([P, P, P, P], None),
        "d_ocp_qp_ipm_solve": ([P, P, P, P], None),
        "d_ocp_qp_ipm_get_status": ([P, P], None), "d_ocp_qp_ipm_get_iter": ([P, P], None),
    }
    for name, (args, res) in sig.items():
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
    _LIB = lib
    return lib


def available() -> bool:
    """Whether the direct interface can load HPIPM here."""
    try:
        _lib()
        return True
    except (OSError, AttributeError, FileNotFoundError):
        return False


class _Mem:
    """A block of aligned bytes that lives as long as its owner."""

    def __init__(self, nbytes: int):
        self._raw = np.zeros(int(nbytes) + _ALIGN, dtype=np.uint8)
        base = self._raw.ctypes.data
        self.ptr = base + (-base) % _ALIGN


@dataclass(frozen=True)
class HpipmLayout:
    """Where each stage's block sits in the flat data buffer (offsets in doubles), and the
    dimensions. Blocks per stage k, in this order: A_k B_k b_k (k < N); Q_k S_k R_k q_k r_k;
    lbx_k ubx_k (nbx_k), lbu_k ubu_k (nbu_k); C_k D_k lg_k ug_k."""

    nx: tuple
    nu: tuple
    nbx: tuple
    nbu: tuple
    ng: tuple
    offsets: dict  # name -> tuple of N(+1) offsets
    size: int
    shapes: dict  # name -> tuple of N+1 (rows, columns)

    @property
    def N(self) -> int:
        return len(self.nx) - 1

    @classmethod
    def build(cls, nx, nu, nbx, nbu, ng) -> "HpipmLayout":
        N = len(nx) - 1
        shapes = {f: [] for f in _STAGE_FIELDS}
        for k in range(N + 1):
            nx1 = nx[k + 1] if k < N else 0
            for f, shape in (("A", (nx1, nx[k])), ("B", (nx1, nu[k])), ("b", (nx1, 1)), ("Q", (nx[k], nx[k])),
                             ("S", (nu[k], nx[k])), ("R", (nu[k], nu[k])), ("q", (nx[k], 1)), ("r", (nu[k], 1)),
                             ("lbx", (nbx[k], 1)), ("ubx", (nbx[k], 1)), ("lbu", (nbu[k], 1)), ("ubu", (nbu[k], 1)),
                             ("C", (ng[k], nx[k])), ("D", (ng[k], nu[k])), ("lg", (ng[k], 1)), ("ug", (ng[k], 1))):
                shapes[f].append(shape)
        offsets = {f: [] for f in _STAGE_FIELDS}
        o = 0
        for k in range(N + 1):  # per stage: A B b (k < N); Q S R q r; lbx ubx lbu ubu; C D lg ug
            for f in _STAGE_FIELDS:
                if f in ("A", "B", "b") and k >= N:
                    continue
                offsets[f].append(o)
                r, c = shapes[f][k]
                o += r * c
        return cls(tuple(nx), tuple(nu), tuple(nbx), tuple(nbu), tuple(ng),
                   {f: tuple(v) for f, v in offsets.items()}, o, {f: tuple(v) for f, v in shapes.items()})

    def block_shape(self, f: str, k: int) -> tuple[int, int]:
        """Stage k's block ``f`` as (rows, columns); a vector's columns are 1."""
        return self.shapes[f][k]

    def block_size(self, f: str, k: int) -> int:
        """How many doubles stage k's block ``f`` holds (0: none; A, B, b at k = N)."""
        r, c = self.shapes[f][k]
        return r * c


class HpipmOcp:
    """One OCP QP's HPIPM structures, built once; ``solve`` reads ``data`` (``layout.size``
    doubles) and writes the primal solution into ``solution`` (x_k then u_k per stage,
    ``sum(nx) + sum(nu)`` doubles: the order of the RTI's packed w).

    ``idxbx`` / ``idxbu``: per stage, the indices of the boxed states / inputs."""

    def __init__(self, layout: HpipmLayout, idxbx, idxbu, *, mode: str = "speed_abs", iter_max: int = 30,
                 mu0: float = 10.0, tol: float = 1e-5, warm_start: bool = True):
        lib = self._lib = _lib()
        self.layout = L = layout
        N = L.N
        self.data = np.zeros(L.size)
        self._ints = []  # keeps every int array the structures point into alive

        def ints(v):
            a = np.ascontiguousarray(v, dtype=np.int32)
            self._ints.append(a)
            return a

        self._dim_s = _Mem(lib.d_ocp_qp_dim_strsize())
        self._dim_m = _Mem(lib.d_ocp_qp_dim_memsize(N))
        self.dim = self._dim_s.ptr
        lib.d_ocp_qp_dim_create(N, self.dim, self._dim_m.ptr)
        for f in ("nx", "nu", "nbx", "nbu", "ng"):
            for k, n in enumerate(getattr(L, f)):
                getattr(lib, f"d_ocp_qp_dim_set_{f}")(k, int(n), self.dim)
        self._qp_s, self._qp_m = _Mem(lib.d_ocp_qp_strsize()), _Mem(lib.d_ocp_qp_memsize(self.dim))
        self.qp = self._qp_s.ptr
        lib.d_ocp_qp_create(self.dim, self.qp, self._qp_m.ptr)
        self._sol_s, self._sol_m = _Mem(lib.d_ocp_qp_sol_strsize()), _Mem(lib.d_ocp_qp_sol_memsize(self.dim))
        self.sol = self._sol_s.ptr
        lib.d_ocp_qp_sol_create(self.dim, self.sol, self._sol_m.ptr)
        self._arg_s, self._arg_m = _Mem(lib.d_ocp_qp_ipm_arg_strsize()), _Mem(lib.d_ocp_qp_ipm_arg_memsize(self.dim))
        self.arg = self._arg_s.ptr
        lib.d_ocp_qp_ipm_arg_create(self.dim, self.arg, self._arg_m.ptr)
        if mode not in MODES:
            raise ValueError(f"nmpc: hpipm mode {mode!r} is not one of {tuple(MODES)} (nmpc.hpipm_mode)")
        lib.d_ocp_qp_ipm_arg_set_default(MODES[mode], self.arg)
        it, ws_flag = ctypes.c_int(int(iter_max)), ctypes.c_int(int(bool(warm_start)))
        mu, t = ctypes.c_double(float(mu0)), ctypes.c_double(float(tol))
        lib.d_ocp_qp_ipm_arg_set_iter_max(ctypes.byref(it), self.arg)
        lib.d_ocp_qp_ipm_arg_set_mu0(ctypes.byref(mu), self.arg)
        for setter in ("stat", "eq", "ineq", "comp"):
            getattr(lib, f"d_ocp_qp_ipm_arg_set_tol_{setter}")(ctypes.byref(t), self.arg)
        lib.d_ocp_qp_ipm_arg_set_warm_start(ctypes.byref(ws_flag), self.arg)
        self._ws_s = _Mem(lib.d_ocp_qp_ipm_ws_strsize())
        self._ws_m = _Mem(lib.d_ocp_qp_ipm_ws_memsize(self.dim, self.arg))
        self.ws = self._ws_s.ptr
        lib.d_ocp_qp_ipm_ws_create(self.dim, self.arg, self.ws, self._ws_m.ptr)

        # the box indices do not change: set once
        for name, idx in (("idxbx", idxbx), ("idxbu", idxbu)):
            for k, i in enumerate(idx):
                if len(i):
                    getattr(lib, f"d_ocp_qp_set_{name}")(k, ints(i).ctypes.data, self.qp)
        # the per-solve setter calls (setter, stage, pointer into the data buffer), made once
        base = self.data.ctypes.data
        self._sets = []
        for f in _STAGE_FIELDS:
            fn = getattr(lib, f"d_ocp_qp_set_{f}")
            for k, o in enumerate(L.offsets[f]):
                if L.block_size(f, k):
                    self._sets.append((fn, k, base + 8 * o))
        # the solution: x_k then u_k per stage, contiguous
        self.solution = np.zeros(sum(L.nx) + sum(L.nu))
        sb = self.solution.ctypes.data
        self._x_ptr, self._u_ptr, o = [], [], 0
        for k in range(N + 1):
            self._x_ptr.append(sb + 8 * o); o += L.nx[k]
            self._u_ptr.append(sb + 8 * o); o += L.nu[k]
        self._status, self._iter = ctypes.c_int(0), ctypes.c_int(0)

    def solve(self, warm: np.ndarray | None = None) -> tuple[int, int]:
        """Solve the QP in ``data``; ``warm``: a primal guess in ``solution``'s layout (``solution``
        itself may be passed: it is used in place). Returns (HPIPM status, iterations); the primal
        answer is in ``solution``."""
        lib, N, qp = self._lib, self.layout.N, self.qp
        for fn, k, ptr in self._sets:
            fn(k, ptr, qp)
        if warm is not None:
            if warm is not self.solution:
                self.solution[:] = warm
            for k in range(N + 1):
                lib.d_ocp_qp_sol_set_x(k, self._x_ptr[k], self.sol)
                if self.layout.nu[k]:
                    lib.d_ocp_qp_sol_set_u(k, self._u_ptr[k], self.sol)
        lib.d_ocp_qp_ipm_solve(self.qp, self.sol, self.arg, self.ws)
        lib.d_ocp_qp_ipm_get_status(self.ws, ctypes.byref(self._status))
        lib.d_ocp_qp_ipm_get_iter(self.ws, ctypes.byref(self._iter))
        for k in range(N + 1):
            lib.d_ocp_qp_sol_get_x(k, self.sol, self._x_ptr[k])
            if self.layout.nu[k]:
                lib.d_ocp_qp_sol_get_u(k, self.sol, self._u_ptr[k])
        return self._status.value, self._iter.value


@dataclass(frozen=True)
class Reduction:
    """A smaller QP cut from a full layout's: ``layout`` (the kept inputs and rows of each stage),
    ``gather`` (its data buffer is ``full_data[gather]``) and ``keep_w`` (its solution is
    ``full_solution[keep_w]``: the warm start gathers so, the answer scatters back so)."""

    layout: HpipmLayout
    gather: np.ndarray
    keep_w: np.ndarray


def reduce(full: HpipmLayout, keep_u, keep_g, stage_cache: dict | None = None) -> Reduction:
    """``full`` with only the inputs ``keep_u[k]`` and the general rows ``keep_g[k]`` of each stage k
    (index arrays, increasing; ``keep_u`` may stop at N: the last stage has no input). Every input
    must be boxed (nbu = nu) or none; the state boxes are kept whole. ``stage_cache``: a dict the
    caller keeps, each stage's gather segment memoised in it by (stage, kept inputs, kept rows)."""
    N = full.N
    keep_u = [np.asarray(keep_u[k] if k < len(keep_u) else [], dtype=np.intp) for k in range(N + 1)]
    keep_g = [np.asarray(g, dtype=np.intp) for g in keep_g]
    nu = [len(keep_u[k]) for k in range(N + 1)]
    ng = [len(keep_g[k]) for k in range(N + 1)]
    for k in range(N + 1):
        if full.nbu[k] not in (0, full.nu[k]):
            raise ValueError(f"nmpc: hpipm reduce: stage {k} boxes {full.nbu[k]} of its {full.nu[k]} inputs")
    nbu = [nu[k] if full.nbu[k] else 0 for k in range(N + 1)]
    lay = HpipmLayout.build(full.nx, nu, full.nbx, nbu, ng)
    parts = []
    for k in range(N + 1):
        key = (k, keep_u[k].tobytes(), keep_g[k].tobytes())
        seg = None if stage_cache is None else stage_cache.get(key)
        if seg is None:
            seg = _stage_gather(full, k, keep_u[k], keep_g[k])
            if stage_cache is not None:
                stage_cache[key] = seg
        parts.append(seg)
    gather = np.concatenate(parts).astype(np.int32)  # half the memory of intp; np.take reads either
    if gather.size != lay.size:  # pragma: no cover - the two orders are the same by construction
        raise RuntimeError(f"nmpc: hpipm reduce: {gather.size} gathered for a layout of {lay.size}")
    keep_w, o = [], 0
    for k in range(N + 1):
        keep_w.append(o + np.arange(full.nx[k], dtype=np.intp))
        o += full.nx[k]
        keep_w.append(o + keep_u[k])
        o += full.nu[k]
    return Reduction(lay, gather, np.concatenate(keep_w))


def _stage_gather(full: HpipmLayout, k: int, u: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Stage k's part of a reduction's gather: for each of its blocks in the layout's order, the
    full buffer's positions of the kept rows and columns (column-major both)."""
    N = full.N
    x = np.arange(full.nx[k], dtype=np.intp)
    x1 = np.arange(full.nx[k + 1] if k < N else 0, dtype=np.intp)
    bx = np.arange(full.nbx[k], dtype=np.intp)
    bu = u if full.nbu[k] else u[:0]
    picks = {"A": (x1, x), "B": (x1, u), "b": (x1, None), "Q": (x, x), "S": (u, x), "R": (u, u), "q": (x, None),
             "r": (u, None), "lbx": (bx, None), "ubx": (bx, None), "lbu": (bu, None), "ubu": (bu, None),
             "C": (g, x), "D": (g, u), "lg": (g, None), "ug": (g, None)}
    out = []
    for f in _STAGE_FIELDS:
        if f in ("A", "B", "b") and k >= N:
            continue
        rows, cols = picks[f]
        o = full.offsets[f][k]
        if cols is None:  # a vector
            out.append(o + rows)
        else:  # column-major (n_rows, n_cols) at o: element (i, j) at o + i + j n_rows
            out.append((o + rows[:, None] + full.shapes[f][k][0] * cols[None, :]).ravel(order="F"))
    return np.concatenate(out)
