"""The QP backends (kbctrl.mpc.qp): the same answers on random OCP-shaped QPs and on the MPC's own QPs."""
import importlib.util
import math
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from kbctrl.errors import UserError
from kbctrl.mpc import qp as Q

INSTALLED = Q.available_qp_solvers()
SOLVERS = [pytest.param(n, marks=pytest.mark.skipif(n not in INSTALLED, reason=f"{n} not installed"))
           for n in Q.QP_SOLVERS]
# Tight settings for the comparisons: each backend's tolerance where it has one.
TIGHT = {"osqp": {"eps": 1e-8, "max_iter": 200000, "polish": True},
         "hpipm": {"mode": "robust", "eps": 1e-7, "max_iter": 100}, "proxqp": {"eps": 1e-9},
         "clarabel": {"eps": 1e-10}, "piqp": {"eps": 1e-9}}


def _reference(P, q, A, lo, hi, structure) -> np.ndarray:
    """Clarabel at 1e-10 where installed, else OSQP polished at 1e-9."""
    if "clarabel" in INSTALLED:
        be = Q.make_qp("clarabel", eps=1e-10)
    else:
        be = Q.make_qp("osqp", eps=1e-9, max_iter=500000, polish=True)
    be.setup(P, q, A, lo, hi, structure)
    r = be.solve()
    assert r.ok, r.status
    return r.x


def random_stages(rng, n_stages, nx=3, nu=2):
    """Random stage data of a long linear-quadratic OCP (stages 0..n_stages-1 and a terminal one),
    as :func:`ocp_qp` takes them; a horizon is a window of them."""
    H, q, AB = [], [], []
    for k in range(n_stages + 1):
        size = nx + nu if k < n_stages else nx
        L = rng.normal(size=(size, size))
        H.append(L @ L.T + 0.1 * np.eye(size))
        q.append(5.0 * rng.normal(size=size))
        if k < n_stages:
            AB.append((np.eye(nx) + 0.1 * rng.normal(size=(nx, nx)), rng.normal(size=(nx, nu))))
    return H, q, AB


def ocp_qp(H, q, AB, x0):
    """The OCP of these stages (:func:`random_stages`) from ``x0`` in the backends' form: init,
    dynamics, one stage row (-1 <= x_k[0] + u_k[0] <= 1), bounds on u (+-0.5)."""
    N, nx, nu = len(AB), len(x0), AB[0][1].shape[1]
    x_idx, u_idx, off = [], [], 0
    for k in range(N + 1):
        x_idx.append(np.arange(off, off + nx))
        off += nx
        if k < N:
            u_idx.append(np.arange(off, off + nu))
            off += nu
    n = off
    Hm, qv = np.zeros((n, n)), np.zeros(n)
    for k in range(N + 1):
        idx = np.r_[x_idx[k], u_idx[k]] if k < N else x_idx[k]
        Hm[np.ix_(idx, idx)] = H[k]
        qv[idx] = q[k]
    rows, lo, hi = [], [], []

    def row(entries, lo_, hi_):
        r = np.zeros(n)
        for i, v in entries:
            r[i] = v
        rows.append(r)
        lo.append(lo_)
        hi.append(hi_)

    init = []
    for i in range(nx):
        init.append(len(rows))
        row([(x_idx[0][i], 1.0)], x0[i], x0[i])
    dyn, stage = [], []
    for k, (Ak, Bk) in enumerate(AB):
        d = []
        for i in range(nx):
            d.append(len(rows))
            ent = [(x_idx[k + 1][i], 1.0)] + [(x_idx[k][j], -Ak[i, j]) for j in range(nx)] + \
                  [(u_idx[k][j], -Bk[i, j]) for j in range(nu)]
            row(ent, 0.0, 0.0)
        dyn.append(np.array(d))
        stage.append(np.array([len(rows)]))
        row([(x_idx[k][0], 1.0), (u_idx[k][0], 1.0)], -1.0, 1.0)
    stage.append(np.array([], dtype=int))
    bvar = np.concatenate(u_idx)
    brows = []
    for v in bvar:
        brows.append(len(rows))
        row([(v, 1.0)], -0.5, 0.5)
    A = sp.csc_matrix(np.array(rows))
    P = sp.triu(sp.csc_matrix(Hm), format="csc")
    st = Q.OCPStructure(tuple(x_idx), tuple(u_idx), np.array(init), tuple(dyn), tuple(stage), np.array(brows), bvar)
    return P, qv, A, np.array(lo), np.array(hi), st


