"""Per-bar CasADi functions derived from a law, and fast evaluation of CasADi functions.

For one bar with end positions ``xi, xj`` the law's expressions give the force the bar
exerts at its j end, ``g = N e`` with ``e = (xj - xi)/l`` (the i end gets ``-g``), and
the rate residual ``r``.  Differentiating these once, symbolically, gives every matrix
the integrators need; the blocks here are the only place where derivatives are taken.

Local blocks of one bar (column-major ``vec``), evaluated at (xi, xj, z, zd):

``K  = dg/dxj``               (dim x dim)   [dg/dxi = -K]
``Gz = dg/dz``                (dim x nz)
``Rx = dr/dxj``               (nz x dim)    [dr/dxi = -Rx]
``Rz = dr/dz + cj dr/dzd``    (nz x nz)     (IDA's iteration matrix, cj from IDA)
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
    observe: ca.Function        # (xi, xj, L0, z, zd, mode, p) -> [l, N, s..., fields...]
    monitor: ca.Function        # (xi, xj, L0, z, zd, mode, p) -> [margins..., switches...]
    observe_names: tuple
    bound_names: tuple

    @property
    def block_size(self):
        d, n = self.dim, self.nz
        return d * d + 2 * d * n + n * n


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
    # the law is written in terms of a scalar length; substitute l afterwards so that
    # d/dl (effective stiffness) is available to the law itself
    l_sym = ca.SX.sym("l")
    ex = law.expressions(l_sym, L0, z, zd, mode, pdict)
    subs = lambda expr: ca.substitute(ca.SX(expr), l_sym, l)
    N = subs(ex.tension)
    r = subs(ex.rate_residual)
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

    fields = {name: subs(v) for name, v in ex.fields.items()}
    names = ("length", "tension") + tuple(fields)
    observe = ca.Function("bar_observe", args,
                          [ca.densify(ca.vertcat(l, N, *fields.values()))])
    bounds = subs(ex.bounds)
    monitor = ca.Function("bar_monitor", args,
                          [ca.densify(ca.vertcat(l / L0 - LENGTH_FLOOR, bounds,
                                                 subs(ex.switch)))])
    return BarFunctions(dim, nz, nsw, len(law.param_names), residual, blocks, mask,
                        observe, monitor, names,
                        ("bar length l/L0 > 0.001",) + tuple(ex.bound_names))


def mapped(fn, n, broadcast):
    """``fn`` evaluated for ``n`` bars at once (inputs horizontally concatenated).

    Inputs whose indices are in ``broadcast`` are shared by all bars (the parameters).
    """
    return fn.map(f"{fn.name()}_map", "serial", n, list(broadcast), [])


class Bound:
    """A CasADi function bound to preallocated numpy arrays.

    Evaluation through a FunctionBuffer costs about a quarter of a microsecond, against
    tens of microseconds for an ordinary call that converts to and from DM; the hot
    paths (residual, Jacobian, event functions) go through here.  Fill ``inputs[i]`` in
    place, call, read ``outputs[i]``.
    """

    def __init__(self, fn):
        self.fn = fn
        self.buffer, self._trigger = fn.buffer()
        self.inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.inputs):
            self.buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self.buffer.set_res(i, memoryview(a))

    def __call__(self):
        self._trigger()
        return self.outputs
