"""The QP solvers of the real-time iteration behind one small interface.

Every backend solves ``min 0.5 x'Px + q'x  s.t.  l <= A x <= u`` given as OSQP
takes it (P upper-triangular CSC, A CSC, ``l == u`` for equalities), is set up
once and updated in place with new nonzeros in the setup pattern's CSC order,
and warm-starts from its previous solution where the solver can:

* ``osqp``: ADMM, sparse (the default before HPIPM was called directly; settings as RTISolver's);
* ``hpipm``: HPIPM's Riccati-recursion interior point on the OCP's stages, called
  directly through a small C driver built once against the HPIPM in the casadi
  wheel (through CasADi's conic interface where no C compiler is found),
  hot-started from the last solution's multipliers and slacks where asked
  (``hot_start``; the RTI's default);
* ``daqp``: DAQP's dual active set on the condensed QP (the states eliminated
  by the dynamics), warm-started from the previous active set;
* ``qpoases``: qpOASES' online active set on the condensed QP, through CasADi
  (hot-started from the previous working set);
* ``piqp``: PIQP's sparse proximal interior point (its multistage KKT solver);
* ``clarabel``: Clarabel's sparse interior point, set up anew per solve
  (the converged reference of the benchmark and the tests);
* ``proxqp``: proxsuite's sparse proximal augmented Lagrangian, warm-started.

The solvers besides OSQP and CasADi's are optional packages, imported only
when chosen. :class:`OCPStructure` tells the structured backends which variables
and rows belong to which stage.

Condensing (``daqp``, ``qpoases``): ``X = T_e e + T_u U`` expresses the states
X by the inputs U and the equality rows' right-hand side e (the initial state
and the dynamics' defects), so a QP in the N nu inputs alone remains. Setting
new matrices (``update(Px=..., Ax=...)``) condenses them: the preparation phase.
New ``q``, ``l`` or ``u`` only (the measured initial state, between the
preparation and the solve) enter through matrix-vector products: the feedback
phase is ``set_equal(rows, x0)`` (or ``update(l=..., u=...)``) and ``solve()``.
"""
from __future__ import annotations

import ctypes
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from kbctrl.errors import UserError

QP_SOLVERS = ("osqp", "hpipm", "daqp", "qpoases", "piqp", "clarabel", "proxqp")
DEFAULT_QP = "hpipm"
_PACKAGES = {"daqp": "daqp", "piqp": "piqp", "clarabel": "clarabel", "proxqp": "proxsuite"}
_INF = 1e20   # bounds beyond this are no bounds


@dataclass
class QPResult:
    x: np.ndarray
    """The primal solution (the step, in the RTI)."""
    y: np.ndarray | None
    """The multipliers of the rows of A (positive on an active upper bound), where the backend gives them."""
    ok: bool
    """A solution was returned (solved, or solved inaccurately)."""
    inaccurate: bool
    status: str
    iterations: int


@dataclass(frozen=True)
class OCPStructure:
    """Which variables and rows of the QP belong to which stage of the OCP.

    ``x_idx[k]`` (k = 0..N) and ``u_idx[k]`` (k = 0..N-1) are the variable indices of
    stage k's states and inputs (here the inputs and the slacks); ``init_rows`` fix
    ``x_0`` (one row per entry of ``x_idx[0]``, in that order); ``dyn_rows[k]`` define
    ``x_{k+1}`` (one per entry of ``x_idx[k+1]``, each with a single coefficient on it),
    from ``x_k`` and ``u_k`` alone; ``stage_rows[k]`` (k = 0..N) are the other general
    rows, on stage k's variables alone; ``bound_rows`` are rows on one variable each,
    ``bound_var`` that variable.
    """

    x_idx: tuple[np.ndarray, ...]
    u_idx: tuple[np.ndarray, ...]
    init_rows: np.ndarray
    dyn_rows: tuple[np.ndarray, ...]
    stage_rows: tuple[np.ndarray, ...]
    bound_rows: np.ndarray
    bound_var: np.ndarray

    @property
    def N(self) -> int:
        return len(self.u_idx)

    @property
    def n(self) -> int:
        return sum(map(len, self.x_idx)) + sum(map(len, self.u_idx))

    @property
    def m(self) -> int:
        return (len(self.init_rows) + sum(map(len, self.dyn_rows)) + sum(map(len, self.stage_rows))
                + len(self.bound_rows))

    @classmethod
    def from_ocp(cls, ocp) -> OCPStructure:
        """The structure of :class:`kbctrl.mpc.nmpc.OCP`'s QP (``qp_data``'s rows and ``w``'s order).

        Its rows: ``z_0 - z_init`` (nz), then per stage k the dynamics (nz, defining
        ``z_{k+1}``), the rate rows and the coupling rows, then the bound rows of
        ``w[bound_idx]``; the stage's inputs are ``a_k`` and the slacks ``sl_k``.
        """
        N = ocp.N
        nz = len(ocp.iz[0])
        x_idx = tuple(np.asarray(i) for i in ocp.iz)
        u_idx = tuple(np.r_[ocp.ia[k], ocp.isl[k]] for k in range(N))
        n_g = len(ocp.lbg)
        per = (n_g - nz) // N
        dyn, stage = [], []
        for k in range(N):
            r0 = nz + k * per
            dyn.append(np.arange(r0, r0 + nz))
            stage.append(np.arange(r0 + nz, r0 + per))
        stage.append(np.arange(0))
        bound_var = np.asarray(ocp.bound_idx)
        return cls(x_idx, u_idx, np.arange(nz), tuple(dyn), tuple(stage),
                   np.arange(n_g, n_g + len(bound_var)), bound_var)


def _need(name: str):
    """Import an optional solver's package, or say which one to install."""
    import importlib
    pkg = _PACKAGES[name]
    try:
        return importlib.import_module(pkg)
    except ImportError:
        raise UserError(f"qp solver {name!r} needs `pip install {pkg}`") from None


def _index_map(M: sp.csc_matrix) -> sp.csc_matrix:
    """M's pattern with the data replaced by 1 + the position of each nonzero (to trace it through slicing)."""
    out = sp.csc_matrix((np.arange(1, M.nnz + 1, dtype=float), M.indices.copy(), M.indptr.copy()), shape=M.shape)
    return out


def _symmetric(P_upper_map: sp.csc_matrix) -> sp.csc_matrix:
    """The full symmetric pattern of an upper-triangular index map (both triangles carry the same index)."""
    strict = sp.triu(P_upper_map, 1, format="csc")
    full = (P_upper_map + strict.T).tocsc()
    full.sort_indices()
    return full


def _finite(v: np.ndarray) -> np.ndarray:
    return np.clip(v, -_INF, _INF)


class QPBackend:
    """One QP solver set up once and updated in place; see the module's doc for the problem's form."""

    name = "?"
    exact = True
    """Whether its solution meets the constraints to round-off; a first-order solver (ADMM, proximal
    augmented Lagrangian) stops at its tolerance, and the RTI draws its bounds in for it."""

    def setup(self, P_upper: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, l: np.ndarray, u: np.ndarray,  # noqa: E741
              structure: OCPStructure | None = None) -> None:
        """Take the problem's pattern and first values (every pattern entry counts, zero or not)."""
        self.P = sp.csc_matrix(P_upper, copy=True, dtype=float)
        self.A = sp.csc_matrix(A, copy=True, dtype=float)
        self.P.sort_indices()
        self.A.sort_indices()
        self.q = np.array(q, dtype=float).ravel()
        self.l = np.array(l, dtype=float).ravel()
        self.u = np.array(u, dtype=float).ravel()
        self.structure = structure
        self.n, self.m = self.A.shape[1], self.A.shape[0]
        self._setup()

    def update(self, Px=None, Ax=None, q=None, l=None, u=None) -> None:  # noqa: E741
        """New values; ``Px``/``Ax`` the nonzeros in the setup pattern's CSC order; None keeps a part."""
        if Px is not None:
            self.P.data[:] = np.ravel(Px)
        if Ax is not None:
            self.A.data[:] = np.ravel(Ax)
        if q is not None:
            self.q[:] = np.ravel(q)
        if l is not None:
            self.l[:] = np.ravel(l)
        if u is not None:
            self.u[:] = np.ravel(u)
        self._update(Px is not None, Ax is not None, q is not None, l is not None or u is not None)

    def set_equal(self, rows: slice, value: np.ndarray) -> None:
        """Rows that hold as equalities, ``l = u = value`` (the RTI's feedback: the initial state's
        rows), every other part as it was."""
        self.l[rows] = value
        self.u[rows] = value
        self._update(False, False, False, True)

    def solve(self) -> QPResult:
        raise NotImplementedError

    def time_limit(self, seconds: float) -> None:
        """Ask the solver to stop after ``seconds`` (0: no limit); a solver that cannot is judged afterwards."""

    # ---- for the backends
    def _setup(self) -> None:
        pass

    def _update(self, P: bool, A: bool, q: bool, bounds: bool) -> None:
        pass

    def _need_structure(self) -> OCPStructure:
        if self.structure is None:
            raise UserError(f"qp solver {self.name!r} needs the OCP's structure (OCPStructure)")
        return self.structure

    def _split(self):
        """Rows as equalities (init and dynamics) and inequalities (the rest), bound rows apart."""
        st = self._need_structure()
        eq = np.concatenate([st.init_rows, *st.dyn_rows])
        ineq = np.concatenate(st.stage_rows)
        return eq, ineq, st.bound_rows, st.bound_var