def random_ocp_qp(rng, N=4, nx=3, nu=2, active=True):
    """A random linear-quadratic OCP in the backends' form: init, dynamics, one stage row, bounds on u."""
    sizes = [nx + nu] * N + [nx]
    H = []
    for size in sizes:
        L = rng.normal(size=(size, size))
        H.append(L @ L.T + 0.1 * np.eye(size))
    q = np.split(rng.normal(size=sum(sizes)) * (5.0 if active else 0.1), np.cumsum(sizes)[:-1])
    x0 = rng.normal(size=nx)
    AB = [(np.eye(nx) + 0.1 * rng.normal(size=(nx, nx)), rng.normal(size=(nx, nu))) for _ in range(N)]
    return ocp_qp(H, q, AB, x0)


def _solve(name, P, q, A, lo, hi, st, **extra):
    be = Q.make_qp(name, **{**TIGHT.get(name, {}), **extra})
    be.setup(P, q, A, lo, hi, st)
    return be, be.solve()


@pytest.mark.parametrize("name", SOLVERS)
def test_random_ocp_qps_agree_with_the_reference_and_hold_the_bounds(name):
    rng = np.random.default_rng(3)
    for trial in range(4):
        P, q, A, lo, hi, st = random_ocp_qp(rng, active=trial % 2 == 0)
        ref = _reference(P, q, A, lo, hi, st)
        _, r = _solve(name, P, q, A, lo, hi, st)
        assert r.ok and not r.inaccurate, r.status
        np.testing.assert_allclose(r.x, ref, atol=1e-5)
        ax = A @ r.x
        assert np.all(ax >= lo - 1e-6) and np.all(ax <= hi + 1e-6)
    assert st.n == A.shape[1] and st.m == A.shape[0] and st.N == 4


@pytest.mark.parametrize("name", SOLVERS)
def test_warm_started_updates_solve_the_new_problem(name):
    rng = np.random.default_rng(7)
    P, q, A, lo, hi, st = random_ocp_qp(rng)
    be, r = _solve(name, P, q, A, lo, hi, st)
    assert r.ok
    # new values everywhere, in the setup pattern's order; an init row moved (the measurement)
    P2, q2, A2, l2, u2, _ = random_ocp_qp(np.random.default_rng(8))
    l2[st.init_rows[0]] = u2[st.init_rows[0]] = 0.3
    be.update(Px=P2.data, Ax=A2.data, q=q2, l=l2, u=u2)
    r2 = be.solve()
    assert r2.ok, r2.status
    np.testing.assert_allclose(r2.x, _reference(P2, q2, A2, l2, u2, st), atol=1e-5)
    # the feedback phase alone: only the bounds change
    l2[st.init_rows[1]] = u2[st.init_rows[1]] = -0.2
    be.update(l=l2, u=u2)
    r3 = be.solve()
    assert r3.ok
    np.testing.assert_allclose(r3.x, _reference(P2, q2, A2, l2, u2, st), atol=1e-5)


@pytest.mark.parametrize("name", SOLVERS)
def test_infeasible_qp_is_reported_as_failed(name):
    rng = np.random.default_rng(5)
    P, q, A, lo, hi, st = random_ocp_qp(rng)
    # the stage row x_0[0] + u_0[0] in [5, 6], with |u_0[0]| <= 0.5 and x_0[0] fixed near 0: no solution
    r0 = st.stage_rows[0][0]
    lo[st.init_rows] = hi[st.init_rows] = 0.0
    lo[r0], hi[r0] = 5.0, 6.0
    _, r = _solve(name, P, q, A, lo, hi, st, max_iter=200)
    assert not r.ok, (r.status, r.x)
    assert isinstance(r.status, str) and r.status


