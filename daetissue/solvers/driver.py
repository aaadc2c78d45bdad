"""The one protocol driver: phases, breakpoints, conditions, outputs, restarts.

The protocol runs phase by phase (daetissue.scene.protocol); each phase is one smooth
segment whose end is a breakpoint.  At every segment start the driver re-solves the
equilibrium and the consistent rates (daetissue.dae.consistent) and hands the segment
to the integrator (the contract in daetissue.solvers.base), which never steps across
its end.  A phase that ends on a condition (force below a threshold, ...) ends where
the integrator locates the condition; outputs after it belong to the next phase.

With remodelling (``scene.remodelling``; thesis 2.2 and 3.3.2) the integrator also
stops where the bars of the rule may have changed; :class:`Remodeller` then derives the
rule's bars at that instant (cascades and simultaneous changes at once), rebuilds the
layout and the System when they changed, re-equilibrates the positions and the driver
continues the same segment with its remaining outputs and its resolved condition.
"""

from dataclasses import asdict
import gc
import time

import numpy as np

from ..dae.consistent import at_segment_start, equilibrate, equilibrium
from ..dae.diagnosis import domain_exit
from ..dae.layout import DETACHED, FREE
from ..errors import SolverError
from ..scene import protocol
from .base import Condition, ProtocolError, Running, measure

SEGMENT_END_SLACK = 1e-14   # an output within this relative distance of a segment's end
                            # belongs to it (outputs are typed, ends are computed)
CASCADE_LIMIT = 20          # rebuilds at one instant before the rule is said not to settle
COST_PARTS = ("triangulate", "rebuild_system", "new_solver", "equilibrate")
NUDGE = 1e-7                # at a stop the rule is taken at the positions moved this far
                            # (x mean bar length) along their rates: at a root of an
                            # in-circle test the four centres are cocircular to rounding,
                            # and Qhull may still return the old diagonal there


def run_protocol(system, recorder, integrator, resume=None):
    """Run the scene's protocol with ``integrator``; returns the integrator's stats.

    ``resume`` = (context, t, y): continue from a checkpoint -- the phase described by
    ``context`` (as :func:`context_of` wrote it) from the state y at time t.  Raises
    SolverError when the run cannot go on; everything recorded so far stays in
    ``recorder``.  ``integrator.finish()`` is called whatever happens.
    """
    if remodelling_of(system.scene) is not None:
        integrator.remodeller = Remodeller(system, recorder, integrator)
    try:
        _phases(system, recorder, integrator, resume)
    finally:
        integrator.finish()
    return integrator.stats


def remodelling_of(scene):
    """The scene's ``[remodelling]`` (boundary, transfer, tol), or None (off)."""
    return getattr(scene, "remodelling", None)


