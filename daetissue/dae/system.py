"""The scene's DAE F(t, y, ydot) = 0 as one CasADi graph over all bars (model.md 3).

Everything is evaluated for all bars at once: the positions of every bar's ends are
gathered from ``y`` and the drive (daetissue.dae.drive), the per-bar kernels of the law
(daetissue.model.kernels) are mapped over the bars, and the results are scattered into
the residual and into the CSC data of the iteration matrix dF/dy + cj dF/dydot through
constant sparse matrices (daetissue.dae.assembly) computed once from the unknowns'
layout (daetissue.dae.layout).

Every whole-system function here takes the same named inputs:

``y``, ``yd``  the unknowns and their rates (daetissue.dae.layout)
``drive``      [u_applied, F_target, c_force] (daetissue.dae.drive)
``mode``       the porosity-switch mode of every bar (+1, -1, or 0 = by the sign of s)
``p``          the law's parameter values
``cj``         IDA's coefficient of dF/dydot (matrix functions only)

and is evaluated through a :class:`~daetissue.model.codegen.BufferedFunction` whose
``mode`` and ``p`` inputs the System keeps filled.
"""

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..model.codegen import CHUNK, BufferedFunction, mapped
from ..model.kernels import bar_functions
from .assembled import AssembledCondensedSolver, Assembly, Evaluator, drive_kernel
from .assembly import csc_assembler, dm
from .condensation import CondensedSolver
from .drive import SIZE, SegmentDrive
from .layout import DRIVEN, FIXED, Layout

INPUTS = ("y", "yd", "drive", "mode", "p")
BATCH = 64                  # states per call of evaluate_many, at least ...
BATCH_VALUES = 8192         # ... and up to this many unknowns' worth of states per call
MAX_BATCH = 1024            # (a one-bar run's 10,041 outputs: 10 calls instead of 157)
# from this many bars on a System is assembled (daetissue.dae.assembled) by default:
# the same compiled kernels and the same residual to the bit, without the CasADi graph
# over all bars, whose construction (the gathers' and scatters' constant matrices, six
# maps, their buffers) was 0.91 s of CPU against 0.14 s at 29,403 bars (24 Dec,
# docs/performance.md; python studies/scale.py --parts levers --levers assembled);
# since its kernels run in one C loop (codegen.ChunkLoop) the whole run takes 0.85x /
# 0.93x / 0.81x the graph's CPU at 1,121 / 2,611 / 7,301 bars (20 x 20, 30 x 30,
# 50 x 50; the same force to the bit; --parts candidates --candidates assembled1k)
ASSEMBLED_FROM = 1000


def cached_bar_functions(law, dim):
    """:func:`~daetissue.model.kernels.bar_functions` of ``law``, built once per law
    object and dimension (a System rebuilt for another list of bars reuses them)."""
    key = (id(law), dim)
    hit = _BARS.get(key)
    if hit is None or hit[0] is not law:
        if len(_BARS) >= MAX_CACHED_LAWS:
            _BARS.pop(next(iter(_BARS)))
        hit = _BARS[key] = (law, bar_functions(law, dim))
    return hit[1]


_BARS = {}
MAX_CACHED_LAWS = 16


def expanded(fn):
    """``fn`` as a scalar (SX) graph, or ``fn`` itself where CasADi cannot expand it.

    Below CHUNK bars (where the per-bar maps are not compiled C) the MX virtual
    machine's cost per node dominates an evaluation; expanded, one costs 0.04-0.87x as
    much (the residual, the sensitivities' residual and d(force)/dp of the Fig. 4.7 bar
    and of 2 x 2 to 7 x 7 grids), for at most ~8 ms of expansion
    (``python studies/callback_floor.py --expand``, docs/performance.md).  A graph
    CasADi cannot expand (a linear solver's node, say) raises, and is kept."""
    try:
        return fn.expand()
    except RuntimeError:
        return fn