# --------------------------------------------------------------------------- OSQP

class OSQPBackend(QPBackend):
    """OSQP, as the RTI set it up before the backends: polishing and adaptive rho as given, warm start."""

    name = "osqp"
    exact = False

    def __init__(self, eps: float = 1e-3, max_iter: int = 400, polish: bool = False, **options: Any):
        self.settings = dict(eps_abs=eps, eps_rel=eps, max_iter=max_iter, polishing=polish, verbose=False,
                             warm_starting=True, adaptive_rho=True, check_termination=10, **options)

    def _setup(self) -> None:
        import osqp
        self._osqp = osqp
        P0, A0 = self.P.copy(), self.A.copy()
        # Every entry of the pattern nonzero, so OSQP drops none and later updates fit.
        P0.data = np.where(P0.data == 0, 1e-30, P0.data)
        A0.data = np.where(A0.data == 0, 1e-30, A0.data)
        self.solver = osqp.OSQP()
        self.solver.setup(P0, self.q, A0, self.l, self.u, **self.settings)
        self._limit = 1e10

    def _update(self, P, A, q, bounds) -> None:
        # Handed over at once: new matrices are factored here, in the preparation phase.
        new: dict[str, np.ndarray] = {}
        if P:
            new["Px"] = self.P.data
        if A:
            new["Ax"] = self.A.data
        if q:
            new["q"] = self.q
        if bounds:
            new["l"], new["u"] = self.l, self.u
        if new:
            self.solver.update(**new)

    def time_limit(self, seconds: float) -> None:
        limit = seconds if seconds > 0 else 1e10   # OSQP's own "no limit"
        if limit != self._limit:
            self.solver.update_settings(time_limit=limit)
            self._limit = limit

    def solve(self) -> QPResult:
        res = self.solver.solve(raise_error=False)
        st = self._osqp.SolverStatus
        val = res.info.status_val
        ok = val in (int(st.OSQP_SOLVED), int(st.OSQP_SOLVED_INACCURATE)) and bool(np.all(np.isfinite(res.x)))
        return QPResult(np.array(res.x), np.array(res.y), ok, val == int(st.OSQP_SOLVED_INACCURATE),
                        str(res.info.status), int(res.info.iter))


# --------------------------------------------------------------------------- HPIPM (direct)

_HPIPM_MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
HPIPM_MODES = tuple(_HPIPM_MODES)
"""HPIPM's modes, fastest first (mpc.yaml's ``hpipm_mode``)."""
_BIG = 1e19   # a bound at least this large is no bound (HPIPM's mask drops it)


_LINKED_BLASFEO: list[str] = []   # what the loaded driver linked (hpipm_blasfeo)


@functools.lru_cache(maxsize=1)
def _hpipm_library():
    """The compiled driver of HPIPM's OCP QP solver (``hpipm_ocp.c``), or None without a C compiler."""
    from pathlib import Path

    import casadi

    from kbctrl.model.codegen import shared_library
    from kbctrl.mpc.blasfeo import choice
    home = Path(casadi.__file__).parent
    if not (home / "include" / "hpipm_d_ocp_qp_ipm.h").exists():
        return None
    source = (Path(__file__).parent / "hpipm_ocp.c").read_bytes()
    blas = choice()
    if blas.path is not None and _loaded("libhpipm.so"):
        # libhpipm is loaded once a process, its BLASFEO calls bound at that load: here by casadi's
        # own HPIPM plugin, to casadi's BLASFEO, so linking the AVX2 one now would not change that.
        blas = type(blas)("generic", None, "casadi wheel's: this process had loaded casadi's HPIPM plugin first")
    # With the AVX2 BLASFEO its folder is searched first and it is linked ahead of libhpipm, so that
    # the driver's and casadi's libhpipm's BLASFEO calls resolve in it (casadi's is linked after).
    dirs = [blas.path.parent, home] if blas.path is not None else [home]
    path = shared_library("kb_hpipm_ocp", source, [f"-I{home / 'include'}", *(f"-L{d}" for d in dirs),
                                                   "-lblasfeo", "-lhpipm",
                                                   f"-Wl,-rpath,{':'.join(str(d) for d in dirs)}", "-lm"])
    if path is None:
        return None
    lib = ctypes.CDLL(str(path))
    _LINKED_BLASFEO[:] = [blas.describe()]
    vp, ip, dp = ctypes.c_void_p, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double)
    lib.kb_new.restype = vp
    lib.kb_new.argtypes = [ctypes.c_int, ip, ip, ip, ip, ip, ctypes.c_int, ctypes.c_int, ctypes.c_double]
    lib.kb_free.argtypes = [vp]
    lib.kb_data_size.restype = ctypes.c_int
    lib.kb_data_size.argtypes = [vp]
    lib.kb_data.restype = dp
    lib.kb_data.argtypes = [vp]
    lib.kb_load.argtypes = [vp]
    lib.kb_set_map.restype = ctypes.c_int
    lib.kb_set_map.argtypes = [vp, ctypes.c_int, ctypes.c_int, vp, vp, ctypes.c_int, vp, vp, ctypes.c_int, vp, vp]
    lib.kb_pack.restype = ctypes.c_int
    lib.kb_pack.argtypes = [vp, vp, ctypes.c_int, vp, ctypes.c_int, vp, ctypes.c_int, vp, vp, ctypes.c_int,
                            ctypes.c_double]
    lib.kb_solve.restype = ctypes.c_int
    lib.kb_solve.argtypes = [vp, vp, vp, vp, vp, vp]
    lib.kb_set_hot.argtypes = [vp, ctypes.c_int, ctypes.c_double, ctypes.c_int]
    lib.kb_forget.argtypes = [vp]
    lib.kb_shift_duals.argtypes = [vp]
    lib.kb_set_tol.argtypes = [vp, ctypes.c_double]
    lib.kb_enable_sensitivities.argtypes = [vp]
    lib.kb_sensitivities.restype = ctypes.c_int
    lib.kb_sensitivities.argtypes = [vp, vp, vp]
    lib.kb_nlam.restype = ctypes.c_int
    lib.kb_nlam.argtypes = [vp]
    lib.kb_multipliers.argtypes = [vp, vp]
    lib.kb_tangent.restype = ctypes.c_int
    lib.kb_tangent.argtypes = [vp, vp, ctypes.c_double, vp]
    return lib


def _loaded(name: str) -> bool:
    """Whether a shared library of this file name is mapped into this process (Linux; else False)."""
    try:
        with open("/proc/self/maps") as fh:
            return any(line.rstrip().endswith("/" + name) for line in fh)
    except OSError:
        return False


def hpipm_blasfeo() -> str:
    """The BLASFEO the direct HPIPM driver of this process linked (:mod:`kbctrl.mpc.blasfeo`), one line."""
    lib = _hpipm_library()
    return "no direct HPIPM driver (no C compiler)" if lib is None else _LINKED_BLASFEO[0]


