"""The System's evaluators without a graph over the bar list (remodelling, issue 13).

A :class:`~daetissue.dae.system.System` normally builds one CasADi graph over all its
bars: the gathers, the per-bar kernels and the scatters are constants of that graph, so
a new list of bars needs a new graph (0.15 s at 5800 bars, rebuilt at every change of a
remodelling run).  Here the same functions are evaluated in three parts, of which only
the first and last depend on the bars, and neither is CasADi:

1. numpy gathers the ends' coordinates and the states of every bar from (y, drive)
   (index arrays of the layout);
2. the law's per-bar kernels (daetissue.model.kernels) run over a fixed number of bar
   *slots* (the capacity: the bar count rounded up to SLOTS), compiled once per law and
   capacity and kept (:func:`kernels_for`): a change that keeps the capacity reuses
   them as they are;
3. scipy's sparse products scatter the per-bar outputs into the residual, the CSC data
   of the iteration matrix and the reactions (the same constant maps as the graph's,
   daetissue.dae.assembly), with the force-control row (model.md 3) applied in numpy.

The residual runs the three parts in one C call where the kernels run in the C loop
(daetissue.dae.compiled_residual: the same float operations, the same bits); the numpy
path below stays its reference and its fallback.

Slots beyond the bars hold a unit bar at rest and are never read.  Each evaluator has
the interface of :class:`~daetissue.model.codegen.BufferedFunction` (``input(name)``,
``inputs``, ``outputs``, ``trigger()``, ``set``, call), so that the integrators' callbacks
are the same for both kinds of System.
"""

import casadi as ca
import numpy as np

from ..model.codegen import CHUNK, Buffered, BufferedFunction, mapped, slot_loop
from .compiled_residual import compiled_residual
from .condensation import Condensation, CondensedSolver
from .layout import DRIVEN, FIXED

INPUTS = ("y", "yd", "drive", "mode", "p")
SLOTS = 16                  # capacities below CHUNK are multiples of this (above: CHUNK)
MAX_CAPACITIES = 8          # kernel sets kept per law (least recently built dropped)
_KERNELS = {}