class System:
    """The CasADi graph and bound evaluators of one scene's DAE.

    Parameters
    ----------
    scene : daetissue.scene.Scene
        The validated scene.
    force_control : bool, optional
        Model the driven boundary as an unknown (default: if a phase controls force).
    layout : daetissue.dae.layout.Layout, optional
        The unknowns' layout (default: the scene's at t = 0); a rebuilt layout gives
        the system of another list of bars.
    assembled : bool, optional
        Evaluate without a graph over the bars (daetissue.dae.assembled: numpy gathers
        and scipy scatters around per-bar kernels kept per law and capacity, so that a
        rebuild for another list of bars builds index arrays only); default: when the
        scene remodels, or from ASSEMBLED_FROM bars on where all bars share the law's
        parameters.  The graph (``sym``, ``bar_args``, ``function`` ...) is then
        built on first use, for the users that build their own functions on it (the
        theta-scheme, the linear probe).
    """

    def __init__(self, scene, force_control=None, layout=None, assembled=None):
        self.scene, self.law = scene, scene.law
        self.layout = layout if layout is not None else Layout.from_scene(scene,
                                                                          force_control)
        L = self.layout
        self.sign, self.H = scene.boundary.sign, scene.boundary.H
        self.bar = cached_bar_functions(self.law, L.dim)
        self.params = self.law.param_values
        #: per-bar parameters (n_params, bars of the whole tissue), or None: every bar
        #: has the law's values (scene.bar_params: [[law.region]], law.bar_parameters)
        self.bar_params = None if scene.bar_params is None else \
            np.asarray(scene.bar_params, float).T.copy()
        self.modes = np.zeros(L.nb * L.nsw)
        self._evaluators = []
        self._many = {}
        if assembled is None:
            assembled = (getattr(scene, "remodelling", None) is not None
                         or (L.nb >= ASSEMBLED_FROM and self.bar_params is None))
        if assembled and self.bar_params is not None:
            raise ValueError("an assembled System needs the law's parameters shared by "
                             "all bars")
        self.assembled = bool(assembled)
        if self.assembled:
            self._build_assembled()
        else:
            self._build()

    #: built on first use by an assembled System (the graph over the bars)
    GRAPH = frozenset(("sym", "bar_args", "_A_force", "_B"))

    def __getattr__(self, name):
        # only reached when the attribute is missing: an assembled System's graph
        if name in System.GRAPH and self.__dict__.get("assembled"):
            self._build(bind=False)
            return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    # the sizes every caller needs
    n = property(lambda self: self.layout.n)
    n_x = property(lambda self: self.layout.n_x)
    nb = property(lambda self: self.layout.nb)
    nz = property(lambda self: self.layout.nz)
    nsw = property(lambda self: self.layout.nsw)
    dim = property(lambda self: self.layout.dim)
    force_control = property(lambda self: self.layout.force_control)

    def drive_of(self, segment):
        """The :class:`~daetissue.dae.drive.SegmentDrive` of a protocol segment."""
        return SegmentDrive(segment, self.sign, self.H, self.layout.u_index)

    def _build_assembled(self):
        """The evaluators of daetissue.dae.assembled: the pattern and scatter maps of
        this layout, the kernels of its capacity (kept across rebuilds)."""
        L = self.layout
        self.broadcast = [6]
        self.A_force = L.equilibrium_scatter()
        m = self.bar.block_size
        triplets = L.block_triplets(m, self.block_offsets(), self.bar.block_mask)
        self.pattern_rows, self.pattern_cols, self.indptr, self._assemble = csc_assembler(
            *triplets, L.n, L.nb * m)
        self.nnz = self.pattern_rows.size
        self.assembly = Assembly(self)
        made = self.assembly.evaluators()
        for bound in made.values():
            bound.set(mode=self.modes, p=self.params)
            self._evaluators.append(bound)
        self.residual_eval = self.f_residual = made["residual"]
        self.jacobian_eval = self.f_jacobian = made["jacobian"]
        self.observe_eval = self.f_observe = made["observe"]
        self.monitor_eval = self.f_monitor = made["monitor"]
        self.events_eval = self.f_events = made["events"]
        self.drive_eval = self.f_residual_drive = made["residual_drive"]
        self.__dict__["blocks_eval"] = made["blocks"]

    def block_offsets(self):
        """Where K, Gz, Rx, Rz lie in a bar's block vector (column-major)."""
        dim, nz = self.layout.dim, self.layout.nz
        return {"K": 0, "Gz": dim * dim, "Rx": dim * dim + dim * nz,
                "Rz": dim * dim + 2 * dim * nz}

    def condensed_solver(self):
        """IDA's preconditioner (daetissue.dae.condensation.CondensedSolver) for this
        system; an assembled System's condenses without a graph."""
        return (AssembledCondensedSolver if self.assembled else CondensedSolver)(self)

    # -- the graph -------------------------------------------------------------------
    def _build(self, bind=True):
        """The CasADi graph over the bars; ``bind``: its evaluators become the
        System's (an assembled System builds the graph for other users only)."""
        L = self.layout
        n, nb, nz, nsw = L.n, L.nb, L.nz, L.nsw
        sym = self.sym = {"y": ca.MX.sym("y", n), "yd": ca.MX.sym("yd", n),
                          "drive": ca.MX.sym("drive", SIZE),
                          "mode": ca.MX.sym("mode", nb * nsw),
                          "p": ca.MX.sym("p", self.bar.n_params), "cj": ca.MX.sym("cj")}
        y, yd, drive = sym["y"], sym["yd"], sym["drive"]
        x_all, Xi, Xj, Z = self.gather(y, drive)
        Zd = ca.reshape(yd[L.n_x:], nz, nb)
        M = ca.reshape(sym["mode"], nsw, nb)
        #: the per-bar kernels' arguments (xi, xj, L0, z, zd, mode, p) as graphs; with
        #: per-bar parameters p is a constant matrix (one column per bar), otherwise the
        #: symbol ``p`` shared by all bars (``broadcast``: which arguments are shared)
        if self.bar_params is None:
            p_bars, self.broadcast = sym["p"], [6]
        else:
            p_bars, self.broadcast = dm(self.bar_params[:, L.bar_ids]), []
        self.bar_args = [Xi, Xj, dm(L.L0[None, :]), Z, Zd, M, p_bars]

        G, R = mapped(self.bar.residual, nb, self.broadcast)(*self.bar_args)
        self.A_force = L.equilibrium_scatter()
        self._A_force = dm(self.A_force)        # one CasADi copy for every use
        res = ca.vertcat(self.equilibrium(G), ca.vec(R))
        self.f_residual = self.function("residual", [res])
        self.f_residual_drive = self.function("residual_drive",
                                              [self.drive_derivative(G)])

        m = self.bar.block_size
        triplets = L.block_triplets(m, self.block_offsets(), self.bar.block_mask)
        self.pattern_rows, self.pattern_cols, self.indptr, assemble = csc_assembler(
            *triplets, n, nb * m)
        self.nnz = self.pattern_rows.size
        B = mapped(self.bar.blocks, nb, self.broadcast)(*self.bar_args, sym["cj"])
        JJ = self.force_control_matrix(ca.mtimes(dm(assemble), ca.vec(B)), drive,
                                       self.pattern_rows, self.pattern_cols)
        self.f_jacobian = self.function("jacobian", [JJ], with_cj=True)
        self._B = B                     # every bar's raw blocks: f_blocks, when asked for

        obs = mapped(self.bar.observe, nb, self.broadcast)(*self.bar_args)
        force = self.reaction(G, DRIVEN)
        force_fixed = self.reaction(G, FIXED)
        self.f_observe = self.function("observe", [ca.vertcat(force, force_fixed, x_all,
                                                              ca.vec(obs))])
        mon = mapped(self.bar.monitor, nb, self.broadcast)(*self.bar_args)
        n_margins = len(self.bar.bound_names)
        self.f_monitor = self.function("monitor", [ca.vec(mon)])
        # the event functions: the smallest admissibility margin over all bars, the
        # force on the driven side (for phase conditions), every bar's switch function
        smallest = ca.mmin(mon[:n_margins, :]) if nb else ca.MX(1.0)
        self.f_events = self.function("events", [ca.vertcat(smallest, force,
                                                            ca.vec(mon[n_margins:, :]))])
        if not bind:            # an assembled System keeps its own evaluators
            return
        self.residual_eval = self.evaluator(self.f_residual)
        self.jacobian_eval = self.evaluator(self.f_jacobian)
        self.observe_eval = self.evaluator(self.f_observe)
        self.monitor_eval = self.evaluator(self.f_monitor)
        self.events_eval = self.evaluator(self.f_events)
        self.drive_eval = self.evaluator(self.f_residual_drive)

    # built on first use: only the linear probe asks for every bar's raw blocks
    @property
    def f_blocks(self):
        if "f_blocks" not in self.__dict__:
            self.__dict__["f_blocks"] = self.function("blocks", [ca.vec(self._B)],
                                                      with_cj=True)
        return self.__dict__["f_blocks"]

    @property
    def blocks_eval(self):
        if "blocks_eval" not in self.__dict__:
            self.__dict__["blocks_eval"] = self.evaluator(self.f_blocks)
        return self.__dict__["blocks_eval"]

    def drive_derivative(self, G):
        """MX: dF/d(drive), (n x 3) dense, used at restarts.  The applied displacement
        moves the prescribed coordinates by D (layout.D_flat): its column is every bar's
        forward derivative (the kernel's ``forward(1)``, seeded with D at both ends),
        scattered like the residual; the force-control row is differentiated by hand.
        The same per-bar derivatives as differentiating the whole graph, without
        building that graph's Jacobian (0.2 s at 6000 bars, at every rebuild)."""
        L = self.layout
        nb, dim = L.nb, L.dim
        y, drive = self.sym["y"], self.sym["drive"]
        D = L.D_flat
        Di, Dj = (dm(D[c].reshape(nb, dim).T) for c in (L.i_coord, L.j_coord))
        dG, dR = mapped(drive_kernel(self.bar), nb, self.broadcast,
                        compiled=False)(*self.bar_args, Di, Dj)
        dres_x = ca.mtimes(self._A_force, ca.vec(dG))
        du = ca.vertcat(dres_x, ca.vec(dR))
        dF, dc = ca.MX(self.n, 1), ca.MX(self.n, 1)
        if self.force_control:
            u, c = L.u_index, drive[2]
            res_x = ca.mtimes(self._A_force, ca.vec(G))
            row = lambda col, value: ca.vertcat(col[:u], value, col[u + 1:]) if u else \
                ca.vertcat(value, col[1:])
            du = row(du, c * (self.sign * dres_x[u]) + (1 - c) * -1)
            dF = row(dF, -c)
            dc = row(dc, (self.sign * res_x[u] - drive[1]) - (y[u] - drive[0]))
        return ca.densify(ca.horzcat(du, dF, dc))

    def function(self, name, outputs, with_cj=False, extra=()):
        """A CasADi function of this system's named inputs (and ``cj``, and ``extra``
        (name, symbol) pairs) with the given output graphs."""
        names = list(INPUTS) + (["cj"] if with_cj else [])
        args = [self.sym[k] for k in names] + [s for _, s in extra]
        return ca.Function(name, args, outputs, names + [k for k, _ in extra],
                           [f"o{k}" for k in range(len(outputs))])

    def evaluator(self, fn):
        """A BufferedFunction of ``fn`` whose ``mode`` and ``p`` follow this system."""
        if self.nb < CHUNK:        # below the compiled kernels' size (codegen.mapped)
            fn = expanded(fn)
        bound = BufferedFunction(fn)
        bound.set(mode=self.modes, p=self.params)
        self._evaluators.append(bound)
        return bound

    def gather(self, y, drive):
        """MX: all node coordinates, both ends of every bar (dim x nb), and the states
        (nz x nb) for unknowns y and drive [u_applied, F_target, c_force]."""
        L = self.layout
        x_all = (dm(L.X_flat) + dm(L.D_flat) * drive[0] + ca.mtimes(dm(L.S), y))
        Xi = ca.reshape(x_all[L.i_coord.tolist()], L.dim, L.nb)
        Xj = ca.reshape(x_all[L.j_coord.tolist()], L.dim, L.nb)
        Z = dm(L.z_rest_active.T) + ca.reshape(y[L.n_x:], L.nz, L.nb)
        return x_all, Xi, Xj, Z

    def equilibrium(self, G, y=None, drive=None):
        """MX: the equilibrium rows (4.12) from the bars' end forces G (dim x nb)."""
        return self.force_control_row(ca.mtimes(self._A_force, ca.vec(G)),
                                      self.sym["y"] if y is None else y,
                                      self.sym["drive"] if drive is None else drive)

    def reaction(self, G, which=DRIVEN):
        """MX: the total force along the stretch direction on the nodes of kind
        ``which`` (DRIVEN or FIXED), positive in traction."""
        return self.sign * ca.mtimes(dm(self.layout.boundary_scatter(which)), ca.vec(G))

    def force_control_row(self, res_x, y, drive):
        """MX: under force control, the driven boundary's row becomes
        c (sign sum g - F) + (1 - c)(u - u_applied): force balance in force-controlled
        phases, the prescribed displacement in strain-controlled ones."""
        if not self.force_control:
            return res_x
        u, c = self.layout.u_index, drive[2]
        row = c * (self.sign * res_x[u] - drive[1]) + (1 - c) * (y[u] - drive[0])
        return ca.vertcat(res_x[:u], row) if u else row     # [:0] of an MX is 1 x 0

    def force_control_matrix(self, data, drive, rows, cols):
        """MX: the same row change applied to the CSC data of a matrix."""
        if not self.force_control:
            return data
        u, c = self.layout.u_index, drive[2]
        in_row = (rows == u).astype(float)
        uu = ((rows == u) & (cols == u)).astype(float)
        return data * (1 + (c * self.sign - 1) * dm(in_row)) + (1 - c) * dm(uu)

    def parameters_of(self, bars):
        """The law's parameters of the given bars (ids of the whole tissue), shape
        (n_params, len(bars))."""
        bars = np.asarray(bars, np.int64)
        if self.bar_params is None:
            return np.repeat(self.params[:, None], bars.size, axis=1)
        return self.bar_params[:, bars]

    def set_modes(self, modes):
        """Fix the porosity-switch mode of every bar (+1, -1, or 0 = by sign of s)."""
        self.modes[:] = modes
        for bound in self._evaluators:
            bound.input("mode")[:] = self.modes

    # -- matrices --------------------------------------------------------------------
    def sparsity(self):
        """The iteration matrix pattern as a scipy CSC matrix of ones (int32 indices)."""
        return sp.csc_matrix((np.ones(self.nnz), self.pattern_rows, self.indptr),
                             shape=(self.n, self.n))

    def matrix(self, data):
        """A scipy CSC matrix with this system's pattern and the given data."""
        return sp.csc_matrix((data, self.pattern_rows, self.indptr), shape=(self.n, self.n))

    # -- evaluation helpers (not on the hot path) ------------------------------------
    @staticmethod
    def evaluate(bound, y, yd, drive, **extra):
        """A copy of the first output of ``bound`` at (y, ydot, drive, extra)."""
        return bound(y=y, yd=yd, drive=drive, **extra)[0].copy()

    def residual(self, y, yd, drive):
        """F(t, y, ydot) for the drive at t."""
        return self.evaluate(self.residual_eval, y, yd, drive)

    def jacobian(self, y, yd, drive, cj):
        """The iteration matrix dF/dy + cj dF/dydot as a scipy CSC matrix."""
        return self.matrix(self.evaluate(self.jacobian_eval, y, yd, drive, cj=cj))

    def drive_jacobian(self, y, yd, drive):
        """dF/d(drive), shape (n, 3)."""
        return self.evaluate(self.drive_eval, y, yd, drive).reshape(SIZE, self.n).T

    def blocks(self, y, yd, drive, cj):
        """Every bar's local blocks (K, Gz, Rx, Rz at cj) as arrays (nb, ., .)."""
        out = self.evaluate(self.blocks_eval, y, yd, drive, cj=cj)
        d, nz, nb = self.dim, self.nz, self.nb
        v = out.reshape(nb, self.bar.block_size)
        col = lambda a, rows, cols: a.reshape(nb, cols, rows).transpose(0, 2, 1)
        K = col(v[:, :d * d], d, d)
        Gz = col(v[:, d * d:d * d + d * nz], d, nz)
        Rx = col(v[:, d * d + d * nz:d * d + 2 * d * nz], nz, d)
        Rz = col(v[:, d * d + 2 * d * nz:], nz, nz)
        return K, Gz, Rx, Rz

    @property
    def batch(self):
        """States per mapped call of :meth:`evaluate_many`: BATCH, more for small
        systems (BATCH_VALUES unknowns' worth, at most MAX_BATCH)."""
        return int(min(MAX_BATCH, max(BATCH, BATCH_VALUES // max(self.n, 1))))

    def evaluate_many(self, fn, Y, YD, drives, batch=None):
        """Rows fn(y_k, yd_k, drive_k) of a whole-system function (f_observe,
        f_events, ...) for many states (rows of Y, YD, drives), by one CasADi map over
        ``batch`` states per call (default :attr:`batch`; the last call padded with the
        last state)."""
        if isinstance(fn, Evaluator):          # an assembled System's: state by state
            out = np.empty((len(Y), fn.outputs[0].size))
            for k in range(len(Y)):
                out[k] = fn(y=Y[k], yd=YD[k], drive=drives[k])[0]
            return out
        if batch is None:       # a power of two from BATCH: a few states are not padded
            batch = min(self.batch, max(BATCH, 1 << (len(Y) - 1).bit_length()))  # to 1024
        bound = self._many.get((fn.name(), batch))
        if bound is None:
            one = expanded(fn) if self.nb < CHUNK else fn    # as evaluator() does
            bound = BufferedFunction(one.map(f"{fn.name()}_many", "serial", batch,
                                             [3, 4], []))
            bound.set(p=self.params)
            self._many[fn.name(), batch] = bound
        bound.input("mode")[:] = self.modes
        y_in, yd_in, drive_in = bound.input("y"), bound.input("yd"), bound.input("drive")
        k = len(Y)
        out = np.empty((k, fn.nnz_out(0)))
        for i in range(0, k, batch):
            m = min(batch, k - i)
            pad = np.r_[np.arange(i, i + m), np.full(batch - m, i + m - 1)]
            y_in[:] = Y[pad].ravel()
            yd_in[:] = YD[pad].ravel()
            drive_in[:] = drives[pad].ravel()
            out[i:i + m] = bound()[0].reshape(batch, -1)[:m]
        return out

    def observe(self, y, yd, drive):
        """force, force on the fixed side, node positions, per-bar observables."""
        out = self.evaluate(self.observe_eval, y, yd, drive)
        nn, dim, nb = self.layout.n_nodes, self.dim, self.nb
        x = out[2:2 + nn * dim].reshape(nn, dim)
        per_bar = out[2 + nn * dim:].reshape(nb, len(self.bar.observe_names))
        return out[0], out[1], x, per_bar

    def monitor(self, y, yd, drive):
        """Per-bar [l/L0, bounds..., switch functions...], shape (nb, k)."""
        return self.evaluate(self.monitor_eval, y, yd, drive).reshape(self.nb, -1)

    def margins(self, y, yd, drive):
        """Per-bar admissibility margins (the monitor without the switch functions)."""
        return self.monitor(y, yd, drive)[:, :len(self.bar.bound_names)]

    def switches(self, y, yd, drive):
        """Every bar's switch functions s_b, flat (bar-major)."""
        return self.monitor(y, yd, drive)[:, len(self.bar.bound_names):].ravel()