@pytest.fixture(scope="module")
def ocp_qps():
    """The MPC's QPs at an initial plan: tracking a straight leg, and turning hard (rates and bounds active)."""
    from kbctrl.model.params import load_params
    from kbctrl.mpc.course import load_course
    from kbctrl.mpc.nmpc import PathMPC, _csc, load_mpc_settings
    params = load_params()
    settings = load_mpc_settings(params=params)
    mpc = PathMPC(params, settings, load_course("square"))
    o = mpc.ocp
    st = Q.OCPStructure.from_ocp(o)
    lb = np.concatenate([o.lbg, o.lbx[o.bound_idx]])
    ub = np.concatenate([o.ubg, o.ubx[o.bound_idx]])
    out = []
    for psi_deg, a_prev in ((-10.0, (1.7, 0.04, 0.05)), (120.0, (2.9, 0.0, -1.2))):
        s = np.array([5.0, 0.4, math.radians(psi_deg), 0.14, 0.0, 0.0])
        mpc.a_prev = np.array(a_prev)
        w = mpc._initial_plan(s)
        xy = np.array([w[iz[:2]] for iz in o.iz])
        P = o.parameters(np.r_[s, mpc.a_prev], mpc.guidance.stage_params(xy, s[:2], s[2]))
        Hx, q, Ax, g = (np.ravel(v) for v in o.qp_data(w, P))
        lin = np.concatenate([g, w[o.bound_idx]])
        H, A = _csc(o.H_sp, o.nw, o.nw), _csc(o.A_sp, len(lb), o.nw)
        H.data, A.data = Hx, Ax
        out.append((H, q, A, lb - lin, ub - lin, st))
    return out


@pytest.mark.parametrize("name", SOLVERS)
def test_the_mpc_qps_agree_with_the_reference(name, ocp_qps):
    for k, (P, q, A, lo, hi, st) in enumerate(ocp_qps):
        ref = _reference(P, q, A, lo, hi, st)
        if k == 1:  # the hard turn has inequality rows at their bounds
            ax = A @ ref
            ineq = np.r_[np.concatenate(st.stage_rows), st.bound_rows]
            assert np.any(np.isclose(ax[ineq], lo[ineq], atol=1e-7) | np.isclose(ax[ineq], hi[ineq], atol=1e-7))
        _, r = _solve(name, P, q, A, lo, hi, st)
        assert r.ok, r.status
        np.testing.assert_allclose(r.x, ref, atol=2e-4 if name == "osqp" else 1e-5)
        ax = A @ r.x
        assert np.all(ax >= lo - 1e-5) and np.all(ax <= hi + 1e-5)


def test_the_ocp_structure_covers_every_variable_and_row(ocp_qps):
    P, q, A, lo, hi, st = ocp_qps[0]
    xs = np.concatenate([*st.x_idx, *st.u_idx])
    assert np.array_equal(np.sort(xs), np.arange(A.shape[1]))
    rows = np.concatenate([st.init_rows, *st.dyn_rows, *st.stage_rows, st.bound_rows])
    assert np.array_equal(np.sort(rows), np.arange(A.shape[0]))
    assert st.N == 25 and len(st.x_idx[0]) == 9 and len(st.u_idx[0]) == 5


def test_unknown_and_missing_solvers_are_user_errors(monkeypatch):
    with pytest.raises(UserError, match="unknown qp solver 'gurobi'"):
        Q.make_qp("gurobi")
    monkeypatch.setitem(sys.modules, "daqp", None)   # import daqp now raises ImportError
    with pytest.raises(UserError, match=r"qp solver 'daqp' needs `pip install daqp`"):
        Q.make_qp("daqp")
    monkeypatch.setitem(sys.modules, "proxsuite", None)
    with pytest.raises(UserError, match=r"`pip install proxsuite`"):
        Q.make_qp("proxqp")


def test_structured_backends_need_the_structure():
    rng = np.random.default_rng(1)
    P, q, A, lo, hi, _ = random_ocp_qp(rng)
    with pytest.raises(UserError, match="structure"):
        Q.make_qp("hpipm").setup(P, q, A, lo, hi, None)