class HPIPMBackend(QPBackend):
    """HPIPM's Riccati-recursion interior point, called directly (``hpipm_ocp.c``, built once with gcc
    against the HPIPM that ships in the casadi wheel).

    The OCP's blocks are gathered from the QP's nonzeros by one precomputed index map;
    ``x_0`` is eliminated (HPIPM's stage 0 has no states) and folded into stage 0 at
    the solve, so the preparation hands HPIPM every stage's data (``update`` of the
    matrices) and the feedback is ``kb_solve``: the products with ``x_0`` and the
    interior point. ``mode`` is HPIPM's (speed_abs, speed, balance, robust), ``eps``
    its tolerance on every residual. Without a C compiler, :func:`make_qp` falls back
    to :class:`HPIPMConicBackend`.

    ``hot_start``: each solve after a successful one starts from that solution's
    multipliers and slacks (clipped from below at ``eps``) and a zero step, HPIPM's hot
    start. In the RTI the QP is in the step from a linearisation point that continues the
    last solution, so the last multipliers are close to the new ones: most QPs then take
    one interior-point iteration. When the caller shifts its plan by a sample,
    :meth:`shift_duals` shifts the multipliers and slacks with it, so that each stage starts
    from those of the stage it continues. It needs a mode that checks its residuals (not
    speed_abs, which stops on complementarity alone); a hot solve that fails, or takes
    more than ``hot_max_iter`` iterations (default ``max_iter``), is retried cold at once
    (``hot_fallbacks`` counts those), and :meth:`forget` makes the next solve cold.
    """

    name = "hpipm"

    def __init__(self, eps: float = 1e-6, max_iter: int = 50, mode: str = "speed", hot_start: bool = False,
                 hot_max_iter: int | None = None, lib=None, **options: Any):
        if mode not in _HPIPM_MODES:
            raise UserError(f"hpipm mode {mode!r}: expected one of {', '.join(_HPIPM_MODES)}")
        if options:
            raise UserError(f"hpipm: unknown options {', '.join(sorted(options))}")
        if hot_start and mode == "speed_abs":
            raise UserError("hpipm: a hot start needs a mode that checks its residuals (speed, balance, robust): "
                            "speed_abs stops on complementarity alone, which the last solution already meets")
        self.eps, self.max_iter, self.mode, self.hot_start = float(eps), int(max_iter), mode, bool(hot_start)
        self.hot_max_iter = self.max_iter if hot_max_iter is None else int(hot_max_iter)
        self.hot_fallbacks = 0
        self.hot_solves = 0
        self._lib = lib if lib is not None else _hpipm_library()
        self._h = None
        self._tol = self.eps

    def _setup(self) -> None:
        st = self._need_structure()
        N, n, m = st.N, self.n, self.m
        xs = [np.asarray(x, dtype=int) for x in st.x_idx]
        us = [np.asarray(u, dtype=int) for u in st.u_idx]
        nx = [len(x) for x in xs]
        nu = [len(u) for u in us]
        nP, nA = self.P.nnz, self.A.nnz
        o_A, o_q, o_l, o_u = nP, nP + nA, nP + nA + n, nP + nA + n + m
        ZERO, ONE = o_u + m, o_u + m + 1
        self._o = (o_A, o_q, o_l, o_u)
        # Where each (row, col) of P's upper triangle and of A sits in the source vector.
        hpos = {}
        for c in range(n):
            for j in range(self.P.indptr[c], self.P.indptr[c + 1]):
                hpos[(int(self.P.indices[j]), c)] = j
        A = self.A
        arow: dict[int, dict[int, int]] = {}
        for c in range(n):
            for j in range(A.indptr[c], A.indptr[c + 1]):
                arow.setdefault(int(A.indices[j]), {})[c] = o_A + j
        used_h: set[int] = set()

        def hess(ri, ci):
            """The source positions of the dense block H[ri, ci], column-major."""
            out = []
            for c in ci:
                for r in ri:
                    j = hpos.get((min(r, c), max(r, c)))
                    if j is not None:
                        used_h.add(j)
                    out.append(ZERO if j is None else j)
            return out

        def rowblock(rows, ci):
            out = []
            for c in ci:
                for r in rows:
                    out.append(arow.get(int(r), {}).get(int(c), ZERO))
            return out

        # Bounds: every bound row on one input of one stage.
        stage_of = {}
        for k, u in enumerate(us):
            for i, v in enumerate(u):
                stage_of[int(v)] = (k, i)
        b_rows: list[list[int]] = [[] for _ in range(N)]
        b_pos: list[list[int]] = [[] for _ in range(N)]
        for r, v in zip(st.bound_rows, st.bound_var):
            if int(v) not in stage_of:
                raise UserError("hpipm backend: bounds are supported on the inputs only")
            k, i = stage_of[int(v)]
            b_rows[k].append(int(r))
            b_pos[k].append(i)
            if arow.get(int(r), {}).keys() != {int(v)}:
                raise UserError("hpipm backend: a bound row must be on its one variable")
        idx: list[int] = []
        sgn: list[float] = []
        div_at: list[int] = []     # positions in the packed data divided by a coefficient ...
        div_by: list[int] = []     # ... at these source positions
        mask_at: list[int] = []    # mask positions ...
        mask_of: list[int] = []    # ... of these bound positions

        def put(src, sign=1.0, by=None):
            for j in src:
                if by is not None:
                    div_at.append(len(idx))
                    div_by.append(by)
                idx.append(j)
                sgn.append(sign)

        def put_bounds(lo_src, hi_src, by=None):
            """Lower and upper bounds, then their masks (a bound of at least _BIG is no bound)."""
            start = len(idx)
            for j, b in zip(lo_src, by or [None] * len(lo_src)):
                put([j], 1.0, b)
            mid = len(idx)
            for j, b in zip(hi_src, by or [None] * len(hi_src)):
                put([j], 1.0, b)
            for p in range(start, len(idx)):
                mask_at.append(len(idx) + (p - start))
                mask_of.append(p)
            put([ONE] * (len(idx) - start))
            assert mid - start == len(lo_src)

        x0_src: list[int] = []
        x0_div: list[int] = []
        init_of = {}
        for r in st.init_rows:
            ent = arow.get(int(r), {})
            if len(ent) != 1 or next(iter(ent)) not in set(xs[0].tolist()):
                raise UserError("hpipm backend: each initial-state row must be on one entry of x_0")
            init_of[next(iter(ent))] = int(r)
        if set(init_of) != set(xs[0].tolist()):
            raise UserError("hpipm backend: every entry of x_0 needs its initial-state row")
        for v in xs[0]:
            r = init_of[int(v)]
            x0_src.append(o_l + r)
            x0_div.append(arow[r][int(v)])
        covered = set()
        for k in range(N + 1):
            x, ng_rows = xs[k], np.asarray(st.stage_rows[k], dtype=int)
            allowed = set(x.tolist())
            if k < N:
                u, x1 = us[k], xs[k + 1]
                allowed |= set(u.tolist())
                # Dynamics: c x1[i] + a x + b u = e (l == u) -> x1 = -(a/c) x - (b/c) u + e/c.
                rows = np.asarray(st.dyn_rows[k], dtype=int)
                order, coef = [], []
                x1set = {int(v): i for i, v in enumerate(x1)}
                for r in rows:
                    ent = arow.get(int(r), {})
                    on = [c for c in ent if c in x1set]
                    if len(on) != 1 or not set(ent) <= allowed | set(x1set):
                        raise UserError("hpipm backend: a dynamics row must define one state of the next stage "
                                        "from this stage's variables")
                    order.append(x1set[on[0]])
                    coef.append(ent[on[0]])
                if sorted(order) != list(range(len(x1))):
                    raise UserError("hpipm backend: the dynamics rows must define each next state once")
                perm_rows = rows[np.argsort(order)]
                perm_coef = [coef[i] for i in np.argsort(order)]
                for c in x:
                    for r, cf in zip(perm_rows, perm_coef):
                        put([arow.get(int(r), {}).get(int(c), ZERO)], -1.0, cf)
                for c in u:
                    for r, cf in zip(perm_rows, perm_coef):
                        put([arow.get(int(r), {}).get(int(c), ZERO)], -1.0, cf)
                for r, cf in zip(perm_rows, perm_coef):
                    put([o_l + int(r)], 1.0, cf)
                covered |= set(int(r) for r in rows)
                put(hess(x, x))
                put(hess(u, x))
                put(hess(u, u))
                put([o_q + int(v) for v in x])
                put([o_q + int(v) for v in u])
                br = b_rows[k]
                order_b = np.argsort(b_pos[k])
                br = [br[i] for i in order_b]
                bcoef = [arow[r][int(u[b_pos[k][i]])] for r, i in zip(br, order_b)]
                put_bounds([o_l + r for r in br], [o_u + r for r in br], bcoef)
            else:
                put(hess(x, x))
                put([o_q + int(v) for v in x])
            for r in ng_rows:
                if not set(arow.get(int(r), {})) <= allowed:
                    raise UserError("hpipm backend: a stage row must be on its stage's variables alone")
            put(rowblock(ng_rows, x))
            if k < N:
                put(rowblock(ng_rows, us[k]))
            put_bounds([o_l + int(r) for r in ng_rows], [o_u + int(r) for r in ng_rows])
            covered |= set(int(r) for r in ng_rows)
        covered |= set(int(r) for r in st.init_rows) | set(int(r) for r in st.bound_rows)
        if len(covered) != m or len(used_h) != nP:
            raise UserError("hpipm backend: the QP is not a stage-wise OCP (rows or Hessian entries between stages)")
        # The gather map, kept (as int32, for the driver's kb_pack) for the life of the backend.
        self._map = {"src": ONE + 1, "idx": np.asarray(idx, dtype=np.int32), "sgn": np.asarray(sgn, dtype=float),
                     "div_at": np.asarray(div_at, dtype=np.int32), "div_by": np.asarray(div_by, dtype=np.int32),
                     "mask_at": np.asarray(mask_at, dtype=np.int32), "mask_of": np.asarray(mask_of, dtype=np.int32)}
        self._x0_src, self._x0_div = np.asarray(x0_src, dtype=np.intp), np.asarray(x0_div, dtype=np.intp)
        # The solution's order: u_0, x_1, u_1, ..., u_{N-1}, x_N.
        self._sol_var = np.concatenate([np.r_[xs[k] if k > 0 else [], us[k] if k < N else []]
                                        for k in range(N + 1)]).astype(np.intp)
        self._x0_var = xs[0]
        ints = ctypes.c_int * (N + 1)
        nbu = [len(b) for b in b_rows] + [0]
        idxbu = [i for k in range(N) for i in sorted(b_pos[k])]
        c_idxbu = (ctypes.c_int * max(1, len(idxbu)))(*idxbu)
        ng = [len(r) for r in st.stage_rows]
        self._h = self._lib.kb_new(N, ints(*nx), ints(*(nu + [0])), ints(*nbu), ints(*ng), c_idxbu,
                                   _HPIPM_MODES[self.mode], self.max_iter, self.eps)
        size = self._lib.kb_data_size(self._h)
        mp = self._map
        if self._lib.kb_set_map(self._h, mp["src"], len(mp["idx"]), mp["idx"].ctypes.data, mp["sgn"].ctypes.data,
                                len(mp["div_at"]), mp["div_at"].ctypes.data, mp["div_by"].ctypes.data,
                                len(mp["mask_at"]), mp["mask_at"].ctypes.data, mp["mask_of"].ctypes.data) != 0:
            raise RuntimeError(f"hpipm backend: packed {len(mp['idx'])} numbers for a buffer of {size}")
        self._buf = np.ctypeslib.as_array(self._lib.kb_data(self._h), shape=(size,))
        # x_0 then the driver's solution, one buffer; the QP's order is one gather from it.
        n0 = len(xs[0])
        self._xu = np.zeros(n0 + len(self._sol_var))
        self._x0, self._ux = self._xu[:n0], self._xu[n0:]
        self._xu_tangent = np.zeros_like(self._xu)
        self._gather = np.empty(self.n, dtype=np.intp)
        self._gather[self._x0_var] = np.arange(n0)
        self._gather[self._sol_var] = n0 + np.arange(len(self._sol_var))
        self._x0_l = self._x0_src - self._o[2]
        self._x0_a = self._x0_div - self._o[0]
        self._iter = ctypes.c_int(0)
        self._res = ctypes.c_double(0.0)
        self._l_seen = np.full(m, np.nan)
        self._u_seen = np.full(m, np.nan)
        self._other_rows = np.setdiff1d(np.arange(m), np.asarray(st.init_rows, dtype=int))
        init = np.sort(np.asarray(st.init_rows, dtype=int))
        contiguous = len(init) > 0 and np.array_equal(init, np.arange(init[0], init[0] + len(init)))
        self._init_slice = slice(int(init[0]), int(init[-1]) + 1) if contiguous else None
        self._x0_in_init = self._x0_l - (init[0] if contiguous else 0)
        # the tangent's buffer (x_0's change, then the solution's) and its C arguments, made once
        xu_t = self._xu_tangent
        self._tangent_args = (xu_t, xu_t[:n0], self._h, xu_t[:n0].ctypes.data, xu_t[n0:].ctypes.data)
        if getattr(self, "_need_sens", False):
            self._lib.kb_enable_sensitivities(self._h)
        self._lib.kb_set_hot(self._h, int(self.hot_start), self.eps, self.hot_max_iter)
        if self._tol != self.eps:
            self._lib.kb_set_tol(self._h, self._tol)
        self._hot_used = ctypes.c_int(0)
        # The pack's and the solve's arguments, all buffers that live as long as the backend (update
        # writes into them in place).
        self._pack_args = (self._h, self.P.data.ctypes.data, self.P.nnz, self.A.data.ctypes.data, self.A.nnz,
                           self.q.ctypes.data, self.n, self.l.ctypes.data, self.u.ctypes.data, self.m, _BIG)
        self._solve_args = (self._h, self._x0.ctypes.data, self._ux.ctypes.data, ctypes.addressof(self._iter),
                            ctypes.addressof(self._res), ctypes.addressof(self._hot_used))
        self._pack()

    def set_equal(self, rows: slice, value: np.ndarray) -> None:
        # x_0's rows are read at the solve: nothing to pack when they are all that changes.
        if self._h is not None and rows == self._init_slice:
            self.l[rows] = value
            self.u[rows] = value
        else:
            super().set_equal(rows, value)

    def _update(self, P, A, q, bounds) -> None:
        # New stage data go to HPIPM here (the preparation); new bounds on x_0's rows alone wait for the solve.
        r = self._other_rows
        if P or A or q or (bounds and not (np.array_equal(self.l[r], self._l_seen[r])
                                          and np.array_equal(self.u[r], self._u_seen[r]))):
            self._pack()

    def _pack(self) -> None:
        """The QP's data into HPIPM's stage blocks, through the gather map (in C: ``kb_pack``)."""
        if self._lib.kb_pack(*self._pack_args) != 0:
            raise RuntimeError("hpipm backend: the QP's sizes changed since its setup")
        self._l_seen[:] = self.l
        self._u_seen[:] = self.u

    def solve(self) -> QPResult:
        np.divide(self.l[self._x0_l], self.A.data[self._x0_a], out=self._x0)
        status = self._lib.kb_solve(*self._solve_args)
        hot = self._hot_used.value
        if hot == 1:
            self.hot_solves += 1
        elif hot == 2:
            self.hot_fallbacks += 1
        x = self._xu[self._gather]
        res = self._res.value
        finite = bool(np.isfinite(x).all())
        # Stopped short of the tolerance (max iterations, minimum step): kept as inaccurate near the
        # backend's own eps, whatever looser tolerance set_tolerance asked for.
        ok = finite and (status == 0 or (status in (1, 2) and res < 1e3 * self.eps))
        inaccurate = ok and status != 0
        name = {0: "solved", 1: "max iterations", 2: "minimum step", 3: "nan"}.get(status, str(status))
        return QPResult(x, None, ok, inaccurate, name, int(self._iter.value))

    def set_tolerance(self, eps: float | None = None) -> None:
        """The tolerance on every residual from the next solve on; None: back to the backend's ``eps``."""
        tol = self.eps if eps is None else float(eps)
        if self._h is not None and tol != self._tol:
            self._lib.kb_set_tol(self._h, tol)
        self._tol = tol

    def shift_duals(self) -> None:
        """Shift the last solution's multipliers and slacks by one stage, for the next hot start."""
        if self._h is not None:
            self._lib.kb_shift_duals(self._h)

    def forget(self) -> None:
        """Make the next solve start cold (a hot start would start from a solution of another problem)."""
        if self._h is not None:
            self._lib.kb_forget(self._h)

    def enable_sensitivities(self) -> None:
        """Keep the interior point's factorisation at its exit, for :meth:`sensitivities` (one more
        factorisation per solve)."""
        self._need_sens = True
        if self._h is not None:
            self._lib.kb_enable_sensitivities(self._h)

    def sensitivities(self) -> np.ndarray:
        """After :meth:`solve`: the derivative of its solution with respect to ``x_0`` (the values its
        initial-state rows fix), shape (n, len(x_0)), from the interior point's last KKT system (the
        barrier's: at the solver's tolerance, near the active set's)."""
        S, _, _ = self.sensitivities_with_multipliers()
        return S

    def multipliers(self) -> np.ndarray:
        """After :meth:`solve`: the solution's inequality multipliers (HPIPM's, >= 0), stage by stage:
        each stage's input bounds' lower and upper sides, then its general rows' lower and upper sides."""
        if self._h is None:
            raise RuntimeError("hpipm backend: multipliers need a solve")
        lam = np.empty(self._lib.kb_nlam(self._h))
        self._lib.kb_multipliers(self._h, lam.ctypes.data)
        return lam

    def sensitivities_with_multipliers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`sensitivities`, and the solution's inequality multipliers (HPIPM's, >= 0: each
        bound's and general row's lower and upper side, stage by stage) with their derivatives
        with respect to ``x_0``, shapes (m,) and (m, len(x_0))."""
        if self._h is None or not getattr(self, "_need_sens", False):
            raise RuntimeError("hpipm backend: sensitivities need enable_sensitivities() and a solve")
        n0 = len(self._x0_var)
        cols = np.empty((n0, len(self._sol_var)))
        m = self._lib.kb_nlam(self._h)
        dlam = np.empty((n0, m))
        if self._lib.kb_sensitivities(self._h, cols.ctypes.data, dlam.ctypes.data) != 0:
            raise RuntimeError("hpipm backend: sensitivities were not enabled")
        lam = self.multipliers()
        S = np.zeros((self.n, n0))
        S[self._sol_var] = cols.T
        S[self._x0_var, np.arange(n0)] = 1.0
        return S, lam, dlam.T

    def tangent(self, rows: slice, value: np.ndarray, tol: float = 1e-6) -> np.ndarray | None:
        """After :meth:`solve` (sensitivities enabled): the solution of the same QP with the
        initial-state rows ``rows`` fixed at ``value`` instead (as :meth:`set_equal` would fix them),
        by the tangential predictor: the last solution plus one solve of the interior point's last
        KKT system with the change of ``x_0`` (in C: ``kb_tangent``), which is the QP's solution
        while its active set holds. None where it does not hold: a side of a row would pass its
        bound by more than ``tol``, or an active side (multiplier above ``tol``) would be released."""
        if self._h is None or not getattr(self, "_need_sens", False):
            raise RuntimeError("hpipm backend: the tangent needs enable_sensitivities() and a solve")
        if isinstance(rows, slice) and rows == self._init_slice:
            # x_0's rows alone (the feedback's case): their values straight from the given ones
            vals = np.asarray(value, dtype=float)[self._x0_in_init]
        else:
            l = self.l.copy()  # noqa: E741
            l[rows] = value
            vals = l[self._x0_l]
        xu, d, h, d_ptr, dux_ptr = self._tangent_args
        np.divide(vals, self.A.data[self._x0_a], out=d)
        d -= self._x0
        status = self._lib.kb_tangent(h, d_ptr, tol, dux_ptr)
        if status < 0:
            raise RuntimeError("hpipm backend: the tangent needs a successful solve")
        if status == 0:
            return None
        xu += self._xu
        return xu[self._gather]

    def __del__(self) -> None:
        if getattr(self, "_h", None) is not None and self._lib is not None:
            self._lib.kb_free(self._h)
            self._h = None


# --------------------------------------------------------------------------- HPIPM (CasADi)

def _ca_sparsity(M: sp.csc_matrix):
    import casadi as ca
    return ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())


class HPIPMConicBackend(QPBackend):
    """HPIPM through ``casadi.conic``, where no C compiler builds the direct driver.

    Variables are reordered to x0 u0 x1 u1 ... xN, rows to dyn0 g0 dyn1 g1 ...;

    ``x_0``'s rows become its bounds (lbx = ubx), the bound rows the variables' bounds;
    the stage rows are HPIPM's general constraints. ``mode`` is HPIPM's
    (speed_abs, speed, balance, robust); ``eps`` sets its residual tolerances.
    ``hot_start`` is accepted and has no effect: CasADi's interface keeps no multipliers
    between calls, so every solve starts cold.
    """

    name = "hpipm"

    def __init__(self, eps: float = 1e-6, max_iter: int = 50, mode: str = "speed", warm_start: bool = False,
                 hot_start: bool = False, hot_max_iter: int | None = None, **options: Any):
        # HPIPM's own defaults (1e-8 and below) were out of reach on random OCPs: 100 iterations at a
        # solution already right to 1e-9, because of the 1e8 bounds CasADi puts on every free variable.
        self.hpipm_options = {"mode": mode, "iter_max": max_iter, "warm_start": int(warm_start),
                              "res_g_max": eps, "res_b_max": eps, "res_d_max": eps, "res_m_max": eps, **options}

    def _setup(self) -> None:
        import casadi as ca
        st = self._need_structure()
        N = st.N
        perm = np.concatenate([np.r_[st.x_idx[k], st.u_idx[k]] if k < N else st.x_idx[k] for k in range(N + 1)])
        rows = np.concatenate([np.r_[st.dyn_rows[k], st.stage_rows[k]] if k < N else st.stage_rows[k]
                               for k in range(N + 1)]).astype(int)
        self.perm, self.rows = perm, rows
        Hmap = _symmetric(_index_map(self.P))[perm][:, perm].tocsc()
        Hmap.sort_indices()
        Amap = _index_map(self.A)[rows][:, perm].tocsc()
        Amap.sort_indices()
        self.h_src = Hmap.data.astype(int) - 1
        self.a_src = Amap.data.astype(int) - 1
        # Bounds: x_0 fixed by its rows, the bound rows' variables; positions in the permuted order.
        inv = np.empty(self.n, dtype=int)
        inv[perm] = np.arange(self.n)
        A = self.A.tocsr()
        self.init_pos = inv[np.asarray(st.x_idx[0])]
        self.init_coef = np.asarray(A[st.init_rows][:, st.x_idx[0]].diagonal()).ravel()
        self.bound_pos = inv[st.bound_var]
        self.bound_coef = np.asarray(A[st.bound_rows, st.bound_var]).ravel()
        if np.any(self.init_coef <= 0) or np.any(self.bound_coef <= 0):
            raise UserError("hpipm backend: the initial-state and bound rows need positive unit-like coefficients")
        nx = [len(x) for x in st.x_idx]
        nu = [len(u) for u in st.u_idx] + [0]
        ng = [len(g) for g in st.stage_rows]
        opts: dict[str, Any] = {"N": N, "nx": nx, "nu": nu, "ng": ng, "hpipm": self.hpipm_options,
                                "error_on_fail": False, "print_problem": False}
        self._ca = ca
        self.h_sp, self.a_sp = _ca_sparsity(Hmap), _ca_sparsity(Amap)
        self.solver = ca.conic("kb_qp_hpipm", "hpipm", {"h": self.h_sp, "a": self.a_sp}, opts)
        self.x_prev = np.zeros(self.n)
        self.lam_a = np.zeros(len(rows))
        self.lam_x = np.zeros(self.n)

    def solve(self) -> QPResult:
        lbx, ubx = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        st = self.structure
        assert st is not None
        lbx[self.init_pos] = self.l[st.init_rows] / self.init_coef
        ubx[self.init_pos] = self.u[st.init_rows] / self.init_coef
        lbx[self.bound_pos] = self.l[st.bound_rows] / self.bound_coef
        ubx[self.bound_pos] = self.u[st.bound_rows] / self.bound_coef
        DM = self._ca.DM
        sol = self.solver(h=DM(self.h_sp, self.P.data[self.h_src]), g=self.q[self.perm],
                          a=DM(self.a_sp, self.A.data[self.a_src]),
                          lba=self.l[self.rows], uba=self.u[self.rows], lbx=lbx, ubx=ubx, x0=self.x_prev)
        stats = self.solver.stats()
        xp = np.asarray(sol["x"]).ravel()
        x = np.empty(self.n)
        x[self.perm] = xp
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(x)))
        y = np.zeros(self.m)
        y[self.rows] = np.asarray(sol["lam_a"]).ravel()
        lam_x = np.asarray(sol["lam_x"]).ravel()
        y[st.init_rows] = lam_x[self.init_pos] / self.init_coef
        y[st.bound_rows] = lam_x[self.bound_pos] / self.bound_coef
        if ok:
            self.x_prev = xp
        code = int(stats.get("return_status", -1))
        status = {0: "solved", 1: "max iterations", 2: "minimum step", 3: "nan"}.get(code, str(code))
        return QPResult(x, y, ok, False, status, int(stats.get("iter_count", -1)))


# --------------------------------------------------------------------------- condensing

class _Condenser:
    """The OCP's QP with the states eliminated: ``min 0.5 U'Hc U + qc'U  s.t.  bounds on U, lg <= G U <= ug``.

    ``X = Te e + Tu U`` by the dynamics, e the equality rows' right-hand side;
    U is ordered with the bounded inputs first (``nb`` of them, DAQP's simple bounds).
    """

    def __init__(self, be: QPBackend):
        st = be._need_structure()
        N, n = st.N, be.n
        self.st, self.be = st, be
        xs = [np.asarray(x) for x in st.x_idx]
        us = [np.asarray(u) for u in st.u_idx]
        nxs = [len(x) for x in xs]
        self.x_all = np.concatenate(xs)
        x_off = np.r_[0, np.cumsum(nxs)]
        bounded_u = np.isin(np.concatenate(us), st.bound_var)
        u_all = np.concatenate(us)
        order = np.r_[np.flatnonzero(bounded_u), np.flatnonzero(~bounded_u)]
        self.u_all = u_all[order]                     # U's variables, the bounded first
        self.nU, self.nb = len(u_all), int(bounded_u.sum())
        u_pos = np.empty(n, dtype=int)
        u_pos[self.u_all] = np.arange(self.nU)
        x_pos = np.empty(n, dtype=int)
        x_pos[self.x_all] = np.arange(len(self.x_all))
        self.eq_rows = np.concatenate([st.init_rows, *st.dyn_rows]).astype(int)
        eq_pos = np.empty(be.m, dtype=int)
        eq_pos[self.eq_rows] = np.arange(len(self.eq_rows))
        self.nX, self.ne = len(self.x_all), len(self.eq_rows)
        # The equality rows' nonzeros into dense blocks: init coefficients, and per stage (F | G | D).
        A = be.A
        cols = np.repeat(np.arange(n), np.diff(A.indptr))
        rows = A.indices
        stage_of_x = np.empty(n, dtype=int)
        for k, x in enumerate(xs):
            stage_of_x[x] = k
        stage_of_u = np.full(n, -1)
        for k, u in enumerate(us):
            stage_of_u[u] = k
        is_u = np.zeros(n, dtype=bool)
        is_u[u_all] = True
        is_x = ~is_u
        # init rows
        init_set = np.zeros(be.m, dtype=bool)
        init_set[st.init_rows] = True
        sel = init_set[rows]
        if np.any(~np.isin(cols[sel], xs[0])):
            raise UserError("condensing: the initial-state rows must be on x_0 alone")
        self.init_nz = np.flatnonzero(sel)
        self.init_local = x_pos[cols[sel]]              # which x_0 entry (0..nx0-1)
        self.init_row_local = eq_pos[rows[sel]]         # which init row
        # dyn rows
        nmax = max(nxs)
        self.Fsize = (N, nmax, nmax + max(map(len, us)) + nmax)
        dyn_k = np.full(be.m, -1)
        dyn_i = np.zeros(be.m, dtype=int)
        for k, r in enumerate(st.dyn_rows):
            dyn_k[r] = k
            dyn_i[r] = np.arange(len(r))
        sel = dyn_k[rows] >= 0
        nz = np.flatnonzero(sel)
        k_, i_, c_ = dyn_k[rows[nz]], dyn_i[rows[nz]], cols[nz]
        nu_max = self.Fsize[2] - 2 * nmax
        j = np.empty(len(nz), dtype=int)
        ok = np.zeros(len(nz), dtype=bool)
        xk = is_x[c_] & (stage_of_x[c_] == k_)
        j[xk] = x_pos[c_[xk]] - x_off[k_[xk]]
        ok |= xk
        uk = is_u[c_] & (stage_of_u[c_] == k_)
        uu = np.array([np.flatnonzero(us[k] == c)[0] if ukk else 0 for k, c, ukk in zip(k_, c_, uk)], dtype=int)
        j[uk] = nmax + uu[uk]
        ok |= uk
        xn = is_x[c_] & (stage_of_x[c_] == k_ + 1)
        j[xn] = nmax + nu_max + x_pos[c_[xn]] - x_off[k_[xn] + 1]
        ok |= xn
        if not np.all(ok):
            raise UserError("condensing: a dynamics row reaches beyond its stage")
        self.dyn_nz = nz
        self.dyn_flat = np.ravel_multi_index((k_, i_, j), self.Fsize)
        self.nxs, self.nus, self.x_off, self.nmax, self.nu_max = nxs, [len(u) for u in us], x_off, nmax, nu_max
        self.us = us
        self.u_pos, self.x_pos, self.eq_pos = u_pos, x_pos, eq_pos
        # the inequality rows: general (stage rows, bounds on states) and simple (bounds on U)
        ineq = np.concatenate(st.stage_rows).astype(int)
        bu = np.isin(st.bound_var, self.u_all[:self.nb])
        self.simple_rows, self.simple_var = st.bound_rows[bu], st.bound_var[bu]
        self.simple_pos = u_pos[self.simple_var]
        self.gen_rows = np.r_[ineq, st.bound_rows[~bu]].astype(int)
        if len(np.unique(self.simple_var)) != len(self.simple_var):
            raise UserError("condensing: one bound row per variable")
        self.simple_order = np.argsort(self.simple_pos)
        if not np.array_equal(self.simple_pos[self.simple_order], np.arange(self.nb)):
            raise UserError("condensing: every bounded input needs one bound row")
        # index maps of the matrices condensing reads, so each prepare only gathers values
        self.Hs = _symmetric(_index_map(be.P))
        self.Hs_src = self.Hs.data.astype(int) - 1
        Amap = _index_map(be.A).tocsr()
        self.Ag = Amap[self.gen_rows]
        self.Ag.sort_indices()
        self.Ag_src = self.Ag.data.astype(int) - 1
        self.simple_src = np.asarray(Amap[self.simple_rows, self.simple_var]).ravel().astype(int) - 1
        if np.any(self.simple_src < 0):
            raise UserError("condensing: a bound row without its coefficient")
        self.prepare()

    def prepare(self) -> None:
        """Condense the current matrices: Te, Tu, Hc, the general rows' G and the maps of e into q and bounds."""
        be, st = self.be, self.st
        Ad = be.A.data
        c0 = np.zeros(self.nxs[0])
        c0[self.init_row_local] = Ad[self.init_nz]      # the init rows are diagonal on x_0 (one per entry)
        blk = np.zeros(self.Fsize)
        blk.flat[self.dyn_flat] = Ad[self.dyn_nz]
        nm, numax = self.nmax, self.nu_max
        T = np.zeros((self.nX, self.ne + self.nU))      # columns: e, then U (in u_all's order)
        nx0 = self.nxs[0]
        T[np.arange(nx0), self.eq_pos[st.init_rows]] = 1.0 / c0
        if not hasattr(self, "_cols"):
            self._cols = [(self.ne + self.u_pos[self.us[k]], np.arange(self.nxs[k + 1]), self.eq_pos[st.dyn_rows[k]])
                          for k in range(st.N)]
        dinv = 1.0 / np.diagonal(blk[:, :, nm + numax:], axis1=1, axis2=2)   # (N, nmax)
        Fs = -blk[:, :, :nm] * dinv[:, :, None]
        Gs = -blk[:, :, nm:nm + numax] * dinv[:, :, None]
        xo = self.x_off
        for k in range(st.N):
            nxk, nuk, nxn = self.nxs[k], self.nus[k], self.nxs[k + 1]
            cu, r, ce = self._cols[k]
            Tn = T[xo[k + 1]:xo[k + 2]]
            np.matmul(Fs[k, :nxn, :nxk], T[xo[k]:xo[k + 1]], out=Tn)
            Tn[:, cu] += Gs[k, :nxn, :nuk]
            Tn[r, ce] += dinv[k, :nxn]
        self.T = T
        # w = W e + M U: the full variables in their own order
        n = be.n
        M = np.zeros((n, self.nU))
        M[self.x_all] = T[:, self.ne:]
        M[self.u_all, np.arange(self.nU)] = 1.0
        self.M = M
        self.Hs.data = be.P.data[self.Hs_src]
        HM = np.asarray(self.Hs @ M)
        self.HM = HM
        Hc = M.T @ HM
        self.Hc = 0.5 * (Hc + Hc.T)
        self.Ag.data = be.A.data[self.Ag_src]
        self.Ag_csr = self.Ag
        self.Gc = np.asarray(self.Ag @ M)
        # coefficients of the simple bound rows
        self.simple_coef = be.A.data[self.simple_src]
        if np.any(self.simple_coef <= 0):
            raise UserError("condensing: bound rows need positive coefficients")
        self.Mq = M.T @ be.q

    def feedback(self) -> None:
        """The linear terms and bounds for the current q, l, u (e from l on the equality rows).

        Between a preparation and its feedback only the initial-state rows' right-hand
        side moves (the measured state): the rest of e's contribution is kept from the
        first feedback after the preparation, and the initial state enters through three
        small products (the states, q and the general rows' offsets per initial-state entry).
        """
        be = self.be
        e = be.l[self.eq_rows]
        n0 = self.nxs[0]
        e_rest = e[n0:]
        base = getattr(self, "_base", None)
        if base is None or base[0] is not self.T or not np.array_equal(base[1], e_rest) \
                or not np.array_equal(base[2], be.q):
            e0 = np.r_[np.zeros(n0), e_rest]
            X_rest = self.T[:, :self.ne] @ e0
            w_rest = np.zeros(be.n)
            w_rest[self.x_all] = X_rest
            T0 = self.T[:, :n0]                      # the states per initial-state row's right-hand side
            W0 = np.zeros((be.n, n0))
            W0[self.x_all] = T0
            self._base = base = (self.T, e_rest.copy(), be.q.copy(), w_rest, W0,
                                 self.HM.T @ w_rest + self.Mq, self.HM.T @ W0,
                                 self.Ag_csr @ w_rest, np.asarray(self.Ag_csr @ W0))
        _, _, _, w_rest, W0, q_rest, Fq, g_rest, Fg = base
        e_init = e[:n0]
        w0 = w_rest + W0 @ e_init
        self.w0 = w0
        self.qc = q_rest + Fq @ e_init
        off = g_rest + Fg @ e_init
        self.lg, self.ug = be.l[self.gen_rows] - off, be.u[self.gen_rows] - off
        lb = np.full(self.nU, -np.inf)
        ub = np.full(self.nU, np.inf)
        lb[self.simple_pos] = be.l[self.simple_rows] / self.simple_coef - w0[self.simple_var]
        ub[self.simple_pos] = be.u[self.simple_rows] / self.simple_coef - w0[self.simple_var]
        self.lb, self.ub = lb, ub

    def expand(self, U: np.ndarray) -> np.ndarray:
        return self.w0 + self.M @ U


class _CondensedBackend(QPBackend):
    """A dense solver on the condensed QP: matrices condensed in ``update``, the rest in ``solve``."""

    def _setup(self) -> None:
        self.cond = _Condenser(self)
        self._setup_dense()

    def _update(self, P, A, q, bounds) -> None:
        if P or A:
            self.cond.prepare()
            self._matrices()
        elif q:
            self.cond.Mq = self.cond.M.T @ self.q    # the feedback reads it
        if P or A or q:
            # The right-hand side's part that stays until the feedback, kept now (preparation work).
            self.cond.feedback()

    def _matrices(self) -> None:
        """Hand the condensed matrices to the solver (the preparation phase's end)."""

    def _setup_dense(self) -> None:
        raise NotImplementedError


class DAQPBackend(_CondensedBackend):
    """DAQP (dual active set) on the condensed QP, its workspace kept and warm-started from the last active set."""

    name = "daqp"

    def __init__(self, eps: float | None = None, max_iter: int = 1000, **options: Any):
        self.daqp = _need("daqp")
        self.options = dict(iter_limit=max_iter, **options)
        if eps is not None:
            self.options["primal_tol"] = eps

    def _setup_dense(self) -> None:
        c = self.cond
        c.feedback()
        self.model = self.daqp.Model()
        bu, bl = self._b()
        self.model.setup(c.Hc, c.qc, c.Gc, bu, bl)
        self.model.settings = self.options

    def _matrices(self) -> None:
        c = self.cond
        self.model.update(H=c.Hc, A=c.Gc)

    def _b(self):
        c = self.cond
        bu = np.r_[c.ub[:c.nb], c.ug]
        bl = np.r_[c.lb[:c.nb], c.lg]
        return np.ascontiguousarray(np.clip(bu, -1e30, 1e30)), np.ascontiguousarray(np.clip(bl, -1e30, 1e30))

    def solve(self) -> QPResult:
        c = self.cond
        c.feedback()
        bu, bl = self._b()
        self.model.update(f=c.qc, bupper=bu, blower=bl)
        U, _fval, flag, info = self.model.solve()
        U = np.asarray(U)
        ok = flag > 0 and bool(np.all(np.isfinite(U)))
        status = {1: "solved", 2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
                  -4: "iteration limit", -5: "nonconvex", -6: "overdetermined initial active set"}.get(flag, str(flag))
        x = c.expand(U) if ok else np.full(self.n, np.nan)
        return QPResult(x, None, ok, False, status, int(info.get("iterations", -1)))


class QpOASESBackend(_CondensedBackend):
    """qpOASES (online active set) on the condensed QP through ``casadi.conic``, hot-started by CasADi."""

    name = "qpoases"

    def __init__(self, eps: float | None = None, max_iter: int = 1000, **options: Any):
        self.options: dict[str, Any] = {"printLevel": "none", "nWSR": max_iter, "error_on_fail": False, **options}
        if eps is not None:
            self.options["terminationTolerance"] = eps

    def _setup_dense(self) -> None:
        import casadi as ca
        c = self.cond
        self.solver = ca.conic("kb_qp_qpoases", "qpoases",
                               {"h": ca.Sparsity.dense(c.nU, c.nU), "a": ca.Sparsity.dense(len(c.gen_rows), c.nU)},
                               self.options)

    def solve(self) -> QPResult:
        c = self.cond
        c.feedback()
        sol = self.solver(h=c.Hc, g=c.qc, a=c.Gc, lbx=_finite(c.lb),
                          ubx=_finite(c.ub), lba=_finite(c.lg), uba=_finite(c.ug))
        stats = self.solver.stats()
        U = np.asarray(sol["x"]).ravel()
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(U)))
        x = c.expand(U) if ok else np.full(self.n, np.nan)
        if not ok:
            # CasADi's qpOASES hot-starts every solve from the last one and, after a failed one,
            # refuses all that follow ("Unable to perform homotopy as previous QP is not solved"):
            # a new instance makes the next solve start cold.
            self._setup_dense()
        return QPResult(x, None, ok, False, str(stats.get("return_status", "?")), int(stats.get("iter_count", -1)))


