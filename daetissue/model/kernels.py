"""Per-bar CasADi functions derived from a law: the only place where derivatives are taken.

For one bar with end positions ``xi, xj`` the law's expressions give the force the bar
exerts at its j end, ``g = N e`` with ``e = (xj - xi)/l`` (the i end gets ``-g``), and
the rate residual ``r``.  Differentiating these once, symbolically, gives every matrix
the integrators need; the blocks here are the only place where derivatives are taken.

Local blocks of one bar (column-major ``vec``), evaluated at (xi, xj, z, zd):

``K  = dg/dxj``               (dim x dim)   [dg/dxi = -K]
``Gz = dg/dz``                (dim x nz)
``Rx = dr/dxj``               (nz x dim)    [dr/dxi = -Rx]
``Rz = dr/dz + cj dr/dzd``    (nz x nz)     (IDA's iteration matrix, cj from IDA)
``Gp = dg/dp``, ``Rp = dr/dp`` (dim x n_params), (nz x n_params): the forward
sensitivities' inhomogeneous terms (daetissue.dae.sensitivity)
"""

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .laws import LENGTH_FLOOR


@dataclass
class BarFunctions:
    """The per-bar SX functions of one law in ``dim`` dimensions."""

    dim: int
    nz: int
    n_switch: int
    n_params: int
    residual: ca.Function       # (xi, xj, L0, z, zd, mode, p) -> (g, r)
    blocks: ca.Function         # (xi, xj, L0, z, zd, mode, p, cj) -> vec[K, Gz, Rx, Rz]
    block_mask: np.ndarray      # which block entries are structurally non-zero
    condensed: ca.Function      # (xi, xj, L0, z, zd, mode, p, cj) -> vec[Kc, Gz, W]
    observe: ca.Function        # (xi, xj, L0, z, zd, mode, p) -> [l, N, s..., fields...]
    monitor: ca.Function        # (xi, xj, L0, z, zd, mode, p) -> [margins..., switches...]
    observe_names: tuple
    bound_names: tuple
    parameters: ca.Function = None  # (xi, xj, L0, z, zd, mode, p) -> vec[Gp, Rp]

    @property
    def block_size(self):
        d, n = self.dim, self.nz
        return d * d + 2 * d * n + n * n


def law_at(law, length, L0, z, zd, mode, p):
    """The law's expressions with the bar length given as an expression.

    Laws are written in a scalar length symbol (so that they may differentiate with
    respect to it); it is substituted here by ``length``."""
    l_sym = ca.SX.sym("l")
    ex = law.expressions(l_sym, L0, z, zd, mode, p)
    subs = lambda expr: ca.substitute(ca.SX(expr), l_sym, length)
    ex.tension, ex.rate_residual = subs(ex.tension), subs(ex.rate_residual)
    ex.switch, ex.bounds = subs(ex.switch), subs(ex.bounds)
    ex.fields = {name: subs(v) for name, v in ex.fields.items()}
    return ex


def bar_functions(law, dim):
    """Build the per-bar functions of ``law`` (see module docstring)."""
    nz, nsw = len(law.states), law.n_switch
    xi, xj = ca.SX.sym("xi", dim), ca.SX.sym("xj", dim)
    L0 = ca.SX.sym("L0")
    z, zd = ca.SX.sym("z", nz), ca.SX.sym("zd", nz)
    mode = ca.SX.sym("mode", nsw)
    p = ca.SX.sym("p", len(law.param_names))
    cj = ca.SX.sym("cj")
    pdict = {name: p[k] for k, name in enumerate(law.param_names)}

    d = xj - xi
    l = ca.sqrt(ca.dot(d, d))
    e = d / l
    ex = law_at(law, l, L0, z, zd, mode, pdict)
    N, r = ex.tension, ex.rate_residual
    g = N * e

    args = [xi, xj, L0, z, zd, mode, p]
    residual = ca.Function("bar_residual", args, [g, r])

    K = ca.jacobian(g, xj)
    Gz = ca.jacobian(g, z)
    Rx = ca.jacobian(r, xj)
    Rz = ca.jacobian(r, z) + cj * ca.jacobian(r, zd)
    stacked = ca.vertcat(ca.vec(K), ca.vec(Gz), ca.vec(Rx), ca.vec(Rz))
    mask = np.zeros(stacked.shape[0], bool)
    mask[stacked.sparsity().row()] = True
    blocks = ca.Function("bar_blocks", args + [cj], [ca.densify(stacked)])
    # the iteration matrix with the bar's states eliminated (static condensation, as
    # (4.20)-(4.22) for the theta-scheme): Kc = K - Gz Rz^-1 Rx, and for the solve with
    # it, Gz and W = Rz^-1 [Rx, I] (dz = W [-(dxj - dxi); r_z])
    if nz:
        W = ca.solve(Rz, ca.horzcat(Rx, ca.SX.eye(nz)))
        Kc = K - ca.mtimes(Gz, W[:, :dim])
    else:
        W, Kc = ca.SX(0, dim), K
    condensed = ca.Function("bar_condensed", args + [cj],
                            [ca.densify(ca.vertcat(ca.vec(Kc), ca.vec(Gz), ca.vec(W)))])

    names = ("length", "tension") + tuple(ex.fields)
    observe = ca.Function("bar_observe", args,
                          [ca.densify(ca.vertcat(l, N, *ex.fields.values()))])
    monitor = ca.Function("bar_monitor", args,
                          [ca.densify(ca.vertcat(l / L0 - LENGTH_FLOOR, ex.bounds,
                                                 ex.switch))])
    # dg/dp and dr/dp of the one law definition (column-major, one column per parameter)
    parameters = ca.Function("bar_parameters", args,
                             [ca.densify(ca.vertcat(ca.vec(ca.jacobian(g, p)),
                                                    ca.vec(ca.jacobian(r, p))))])
    return BarFunctions(dim, nz, nsw, len(law.param_names), residual, blocks, mask,
                        condensed, observe, monitor, names,
                        (f"bar length l/L0 > {LENGTH_FLOOR:g}",) + tuple(ex.bound_names),
                        parameters)