def test_available_lists_what_imports():
    assert "osqp" in INSTALLED and "hpipm" in INSTALLED and "qpoases" in INSTALLED
    for n in INSTALLED:
        pkg = Q._PACKAGES.get(n)
        assert pkg is None or importlib.util.find_spec(pkg) is not None


def test_hpipm_direct_and_through_casadi_agree(monkeypatch):
    """HPIPM called directly (the compiled driver) and, without a compiler, through casadi.conic."""
    if Q._hpipm_library() is None:
        pytest.skip("no C compiler for the direct HPIPM driver")
    rng = np.random.default_rng(11)
    P, q, A, lo, hi, st = random_ocp_qp(rng)
    direct = Q.make_qp("hpipm")
    assert isinstance(direct, Q.HPIPMBackend)
    direct.setup(P, q, A, lo, hi, st)
    r1 = direct.solve()
    monkeypatch.setattr(Q, "_hpipm_library", lambda: None)
    conic = Q.make_qp("hpipm")
    assert isinstance(conic, Q.HPIPMConicBackend)
    conic.setup(P, q, A, lo, hi, st)
    r2 = conic.solve()
    assert r1.ok and r2.ok
    np.testing.assert_allclose(r1.x, r2.x, atol=1e-5)
    np.testing.assert_allclose(r1.x, _reference(P, q, A, lo, hi, st), atol=1e-6)


def test_hpipm_rejects_a_qp_that_is_not_stagewise():
    if Q._hpipm_library() is None:
        pytest.skip("no C compiler for the direct HPIPM driver")
    rng = np.random.default_rng(12)
    P, q, A, lo, hi, st = random_ocp_qp(rng)
    H = P.toarray()
    H[st.x_idx[0][0], st.x_idx[2][0]] = 0.1     # a Hessian entry between stages 0 and 2
    with pytest.raises(UserError, match="not a stage-wise OCP"):
        Q.make_qp("hpipm").setup(sp.csc_matrix(H), q, A, lo, hi, st)


def _solved_with_sensitivities(rng, active, **opts):
    """A random OCP QP (5 stages) solved by HPIPM's driver with its sensitivities kept: the backend,
    its first result and the QP."""
    qp = random_ocp_qp(rng, N=5, active=active)
    be = Q.make_qp("hpipm", max_iter=100, **opts)
    be.enable_sensitivities()
    be.setup(*qp)
    r0 = be.solve()
    assert r0.ok
    return be, r0, qp


@pytest.mark.skipif(Q._hpipm_library() is None, reason="no C compiler for HPIPM's direct driver")
@pytest.mark.parametrize("active", [False, True])
def test_hpipm_sensitivities_match_finite_differences(active):
    # d(solution)/d(x_0) from HPIPM's last KKT factorisation against re-solving with x_0 moved:
    # the QP's solution is affine in x_0 while its active set holds, so the two agree to the tolerance.
    be, r0, (P, q, A, lo, hi, st) = _solved_with_sensitivities(np.random.default_rng(7 if active else 3), active,
                                                                eps=1e-10, mode="robust")
    S, lam0, dlam = be.sensitivities_with_multipliers()
    np.testing.assert_array_equal(S, be.sensitivities())
    assert S.shape == (len(q), len(st.init_rows)) and dlam.shape == (len(lam0), len(st.init_rows))
    assert lam0.min() > -1e-9   # HPIPM's multipliers are those of one-sided rows: never negative
    if active:
        assert np.any(np.isclose(np.abs(r0.x[st.bound_var]), 0.5, atol=1e-6))   # some bound holds
        assert lam0.max() > 1e-3                                                 # with its multiplier
    delta = 1e-5
    for j, row in enumerate(st.init_rows):
        lo_j, hi_j = lo.copy(), hi.copy()
        lo_j[row] += delta
        hi_j[row] += delta
        be.update(l=lo_j, u=hi_j)
        r = be.solve()
        assert r.ok
        np.testing.assert_allclose((r.x - r0.x) / delta, S[:, j], atol=1e-4 * max(1.0, np.abs(S).max()))
        _, lam, _ = be.sensitivities_with_multipliers()
        np.testing.assert_allclose((lam - lam0) / delta, dlam[:, j], atol=1e-4 * max(1.0, np.abs(dlam).max()))