# --------------------------------------------------------------------------- sparse interior points

class PIQPBackend(QPBackend):
    """PIQP, sparse: equalities (initial state, dynamics), general inequalities, the bound rows as bounds."""

    name = "piqp"

    def __init__(self, eps: float | None = None, max_iter: int = 100, kkt: str = "sparse_multistage",
                 **options: Any):
        self.piqp = _need("piqp")
        self.eps, self.max_iter, self.kkt, self.options = eps, max_iter, kkt, options

    def _setup(self) -> None:
        piqp = self.piqp
        eq, ineq, brows, bvar = self._split()
        self.eq, self.ineq, self.brows, self.bvar = eq, ineq, brows, bvar
        Ar = self.A.tocsr()
        self.bcoef = np.asarray(Ar[brows, bvar]).ravel()
        self.Aeq_map = _index_map(self.A)[eq].tocsc()
        self.G_map = _index_map(self.A)[ineq].tocsc()
        for M in (self.Aeq_map, self.G_map):
            M.sort_indices()
        self.Aeq_src, self.G_src = self.Aeq_map.data.astype(int) - 1, self.G_map.data.astype(int) - 1
        s = piqp.SparseSolver()
        s.settings.verbose = False
        s.settings.max_iter = self.max_iter
        s.settings.kkt_solver = getattr(piqp.KKTSolver, self.kkt)
        if self.eps is not None:
            s.settings.eps_abs = self.eps
            s.settings.eps_rel = self.eps
        for k, v in self.options.items():
            setattr(s.settings, k, v)
        self.s = s
        self._first = True

    def _mats(self):
        Aeq = self.Aeq_map.copy()
        Aeq.data = self.A.data[self.Aeq_src]
        G = self.G_map.copy()
        G.data = self.A.data[self.G_src]
        return Aeq, G

    def solve(self) -> QPResult:
        piqp = self.piqp
        Aeq, G = self._mats()
        xl = np.full(self.n, -np.inf)
        xu = np.full(self.n, np.inf)
        xl[self.bvar] = self.l[self.brows] / self.bcoef
        xu[self.bvar] = self.u[self.brows] / self.bcoef
        args = dict(P=self.P, c=self.q, A=Aeq, b=self.l[self.eq], G=G, h_l=self.l[self.ineq], h_u=self.u[self.ineq],
                    x_l=xl, x_u=xu)
        if self._first:
            self.s.setup(**args)
            self._first = False
        else:
            self.s.update(**args)
        status = self.s.solve()
        r = self.s.result
        ok = status == piqp.PIQP_SOLVED and bool(np.all(np.isfinite(r.x)))
        y = np.zeros(self.m)
        y[self.eq] = -np.asarray(r.y)
        y[self.ineq] = np.asarray(r.z_u) - np.asarray(r.z_l)
        y[self.brows] = (np.asarray(r.z_bu) - np.asarray(r.z_bl))[self.bvar] / self.bcoef
        return QPResult(np.array(r.x), y, ok, False, str(status).split(".")[-1].lower(), int(r.info.iter))