def capacity_of(nb):
    """Bar slots for nb bars: a multiple of SLOTS below CHUNK, of CHUNK from there (the
    compiled kernels' chunk: no padding inside them)."""
    step = CHUNK if nb >= CHUNK else SLOTS
    return max(step, -(-nb // step) * step)


def drive_kernel(bar):
    """The per-bar forward derivative of the residual kernel seeded at the two ends,
    (xi, xj, L0, z, zd, mode, p, di, dj) -> (dg, dr) = d(g, r)/dxi di + d(g, r)/dxj dj:
    the kernel's ``forward(1)`` with the other seeds structurally zero (a map over the
    bars of this 9-input function is built 4x faster than one of the 16-input
    ``forward(1)`` itself).  Cached on ``bar``."""
    cached = getattr(bar, "_drive_kernel", None)
    if cached is not None:
        return cached
    f = bar.residual
    forward = f.forward(1)
    args = [ca.SX.sym(f.name_in(k), f.sparsity_in(k)) for k in range(f.n_in())]
    di, dj = ca.SX.sym("di", bar.dim), ca.SX.sym("dj", bar.dim)
    nominal = [ca.SX(*f.size_out(k)) for k in range(f.n_out())]     # structural zeros
    seeds = [di, dj] + [ca.SX(*f.size_in(k)) for k in range(2, f.n_in())]
    kernel = ca.Function("bar_residual_drive", args + [di, dj],
                         forward(*args, *nominal, *seeds))
    bar._drive_kernel = kernel
    return kernel


class Kernels:
    """The per-bar kernels of one law mapped over ``capacity`` slots, each a
    BufferedFunction of (xi, xj, L0, z, zd, mode, p[, cj][, di, dj]) with one column
    per slot (flat, slot-major), built on first use."""

    def __init__(self, law, bar, capacity):
        self.law, self.bar, self.capacity = law, bar, capacity
        d, nz, nsw, cap = bar.dim, bar.nz, bar.n_switch, capacity
        self._sym = [ca.MX.sym("xi", d, cap), ca.MX.sym("xj", d, cap),
                     ca.MX.sym("L0", 1, cap), ca.MX.sym("z", nz, cap),
                     ca.MX.sym("zd", nz, cap), ca.MX.sym("mode", nsw, cap),
                     ca.MX.sym("p", bar.n_params)]
        self._names = ["xi", "xj", "L0", "z", "zd", "mode", "p"]
        self._built = {}

    def get(self, kind):
        """The BufferedFunction of ``kind`` (residual, blocks, condensed, observe,
        monitor, drive)."""
        hit = self._built.get(kind)
        if hit is None:
            hit = self._built[kind] = self._build(kind)
        return hit

    def _build(self, kind):
        bar, cap = self.bar, self.capacity
        args, names = list(self._sym), list(self._names)
        fn, compiled = getattr(bar, kind, None), True
        if kind in ("blocks", "condensed"):
            args.append(ca.MX.sym("cj"))
            names.append("cj")
        elif kind == "drive":
            fn, compiled = drive_kernel(bar), False
            args += [ca.MX.sym("di", bar.dim, cap), ca.MX.sym("dj", bar.dim, cap)]
            names += ["di", "dj"]
        # p shared by all slots, cj passed at its own size (the map repeats it): the
        # broadcast of the System's graph, so that the compiled kernels are the same;
        # run over the slots by the C loop where it builds (one call, no CasADi map
        # around the chunks; codegen.THREADS may split them), else by CasADi's map
        bound = slot_loop(fn, names, cap, [6], [6, 7]) if compiled else None
        if bound is None:
            out = mapped(fn, cap, [6], compiled)(*args)
            out = out if isinstance(out, (list, tuple)) else [out]
            f = ca.Function(f"{kind}_slots", args, [ca.vec(o) for o in out], names,
                            [f"o{k}" for k in range(len(out))])
            bound = BufferedFunction(f)
        # the slots beyond the bars: a unit bar along x at its rest state
        bound.input("xj")[0::bar.dim] = 1.0
        bound.input("L0")[:] = 1.0
        if bar.nz:
            rest = np.atleast_2d(self.law.initial_state(np.ones(1)))
            bound.input("z")[:] = np.tile(rest.ravel(), cap)
        return bound


def kernels_for(law, bar, nb):
    """The :class:`Kernels` of ``law`` for nb bars (cached per law object, dimension
    and capacity: a System rebuilt for another list of bars of the same capacity reuses
    every compiled kernel)."""
    key = (id(law), bar.dim, capacity_of(nb))
    hit = _KERNELS.get(key)
    if hit is None or hit.law is not law:
        if len(_KERNELS) >= MAX_CAPACITIES:
            _KERNELS.pop(next(iter(_KERNELS)))
        hit = _KERNELS[key] = Kernels(law, bar, capacity_of(nb))
    return hit


class Evaluator(Buffered):
    """A BufferedFunction look-alike: named input arrays filled in place, output arrays
    overwritten in place by ``trigger()`` (callbacks keep references to both)."""

    def __init__(self, names, sizes, out_sizes, compute):
        self.names = tuple(names)
        self.inputs = {k: np.zeros(n) for k, n in zip(names, sizes)}
        self.outputs = [np.zeros(n) for n in out_sizes]
        self._compute = compute

    def trigger(self):
        self._compute(self.inputs, self.outputs)


class Assembly:
    """The numpy side of one System's evaluators: its layout's index arrays and scatter
    maps, and the kernels over its capacity."""

    def __init__(self, system):
        s = self.system = system
        L = s.layout
        self.kernels = kernels_for(s.law, s.bar, L.nb)
        self.nb, self.dim, self.nz, self.nsw = L.nb, L.dim, L.nz, L.nsw
        rows, cols = np.nonzero(L.dof >= 0)
        self.coords = rows * L.dim + cols                   # node coordinates moved by y
        self.dofs = L.dof[rows, cols]
        self.A_force = s.A_force.tocsr()
        self.scatter = {which: L.boundary_scatter(which).tocsr() for which in (DRIVEN,
                                                                              FIXED)}
        self.z_rest = L.z_rest_active.ravel()
        self.D_ends = (L.D_flat[L.i_coord], L.D_flat[L.j_coord])
        # the ends' coordinates gathered straight into the kernels' slots: the unknown
        # of each end coordinate (index n_x, the last of ``_moved``: a prescribed one,
        # which does not move) plus its start position, and the drive's motion added
        # on the few driven coordinates only -- instead of every node's position and
        # two index gathers from it (0.4 ms of a 2.8 ms residual in the 10,000-cell
        # run, the temporaries included; the same sums, so the same bits).  The indices are
        # in range, so the gather need not check them ("clip": 51 against 88 us into
        # a given array at 29,403 bars)
        self._moved = np.zeros(L.n_x + 1)
        self._ends = [(np.where(g < 0, L.n_x, g).ravel(), L.X_flat[c], np.flatnonzero(D),
                       D[D != 0])
                      for g, c, D in ((L.gi, L.i_coord, self.D_ends[0]),
                                      (L.gj, L.j_coord, self.D_ends[1]))]

    # -- the three parts ---------------------------------------------------------------
    def positions(self, y, drive):
        L = self.system.layout
        x = L.X_flat + L.D_flat * drive[0]
        x[self.coords] += y[self.dofs]
        return x

    def ends_into(self, xi, xj, y, drive):
        """The coordinates of every bar's ends, bar-major, written into ``xi``, ``xj``
        (the values of :meth:`positions` at the ends, to the bit)."""
        moved = self._moved
        moved[:-1] = y[:moved.size - 1]
        for out, (unknown, start, driven, D) in zip((xi, xj), self._ends):
            np.take(moved, unknown, out=out, mode="clip")
            out += start
            if driven.size:
                out[driven] += D * drive[0]

    def load(self, kind, inputs):
        """Fill the slots of kernel ``kind`` from (y, yd, drive, mode, p[, cj]) and
        evaluate; returns its outputs (flat, slot-major)."""
        L, nb, dim, nz = self.system.layout, self.nb, self.dim, self.nz
        k = self.kernels.get(kind)
        y = inputs["y"]
        kin = k.inputs
        self.ends_into(kin["xi"][:nb * dim], kin["xj"][:nb * dim], y, inputs["drive"])
        kin["L0"][:nb] = L.L0
        if nz:
            np.add(self.z_rest, y[L.n_x:], out=kin["z"][:nb * nz])
            kin["zd"][:nb * nz] = inputs["yd"][L.n_x:]
        if self.nsw:
            kin["mode"][:nb * self.nsw] = inputs["mode"]
        kin["p"][:] = inputs["p"]
        if "cj" in kin:
            kin["cj"][:] = inputs["cj"]
        if kind == "drive":
            kin["di"][:nb * dim], kin["dj"][:nb * dim] = self.D_ends
        k.trigger()
        return k.outputs

    def equilibrium(self, G, y, drive):
        """The equilibrium rows from the bars' end forces G (flat, bar-major), with the
        force-control row (c (sign sum g - F) + (1 - c)(u - u_applied))."""
        s = self.system
        res_x = self.A_force @ G
        if s.force_control:
            u, c = s.layout.u_index, drive[2]
            res_x[u] = c * (s.sign * res_x[u] - drive[1]) + (1 - c) * (y[u] - drive[0])
        return res_x

    def reaction(self, G, which):
        return float(self.system.sign * (self.scatter[which] @ G)[0])

    def matrix_rows(self, data, drive, rows, cols):
        """The force-control row change applied to CSC data (as the graph's
        ``force_control_matrix``)."""
        s = self.system
        if not s.force_control:
            return data
        u, c = s.layout.u_index, drive[2]
        in_row = rows == u
        data[in_row] *= c * s.sign
        data[in_row & (cols == u)] += 1 - c
        return data

    # -- the evaluators ----------------------------------------------------------------
    def evaluators(self):
        """BufferedFunction look-alikes of the System's functions: residual, jacobian,
        drive (dF/d(drive)), observe, monitor, events, blocks."""
        s = self.system
        L = s.layout
        n, nb, dim, nz = L.n, self.nb, self.dim, self.nz
        nn = L.n_nodes
        bar = s.bar
        n_obs, n_margins = len(bar.observe_names), len(bar.bound_names)
        n_mon = n_margins + self.nsw
        m = bar.block_size
        sizes = [n, n, 3, nb * self.nsw, bar.n_params]
        names = ["y", "yd", "drive", "mode", "p"]

        def residual(i, o):
            (G, R) = self.load("residual", i)
            o[0][:L.n_x] = self.equilibrium(G[:nb * dim], i["y"], i["drive"])
            o[0][L.n_x:] = R[:nb * nz]

        assemble = s._assemble.tocsr()

        def jacobian(i, o):
            (B,) = self.load("blocks", i)
            data = assemble @ B[:nb * m]
            o[0][:] = self.matrix_rows(data, i["drive"], s.pattern_rows, s.pattern_cols)

        def drive(i, o):
            (dG, dR) = self.load("drive", i)
            du = np.concatenate([self.A_force @ dG[:nb * dim], dR[:nb * nz]])
            dF, dc = np.zeros(n), np.zeros(n)
            if s.force_control:
                (G, _) = self.load("residual", i)
                y, d, u = i["y"], i["drive"], L.u_index
                c = d[2]
                res_u = (self.A_force @ G[:nb * dim])[u]
                du[u] = c * (s.sign * du[u]) + (1 - c) * -1
                dF[u] = -c
                dc[u] = (s.sign * res_u - d[1]) - (y[u] - d[0])
            o[0][:] = np.concatenate([du, dF, dc])

        def observe(i, o):
            (G, _) = self.load("residual", i)
            (obs,) = self.load("observe", i)
            x = self.positions(i["y"], i["drive"])
            out = o[0]
            out[0] = self.reaction(G[:nb * dim], DRIVEN)
            out[1] = self.reaction(G[:nb * dim], FIXED)
            out[2:2 + nn * dim] = x
            out[2 + nn * dim:] = obs[:nb * n_obs]

        def monitor(i, o):
            (mon,) = self.load("monitor", i)
            o[0][:] = mon[:nb * n_mon]

        def events(i, o):
            (G, _) = self.load("residual", i)
            (mon,) = self.load("monitor", i)
            per = mon[:nb * n_mon].reshape(nb, n_mon)
            out = o[0]
            out[0] = per[:, :n_margins].min() if nb and n_margins else 1.0
            out[1] = self.reaction(G[:nb * dim], DRIVEN)
            out[2:] = per[:, n_margins:].ravel()

        def blocks(i, o):
            (B,) = self.load("blocks", i)
            o[0][:] = B[:nb * m]

        made = {"residual": Evaluator(names, sizes, [n], residual),
                "jacobian": Evaluator(names + ["cj"], sizes + [1], [s.nnz], jacobian),
                "residual_drive": Evaluator(names, sizes, [3 * n], drive),
                "observe": Evaluator(names, sizes, [2 + nn * dim + nb * n_obs], observe),
                "monitor": Evaluator(names, sizes, [nb * n_mon], monitor),
                "events": Evaluator(names, sizes, [2 + nb * self.nsw], events),
                "blocks": Evaluator(names + ["cj"], sizes + [1], [nb * m], blocks)}
        # the residual, IDA's most frequent call, in one C call where it builds (the
        # same bits; ``checked()`` for the callback: daetissue.dae.compiled_residual)
        compiled_residual(self, made["residual"])
        return made


class AssembledCondensedSolver(CondensedSolver):
    """:class:`~daetissue.dae.condensation.CondensedSolver` whose per-bar condensed
    blocks come from the slot kernels and whose positions-only matrix is assembled by
    scipy (no graph over the bars): the same setup and solve."""

    def __init__(self, system):
        s = self.system = system
        nz, dim = s.nz, s.dim
        stride = dim * dim + dim * nz + nz * (dim + nz)
        self.condensation = con = Condensation(s, stride)
        assembly = s.assembly
        assembler = con.assembler.tocsr()
        nb = s.nb

        def condensed(i, o):
            (out,) = assembly.load("condensed", i)
            per = out[:nb * stride]
            o[0][:] = assembly.matrix_rows(assembler @ per, i["drive"], con.rows,
                                           con.cols)
            o[1].reshape(nb, stride - dim * dim)[:] = per.reshape(nb, stride)[:, dim * dim:]

        self.bound = Evaluator(["y", "yd", "drive", "mode", "p", "cj"],
                               [s.n, s.n, 3, nb * s.nsw, s.bar.n_params, 1],
                               [len(con.rows), nb * (stride - dim * dim)], condensed)
        self.bound.set(p=s.params)
        self.stride = stride
        self._prepare()

    def condensed(self, y, yd, drive, cj):
        """Kc's CSC data and every bar's blocks [Gz, W] (nb, stride - dim^2) from the
        slot kernels and scipy's assembly (the graph solver's :meth:`condensed`)."""
        s = self.system
        data, blocks = self.bound(y=y, yd=yd, drive=drive, mode=s.modes, cj=cj)
        return data, blocks.reshape(s.nb, self.stride - s.dim * s.dim)
