"""Forward sensitivities of the DAE: the residual of s_k = dy/dp_k (issue 14).

For F(t, y, ydot, p, drive(t, p)) = 0 (daetissue.dae.system), each parameter p_k has the
linear sensitivity DAE

    F_y s_k + F_ydot s_k' + F_p_k + F_drive d(drive)/dp_k = 0,

whose iteration matrix F_y + cj F_ydot is the system's own.  F_p comes from the per-bar
derivatives dg/dp, dr/dp of the one law definition (``BarFunctions.parameters``,
daetissue.model.kernels), scattered by the equilibrium map of the residual
(``Layout.equilibrium_scatter``); F_y s + F_ydot s' and F_drive d are forward
derivatives (CasADi ``jtimes``) of the system's residual graph, all parameters at once.

Parameters are named by the dotted scene keys ``fit`` accepts: ``law.k``,
``law.branch[1].gamma`` (branch 1 of a generalized law), and ``protocol.amplitude``, a
factor on the applied strain or force table (its derivative enters through the drive:
d(drive)/d(amplitude) is the applied value itself).
"""

import copy

import casadi as ca
import numpy as np
import scipy.sparse.linalg as spla

from ..errors import DaetissueError
from ..model.codegen import mapped
from .assembly import dm
from .drive import C_FORCE, SIZE
from .system import expanded
from .layout import DRIVEN

AMPLITUDE = "protocol.amplitude"


def scene_key(name):
    """The dotted scene key of a law parameter name: ``k`` -> ``law.k``, ``1.gamma``
    (branch 1 of a generalized law) -> ``law.branch[1].gamma``."""
    branch, dot, sub = name.partition(".")
    return f"law.branch[{branch}].{sub}" if dot and branch.isdigit() else f"law.{name}"


def has_amplitude(scene):
    """Whether the scene's protocol is a table (``strain`` or ``force`` knots) whose
    applied values ``protocol.amplitude`` scales."""
    table = scene.raw.get("protocol", {})
    return isinstance(table, dict) and ("strain" in table or "force" in table)


def allowed_names(scene):
    """The sensitivity names of a scene: its law's parameters as scene keys, and
    ``protocol.amplitude`` for a table protocol."""
    names = [scene_key(n) for n in scene.law.param_names]
    return names + ([AMPLITUDE] if has_amplitude(scene) else [])


def parameter_indices(scene, names):
    """Indices into ``law.param_names`` of the sensitivity ``names`` (-1 for
    ``protocol.amplitude``); refuses, in one line listing the allowed names, a name
    that is not a numeric parameter of the scene's law, and a repeated one."""
    names = list(names)
    allowed = allowed_names(scene)
    keys = [scene_key(n) for n in scene.law.param_names]
    for name in names:
        if name not in allowed:
            raise DaetissueError(
                f"sensitivity {name!r}: not a parameter of the {scene.law.kind} law of "
                f"{scene.source} (allowed: {', '.join(allowed)})")
        if names.count(name) > 1:
            raise DaetissueError(f"sensitivity {name!r} is given twice")
    if not names:
        raise DaetissueError("sensitivities: give at least one parameter name "
                             f"(allowed: {', '.join(allowed)})")
    for name in names:
        if name != AMPLITUDE and rest_state_depends_on(scene, name):
            raise DaetissueError(
                f"sensitivity {name!r}: the {scene.law.kind} law's rest state depends on "
                f"it (the unknowns are offsets from that state), not supported yet")
    if scene.bar_params is not None:
        raise DaetissueError(f"sensitivities: {scene.source} sets per-bar parameters "
                             "(regions); sensitivities need the law's parameters shared "
                             "by all bars")
    return np.array([-1 if n == AMPLITUDE else keys.index(n) for n in names], np.int64)