class Remodeller:
    """The connectivity that follows the tissue (thesis 2.2, 3.3.2): the topology in
    force, the rebuild at a change, the count of what changed.

    The rule (daetissue.dae.topology): the bars are the edges of the r/R-filtered
    Delaunay triangulation of the current node positions.  New bars take the reference
    stress-free length |X_j - X_i| and states transferred from the nodal tensors
    (3.26)-(3.28) (daetissue.dae.transfer); kept bars keep their L0 and states exactly.
    """

    # a full collection of Python's cyclic garbage after this many rebuilds: a
    # retired System is in reference cycles (its evaluators hold it) and only the
    # cyclic collector frees it, with its native memory, when the allocations of the
    # run happen to trigger a full collection -- at 2000 cells to t = 1 s, 30 Systems
    # were alive at once (RSS 94 -> 443 MB; 20 and 329 MB with the recorder's lists
    # of tuples of before, whose allocations triggered more collections).  Every 16
    # rebuilds: at most 13 alive, RSS 94 -> 275 MB, 36 ms a collection (2.3 ms a
    # rebuild); every rebuild: 5 alive, 201 MB, 31 ms each
    COLLECT_EVERY = 16

    def __init__(self, system, recorder, integrator):
        from ..dae.topology import initial_topology

        table = remodelling_of(system.scene)
        self.boundary, self.transfer_kind, self.tol = (
            (table.boundary, table.transfer, table.tol) if hasattr(table, "tol")
            else tuple(table))
        self.recorder, self.integrator = recorder, integrator
        self.topology = initial_topology(system.scene.geometry, self.tol, self.boundary)
        self.stats = integrator.stats
        self.stats.update(topology_changes=0, bars_removed=0, bars_added=0,
                          topology_stops=0, topology_unsettled=0, nodes_detached=0,
                          # stops that held a change rather than undo it, stops whose
                          # changes were withdrawn (at_stop)
                          topology_holding=0, topology_withdrawn=0)
        # seconds spent in each part of a change (studies/remodelling.py): wall time
        # and this process's CPU time
        self.cost = dict.fromkeys(COST_PARTS, 0.0)
        self.cost_cpu = dict.fromkeys(COST_PARTS, 0.0)
        self._clock = {}
        self.factor = None      # the factor of the last rebuilt system's stiffness
        self.rebuilds = 0       # rebuilds told (COLLECT_EVERY)

    @staticmethod
    def positions(system, y, drive_vector):
        """Node positions (nodes, dim) from the unknowns and the drive vector."""
        L = system.layout
        return (L.X_flat + L.D_flat * drive_vector[0] + L.S @ y).reshape(L.n_nodes, L.dim)

    def _start(self, part):
        self._clock[part] = (time.perf_counter(), time.process_time())

    def _stop(self, part):
        wall, cpu = self._clock.pop(part)
        self.cost[part] += time.perf_counter() - wall
        self.cost_cpu[part] += time.process_time() - cpu

    def _triangulate(self, x, hold=None, hold_filter=None):
        from ..dae.topology import triangulate

        self._start("triangulate")
        top = triangulate(x, self.tol, self.boundary, previous=self.topology, hold=hold,
                          hold_filter=hold_filter)
        self._stop("triangulate")
        return top

    def _stands(self, x):
        """Whether the topology in force is the rule's answer at x, from its roots
        (daetissue.dae.topology.stands; timed as triangulation)."""
        from ..dae.topology import stands

        self._start("triangulate")
        answer = stands(self.topology, x)
        self._stop("triangulate")
        return answer

    def changed(self, system, t, y, drive):
        """Whether the rule's bars at (t, y) differ from the system's (the staggered
        check of the theta-scheme, after each step)."""
        x = self.positions(system, y, drive.at(t))
        # the topology in force is the rule's answer at x, untriangulated (its bars
        # are the system's except after an unsettled stop)
        if same_bars(self.topology.bars, system.layout.bars_all) and self._stands(x):
            return False
        top = self._triangulate(x)
        return not same_bars(top.bars, system.layout.bars_all)

    def just_after(self, system, t, y, yd, drive):
        """Node positions a moment after t: x + dt xdot with dt such that the fastest
        node moves NUDGE mean bar lengths (x itself if nothing moves)."""
        L = system.layout
        x = self.positions(system, y, drive.at(t))
        xdot = (L.D_flat * drive.rate(t)[0] + L.S @ yd).reshape(x.shape)
        speed = np.abs(xdot).max() if xdot.size else 0.0
        if not speed > 0:
            return x
        return x + (NUDGE * float(np.mean(L.L0_all)) / speed) * xdot

    def at_stop(self, system, t, y, yd, drive):
        """The integrator stopped at t where the bars may change: the system and the
        consistent (y, ydot) to continue with (the same system if nothing changed).
        The rule is taken just after t (:meth:`just_after`), then, after each rebuild,
        at the re-equilibrated positions moved as far, until the bars settle
        (cascades).  What the stop changed is not undone at the same stop: an edge it
        made is held (daetissue.dae.topology.HOLD_MARGIN: kept while its quadrilateral
        is within HOLD_MARGIN of cocircular, and the motion decides), and so is a filter
        decision it changed (RATIO_MARGIN).  If the rule cycles even so, the stop's
        changes are withdrawn and what they undid is held instead (:meth:`withdrawn`).
        The recorder and the integrator are told of the rebuilds once the stop's bars
        are decided (:meth:`tell`)."""
        from ..dae.topology import undone

        self.stats["topology_stops"] += 1
        vector = drive.at(t)
        force_before = measure(system, drive, t, y, yd)[0]
        removed_all, added_all = [], []
        x = self.just_after(system, t, y, yd, drive)
        # the same small advance after every rebuild: at the re-equilibrated positions
        # the centres that just flipped are still cocircular to rounding
        ahead = x - self.positions(system, y, vector)
        seen = [_key(system.layout.bars_all)]
        start, first, told, holding = self.topology, None, [], False
        stopped = (system, y, x)
        for _ in range(CASCADE_LIMIT):
            if first is not None and self._stands(x):
                # after a rebuild, the rebuilt topology is still the rule's answer at
                # the re-equilibrated positions (its roots say so): settled
                top = self.topology
            else:
                top = self._triangulate(x)
            if first is None:
                first = top
            elif top is not self.topology:
                # after a rebuild: a flip moves the equilibrium, and the rule may flip
                # it back (or the filter's r/R its decision); what this stop changed is
                # held instead, while within the margins
                edges, triangles = undone(start, self.topology, top, len(x))
                if len(edges) or len(triangles):
                    top = self._triangulate(x, edges, triangles)
                    holding = True
            if same_bars(top.bars, system.layout.bars_all):
                self.topology = top
                break
            if _key(top.bars) in seen[:-1]:
                # the rule cycles even so: the equilibrium moves a held quadrilateral
                # past HOLD_MARGIN (or a held triangle's r/R past RATIO_MARGIN).  The
                # stop's changes are withdrawn and what they undid is held instead
                # (the rule's bars just before the stop, within the margins there)
                withdrawn = self.withdrawn(start, first, stopped[2])
                if withdrawn is not None:
                    self.stats["topology_withdrawn"] += 1
                    self.topology = withdrawn
                    system, y = stopped[:2]
                    removed_all, added_all, told = [], [], []
                    break
                # no connectivity is consistent at this instant; the run goes on with
                # the last bars, watching the roots of the rule's topology there, and
                # the motion decides at the next root
                self.stats["topology_unsettled"] += 1
                self.topology = top
                break
            seen.append(_key(top.bars))
            system, y, removed, added, tell = self.rebuild(system, t, y, vector, top)
            told.append(tell)
            removed_all += removed
            added_all += added
            x = self.positions(system, y, vector) + ahead
        else:
            raise SolverError(f"remodelling at t = {t:.10g}: the rule's bars did not "
                              f"settle after {CASCADE_LIMIT} rebuilds", t)
        for tell in told:
            self.tell(*tell)
        self.stats["topology_holding"] += holding
        if not (removed_all or added_all):
            # the same bars: an integrator that goes on from its own state (IDA, its
            # history kept) needs no consistent restart
            if self.integrator.retopologised():
                return system, y, yd
        self._start("equilibrate")
        # the rates solve with the last rebuild's factor of K (refined to a fresh
        # solve's accuracy, dae/consistent.py) rather than factorising K once more
        y, yd = at_segment_start(system, y, drive, t, self.factor if (
            removed_all or added_all) else None)
        self.factor = None
        self._stop("equilibrate")
        if removed_all or added_all:
            self.stats["topology_changes"] += 1
            self.stats["bars_removed"] += len(removed_all)
            self.stats["bars_added"] += len(added_all)
            force_after = measure(system, drive, t, y, yd)[0]
            self.recorder.topology_change(t, force_before, force_after, removed_all,
                                          added_all)
        return system, y, yd

    def withdrawn(self, start, first, x):
        """The topology ``start`` (before the stop) with what the stop's first rule
        ``first`` changed held, taken at the stop's positions ``x``; None if even so
        its bars are not ``start``'s (the held values are past the margins there)."""
        from ..dae.topology import undone

        edges, triangles = undone(first, start, first, len(x))
        self.topology = start
        top = self._triangulate(x, edges, triangles)
        return top if same_bars(top.bars, start.bars) else None

    def detach(self, L, bars, x, t):
        """The nodes' kinds and start positions for the bars ``bars``: a free node of
        the scene left without a bar is DETACHED where it is now (``x``), a detached
        one that has bars again is free from where it was held (masks ``lost``,
        ``back``: logged as events by :meth:`tell`)."""
        kind = L.node_kind.copy()
        X = L.X_flat.reshape(L.n_nodes, L.dim).copy()
        has_bar = np.bincount(bars.ravel(), minlength=L.n_nodes) > 0
        lost = (kind == FREE) & ~has_bar
        back = (kind == DETACHED) & has_bar
        kind[lost], kind[back] = DETACHED, FREE
        X[lost] = x[lost]
        return kind, X, lost, back

    def tell(self, t, system, removed, added, lost, back, factor):
        """Tell the recorder and the integrator of a rebuild at t (deferred until the
        stop's bars are decided: a stop whose changes are all withdrawn tells
        nobody): the detached and attached nodes, the bars, the new system, and to an
        integrator that takes it (IDA's ``offer_factor``), the rebuild's equilibrium
        factor of the positions' stiffness."""
        for node in np.flatnonzero(lost):
            self.recorder.event(t, "node_detached", -1, f"node {node}")
        for node in np.flatnonzero(back):
            self.recorder.event(t, "node_attached", -1, f"node {node}")
        self.stats["nodes_detached"] += int(lost.sum())
        self.recorder.rebuilt(system, removed, added, t)
        self._start("new_solver")
        self.integrator.rebuilt(system)
        offer = getattr(self.integrator, "offer_factor", None)
        if offer is not None and factor is not None:
            offer(factor)
        self.rebuilds += 1
        if self.rebuilds % self.COLLECT_EVERY == 0:
            gc.collect()                # the retired Systems (COLLECT_EVERY)
        self._stop("new_solver")

    def rebuild(self, system, t, y, vector, top):
        """The System of the bars ``top.bars`` at the state (t, y): kept bars keep L0
        and states, new ones get |X_j - X_i| and transferred states; the states are the
        new rest values (y's state part restarts at 0), the positions unchanged.  Also
        returns the arguments of :meth:`tell`."""
        from ..dae.system import System
        from ..dae.transfer import transfer_states

        self._start("rebuild_system")
        L = system.layout
        x = self.positions(system, y, vector)
        z = L.z_rest.copy()                                  # every bar's states now
        z[L.bar_ids] = L.states_of(y)
        bars_new = np.asarray(top.bars, np.int64)
        X_ref = system.scene.geometry.X                  # new bars' stress-free lengths
        if L.nz:
            z_new = transfer_states(x, L.bars_all, z, L.law.states, bars_new)
        else:
            z_new = np.zeros((len(bars_new), 0))
        L0_new = np.linalg.norm(X_ref[bars_new[:, 1]] - X_ref[bars_new[:, 0]], axis=1)
        kept = matching_bars(L.bars_all, bars_new, L.n_nodes)
        L0_new[kept >= 0] = L.L0_all[kept[kept >= 0]]
        gone = matching_bars(bars_new, L.bars_all, L.n_nodes) < 0
        removed = list(map(tuple, L.bars_all[gone].tolist()))
        added = list(map(tuple, bars_new[kept < 0].tolist()))
        kind, X, lost, back = self.detach(L, bars_new, x, t)
        layout = L.rebuilt(X, bars_new, L0_new, z_new, kind)
        y_new = np.zeros(layout.n)
        if np.array_equal(kind, L.node_kind):
            y_new[:layout.n_x] = y[:L.n_x]          # the same nodes, the same unknowns
        else:
            # the same positions: each free coordinate's displacement from its start
            # (a node attached again starts where it was held)
            free = layout.dof >= 0
            y_new[layout.dof[free]] = (x - X)[free]
            if layout.force_control:
                y_new[layout.u_index] = y[L.u_index]
        system = System(system.scene, layout=layout)
        self._stop("rebuild_system")
        self._start("equilibrate")
        # the last factor of the new stiffness, kept for the rates (at_stop)
        # (by the preconditioner's factorisation: its factor may serve IDA's first
        # setup, consistent.CHOLMOD_POSITIONS)
        y_new, self.factor = equilibrium(system, y_new, vector, t=t, cholesky=True)
        self._stop("equilibrate")
        self.topology = top
        return system, y_new, removed, added, (t, system, removed, added, lost, back,
                                               self.factor)