class ClarabelBackend(QPBackend):
    """Clarabel, sparse: equalities as the zero cone, finite bounds as the nonnegative cone; set up per solve."""

    name = "clarabel"

    def __init__(self, eps: float | None = None, max_iter: int = 200, **options: Any):
        self.clarabel = _need("clarabel")
        self.eps, self.max_iter, self.options = eps, max_iter, options

    def solve(self) -> QPResult:
        cl = self.clarabel
        eq = np.flatnonzero(self.l == self.u)
        up = np.flatnonzero((self.u < _INF) & (self.l != self.u))
        lo = np.flatnonzero((self.l > -_INF) & (self.l != self.u))
        Ar = self.A.tocsr()
        Ac = sp.vstack([Ar[eq], Ar[up], -Ar[lo]]).tocsc()
        b = np.r_[self.u[eq], self.u[up], -self.l[lo]]
        st = cl.DefaultSettings()
        st.verbose = False
        st.max_iter = self.max_iter
        if self.eps is not None:
            st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = self.eps
            st.tol_ktratio = min(st.tol_ktratio, self.eps)
        for k, v in self.options.items():
            setattr(st, k, v)
        cones = [cl.ZeroConeT(len(eq)), cl.NonnegativeConeT(len(up) + len(lo))]
        solver = cl.DefaultSolver(self.P, self.q, Ac, b, cones, st)
        sol = solver.solve()
        status = str(sol.status)
        x = np.array(sol.x)
        ok = status in ("Solved", "AlmostSolved") and bool(np.all(np.isfinite(x)))
        z = np.asarray(sol.z)
        y = np.zeros(self.m)
        y[eq] = z[:len(eq)]
        y[up] += z[len(eq):len(eq) + len(up)]
        y[lo] -= z[len(eq) + len(up):]
        return QPResult(x, y, ok, status == "AlmostSolved", status.lower(), int(sol.iterations))