@pytest.mark.skipif(Q._hpipm_library() is None, reason="no C compiler for HPIPM's direct driver")
def test_hpipm_tangent_is_the_moved_qp_s_solution_while_its_active_set_holds():
    # The tangential predictor (one solve of the last KKT system with the change of x_0) against
    # re-solving the QP with its initial-state rows moved along one direction by more and more: equal
    # while the active set holds (to 1e-4 of the step: the interior point's tangent is its barrier
    # problem's), refused (None) once the move changes it.
    rng = np.random.default_rng(7)
    be, r0, (P, q, A, lo, hi, st) = _solved_with_sensitivities(rng, True, eps=1e-9, mode="speed")
    rows = np.asarray(st.init_rows)
    u = rng.normal(size=len(rows))
    u /= np.linalg.norm(u)
    verdicts = []
    for scale in (1e-5, 1e-3, 1e-2, 0.03, 0.1, 0.3, 1.0):
        x_t = be.tangent(rows, lo[rows] + scale * u, 1e-6)
        lo_j, hi_j = lo.copy(), hi.copy()
        lo_j[rows] += scale * u
        hi_j[rows] += scale * u
        be.update(l=lo_j, u=hi_j)
        r = be.solve()
        assert r.ok, scale
        verdicts.append(x_t is not None)
        if x_t is not None:
            np.testing.assert_allclose(x_t, r.x, atol=1e-4 * np.abs(r.x - r0.x).max() + 1e-8)
        be.update(l=lo, u=hi)   # back to the QP the next tangent starts from
        assert be.solve().ok
    # taken for the small moves, refused from some move on, and never taken again past it
    assert verdicts[:3] == [True] * 3 and not verdicts[-1] and verdicts == sorted(verdicts, reverse=True)
    plain = Q.make_qp("hpipm")
    plain.setup(P, q, A, lo, hi, st)
    plain.solve()
    with pytest.raises(RuntimeError, match="enable_sensitivities"):
        plain.tangent(rows, lo[rows])


@pytest.mark.skipif(Q._hpipm_library() is None, reason="no C compiler for HPIPM's direct driver")
def test_sensitivities_need_enabling():
    P, q, A, lo, hi, st = random_ocp_qp(np.random.default_rng(1))
    be = Q.make_qp("hpipm")
    be.setup(P, q, A, lo, hi, st)
    be.solve()
    with pytest.raises(RuntimeError, match="enable_sensitivities"):
        be.sensitivities()


@pytest.mark.skipif(Q._hpipm_library() is None, reason="no C compiler for HPIPM's direct driver")
def test_hpipm_at_the_shipped_mode_and_tolerance_solves_the_mpc_qps(ocp_qps):
    """mpc.yaml's hpipm_mode, hpipm_eps and hpipm_hot_start reach the backend, and at them the first
    input is the converged QP's to within 1 % of one sample's rate limit, inside every bound and row,
    solved cold and then hot (from the other QP's solution, and from its own)."""
    from kbctrl.model.params import load_params
    from kbctrl.mpc.nmpc import NU, RTISolver, build_ocp, load_mpc_settings
    s = load_mpc_settings()
    assert (s.hpipm_mode, s.hpipm_eps, s.hpipm_hot_start) == ("speed", 1e-6, True)
    params = load_params()
    be = RTISolver(build_ocp(s, params))._backend
    assert (be.mode, be.eps, be.hot_start) == ("speed", 1e-6, True)
    sens = RTISolver(build_ocp(s.replace(rti_feedback="sensitivity"), params))._backend
    assert (sens.mode, sens.eps) == ("speed", 1e-6)
    refs = [_reference(*qp) for qp in ocp_qps]
    be = None
    for P, q, A, lo, hi, st in ocp_qps + ocp_qps[::-1]:
        if be is None:
            be = Q.make_qp("hpipm", eps=s.hpipm_eps, mode=s.hpipm_mode, hot_start=s.hpipm_hot_start)
            be.setup(P, q, A, lo, hi, st)
        else:
            be.update(Px=P.data, Ax=A.data, q=q, l=lo, u=hi)
        r = be.solve()
        assert r.ok and not r.inaccurate, r.status
        ref = refs[[qp[1] is q for qp in ocp_qps].index(True)]
        u0 = st.u_idx[0][:NU]
        assert np.all(np.abs(r.x[u0] - ref[u0]) <= 0.01 * s.rates)
        ax = A @ r.x
        assert np.all(ax >= lo - 1e-9) and np.all(ax <= hi + 1e-9)
    assert be.hot_solves + be.hot_fallbacks == 3