def matching_bars(bars_old, bars_new, n_nodes):
    """For each bar of ``bars_new`` (rows i < j), its row in ``bars_old``, or -1 if it
    is new; vectorised through the keys i n + j."""
    key_old = bars_old[:, 0] * n_nodes + bars_old[:, 1]
    key_new = bars_new[:, 0] * n_nodes + bars_new[:, 1]
    if not len(key_old):
        return np.full(len(key_new), -1, np.int64)
    order = np.argsort(key_old, kind="stable")
    at = np.minimum(np.searchsorted(key_old[order], key_new), len(key_old) - 1)
    return np.where(key_old[order][at] == key_new, order[at], -1).astype(np.int64)


def context_of(k, run):
    """The running phase as a JSON-able dict (for checkpoints)."""
    return {"phase": k, "segment": asdict(run.segment),
            "condition": None if run.condition is None else asdict(run.condition)}


def _canonical(bars):
    """Bars as rows i < j sorted lexicographically (the rule's own order, returned as
    it is: a check instead of two sorts per call)."""
    a = np.asarray(bars, np.int64).reshape(-1, 2)
    if len(a) and (a[:, 0] < a[:, 1]).all():
        key = a[:, 0] * (a[:, 1].max() + 1) + a[:, 1]
        if (key[1:] > key[:-1]).all():
            return a
    a = np.sort(a, axis=1)
    return a[np.lexsort(a.T[::-1])]