class ProxQPBackend(QPBackend):
    """proxsuite's ProxQP, sparse, warm-started from the previous result."""

    name = "proxqp"
    exact = False

    def __init__(self, eps: float | None = None, max_iter: int = 1000, **options: Any):
        self.proxsuite = _need("proxqp")
        self.eps = 1e-6 if eps is None else eps
        self.max_iter, self.options = max_iter, options

    def _setup(self) -> None:
        eq, ineq, brows, _ = self._split()
        self.eq, self.C_rows = eq, np.r_[ineq, brows].astype(int)
        self.Aeq_map = _index_map(self.A)[eq].tocsc()
        self.C_map = _index_map(self.A)[self.C_rows].tocsc()
        self.H_map = _symmetric(_index_map(self.P))
        for M in (self.Aeq_map, self.C_map, self.H_map):
            M.sort_indices()
        self.src = [M.data.astype(int) - 1 for M in (self.H_map, self.Aeq_map, self.C_map)]
        px = self.proxsuite.proxqp
        self.qp = px.sparse.QP(self.n, len(eq), len(self.C_rows))
        self.qp.settings.eps_abs = self.eps
        self.qp.settings.eps_rel = 0.0
        self.qp.settings.max_iter = self.max_iter
        self.qp.settings.verbose = False
        for k, v in self.options.items():
            setattr(self.qp.settings, k, v)
        self._first = True

    def solve(self) -> QPResult:
        px = self.proxsuite.proxqp
        H, Aeq, C = self.H_map.copy(), self.Aeq_map.copy(), self.C_map.copy()
        H.data = self.P.data[self.src[0]]
        Aeq.data = self.A.data[self.src[1]]
        C.data = self.A.data[self.src[2]]
        lc, uc = _finite(self.l[self.C_rows]), _finite(self.u[self.C_rows])
        if self._first:
            self.qp.init(H, self.q, Aeq, self.l[self.eq], C, lc, uc)
            self.qp.settings.initial_guess = px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self._first = False
        else:
            self.qp.update(H, self.q, Aeq, self.l[self.eq], C, lc, uc)
        self.qp.solve()
        r = self.qp.results
        st = r.info.status
        ok = st == px.PROXQP_SOLVED and bool(np.all(np.isfinite(r.x)))
        y = np.zeros(self.m)
        y[self.eq] = np.asarray(r.y)
        y[self.C_rows] = np.asarray(r.z)
        return QPResult(np.array(r.x), y, ok, False, str(st).split(".")[-1].lower(), int(r.info.iter))