@dataclass
class ThetaFunctions:
    """The per-bar function of one theta-step (thesis 4.17-4.22).

    Inputs (xi1, xj1, L0, z1, z0, l0, mode, p, h, theta): end positions and states at
    n+1, states and length at n, the step h and the weight theta.  The equilibrium is
    imposed at n+1 with ``g = N(l1, z1) e1``; each rate law is imposed at n+theta,
    ``fz = h r(l_theta, z_theta, (z1 - z0)/h)`` with ``(.)_theta = (1-theta)(.)_n +
    theta (.)_{n+1}`` -- for ``r = zdot - rate`` this is ``z1 - z0 - h rate``.

    One output vector per bar holds, at ``offsets``: g, fz, the Newton blocks
    K = dg/dxj1, Gz = dg/dz1, Rx = dfz/dxj1, Rz = dfz/dz1, and the static condensation
    of the states (4.20)-(4.22): Kc = K - Gz Rz^-1 Rx, gc = g - Gz Rz^-1 fz, and for the
    back-substitution w = Rz^-1 fz, W = Rz^-1 Rx (dz = -w - W (dxj - dxi)); and the
    switch functions s at n+theta, which decide the porosity modes.
    """

    function: ca.Function
    offsets: dict
    size: int


def theta_functions(law, dim):
    nz, nsw = len(law.states), law.n_switch
    xi1, xj1 = ca.SX.sym("xi1", dim), ca.SX.sym("xj1", dim)
    L0 = ca.SX.sym("L0")
    z1, z0 = ca.SX.sym("z1", nz), ca.SX.sym("z0", nz)
    l0 = ca.SX.sym("l0")
    mode = ca.SX.sym("mode", nsw)
    p = ca.SX.sym("p", len(law.param_names))
    h, theta = ca.SX.sym("h"), ca.SX.sym("theta")
    pdict = {name: p[k] for k, name in enumerate(law.param_names)}

    d = xj1 - xi1
    l1 = ca.sqrt(ca.dot(d, d))
    e1 = d / l1
    l_theta = (1 - theta) * l0 + theta * l1
    z_theta = (1 - theta) * z0 + theta * z1
    zd = (z1 - z0) / h
    at_end = law_at(law, l1, L0, z1, zd, mode, pdict)               # equilibrium at n+1
    at_theta = law_at(law, l_theta, L0, z_theta, zd, mode, pdict)   # rates at n+theta
    g = at_end.tension * e1
    fz = h * at_theta.rate_residual

    K = ca.jacobian(g, xj1)
    Gz = ca.jacobian(g, z1)
    Rx = ca.jacobian(fz, xj1)
    Rz = ca.jacobian(fz, z1)
    if nz:
        solved = ca.solve(Rz, ca.horzcat(Rx, fz))
        W, w = solved[:, :dim], solved[:, dim]
        Kc = K - ca.mtimes(Gz, W)
        gc = g - ca.mtimes(Gz, w)
    else:
        W, w, Kc, gc = ca.SX(0, dim), ca.SX(0, 1), K, g
    parts = [("g", g), ("fz", fz), ("K", K), ("Gz", Gz), ("Rx", Rx), ("Rz", Rz),
             ("Kc", Kc), ("gc", gc), ("w", w), ("W", W), ("s", at_theta.switch)]
    offsets, pieces, at = {}, [], 0
    for name, expr in parts:
        offsets[name] = at
        flat = ca.densify(ca.vec(ca.SX(expr)))
        pieces.append(flat)
        at += flat.shape[0]
    fn = ca.Function("bar_theta", [xi1, xj1, L0, z1, z0, l0, mode, p, h, theta],
                     [ca.vertcat(*pieces)])
    return ThetaFunctions(fn, offsets, at)


def rest_stiffness(law, L0):
    """dN/dl of every bar at rest (l = L0, states at rest), force per length.

    The tangent stiffness of a tissue at rest is sum_b (dN/dl)_b e_b e_b^T: its null
    space, and so whether the scene is a mechanism, depends on these weights (a
    quadratic-elastic bar has none at rest)."""
    nz, nsw = len(law.states), law.n_switch
    l, L0s = ca.SX.sym("l"), ca.SX.sym("L0")
    z, zd = ca.SX.sym("z", nz), ca.SX.sym("zd", nz)
    mode = ca.SX.sym("mode", nsw)
    p = ca.SX.sym("p", len(law.param_names))
    ex = law_at(law, l, L0s, z, zd, mode, {n: p[k] for k, n in enumerate(law.param_names)})
    fn = ca.Function("rest_stiffness", [l, L0s, z, zd, mode, p],
                     [ca.jacobian(ex.tension, l)])
    L0 = np.asarray(L0, float)
    n = L0.size
    out = fn.map(n)(L0[None, :], L0[None, :], law.initial_state(L0).T, np.zeros((nz, n)),
                    np.zeros((nsw, n)), np.repeat(law.param_values[:, None], n, axis=1))
    return np.array(out).ravel()