def _key(bars):
    """A hashable key of a list of bars (in any order)."""
    return _canonical(bars).tobytes()


def same_bars(a, b):
    """Whether two (bars, 2) lists of node pairs hold the same bars (in any order)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        return False
    return np.array_equal(a, b) or np.array_equal(_canonical(a), _canonical(b))


def _restored(context):
    """(phase index, Segment, Condition or None) of a checkpoint's context."""
    seg = dict(context["segment"])
    if seg["condition"] is not None:
        seg["condition"] = protocol.Condition(**seg["condition"])
    cond = context["condition"]
    return (context["phase"], protocol.Segment(**seg),
            None if cond is None else Condition(**cond))


def _phases(system, recorder, integrator, resume=None):
    scene = system.scene
    phases, end = scene.protocol.phases, scene.protocol.end
    outputs = scene.output_times
    first = phases[0]
    segment = first.start(0.0, 0.0 if first.value is None else first.value, end)
    drive = system.drive_of(segment)
    t = 0.0
    yd = None
    out_i = 0
    start_k = 0
    if resume is None:
        y = equilibrate(system, system.layout.initial_y(), drive.at(0.0), t=0.0)
    else:
        context, t, y = resume
        start_k, segment, condition = _restored(context)
        drive = system.drive_of(segment)
        out_i = int(np.searchsorted(outputs, t, side="right"))
    for k, phase in enumerate(phases):
        if k < start_k:
            continue
        if t >= end:
            break
        resumed = resume is not None and k == start_k
        if k > 0 and not resumed:
            force, strain = measure(system, drive, t, y, yd)
            segment = phase.start(t, force if phase.control == "force" else strain, end)
            drive = system.drive_of(segment)
        y, yd = at_segment_start(system, y, drive, t)
        run = Running(segment, drive, condition if resumed else
                      start_condition(system, segment, drive, t, y, yd))
        recorder.phase(context_of(k, run))
        if k == start_k:                   # the first segment this call runs
            integrator.begin(t, y, yd, drive)
            if not resumed:
                recorder.record(0.0, y, yd, drive.at(t), drive.strain(t, y))
                out_i = 1
        targets = []
        while out_i < len(outputs) and outputs[out_i] <= segment.t1 * (1 + SEGMENT_END_SLACK):
            targets.append(float(outputs[out_i]))
            out_i += 1
        t_start = t
        stop = integrator.advance(run, t, y, yd, targets)
        while stop.remodel:                     # the bars may change at stop.t
            t = stop.t
            system, y, yd = integrator.remodeller.at_stop(system, t, stop.y, stop.yd,
                                                          drive)
            if t in targets:                    # not recorded by the integrator
                recorder.record(t, y, yd, drive.at(t), drive.strain(t, y))
            targets = [tk for tk in targets if tk > t]
            stop = integrator.advance(run, t, y, yd, targets)
        t, y, yd = stop.t, stop.y, stop.yd
        if not stop.ended and t > t_start and t >= segment.t1:
            recorder.event(t, "phase", -1, f"phase {segment.index} ended: "
                                           + ("the end of the protocol" if t >= end
                                              else "its duration"))
        if stop.ended:
            recorder.event(t, "phase", -1, f"phase {segment.index} ended: "
                                           f"{segment.condition.describe()}")
            if t in targets:
                recorder.record(t, y, yd, drive.at(t), drive.strain(t, y))
            # the phase ended on its condition: outputs after it belong to the next
            out_i = int(np.searchsorted(outputs, t, side="right"))
    if recorder.last_time is not None and recorder.last_time < t:
        recorder.record(t, y, yd, drive.at(t), drive.strain(t, y))