def _perturbed(rng, P, q, A, lo, hi, st, scale):
    """The same OCP with its gradient, initial state and stage rows' bounds moved by ``scale``: the
    next sample's QP, as the RTI sees it."""
    q2 = q + scale * rng.normal(size=q.shape)
    lo2, hi2 = lo.copy(), hi.copy()
    x0 = lo[st.init_rows] + scale * rng.normal(size=len(st.init_rows))
    lo2[st.init_rows] = hi2[st.init_rows] = x0
    return q2, lo2, hi2


@pytest.mark.skipif(Q._hpipm_library() is None, reason="no C compiler for HPIPM's direct driver")
@pytest.mark.parametrize("active", [False, True])
def test_hpipm_hot_start_solves_a_sequence_as_the_cold_start_does_in_fewer_iterations(active):
    """A sequence of QPs that move a little from one to the next, as the RTI's do: started hot from
    each last solution, every solution is the cold start's to the tolerance, and the iterations are
    fewer in all. A hot start capped at no iteration falls back to the cold start and says so."""
    rng = np.random.default_rng(11 if active else 5)
    P, q, A, lo, hi, st = random_ocp_qp(rng, N=6, active=active)
    seq = [(q, lo, hi)] + [_perturbed(rng, P, q, A, lo, hi, st, 0.02) for _ in range(12)]
    runs = {}
    for hot, cap in ((False, None), (True, None), (True, 0)):
        be = Q.make_qp("hpipm", eps=1e-8, mode="speed", hot_start=hot, hot_max_iter=cap)
        be.setup(P, q, A, lo, hi, st)
        out = []
        for qk, lk, hk in seq:
            be.update(q=qk, l=lk, u=hk)
            r = be.solve()
            assert r.ok and not r.inaccurate, r.status
            out.append(r)
        runs[hot, cap] = (be, out)
    cold_be, cold = runs[False, None]
    hot_be, hot = runs[True, None]
    capped_be, capped = runs[True, 0]
    for rc, rh, rz in zip(cold, hot, capped):
        np.testing.assert_allclose(rh.x, rc.x, atol=1e-6)
        np.testing.assert_allclose(rz.x, rc.x, atol=1e-6)
    assert cold_be.hot_solves == cold_be.hot_fallbacks == 0
    assert hot_be.hot_solves + hot_be.hot_fallbacks == len(seq) - 1
    assert sum(r.iterations for r in hot) < 0.7 * sum(r.iterations for r in cold)
    # capped at no iteration, every hot attempt fails and the cold start gives the solution
    assert capped_be.hot_fallbacks == len(seq) - 1 and capped_be.hot_solves == 0
    # forget(): the next solve starts cold
    hot_be.forget()
    hot_be.update(q=seq[0][0], l=seq[0][1], u=seq[0][2])
    n_hot = hot_be.hot_solves + hot_be.hot_fallbacks
    r = hot_be.solve()
    assert hot_be.hot_solves + hot_be.hot_fallbacks == n_hot and r.iterations == cold[0].iterations