_BACKENDS: dict[str, type[QPBackend]] = {
    "osqp": OSQPBackend, "hpipm": HPIPMBackend, "daqp": DAQPBackend, "qpoases": QpOASESBackend,
    "piqp": PIQPBackend, "clarabel": ClarabelBackend, "proxqp": ProxQPBackend}


def hpipm_direct() -> bool:
    """Whether HPIPM runs through kbctrl's direct driver (``hpipm_ocp.c``, compiled once: a C compiler
    and the casadi wheel's HPIPM headers), which hot-starts and gives sensitivities; else through
    CasADi's conic interface."""
    return _hpipm_library() is not None


def make_qp(name: str, **settings: Any) -> QPBackend:
    """A QP backend by name (one of :data:`QP_SOLVERS`).

    ``settings``: ``eps`` (the solver's tolerance; None or absent: the backend's
    default, OSQP's 1e-3), ``max_iter``, and the backend's own options (OSQP's
    settings, HPIPM's ``mode``, PIQP's ``kkt``, ...). Raises UserError for an
    unknown name or a solver whose package is not installed.
    """
    if name not in _BACKENDS:
        raise UserError(f"unknown qp solver {name!r}: expected one of {', '.join(QP_SOLVERS)}")
    settings = {k: v for k, v in settings.items() if v is not None}
    if name == "hpipm" and not hpipm_direct():
        # No C compiler (or no HPIPM headers): the same solver through CasADi's conic interface.
        return HPIPMConicBackend(**settings)
    return _BACKENDS[name](**settings)


def available_qp_solvers() -> tuple[str, ...]:
    """The backends whose packages are installed."""
    import importlib.util
    return tuple(n for n in QP_SOLVERS if n not in _PACKAGES or importlib.util.find_spec(_PACKAGES[n]) is not None)

