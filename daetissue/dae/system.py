"""The scene's DAE F(t, y, ydot) = 0, assembled over all bars (model.md section 3).

Unknowns ``y = [x_free, (u), z]``, all measured from the rest state:

* ``x_free`` -- displacements of the free nodes from their reference positions,
  node-major (node 0 x, node 0 y, ...);
* ``u``      -- only under force control: the displacement of the rigidly driven
  boundary along the stretch direction;
* ``z``      -- every bar's states minus their rest values (L - L0, P - P0, ev), bar-major.

Measuring from rest is what makes a relative tolerance meaningful: IDA weighs errors by
rtol |y_i|, and the force depends on l - L, a deformation of a few percent of lengths of
order one (or of node coordinates of order the tissue size).  With absolute positions
and lengths as unknowns, rtol = 1e-6 gave force errors a hundred times larger.

Rows follow the same order: equilibrium of each free coordinate (4.12), the force
balance of the driven boundary (force control), then each bar's rate residuals.

Only what the scene needs is modelled: prescribed nodes are not unknowns, and a bar
whose two ends are prescribed and move rigidly together (both fixed, or both driven)
keeps its rest state for ever -- it carries no states and no equations.

Everything is evaluated for all bars at once: the positions of every bar's ends are
gathered from ``y`` and the protocol, the per-bar kernel of the law is mapped over the
bars, and the results are scattered into the residual and into the CSC data of the
iteration matrix through constant sparse matrices computed once here.
"""

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import SolverError
from ..model.kernels import Bound, bar_functions, mapped

FREE, FIXED, DRIVEN = 0, 1, 2


def _dm(a):
    """A CasADi DM; a sparse matrix through its CSC arrays (6x faster than DM(scipy))."""
    if sp.issparse(a):
        a = sp.csc_matrix(a)
        a.sum_duplicates()
        return ca.DM(ca.Sparsity(a.shape[0], a.shape[1], a.indptr.tolist(),
                                 a.indices.tolist()), a.data)
    return ca.DM(np.asarray(a, float))