def bar_tangent(bar):
    """The per-bar forward derivative of (g, r) (the residual kernel's outputs) along
    seeds (dxi, dxj, dz, dzd, dp): an SX function, compilable as the residual is.

    Inputs: (xi, xj, L0, z, zd, mode, p, dxi, dxj, dz, dzd, dp); output vec[dg; dr]."""
    f = bar.residual
    args = [ca.SX.sym(f"a{i}", f.sparsity_in(i)) for i in range(f.n_in())]
    xi, xj, _, z, zd, _, p = args
    seeds = [ca.SX.sym(f"d{i}", a.sparsity()) for i, a in enumerate((xi, xj, z, zd, p))]
    g, r = f(*args)
    out = ca.jtimes(ca.vertcat(g, r), ca.vertcat(xi, xj, z, zd, p), ca.vertcat(*seeds))
    return ca.Function("bar_tangent", args + seeds, [ca.densify(out)])


def consistent_sensitivities(system, graph, y, yd, drive, dd, Sz):
    """(S, Sd, lu) consistent at the state (y, ydot, drive) for the states'
    sensitivities Sz ((n - n_x) x P): the positions' from the differentiated
    equilibrium F_x S_x = -(F_z S_z + F_p + F_drive dd), the states' rates from the
    differentiated rate laws (:func:`state_rates`); the positions' rates left zero (they
    enter no residual).  ``lu`` is the factor of F_x (None without positions)."""
    s = system
    n, nx = s.n, s.n_x
    S = np.zeros((n, graph.P))
    S[nx:] = Sz
    lu = None
    if nx:
        J0 = s.jacobian(y, yd, drive, 0.0).tocsc()
        lu = spla.splu(J0[:nx, :nx].tocsc())
        S[:nx] = -lu.solve(graph.residual(y, yd, drive, S, np.zeros_like(S), dd)[:nx])
    return S, state_rates(system, graph, y, yd, drive, dd, S), lu


def state_rates(system, graph, y, yd, drive, dd, S):
    """Sd (n x P) with the states' rates from the differentiated rate laws,
    F_z' S_z' = -(F_y S + F_p + F_drive dd) in the rate rows; the positions' zero."""
    s = system
    n, nx = s.n, s.n_x
    Sd = np.zeros_like(S)
    if n > nx:
        Jd = (s.jacobian(y, yd, drive, 1.0) - s.jacobian(y, yd, drive, 0.0))[nx:, nx:]
        Sd[nx:] = -spla.splu(Jd.tocsc()).solve(graph.residual(y, yd, drive, S, Sd, dd)[nx:])
    return Sd


def rest_state_depends_on(scene, name, rel=1e-3):
    """Whether the law's states at rest change with the parameter ``name`` (a scene
    key): the porous law's P starts at P0.  The unknowns are offsets from the rest
    state, a constant of the residual graph, so its dependence is not in F_p."""
    L0 = np.ones(1)
    law = scene.law
    own = law.param_names[[scene_key(n) for n in law.param_names].index(name)]
    value = law.params[own]
    moved = value * (1 + rel) if value else rel
    if not hasattr(law, "branches"):
        # the same law with the one parameter moved (a scene re-read per name cost the
        # Fig. 4.7 bar's sensitivity run ~10 ms for six names)
        other = copy.copy(law)
        other.params = {**law.params, own: moved}
    else:
        try:
            other = scene.updated({name: moved}).law
        except DaetissueError:
            return False
    return not np.array_equal(law.initial_state(L0), other.initial_state(L0))