@pytest.mark.skipif(Q._hpipm_library() is None, reason="no C compiler for HPIPM's direct driver")
def test_hpipm_shift_duals_moves_each_stages_multipliers_one_stage_earlier():
    """After shift_duals stage k holds what stage k+1 held (its bounds' and rows' multipliers); the
    last stage before the terminal one and the terminal one keep theirs."""
    N, nu = 5, 2
    P, q, A, lo, hi, st = random_ocp_qp(np.random.default_rng(2), N=N, nu=nu, active=True)
    be = Q.make_qp("hpipm", eps=1e-8, hot_start=True)
    be.setup(P, q, A, lo, hi, st)
    assert be.solve().ok
    per = 2 * nu + 2   # each stage: the inputs' lower and upper bounds, the one row's two sides
    lam = be.multipliers()
    assert lam.shape == (N * per,) and np.all(lam >= 0) and lam.max() > 1e-3   # some bound is active
    be.shift_duals()
    shifted = be.multipliers()
    np.testing.assert_array_equal(shifted[:(N - 1) * per], lam[per:])
    np.testing.assert_array_equal(shifted[(N - 1) * per:], lam[(N - 1) * per:])


@pytest.mark.skipif(Q._hpipm_library() is None, reason="no C compiler for HPIPM's direct driver")
def test_hpipm_hot_start_on_a_receding_horizon_takes_fewer_iterations_with_the_duals_shifted():
    """A receding horizon over a long time-varying OCP: at each sample the window of stages moves
    on by one and starts where the last solution's second state was, so the stage the window ends
    with is new and every other is the last QP's next one. Hot-started with the multipliers
    shifted with the window, every solution is the cold start's, in fewer iterations in all than
    hot-started without the shift (multipliers one stage off)."""
    rng = np.random.default_rng(4)
    N, samples, nx, nu = 8, 14, 3, 2
    H, q, AB = random_stages(rng, N + samples, nx, nu)
    x0 = 0.5 * rng.normal(size=nx)
    qps = []
    for i in range(samples):
        window = ocp_qp(H[i:i + N] + [H[-1]], q[i:i + N] + [q[-1]], AB[i:i + N], x0)
        qps.append(window)
        x0 = _reference(*window)[window[5].x_idx[1]]
    iterations = {}
    for shift in (False, True):
        be = Q.make_qp("hpipm", eps=1e-8, hot_start=True)
        total = 0
        for i, (P, qv, A, lo, hi, st) in enumerate(qps):
            if i == 0:
                be.setup(P, qv, A, lo, hi, st)
            else:
                if shift:
                    be.shift_duals()
                be.update(Px=P.data, Ax=A.data, q=qv, l=lo, u=hi)
            r = be.solve()
            assert r.ok and not r.inaccurate, r.status
            np.testing.assert_allclose(r.x, _reference(P, qv, A, lo, hi, st), atol=1e-5)
            total += r.iterations if i else 0
        assert be.hot_solves + be.hot_fallbacks == samples - 1
        iterations[shift] = total
    assert iterations[True] < 0.8 * iterations[False], iterations


def test_hpipm_hot_start_needs_a_mode_that_checks_its_residuals():
    with pytest.raises(UserError, match="hot start needs a mode"):
        Q.HPIPMBackend(mode="speed_abs", hot_start=True)


@pytest.mark.skipif(Q._hpipm_library() is None, reason="no C compiler for HPIPM's direct driver")
def test_hpipm_packing_in_c_is_the_gather_map_applied_by_hand(ocp_qps):
    """kb_pack against the map applied with numpy, bit for bit, on the MPC's QPs (infinite bounds
    among them: no bound, masked out), and an unmasked bound where one is finite."""
    for P, q, A, lo, hi, st in ocp_qps:
        be = Q.make_qp("hpipm")
        be.setup(P, q, A, lo, hi, st)
        mp = be._map
        src = np.r_[be.P.data, be.A.data, be.q, np.clip(be.l, -Q._BIG, Q._BIG), np.clip(be.u, -Q._BIG, Q._BIG), 0, 1]
        assert len(src) == mp["src"]
        buf = src[mp["idx"]] * mp["sgn"]
        buf[mp["div_at"]] /= src[mp["div_by"]]
        bounds = buf[mp["mask_of"]]
        buf[mp["mask_at"]] = np.abs(bounds) < Q._BIG
        buf[mp["mask_of"]] = np.where(np.abs(bounds) < Q._BIG, bounds, 0.0)
        np.testing.assert_array_equal(be._buf, buf)
        masks = buf[mp["mask_at"]]
        assert set(np.unique(masks)) == {0.0, 1.0}   # the coupling rows have no lower side