def csc_assembler(rows, cols, src, sign, n, n_src):
    """CSC pattern (rows, cols, indptr; int32, diagonal included) of an n x n matrix
    whose entries are signed sums of source values, and the sparse matrix A with
    ``data = A @ sources``."""
    diag = np.arange(n)
    keys = np.concatenate([cols * n + rows, diag * n + diag])
    unique, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse[:rows.size]
    pattern_rows = (unique % n).astype(np.int32)
    pattern_cols = (unique // n).astype(np.int32)
    indptr = np.searchsorted(pattern_cols, np.arange(n + 1)).astype(np.int32)
    A = sp.csc_matrix((sign.astype(float), (inverse, src)), shape=(unique.size, n_src))
    return pattern_rows, pattern_cols, indptr, A


class System:
    """Index maps, CasADi functions and bound evaluators of one scene's DAE."""

    def __init__(self, scene, force_control=None):
        g, b, law = scene.geometry, scene.boundary, scene.law
        self.scene, self.law = scene, law
        if force_control is None:
            force_control = "force" in scene.protocol.controls
        self.dim = dim = g.dim
        self.n_nodes = nn = g.n_nodes
        self.force_control = force_control
        self.axis, self.sign, self.H = b.axis, b.sign, b.H

        kind = np.full(nn, FREE)
        kind[b.fixed] = FIXED
        kind[b.driven] = DRIVEN
        self.node_kind = kind
        ki, kj = kind[g.bars[:, 0]], kind[g.bars[:, 1]]
        self.n_bars_total = g.n_bars
        self.L0_all = g.rest_lengths
        # the start: the reference configuration and every bar at rest, or the last
        # state of an earlier run (scene.initial, prestress)
        start = scene.initial
        X_start = g.X if start is None else start["x"]
        self.z_rest = (law.initial_state(self.L0_all) if start is None else
                       np.column_stack([start[name] for name in law.states])
                       if law.states else np.zeros((g.n_bars, 0)))
        rigid = (ki == kj) & (ki != FREE)
        if start is not None:
            rigid &= self._at_rest(X_start, g.bars)
        self.bar_ids = np.flatnonzero(~rigid)          # bars that are in the system
        bars = g.bars[self.bar_ids]
        self.nb = nb = len(self.bar_ids)
        self.nz = nz = len(law.states)
        self.nsw = law.n_switch
        self.L0 = self.L0_all[self.bar_ids]
        self.z_rest_active = self.z_rest[self.bar_ids]          # (nb, nz)

        # -- unknown layout ---------------------------------------------------------
        free = np.flatnonzero(kind == FREE)
        dof = -np.ones((nn, dim), dtype=np.int64)
        dof[free] = np.arange(free.size * dim).reshape(free.size, dim)
        self.n_free = free.size * dim
        self.u_index = None
        if force_control:
            self.u_index = self.n_free
            dof[b.driven, self.axis] = self.u_index
        self.dof = dof
        self.n_x = self.n_free + (1 if force_control else 0)
        self.n = self.n_x + nb * nz
        self.z_offset = self.n_x

        # prescribed displacement per unit of u_applied (strain control only)
        D = np.zeros((nn, dim))
        if not force_control:
            D[b.driven, self.axis] = 1.0
        self.X_flat = np.asarray(X_start, float).ravel().copy()
        self.D_flat = D.ravel()
        rows, cols = np.nonzero(dof >= 0)
        self.S = sp.csc_matrix((np.ones(rows.size), (rows * dim + cols, dof[rows, cols])),
                               shape=(nn * dim, self.n))
        self.ends = bars
        self.gi, self.gj = dof[bars[:, 0]], dof[bars[:, 1]]      # (nb, dim) unknown ids
        ar = np.arange(dim)
        self.i_coord = (bars[:, 0, None] * dim + ar).ravel()     # gather indices
        self.j_coord = (bars[:, 1, None] * dim + ar).ravel()

        self.bar = bar_functions(law, dim)
        self.params = law.param_values
        self.modes = np.zeros(nb * self.nsw)
        self._many = {}                   # mapped whole-system functions (evaluate_many)
        self._build()

    def _at_rest(self, X, bars):
        """Which bars' start states do not evolve at their (start) length."""
        if not self.law.states:
            return np.ones(len(bars), bool)
        f = bar_functions(self.law, X.shape[1]).residual
        n = len(bars)
        nsw = self.law.n_switch
        _, r = f.map(n)(X[bars[:, 0]].T, X[bars[:, 1]].T, self.L0_all[None, :],
                        self.z_rest.T, np.zeros((len(self.law.states), n)),
                        np.zeros((nsw, n)), np.repeat(self.law.param_values[:, None], n, 1))
        return np.all(np.abs(np.array(r)) <= 1e-12 * (1 + np.abs(self.z_rest.T)), axis=0)

    # -- scatter maps ----------------------------------------------------------------
    def _force_scatter(self, target_rows, n_rows):
        """Sparse matrix summing each bar's end force g (+ at j, - at i) into rows."""
        nb, dim = self.nb, self.dim
        src = np.arange(nb * dim).reshape(nb, dim)
        r_i, r_j = target_rows(self.ends[:, 0]), target_rows(self.ends[:, 1])
        rows = np.concatenate([r_j.ravel(), r_i.ravel()])
        cols = np.concatenate([src.ravel(), src.ravel()])
        vals = np.concatenate([np.ones(nb * dim), -np.ones(nb * dim)])
        keep = rows >= 0
        return sp.csc_matrix((vals[keep], (rows[keep], cols[keep])), shape=(n_rows, nb * dim))

    def block_triplets(self, stride, offsets, mask=None):
        """Where the entries of every bar's local blocks go in the global matrix.

        Each bar's kernel output is a vector of length ``stride``; ``offsets`` gives
        the position of the blocks ``K`` (dim x dim), ``Gz`` (dim x nz), ``Rx``
        (nz x dim), ``Rz`` (nz x nz) in it (column-major; omit a block to leave it out).
        Returns (row, col, source index, sign) arrays; ``mask`` drops block entries that
        are structurally zero.
        """
        nb, dim, nz = self.nb, self.dim, self.nz
        base = np.arange(nb)[:, None, None] * stride
        zid = self.n_x + np.arange(nb)[:, None] * nz + np.arange(nz)[None, :]   # (nb, nz)
        gi, gj = self.gi, self.gj
        a, c = np.arange(dim), np.arange(nz)
        out = []

        def add(rows, cols, local, sign):
            src = base + local
            rows, cols, src = np.broadcast_arrays(rows, cols, src)
            out.append((rows.ravel(), cols.ravel(), src.ravel(), np.full(src.size, sign),
                        np.broadcast_to(local, src.shape).ravel()))

        ends = ((gj, 1), (gi, -1))        # dg_i/d. = -dg_j/d. ;  d./dx_i = -d./dx_j
        if "K" in offsets:
            local = offsets["K"] + a[:, None] + dim * a[None, :]
            for R, sr in ends:
                for C, sc in ends:
                    add(R[:, :, None], C[:, None, :], local[None], sr * sc)
        if "Gz" in offsets:
            local = offsets["Gz"] + a[:, None] + dim * c[None, :]
            for R, sr in ends:
                add(R[:, :, None], zid[:, None, :], local[None], sr)
        if "Rx" in offsets:
            local = offsets["Rx"] + c[:, None] + nz * a[None, :]
            for C, sc in ends:
                add(zid[:, :, None], C[:, None, :], local[None], sc)
        if "Rz" in offsets:
            local = offsets["Rz"] + c[:, None] + nz * c[None, :]
            add(zid[:, :, None], zid[:, None, :], local[None], 1)
        if not out:
            return (np.zeros(0, np.int64),) * 4
        rows, cols, src, sign, local = (np.concatenate(v) for v in zip(*out))
        keep = (rows >= 0) & (cols >= 0)
        if mask is not None:
            keep &= mask[local]
        return rows[keep], cols[keep], src[keep], sign[keep]

    def _pattern(self):
        """CSC pattern of the iteration matrix and the map from local blocks to it."""
        d, nz = self.dim, self.nz
        m = self.bar.block_size
        offsets = {"K": 0, "Gz": d * d, "Rx": d * d + d * nz, "Rz": d * d + 2 * d * nz}
        triplets = self.block_triplets(m, offsets, self.bar.block_mask)
        (self.pattern_rows, self.pattern_cols, self.indptr,
         assemble) = csc_assembler(*triplets, self.n, self.nb * m)
        self.nnz = self.pattern_rows.size
        return assemble

    def sparsity(self):
        """The iteration matrix pattern as a scipy CSC matrix of ones (int32 indices)."""
        return sp.csc_matrix((np.ones(self.nnz), self.pattern_rows, self.indptr),
                             shape=(self.n, self.n))

    def matrix(self, data):
        """A scipy CSC matrix with this system's pattern and the given data."""
        return sp.csc_matrix((data, self.pattern_rows, self.indptr), shape=(self.n, self.n))

    # -- CasADi graph ------------------------------------------------------------------
    def _build(self):
        n, nb, nz, dim, nsw = self.n, self.nb, self.nz, self.dim, self.nsw
        y, yd = ca.MX.sym("y", n), ca.MX.sym("yd", n)
        drive = ca.MX.sym("drive", 3)          # u_applied, force target, force-control weight
        mode = ca.MX.sym("mode", nb * nsw)
        p = ca.MX.sym("p", self.bar.n_params)
        cj = ca.MX.sym("cj")
        x_all, Xi, Xj, Z = self.gather(y, drive)
        Zd = ca.reshape(yd[self.n_x:], nz, nb)
        M = ca.reshape(mode, nsw, nb)
        L0 = _dm(self.L0[None, :])
        bar_args = [Xi, Xj, L0, Z, Zd, M, p]
        args = [y, yd, drive, mode, p]

        G, R = mapped(self.bar.residual, nb, [6])(*bar_args)
        self.A_force = self._force_scatter(lambda nodes: self.dof[nodes], self.n_x)
        res_x = self.force_control_row(ca.mtimes(_dm(self.A_force), ca.vec(G)), y, drive)
        res = ca.vertcat(res_x, ca.vec(R))
        self.f_residual = ca.Function("residual", args, [res])
        # dF/d(drive), by differentiation: needs the uncompiled kernel (used at restarts)
        G_ad, R_ad = mapped(self.bar.residual, nb, [6], compiled=False)(*bar_args)
        res_ad = ca.vertcat(self.force_control_row(
            ca.mtimes(_dm(self.A_force), ca.vec(G_ad)), y, drive), ca.vec(R_ad))
        self.f_residual_drive = ca.Function("residual_drive", args,
                                            [ca.densify(ca.jacobian(res_ad, drive))])

        assemble = self._pattern()
        B = mapped(self.bar.blocks, nb, [6])(*bar_args, cj)
        JJ = self.force_control_matrix(ca.mtimes(_dm(assemble), ca.vec(B)), drive,
                                       self.pattern_rows, self.pattern_cols)
        self.f_jacobian = ca.Function("jacobian", args + [cj], [JJ])
        self.f_blocks = ca.Function("blocks", args + [cj], [ca.vec(B)])  # per bar, raw

        obs = mapped(self.bar.observe, nb, [6])(*bar_args)
        in_set = lambda which: (lambda nodes: np.where(
            (self.node_kind[nodes] == which)[:, None] & (np.arange(dim) == self.axis)[None, :],
            0, -1))
        force = self.sign * ca.mtimes(_dm(self._force_scatter(in_set(DRIVEN), 1)), ca.vec(G))
        force_fixed = self.sign * ca.mtimes(_dm(self._force_scatter(in_set(FIXED), 1)),
                                            ca.vec(G))
        self.f_observe = ca.Function("observe", args,
                                     [ca.vertcat(force, force_fixed, x_all, ca.vec(obs))])
        mon = mapped(self.bar.monitor, nb, [6])(*bar_args)
        n_margins = len(self.bar.bound_names)
        self.f_monitor = ca.Function("monitor", args, [ca.vec(mon)])
        # the event functions: the smallest admissibility margin over all bars, the
        # force on the driven side (for phase conditions), every bar's switch function
        smallest = ca.mmin(mon[:n_margins, :]) if nb else ca.MX(1.0)
        self.f_events = ca.Function("events", args,
                                    [ca.vertcat(smallest, force, ca.vec(mon[n_margins:, :]))])

        self.residual_eval = self._bind(self.f_residual)
        self.jacobian_eval = self._bind(self.f_jacobian)
        self.observe_eval = self._bind(self.f_observe)
        self.monitor_eval = self._bind(self.f_monitor)
        self.events_eval = self._bind(self.f_events)
        self.drive_eval = self._bind(self.f_residual_drive)
        self.blocks_eval = self._bind(self.f_blocks)

    def gather(self, y, drive):
        """MX: all node coordinates, both ends of every bar (dim x nb), and the states
        (nz x nb) for unknowns y and drive [u_applied, F_target, c_force]."""
        x_all = (_dm(self.X_flat) + _dm(self.D_flat) * drive[0]
                 + ca.mtimes(_dm(self.S), y))
        Xi = ca.reshape(x_all[self.i_coord.tolist()], self.dim, self.nb)
        Xj = ca.reshape(x_all[self.j_coord.tolist()], self.dim, self.nb)
        Z = _dm(self.z_rest_active.T) + ca.reshape(y[self.n_x:], self.nz, self.nb)
        return x_all, Xi, Xj, Z

    def force_control_row(self, res_x, y, drive):
        """MX: under force control, the driven boundary's row becomes
        c (sign sum g - F) + (1 - c)(u - u_applied): force balance in force-controlled
        phases, the prescribed displacement in strain-controlled ones."""
        if not self.force_control:
            return res_x
        u, c = self.u_index, drive[2]
        row = c * (self.sign * res_x[u] - drive[1]) + (1 - c) * (y[u] - drive[0])
        return ca.vertcat(res_x[:u], row) if u else row     # [:0] of an MX is 1 x 0

    def force_control_matrix(self, data, drive, rows, cols):
        """MX: the same row change applied to the CSC data of a matrix."""
        if not self.force_control:
            return data
        u, c = self.u_index, drive[2]
        in_row = (rows == u).astype(float)
        uu = ((rows == u) & (cols == u)).astype(float)
        return data * (1 + (c * self.sign - 1) * _dm(in_row)) + (1 - c) * _dm(uu)

    def _bind(self, fn):
        bound = Bound(fn)
        bound.inputs[3][:] = self.modes
        bound.inputs[4][:] = self.params
        return bound

    def set_modes(self, modes):
        """Fix the porosity-switch mode of every bar (+1, -1, or 0 = by sign of s)."""
        self.modes[:] = modes
        for b in (self.residual_eval, self.jacobian_eval, self.observe_eval,
                  self.monitor_eval, self.events_eval, self.drive_eval,
                  self.blocks_eval):
            b.inputs[3][:] = self.modes

    # -- evaluation helpers (not on the hot path) ------------------------------------
    def _eval(self, bound, y, yd, drive, *extra):
        bound.inputs[0][:] = y
        bound.inputs[1][:] = yd
        bound.inputs[2][:] = drive
        for k, v in enumerate(extra):
            bound.inputs[5 + k][:] = v
        return bound()[0].copy()

    def residual(self, y, yd, drive):
        return self._eval(self.residual_eval, y, yd, drive)

    def jacobian(self, y, yd, drive, cj):
        """The iteration matrix dF/dy + cj dF/dydot as a scipy CSC matrix."""
        return self.matrix(self._eval(self.jacobian_eval, y, yd, drive, cj))

    def blocks(self, y, yd, drive, cj):
        """Every bar's local blocks (K, Gz, Rx, Rz at cj) as arrays (nb, ., .)."""
        out = self._eval(self.blocks_eval, y, yd, drive, cj)
        d, nz, nb = self.dim, self.nz, self.nb
        v = out.reshape(nb, self.bar.block_size)
        col = lambda a, rows, cols: a.reshape(nb, cols, rows).transpose(0, 2, 1)
        K = col(v[:, :d * d], d, d)
        Gz = col(v[:, d * d:d * d + d * nz], d, nz)
        Rx = col(v[:, d * d + d * nz:d * d + 2 * d * nz], nz, d)
        Rz = col(v[:, d * d + 2 * d * nz:], nz, nz)
        return K, Gz, Rx, Rz

    def evaluate_many(self, fn, Y, YD, drives, batch=64):
        """Rows fn(y_k, yd_k, drive_k) of a whole-system function (f_observe,
        f_events, ...) for many states (rows of Y, YD, drives), by one CasADi map over
        ``batch`` states per call (the last call padded with the last state)."""
        bound = self._many.get((fn.name(), batch))
        if bound is None:
            bound = Bound(fn.map(f"{fn.name()}_many", "serial", batch, [3, 4], []))
            bound.inputs[4][:] = self.params
            self._many[fn.name(), batch] = bound
        bound.inputs[3][:] = self.modes
        k = len(Y)
        out = np.empty((k, fn.nnz_out(0)))
        for i in range(0, k, batch):
            m = min(batch, k - i)
            pad = np.r_[np.arange(i, i + m), np.full(batch - m, i + m - 1)]
            bound.inputs[0][:] = Y[pad].ravel()
            bound.inputs[1][:] = YD[pad].ravel()
            bound.inputs[2][:] = drives[pad].ravel()
            out[i:i + m] = bound()[0].reshape(batch, -1)[:m]
        return out

    def observe(self, y, yd, drive):
        """force, force on the fixed side, node positions, per-bar observables."""
        out = self._eval(self.observe_eval, y, yd, drive)
        nn, dim, nb = self.n_nodes, self.dim, self.nb
        x = out[2:2 + nn * dim].reshape(nn, dim)
        per_bar = out[2 + nn * dim:].reshape(nb, len(self.bar.observe_names))
        return out[0], out[1], x, per_bar

    def monitor(self, y, yd, drive):
        """Per-bar [l/L0, bounds..., switch functions...], shape (nb, k)."""
        out = self._eval(self.monitor_eval, y, yd, drive)
        return out.reshape(self.nb, -1)

    # -- states ---------------------------------------------------------------------
    def initial_y(self):
        """y at rest: no displacement, every bar at its rest state."""
        return np.zeros(self.n)

    def states_of(self, y):
        """The states of the bars in the system, (nb, nz), from y."""
        return self.z_rest_active + y[self.n_x:].reshape(self.nb, self.nz)

    def drive(self, segment, t):
        """The drive vector [u_applied, F_target, c_force] of a protocol segment at t."""
        v = segment.value(t)
        if segment.control == "force":
            return np.array([0.0, v, 1.0])
        return np.array([self.sign * self.H * v, 0.0, 0.0])

    def drives(self, segment, times):
        """drive(segment, t) for an array of times: shape (len(times), 3)."""
        v = segment.values(times)
        out = np.zeros((v.size, 3))
        if segment.control == "force":
            out[:, 1], out[:, 2] = v, 1.0
        else:
            out[:, 0] = self.sign * self.H * v
        return out

    def drive_rate(self, segment, t):
        dv = segment.value_rate(t)
        if segment.control == "force":
            return np.array([0.0, dv, 0.0])
        return np.array([self.sign * self.H * dv, 0.0, 0.0])

    # -- consistent states (equilibrium, rates) --------------------------------------
    def equilibrate(self, y, drive, t=0.0, tol=1e-12, maxiter=30):
        """Positions (and u) in equilibrium at fixed states: Newton on the algebraic rows.

        Returns a new y.  Raises SolverError naming the time if Newton fails.
        """
        y = y.copy()
        nx = self.n_x
        if nx == 0:
            return y
        yd = np.zeros(self.n)
        scale = max(1.0, np.abs(self.params).max())
        history = []
        for it in range(maxiter):
            r = self.residual(y, yd, drive)[:nx]
            history.append(float(np.abs(r).max()))
            if history[-1] <= tol * scale:
                return y
            K = self.jacobian(y, yd, drive, 0.0)[:nx, :nx].tocsc()
            try:
                dx = spla.splu(K).solve(-r)
            except RuntimeError:
                raise SolverError(f"equilibrium at t = {t:g}: the tangent stiffness is "
                                  f"singular (the DAE is not index 1 here)", t) from None
            step = 1.0
            y[:nx] += step * dx
            if not np.all(np.isfinite(y)):
                break
        raise SolverError(f"equilibrium at t = {t:g} not found: Newton residuals "
                          f"{', '.join(f'{h:.2e}' for h in history[-5:])}", t)

    def rates(self, y, drive, drive_rate):
        """ydot consistent with y: states' rates from r(l, z, zdot) = 0, positions' rates
        from the time derivative of equilibrium, K xdot = -(dF/dz zdot + dF/du udot)."""
        nx, n = self.n_x, self.n
        yd = np.zeros(n)
        try:
            if n > nx:
                for _ in range(3):
                    r = self.residual(y, yd, drive)[nx:]
                    if np.abs(r).max() <= 1e-14 * (1 + np.abs(yd[nx:]).max()):
                        break
                    Jd = self.jacobian(y, yd, drive, 1.0) - self.jacobian(y, yd, drive, 0.0)
                    yd[nx:] -= spla.splu(Jd[nx:, nx:].tocsc()).solve(r)
            if nx:
                J0 = self.jacobian(y, yd, drive, 0.0).tocsc()
                rhs = J0[:nx, nx:] @ yd[nx:] + self._eval(
                    self.drive_eval, y, yd, drive).reshape(3, n).T[:nx] @ drive_rate
                yd[:nx] = spla.splu(J0[:nx, :nx].tocsc()).solve(-rhs)
        except RuntimeError:
            raise SolverError("the rates are not determined by the state: a rate law "
                              "has no dependence on its state's derivative, or the "
                              "tangent stiffness is singular (the DAE is not index 1)"
                              ) from None
        if not np.all(np.isfinite(yd)):
            raise SolverError("non-finite rates: the state left the model's domain")
        return yd
