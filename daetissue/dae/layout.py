"""Where every unknown of the DAE lives (model.md section 3).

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

A :class:`Layout` is built from plain arrays (reference positions, a list of bars, the
node kinds), so that it can be rebuilt mid-run for another list of bars
(:meth:`Layout.rebuilt`); :meth:`Layout.from_scene` builds the one of a scene at t = 0.
"""

import numpy as np
import scipy.sparse as sp

from ..model.kernels import bar_functions

FREE, FIXED, DRIVEN = 0, 1, 2
#: a free node that the remodelling rule left without any bar (the r/R filter removed
#: every triangle it belonged to): no force acts on it, so it has no equation; it is
#: held where it was, not an unknown, until a bar reaches it again
DETACHED = 3
REST_TOLERANCE = 1e-12      # a start state whose rate residual is below this is at rest


class Layout:
    """Index maps of the unknowns and of every bar's ends.

    Parameters
    ----------
    X : (nodes, dim) array
        Node positions of the start (reference or prestressed), length units.
    bars : (bars, 2) int array
        Node ids of every bar of the tissue.
    node_kind : (nodes,) int array
        FREE, FIXED, DRIVEN or DETACHED.
    law : daetissue.model.laws.Law
        The bars' law (its states and switch functions).
    L0 : (bars,) array
        Stress-free lengths.
    z_rest : (bars, nz) array
        Every bar's start states (the rest values the unknowns z are measured from).
    force_control : bool
        The driven boundary is one extra unknown ``u`` along ``axis``.
    axis : int
        The stretch direction.
    active : (bars,) bool array, optional
        Which bars carry states and equations (default: all but those whose ends are
        prescribed and move together).
    """

    def __init__(self, X, bars, node_kind, law, L0, z_rest, force_control, axis,
                 active=None):
        X = np.asarray(X, float)
        bars = np.asarray(bars, np.int64).reshape(-1, 2)
        self.n_nodes, self.dim = nn, dim = X.shape
        self.law = law
        self.force_control = bool(force_control)
        self.axis = axis
        self.node_kind = kind = np.asarray(node_kind)
        self.bars_all = bars
        self.n_bars_total = len(bars)
        self.L0_all = np.asarray(L0, float)
        self.z_rest = np.asarray(z_rest, float).reshape(len(bars), len(law.states))
        if active is None:
            ki, kj = kind[bars[:, 0]], kind[bars[:, 1]]
            active = ~((ki == kj) & (ki != FREE))
        self.bar_ids = np.flatnonzero(active)           # bars that are in the system
        self.ends = ends = bars[self.bar_ids]
        self.nb = nb = len(self.bar_ids)
        self.nz = nz = len(law.states)
        self.nsw = law.n_switch
        self.L0 = self.L0_all[self.bar_ids]
        self.z_rest_active = self.z_rest[self.bar_ids]           # (nb, nz)

        free = np.flatnonzero(kind == FREE)
        dof = -np.ones((nn, dim), dtype=np.int64)
        dof[free] = np.arange(free.size * dim).reshape(free.size, dim)
        self.n_free = free.size * dim
        self.u_index = None
        if force_control:
            self.u_index = self.n_free
            dof[kind == DRIVEN, axis] = self.u_index
        self.dof = dof
        self.n_x = self.n_free + (1 if force_control else 0)
        self.n = self.n_x + nb * nz

        # prescribed displacement per unit of u_applied (strain control only)
        D = np.zeros((nn, dim))
        if not force_control:
            D[kind == DRIVEN, axis] = 1.0
        self.X_flat = X.ravel().copy()
        self.D_flat = D.ravel()
        rows, cols = np.nonzero(dof >= 0)
        self.S = sp.csc_matrix((np.ones(rows.size), (rows * dim + cols, dof[rows, cols])),
                               shape=(nn * dim, self.n))
        self.gi, self.gj = dof[ends[:, 0]], dof[ends[:, 1]]       # (nb, dim) unknown ids
        ar = np.arange(dim)
        self.i_coord = (ends[:, 0, None] * dim + ar).ravel()      # gather indices
        self.j_coord = (ends[:, 1, None] * dim + ar).ravel()

    @classmethod
    def from_scene(cls, scene, force_control=None):
        """The layout of ``scene`` at its start (the reference state, or the prestressed
        state of ``scene.initial``)."""
        g, b, law = scene.geometry, scene.boundary, scene.law
        if force_control is None:
            force_control = "force" in scene.protocol.controls
        kind = np.full(g.n_nodes, FREE)
        kind[b.fixed] = FIXED
        kind[b.driven] = DRIVEN
        start = scene.initial
        X = g.X if start is None else start["x"]
        L0 = g.rest_lengths
        z = (law.initial_state(L0) if start is None else
             np.column_stack([start[name] for name in law.states])
             if law.states else np.zeros((g.n_bars, 0)))
        ki, kj = kind[g.bars[:, 0]], kind[g.bars[:, 1]]
        rigid = (ki == kj) & (ki != FREE)
        if start is not None:
            params = None if scene.bar_params is None else np.asarray(scene.bar_params).T
            rigid &= at_rest(law, X, g.bars, L0, z, params)
        return cls(X, g.bars, kind, law, L0, z, force_control, b.axis, active=~rigid)

    def rebuilt(self, X, bars, L0, z_rest, node_kind=None):
        """The layout of the same nodes with another list of bars (remodelling): start
        positions ``X``, every bar's stress-free length and start states, and the
        nodes' kinds (default: these; DETACHED for free nodes without a bar)."""
        return type(self)(X, bars, self.node_kind if node_kind is None else node_kind,
                          self.law, L0, z_rest, self.force_control, self.axis)

    def rows_of(self, bars):
        """For each bar (i, j) of ``bars``, its row in ``bars_all`` with the same node
        order, or -1: vectorised through the keys i n + j."""
        bars = np.asarray(bars, np.int64).reshape(-1, 2)
        key = self.bars_all[:, 0] * self.n_nodes + self.bars_all[:, 1]
        wanted = bars[:, 0] * self.n_nodes + bars[:, 1]
        if not len(key):
            return np.full(len(wanted), -1, np.int64)
        order = np.argsort(key, kind="stable")
        at = np.minimum(np.searchsorted(key[order], wanted), len(key) - 1)
        return np.where(key[order][at] == wanted, order[at], -1).astype(np.int64)

    def passive_bars(self):
        """The bars outside the system (ends prescribed and moving together), sorted."""
        passive = np.ones(self.n_bars_total, bool)
        passive[self.bar_ids] = False
        return np.flatnonzero(passive)

    # -- maps ----------------------------------------------------------------------
    def force_scatter(self, target_rows, n_rows):
        """Sparse matrix summing each bar's end force g (+ at j, - at i) into rows;
        ``target_rows(nodes)`` gives the row of each node coordinate (-1: none)."""
        nb, dim = self.nb, self.dim
        src = np.arange(nb * dim).reshape(nb, dim)
        r_i, r_j = target_rows(self.ends[:, 0]), target_rows(self.ends[:, 1])
        rows = np.concatenate([r_j.ravel(), r_i.ravel()])
        cols = np.concatenate([src.ravel(), src.ravel()])
        vals = np.concatenate([np.ones(nb * dim), -np.ones(nb * dim)])
        keep = rows >= 0
        return sp.csc_matrix((vals[keep], (rows[keep], cols[keep])), shape=(n_rows, nb * dim))

    def equilibrium_scatter(self):
        """force_scatter into the equilibrium rows of the unknowns (n_x rows)."""
        return self.force_scatter(lambda nodes: self.dof[nodes], self.n_x)

    def boundary_scatter(self, which):
        """force_scatter into one row: the stretch-direction forces on the nodes of
        kind ``which`` (DRIVEN or FIXED)."""
        return self.force_scatter(lambda nodes: np.where(
            (self.node_kind[nodes] == which)[:, None]
            & (np.arange(self.dim) == self.axis)[None, :], 0, -1), 1)

    def block_triplets(self, stride, offsets, mask=None):
        """Where the entries of every bar's local blocks go in the global matrix.

        Each bar's kernel output is a vector of length ``stride``; ``offsets`` gives
        the position of the blocks ``K`` (dim x dim), ``Gz`` (dim x nz), ``Rx``
        (nz x dim), ``Rz`` (nz x nz) in it (column-major; omit a block to leave it out).
        Returns (row, col, source index, sign) arrays; ``mask`` drops block entries that
        are structurally zero.
        """
        nb, dim, nz = self.nb, self.dim, self.nz
        zid = self.n_x + np.arange(nb)[None, :] * nz + np.arange(nz)[:, None]   # (nz, nb)
        # every bar's unknowns by slot: its j end's coordinates, its i end's, its
        # states; the blocks' entries are a template of (row slot, column slot, local
        # index, sign), masked once, gathered over the bars entry by entry -- a few
        # whole-array operations instead of some for each block.  The bars are sorted
        # by (i, j): an entry whose column is an i coordinate or a state, gathered in
        # that order, has its keys (column n + row) in ascending order, and one whose
        # column is a j coordinate has them so with the bars stably sorted by j, so
        # that csc_assembler's stable sort merges a few runs (at 2000 cells 0.5x the
        # time of the triplets and of that sort; the order of the triplets is not
        # csc_assembler's business: its pattern and map are the same, bit for bit)
        by_j = np.argsort(self.ends[:, 1], kind="stable")
        unknowns = np.concatenate([self.gj.T, self.gi.T, zid])        # (2 dim + nz, nb)
        J, I, Z = np.arange(dim), dim + np.arange(dim), 2 * dim + np.arange(nz)
        a, c = np.arange(dim), np.arange(nz)
        ends = ((J, 1), (I, -1))          # dg_i/d. = -dg_j/d. ;  d./dx_i = -d./dx_j
        blocks = []                       # (row slots, column slots, local, sign)
        if "K" in offsets:
            local = offsets["K"] + a[:, None] + dim * a[None, :]
            blocks += [(R, C, local, sr * sc) for R, sr in ends for C, sc in ends]
        if "Gz" in offsets:
            local = offsets["Gz"] + a[:, None] + dim * c[None, :]
            blocks += [(R, Z, local, sr) for R, sr in ends]
        if "Rx" in offsets:
            local = offsets["Rx"] + c[:, None] + nz * a[None, :]
            blocks += [(Z, C, local, sc) for C, sc in ends]
        if "Rz" in offsets:
            blocks.append((Z, Z, offsets["Rz"] + c[:, None] + nz * c[None, :], 1))
        template = [np.concatenate(v) for v in zip(*(
            (*(np.broadcast_to(x, local.shape).ravel() for x in (R[:, None], C[None, :],
                                                                 local, sign)),)
            for R, C, local, sign in blocks))] if blocks else [np.zeros(0, np.int64)] * 4
        if mask is not None:
            kept = mask[template[2]]
            template = [v[kept] for v in template]
        out = []
        for order, of_j in ((np.arange(nb), False), (by_j, True)):
            slot_r, slot_c, local, sign = (v[(template[1] < dim) == of_j] for v in template)
            rows, cols = unknowns[slot_r][:, order], unknowns[slot_c][:, order]
            keep = (rows >= 0) & (cols >= 0)                           # (entries, nb)
            src = local[:, None] + order[None, :] * stride
            out.append((rows[keep], cols[keep], src[keep],
                        np.broadcast_to(sign[:, None], keep.shape)[keep].astype(np.int64)))
        return tuple(np.concatenate(v) for v in zip(*out))

    def relative_motion(self, dx):
        """dx_j - dx_i of every bar's ends, (dim, nb), for position increments dx
        (prescribed coordinates do not move)."""
        ext = np.append(dx, 0.0)                      # index -1: a prescribed coordinate
        return (ext[self.gj] - ext[self.gi]).T

    # -- states ---------------------------------------------------------------------
    def initial_y(self):
        """y at the start: no displacement, every bar at its start state."""
        return np.zeros(self.n)

    def states_of(self, y):
        """The states of the bars in the system, (nb, nz), from y."""
        return self.z_rest_active + y[self.n_x:].reshape(self.nb, self.nz)

    def describe_row(self, row):
        """Which bar or node a residual row belongs to, in words."""
        if row < self.n_free:
            node = int(np.argmax((self.dof == row).any(axis=1)))
            return f"node {node} ({'xyz'[row % self.dim]} equilibrium)"
        if row < self.n_x:
            return "the driven boundary's force balance"
        k = (row - self.n_x) // self.nz
        state = self.law.states[(row - self.n_x) % self.nz]
        bar = self.bar_ids[k]
        i, j = self.bars_all[bar]
        return f"bar {bar} (nodes {i}-{j}), state {state}"


def at_rest(law, X, bars, L0, z, params=None):
    """Which bars' start states ``z`` do not evolve at their start length (their rate
    residual with zero rates vanishes); ``params`` (n_params, bars) per bar, or the
    law's values."""
    if not law.states:
        return np.ones(len(bars), bool)
    f = bar_functions(law, X.shape[1]).residual
    n = len(bars)
    _, r = f.map(n)(X[bars[:, 0]].T, X[bars[:, 1]].T, np.asarray(L0, float)[None, :],
                    z.T, np.zeros((len(law.states), n)), np.zeros((law.n_switch, n)),
                    np.repeat(law.param_values[:, None], n, 1) if params is None else params)
    return np.all(np.abs(np.array(r)) <= REST_TOLERANCE * (1 + np.abs(z.T)), axis=0)