@pytest.mark.parametrize("name", ["hpipm", "osqp"])
def test_set_equal_is_the_bounds_update_of_those_rows(name):
    """set_equal(rows, v) solves the QP that update(l=, u=) with l = u = v on those rows does: on the
    initial state's rows (HPIPM's feedback reads them at the solve, packing nothing) and on another
    row (packed like any bound)."""
    rng = np.random.default_rng(4)
    P, q, A, lo, hi, st = random_ocp_qp(rng, N=5, active=True)
    init = np.asarray(st.init_rows)
    assert np.array_equal(init, np.arange(init[0], init[0] + len(init)))
    rows = slice(int(init[0]), int(init[-1]) + 1)
    other = int(st.stage_rows[1][0])
    cases = ((rows, lo[init] + 0.05 * rng.normal(size=len(init))), (slice(other, other + 1), np.array([0.3])))
    for sel, value in cases:
        a = Q.make_qp(name, **TIGHT.get(name, {}))
        a.setup(P, q, A, lo, hi, st)
        a.solve()
        a.set_equal(sel, value)
        ra = a.solve()
        lo2, hi2 = lo.copy(), hi.copy()
        lo2[sel] = hi2[sel] = value
        b = Q.make_qp(name, **TIGHT.get(name, {}))
        b.setup(P, q, A, lo2, hi2, st)
        rb = b.solve()
        assert ra.ok and rb.ok
        np.testing.assert_allclose(ra.x, rb.x, atol=1e-6)
        np.testing.assert_allclose((A @ ra.x)[sel], value, atol=1e-6)


def _closed_loop_qps(course="uturn", t_max_s=1.2):
    """The QPs HPIPM solved in the first samples of a closed-loop run (as solved: the measured
    initial state in their rows), with the OCP's structure."""
    from kbctrl.model.params import load_params
    from kbctrl.mpc.course import load_course
    from kbctrl.mpc.mission import run_mission
    from kbctrl.mpc.nmpc import PathMPC, load_mpc_settings
    params = load_params()
    settings = load_mpc_settings(params=params)
    c = load_course(course)
    mpc = PathMPC(params, settings, c)
    out = []
    solve = Q.HPIPMBackend.solve

    def recording(self):
        out.append((self.P.copy(), self.q.copy(), self.A.copy(), self.l.copy(), self.u.copy(), self.structure))
        return solve(self)
    Q.HPIPMBackend.solve = recording
    try:
        run_mission(params, c, settings, mpc=mpc, t_max_s=t_max_s)
    finally:
        Q.HPIPMBackend.solve = solve
    return out


def test_qpoases_recovers_from_a_failed_solve():
    """CasADi's qpOASES hot-starts from the last solve and, after one that failed at its
    initialisation, refused every later QP ("Unable to perform homotopy"): a whole run's QPs
    failed after its first. After a failure the backend starts the next solve afresh. The QPs are
    the MPC's own, from the first samples on uturn (some fail at qpOASES' initialisation)."""
    qps = _closed_loop_qps()
    fresh = []
    for P, q, A, lo, hi, st in qps:
        be = Q.make_qp("qpoases")
        be.setup(P, q, A, lo, hi, st)
        fresh.append(be.solve().ok)
    # the subject of the test: a QP qpOASES fails from a fresh start, followed by one it solves
    bad = fresh.index(False)
    good = bad + fresh[bad:].index(True)
    P0, q0, A0, lo0, hi0, st = qps[bad]
    P1, q1, A1, lo1, hi1, _ = qps[good]
    be = Q.make_qp("qpoases")
    be.setup(P0, q0, A0, lo0, hi0, st)
    assert not be.solve().ok
    be.update(Px=P1.data, Ax=A1.data, q=q1, l=lo1, u=hi1)
    r = be.solve()
    assert r.ok, r.status
    np.testing.assert_allclose(r.x, _reference(P1, q1, A1, lo1, hi1, st), atol=1e-5)