def start_condition(system, segment, drive, t, y, yd):
    """The segment's end condition with its threshold resolved at the phase start, or
    None; ProtocolError if it is already met there."""
    cond = segment.condition
    if cond is None:
        return None
    force, strain = measure(system, drive, t, y, yd)
    start = force if cond.quantity == "force" else strain
    threshold = segment.threshold = cond.resolve(start)
    resolved = Condition(cond.quantity, 1.0 if cond.sense == "below" else -1.0,
                         threshold, cond.describe())
    if resolved.margin(force, strain) <= 0:
        raise ProtocolError(
            f"protocol.phase[{segment.index}]: the end condition {cond.describe()} is "
            f"already met at the phase start (t = {t:g}, {cond.quantity} = "
            f"{start:.6g}, threshold {threshold:.6g})", t)
    return resolved


def without_unknowns(system, recorder):
    """A scene with nothing to integrate (elastic bars between prescribed nodes): the
    solution is the protocol itself, evaluated at the output times."""
    empty = np.zeros(0)
    protocol = system.scene.protocol
    if remodelling_of(system.scene) is not None:
        raise SolverError("remodelling needs a law with states or a free node (a scene "
                          "without unknowns has no integrator to stop at a change)")
    segments = protocol.segments()
    if protocol.has_conditions or "force" in protocol.controls:
        raise SolverError("a scene without unknowns cannot end phases on conditions "
                          "or prescribe forces")
    for t in system.scene.output_times:
        segment = next(s for s in segments if t <= s.t1 * (1 + SEGMENT_END_SLACK))
        drive = system.drive_of(segment)
        vector = drive.at(t)
        margins = system.margins(empty, empty, vector)
        if margins.size and margins.min() < 0:
            raise SolverError(domain_exit(system, empty, empty, vector, t), t)
        recorder.record(t, empty, empty, vector, segment.value(t))
    return {"steps": 0, "residual_evals": 0, "jacobian_evals": 0}