class SensitivityGraph:
    """The sensitivity residual and its derivatives for one System and parameter list.

    Parameters
    ----------
    system : daetissue.dae.system.System
    names : sequence of str
        Sensitivity names (see :func:`parameter_indices`).

    Every function takes the system's named inputs ``y, yd, drive, mode, p`` and
    ``S, Sd`` (n x P: the sensitivities and their rates, column k for names[k]) and
    ``dd`` (3 x P: d(drive)/dp at t).
    """

    def __init__(self, system, names):
        s = self.system = system
        self.names = tuple(names)
        self.index = parameter_indices(s.scene, self.names)
        n, nb, P = s.n, s.nb, len(self.names)
        self.P = P
        sym = s.sym
        S, Sd, dd = ca.MX.sym("S", n, P), ca.MX.sym("Sd", n, P), ca.MX.sym("dd", SIZE, P)
        self.sym = {"S": S, "Sd": Sd, "dd": dd}
        extra = [("S", S), ("Sd", Sd), ("dd", dd)]
        y, yd, drive = sym["y"], sym["yd"], sym["drive"]
        # the graphs CasADi differentiates: the uncompiled kernels
        G, R = mapped(s.bar.residual, nb, s.broadcast, compiled=False)(*s.bar_args)
        res = ca.vertcat(s.equilibrium(G), ca.vec(R))
        force = s.reaction(G, DRIVEN)
        Gp = mapped(s.bar.parameters, nb, s.broadcast, compiled=False)(*s.bar_args)
        Fp = self.parameter_columns(Gp, drive)
        Fp = ca.horzcat(*[Fp[:, k] if k >= 0 else ca.MX(n, 1) for k in self.index]) \
            if P else ca.MX(n, 0)
        seeds_in = ca.vertcat(y, yd, drive)
        sens = ca.jtimes(res, seeds_in, ca.vertcat(S, Sd, dd)) + Fp
        # the hot path: the same derivative through the compiled per-bar tangent kernel
        self.f_residual = s.function("sensitivity_residual",
                                     [ca.densify(self.tangent_residual())], extra=extra)
        self._augmented = (ca.vertcat(res, ca.vec(sens)), extra)
        self._jtimes_eval = None
        self._augmented_jacobian_eval = None
        self._force_many = None
        self._force_sx = None
        # the force's sensitivity, and its time derivative along (ydot, drive rate)
        fp = self.force_columns(Gp)
        fp = ca.horzcat(*[fp[:, k] if k >= 0 else ca.MX(1, 1) for k in self.index]) \
            if P else ca.MX(1, 0)
        dforce = ca.jtimes(force, ca.vertcat(y, drive), ca.vertcat(S, dd)) + fp
        # the same through the compiled tangent kernel (the outputs' hot path: 0.2 ms
        # a state against 1.4 ms for CasADi's virtual machine on the 300-cell
        # monolayer); the graph's, the tests' reference, made when asked for
        self._force_graph = (ca.densify(dforce), extra)
        self.f_force = s.function("sensitivity_force", [ca.densify(self.tangent_force())],
                                  extra=extra)
        self.residual_eval = s.evaluator(self.f_residual)
        self.force_eval = s.evaluator(self.f_force)
        self._jacobian_parts_eval = None

    @property
    def jacobian_parts_eval(self):
        """F_y and F_ydot (CSC data on the system's pattern) in one call: the block
        Newton matrix's products at every preconditioner setup (built on first use:
        CasADi's IDAS, daetissue.solvers.casadi_sensitivity, needs none)."""
        if self._jacobian_parts_eval is None:
            s = self.system
            args = [s.sym[k] for k in ("y", "yd", "drive", "mode", "p")]
            J0 = s.f_jacobian(*args, 0.0)
            self.f_jacobian_parts = s.function("jacobian_parts",
                                               [J0, s.f_jacobian(*args, 1.0) - J0])
            self._jacobian_parts_eval = s.evaluator(self.f_jacobian_parts)
        return self._jacobian_parts_eval

    @property
    def f_force_graph(self):
        """d(force)/dp at a fixed time as CasADi's forward derivative of the force's
        graph (uncompiled: the reference :attr:`f_force` is tested against)."""
        expr, extra = self._force_graph
        return self.system.function("sensitivity_force_graph", [expr], extra=extra)

    @property
    def jtimes_eval(self):
        """J_aug v for the augmented system [y, s_1..s_P] at IDA's cj: the forward
        derivatives of the residual and of the sensitivity residual in direction
        (v, cj v) -- second derivatives of F, built on first use (the exact Newton
        matrix only)."""
        if self._jtimes_eval is None:
            s, (aug, extra) = self.system, self._augmented
            n, P, sym = s.n, self.P, s.sym
            S, Sd = self.sym["S"], self.sym["Sd"]
            v = ca.MX.sym("v", n * (P + 1))
            vy, vS, cj = v[:n], ca.vec(ca.reshape(v[n:], n, P)), sym["cj"]
            unknowns = ca.vertcat(sym["y"], sym["yd"], ca.vec(S), ca.vec(Sd))
            jv = ca.jtimes(aug, unknowns, ca.vertcat(vy, cj * vy, vS, cj * vS))
            self.f_jtimes = s.function("sensitivity_jtimes", [ca.densify(jv)],
                                       with_cj=True, extra=extra + [("v", v)])
            self._jtimes_eval = s.evaluator(self.f_jtimes)
        return self._jtimes_eval

    def unit_directions(self):
        """(n_params, P): column k the unit vector of parameter names[k] among the
        law's parameters (zero for ``protocol.amplitude``, which enters by the drive)."""
        unit = np.zeros((self.system.bar.n_params, self.P))
        for k, index in enumerate(self.index):
            if index >= 0:
                unit[index, k] = 1.0
        return unit

    def bar_tangents(self, S, Sd, dd):
        """MX (dim + nz, nb P): every bar's forward derivative of (g, r) along the
        gathered S, Sd, d(drive)/dp and the unit vector of each parameter, column
        k nb + b for bar b and parameter k (the compiled tangent kernel, mapped)."""
        s, L, P = self.system, self.system.layout, self.P
        nb, nz, dim, nx = s.nb, s.nz, s.dim, s.n_x
        # the positions' directions: x_all = X + D u_applied + S_y y is affine in (y, drive)
        dx_all = ca.mtimes(dm(L.D_flat[:, None]), dd[0, :]) + ca.mtimes(dm(L.S), S)
        cols = nb * P                       # column k nb + b: bar b, parameter k
        dXi = ca.reshape(dx_all[L.i_coord.tolist(), :], dim, cols)
        dXj = ca.reshape(dx_all[L.j_coord.tolist(), :], dim, cols)
        dZ = ca.reshape(S[nx:, :], nz, cols)
        dZd = ca.reshape(Sd[nx:, :], nz, cols)
        dp = dm(np.repeat(self.unit_directions(), nb, axis=1))
        base = [ca.repmat(a, 1, P) for a in s.bar_args[:6]] + [s.bar_args[6]]
        return mapped(bar_tangent(s.bar), cols, [6])(*base, dXi, dXj, dZ, dZd, dp)

    def tangent_force(self):
        """MX (1 x P): d(force)/dp at a fixed time -- along S and d(drive)/dp, the rates
        held -- through the compiled tangent kernel: the force is sign B vec(G), linear
        in the bars' end forces, so its derivative is sign B vec(dG)."""
        s, P, nb, dim = self.system, self.P, self.system.nb, self.system.dim
        if P == 0:
            return ca.MX(1, 0)
        S, dd = self.sym["S"], self.sym["dd"]
        out = self.bar_tangents(S, ca.MX.zeros(S.shape), dd)
        B = dm(s.layout.boundary_scatter(DRIVEN))
        return ca.horzcat(*[s.sign * ca.mtimes(B, ca.vec(out[:dim, k * nb:(k + 1) * nb]))
                            for k in range(P)])

    def tangent_residual(self):
        """MX: F_y S + F_ydot Sd + F_p + F_drive dd (n x P) through the per-bar tangent
        kernel (:func:`bar_tangent`), mapped over bars x parameters and compiled like the
        residual (daetissue.model.codegen.mapped): the P directions are P copies of the
        bars, each with its seeds -- the gathered S, Sd, d(drive)/dp and the unit vector
        of its parameter -- and the equilibrium rows are the forward derivative of the
        (linear but for the force-control row) assembly, column by column."""
        s, P = self.system, self.P
        n, nb, nz, dim = s.n, s.nb, s.nz, s.dim
        y, drive = s.sym["y"], s.sym["drive"]
        S, Sd, dd = self.sym["S"], self.sym["Sd"], self.sym["dd"]
        if P == 0:
            return ca.MX(n, 0)
        out = self.bar_tangents(S, Sd, dd)
        # the equilibrium rows' derivative, with G given: linear in (G, y, drive)
        # but for the force-control row's c (sign sum g - F) + (1 - c)(u - u_applied),
        # whose G enters times the direction of c; without force control G's value
        # drops out, and zeros stand for it (no second evaluation of the residual
        # kernel: a third of this function's cost on a 20 x 20 grid)
        G = (mapped(s.bar.residual, nb, s.broadcast)(*s.bar_args)[0] if s.force_control
             else ca.MX.zeros(dim, nb))
        Gs, dGs = ca.MX.sym("G", dim, nb), ca.MX.sym("dG", dim, nb)
        dy, ddrive = ca.MX.sym("dy", n), ca.MX.sym("ddrive", SIZE)
        eq = s.equilibrium(Gs, y, drive)
        d_eq = ca.Function("equilibrium_tangent", [Gs, y, drive, dGs, dy, ddrive],
                           [ca.jtimes(eq, ca.vertcat(ca.vec(Gs), y, drive),
                                      ca.vertcat(ca.vec(dGs), dy, ddrive))])
        rows_x = d_eq.map("equilibrium_tangent_map", "serial", P, [0, 1, 2], [])(G, y, drive, out[:dim, :], S, dd)
        return ca.vertcat(rows_x, ca.reshape(out[dim:, :], nz * nb, P))

    @property
    def augmented_jacobian_eval(self):
        """The exact iteration matrix of the augmented system [y, s_1..s_P] at IDA's
        cj, dense and column-major (the dense path of small systems; built on first
        use): d(F, sens)/d(y, S) + cj d(F, sens)/d(ydot, Sd), second derivatives of F
        in the coupling of s_k to y."""
        if self._augmented_jacobian_eval is None:
            s, (aug, extra) = self.system, self._augmented
            sym, S, Sd = s.sym, self.sym["S"], self.sym["Sd"]
            J = (ca.jacobian(aug, ca.vertcat(sym["y"], ca.vec(S)))
                 + sym["cj"] * ca.jacobian(aug, ca.vertcat(sym["yd"], ca.vec(Sd))))
            fn = s.function("augmented_jacobian", [ca.densify(ca.vec(J))], with_cj=True,
                            extra=extra)
            self._augmented_jacobian_eval = s.evaluator(fn)
        return self._augmented_jacobian_eval

    def force_many(self, Y, YD, drives, S, dd, batch=64):
        """d(force)/dp at many states: rows of Y, YD, drives (k, 3), S (k, n P) as
        integrated (column k of S_t is S[t, k n:(k + 1) n]), dd (k, 3 P) likewise;
        returns (k, P).  A small system's (its function expanded to SX) by one map
        over all k states; otherwise one CasADi map over ``batch`` states per call."""
        s, n, P, k = self.system, self.system.n, self.P, len(Y)
        if self._force_sx is None:
            self._force_sx = expanded(self.f_force)
        if self._force_sx.is_a("SXFunction"):
            # (building an SX map costs ~2 ms at 2000 states; the batched evaluator's,
            # expanded, ~20 ms a run of the Fig. 4.7 bar)
            F = self._force_sx.map("sensitivity_force_all", "serial", k, [3, 4], [])
            out = F(Y.T, YD.T, drives.T, s.modes, s.params, S.reshape(k * P, n).T,
                    np.zeros((n, k * P)), dd.reshape(k * P, SIZE).T)
            return np.asarray(out).reshape(k, P)
        if self._force_many is None:
            fn = self.f_force
            self._force_many = self.system.evaluator(
                fn.map(f"{fn.name()}_many", "serial", batch, [3, 4], []))
        bound = self._force_many
        out = np.empty((k, P))
        zero = np.zeros(n * P * batch)
        for i in range(0, k, batch):
            m = min(batch, k - i)
            rows = np.r_[np.arange(i, i + m), np.full(batch - m, i + m - 1)]
            res = bound(y=Y[rows].ravel(), yd=YD[rows].ravel(), drive=drives[rows].ravel(),
                        S=S[rows].ravel(), Sd=zero, dd=dd[rows].ravel())[0]
            out[i:i + m] = res.reshape(batch, P)[:m]
        return out

    def parameter_columns(self, per_bar, drive):
        """MX: F_p (n x n_params) from the per-bar kernel outputs vec[Gp, Rp] (columns:
        bars): the equilibrium rows by the residual's scatter map, the rate rows bar by
        bar; under force control the driven boundary's row is c sign (its sum of g)."""
        s = self.system
        L = s.layout
        dim, nz, npar = s.dim, s.nz, s.bar.n_params
        cols = []
        for k in range(npar):
            gk = ca.vec(per_bar[dim * k:dim * (k + 1), :])
            eq = ca.mtimes(dm(s.A_force), gk)
            if s.force_control:
                in_row = (np.arange(L.n_x) == L.u_index).astype(float)
                eq = eq * (1 + (drive[C_FORCE] * s.sign - 1) * dm(in_row))
            off = dim * npar + nz * k
            cols.append(ca.vertcat(eq, ca.vec(per_bar[off:off + nz, :])))
        return ca.horzcat(*cols) if cols else ca.MX(s.n, 0)

    def force_columns(self, per_bar):
        """MX: d(force)/dp at fixed state (1 x n_params) from vec[Gp, Rp] per bar."""
        s = self.system
        dim = s.dim
        B = dm(s.layout.boundary_scatter(DRIVEN))
        return ca.horzcat(*[s.sign * ca.mtimes(B, ca.vec(per_bar[dim * k:dim * (k + 1), :]))
                            for k in range(s.bar.n_params)])

    # -- evaluation ---------------------------------------------------------------------
    def residual(self, y, yd, drive, S, Sd, dd):
        """F_y S + F_ydot Sd + F_p + F_drive dd, shape (n, P)."""
        out = self.residual_eval(y=y, yd=yd, drive=drive, S=S.T.ravel(), Sd=Sd.T.ravel(),
                                 dd=dd.T.ravel())[0]
        return out.reshape(self.P, self.system.n).T.copy()

    def force(self, y, yd, drive, S, dd):
        """d(force)/dp_k at fixed time, shape (P,)."""
        return self.force_eval(y=y, yd=yd, drive=drive, S=S.T.ravel(),
                               Sd=np.zeros(S.size), dd=dd.T.ravel())[0].copy()

    def force_rate(self, y, yd, drive, drive_rate):
        """d(force)/dt along the solution (ydot and the drive's rate): the same forward
        derivative with the rates as directions (the parameter term dropped)."""
        n = self.system.n
        out = self.force_eval(y=y, yd=yd, drive=drive, S=np.tile(yd, self.P),
                              Sd=np.zeros(n * self.P), dd=np.tile(drive_rate, self.P))[0]
        return float(out[0] - self._force_parameter_term(y, yd, drive)[0])

    def _force_parameter_term(self, y, yd, drive):
        """The fixed-state term d(force)/dp of every name (zero directions)."""
        return self.force_eval(y=y, yd=yd, drive=drive, S=np.zeros(self.system.n * self.P),
                               Sd=np.zeros(self.system.n * self.P),
                               dd=np.zeros(SIZE * self.P))[0].copy()

    def means(self, S):
        """d(mean state)/dp over the bars in the system, shape (nz, P)."""
        s = self.system
        if not s.nb:
            return np.zeros((s.nz, self.P))
        return S[s.n_x:].reshape(s.nb, s.nz, self.P).mean(axis=0)
