"""An independent reference solver for bar networks, for the tests only.

Written from ``/work/shared/spec/model.md`` section 2 in plain numpy; it imports nothing
from daetissue's laws, kernels, DAE or solvers (the geometry -- node positions, bars,
boundary sets -- may come from a scene, since it is data, not a law).  The network is
solved the nested way: for given bar states ``z`` the free node positions are found by
Newton's method on the equilibrium (4.12), with the tangent stiffness assembled from
``dN/dl`` written by hand; the states then obey the ODE ``zdot = rate(l(z, t), z)``,
integrated by SciPy's ``solve_ivp(method="Radau")`` piece by piece between the
protocol's kinks.  Porosity switching (4.14) is treated exactly: each bar's ``c2`` is
held on one side of ``s = 0`` and the integration restarts whenever any ``s_b`` crosses
zero (located by solve_ivp's event search), so Radau never steps across a kink.

Units: lengths as the geometry's, times in seconds, tensions and forces in the units
of the stiffnesses ``k``.
"""

import numpy as np
from scipy.integrate import solve_ivp

# ---------------------------------------------------------------------------------- laws
# Each law: ``init(L0) -> z (bars, nz)``, ``tension(l, L0, z) -> (N, dN/dl)``,
# ``rate(l, L0, z, mode) -> zdot``, ``switch(l, L0, z) -> s (bars, n_switch)``.


class Elastic:
    """N = k (l - L0)/L0 (2.1)-(2.3); no states."""
    nz, n_switch = 0, 0

    def __init__(self, k):
        self.k = k

    def init(self, L0):
        return np.zeros((len(L0), 0))

    def tension(self, l, L0, z):
        return self.k * (l - L0) / L0, self.k / L0

    def rate(self, l, L0, z, mode):
        return np.zeros((len(l), 0))

    def switch(self, l, L0, z):
        return np.zeros((len(l), 0))


class Active(Elastic):
    """N = k (l - L)/L; Ldot = gamma L ((l - L)/L - ec) (3.24, 5.8)."""
    nz = 1

    def __init__(self, k, gamma, ec=0.0):
        self.k, self.gamma, self.ec = k, gamma, ec

    def init(self, L0):
        return np.asarray(L0, float)[:, None].copy()

    def tension(self, l, L0, z):
        L = z[:, 0]
        return self.k * (l - L) / L, self.k / L

    def rate(self, l, L0, z, mode):
        L = z[:, 0]
        return (self.gamma * L * ((l - L) / L - self.ec))[:, None]


class Porous(Elastic):
    """N = k (1 - c1 (P - P0)/P0) (l - L)/L (4.11); Ldot = gamma0 P (l - L) (4.13);
    Pdot = c2 s, s = P0 - P (L0/L)^c3, c2 = c2_plus for s > 0, c2_minus otherwise (4.14)."""
    nz, n_switch = 2, 1

    def __init__(self, k, gamma0, c1, c2_plus, c2_minus, c3, P0):
        self.k, self.gamma0, self.c1, self.P0 = k, gamma0, c1, P0
        self.c2_plus, self.c2_minus, self.c3 = c2_plus, c2_minus, c3

    def init(self, L0):
        return np.column_stack([L0, np.full(len(L0), self.P0)])

    def tension(self, l, L0, z):
        L, P = z[:, 0], z[:, 1]
        factor = self.k * (1 - self.c1 * (P - self.P0) / self.P0)
        return factor * (l - L) / L, factor / L

    def switch(self, l, L0, z):
        L, P = z[:, 0], z[:, 1]
        return (self.P0 - P * (L0 / L) ** self.c3)[:, None]

    def rate(self, l, L0, z, mode):
        L, P = z[:, 0], z[:, 1]
        s = self.switch(l, L0, z)[:, 0]
        m = mode[:, 0]
        c2 = np.where(m > 0, self.c2_plus, np.where(m < 0, self.c2_minus,
                                                     np.where(s > 0, self.c2_plus,
                                                              self.c2_minus)))
        return np.column_stack([self.gamma0 * P * (l - L), c2 * s])


class Maxwell(Elastic):
    """ee = (l - L0)/L0 - ev; N = k ee exp(-alpha ee^2) (3.19);
    eta0 exp(-beta ev^2) evdot = N (3.23); alpha = beta = 0 is the linear law (3.1)."""
    nz = 1

    def __init__(self, k, eta, alpha=0.0, beta=0.0):
        self.k, self.eta, self.alpha, self.beta = k, eta, alpha, beta

    def init(self, L0):
        return np.zeros((len(L0), 1))

    def tension(self, l, L0, z):
        ee = (l - L0) / L0 - z[:, 0]
        g = np.exp(-self.alpha * ee**2)
        return self.k * ee * g, self.k * g * (1 - 2 * self.alpha * ee**2) / L0

    def rate(self, l, L0, z, mode):
        ev = z[:, 0]
        return (self.tension(l, L0, z)[0] / (self.eta * np.exp(-self.beta * ev**2)))[:, None]


class Generalized(Elastic):
    """k_spring (l - L0)/L0 in parallel with branches, each its own law (Ch. 5)."""

    def __init__(self, k_spring, branches):
        self.k, self.branches = k_spring, list(branches)
        self.cuts = np.cumsum([0] + [b.nz for b in self.branches])
        self.mcuts = np.cumsum([0] + [b.n_switch for b in self.branches])
        self.nz, self.n_switch = int(self.cuts[-1]), int(self.mcuts[-1])

    def _parts(self, z, cuts):
        return [z[:, a:b] for a, b in zip(cuts[:-1], cuts[1:])]

    def init(self, L0):
        return np.hstack([np.zeros((len(L0), 0))] + [b.init(L0) for b in self.branches])

    def tension(self, l, L0, z):
        N, dN = Elastic.tension(self, l, L0, z)
        for b, zb in zip(self.branches, self._parts(z, self.cuts)):
            n, dn = b.tension(l, L0, zb)
            N, dN = N + n, dN + dn
        return N, dN

    def rate(self, l, L0, z, mode):
        return np.hstack([np.zeros((len(l), 0))] + [
            b.rate(l, L0, zb, mb) for b, zb, mb in zip(
                self.branches, self._parts(z, self.cuts), self._parts(mode, self.mcuts))])

    def switch(self, l, L0, z):
        return np.hstack([np.zeros((len(l), 0))] + [
            b.switch(l, L0, zb) for b, zb in zip(self.branches, self._parts(z, self.cuts))])


KINDS = {"elastic": Elastic, "active": Active, "porous": Porous, "maxwell": Maxwell}


def law(table):
    """The reference law of a scene's ``[law]`` table (a dict in the TOML layout)."""
    table = dict(table)
    kind = table.pop("type")
    if kind == "generalized":
        return Generalized(table.get("k_spring", 0.0), [law(b) for b in table["branch"]])
    table.pop("elasticity", None)
    return KINDS[kind](**table)


# ------------------------------------------------------------------------------ network
class Network:
    """Bars between nodes; ``fixed`` nodes held, ``driven`` nodes moved by eps(t) H d.

    Parameters
    ----------
    X : (nodes, dim) reference positions.   bars : (bars, 2) node ids.
    fixed, driven : node ids.   d : unit stretch direction (any direction).
    H : stretch height (length); the driven nodes sit at ``X + eps H d``.
    law : a reference law above.   strain : ``eps(t)``, a callable.
    """

    def __init__(self, X, bars, fixed, driven, d, H, law, strain):
        self.X, self.bars = np.asarray(X, float), np.asarray(bars)
        self.n, self.dim = self.X.shape
        self.law, self.strain, self.H = law, strain, float(H)
        self.d = np.asarray(d, float) / np.linalg.norm(d)
        self.fixed, self.driven = np.asarray(fixed), np.asarray(driven)
        held = np.zeros(self.n, bool)
        held[self.fixed] = held[self.driven] = True
        self.free = np.flatnonzero(~held)
        self.L0 = np.linalg.norm(self.X[self.bars[:, 1]] - self.X[self.bars[:, 0]], axis=1)
        # degree of freedom of every node coordinate, -1 when prescribed
        self.dof = -np.ones((self.n, self.dim), int)
        self.dof[self.free] = np.arange(self.free.size * self.dim).reshape(-1, self.dim)
        self._guess = self.X[self.free].ravel()
        # where each bar's block d(N e)/dxj lands in the free-dof tangent, with its sign:
        # d f_i/dx_j = k, d f_i/dx_i = -k, d f_j/dx_i = k, d f_j/dx_j = -k
        nf, (i, j) = self.free.size * self.dim, self.bars.T
        flat, take, sign = [], [], []
        for a, b, s in ((i, j, 1.0), (i, i, -1.0), (j, i, 1.0), (j, j, -1.0)):
            rr = np.repeat(self.dof[a][:, :, None], self.dim, axis=2)
            cc = np.repeat(self.dof[b][:, None, :], self.dim, axis=1)
            ok = ((rr >= 0) & (cc >= 0)).ravel()
            flat.append((rr * nf + cc).ravel()[ok])
            take.append(np.flatnonzero(ok))
            sign.append(np.full(ok.sum(), s))
        self._flat, self._take = np.concatenate(flat), np.concatenate(take)
        self._sign = np.concatenate(sign)

    def positions(self, t, u):
        x = self.X.copy()
        x[self.driven] += self.strain(t) * self.H * self.d
        x[self.free] = u.reshape(-1, self.dim)
        return x

    def nodal_forces(self, x, z):
        """Sum over bars of the force each bar exerts on each node (N e at i, -N e at
        j: a bar in traction pulls its ends together), the bar lengths and the
        per-bar stiffness blocks."""
        i, j = self.bars.T
        dx = x[j] - x[i]
        l = np.linalg.norm(dx, axis=1)
        e = dx / l[:, None]
        N, dN = self.law.tension(l, self.L0, z)
        Ne = N[:, None] * e
        f = np.stack([np.bincount(i, Ne[:, c], self.n) - np.bincount(j, Ne[:, c], self.n)
                      for c in range(self.dim)], axis=1)
        eye = np.eye(self.dim)
        ee = e[:, :, None] * e[:, None, :]
        k = dN[:, None, None] * ee + (N / l)[:, None, None] * (eye - ee)   # d(N e)/dxj
        return f, l, k

    def equilibrium(self, t, z, tol=1e-13, maxiter=50):
        """Free node positions at time t for states z (Newton, dense tangent)."""
        u = self._guess.copy()
        nf = u.size
        if nf == 0:
            return u
        for it in range(maxiter):
            x = self.positions(t, u)
            f, l, k = self.nodal_forces(x, z)
            res = f[self.free].ravel()
            if np.abs(res).max() <= tol * max(1.0, np.abs(self.law.tension(
                    l, self.L0, z)[0]).max()) and it:
                break
            J = np.bincount(self._flat, self._sign * k.ravel()[self._take],
                            minlength=nf * nf).reshape(nf, nf)
            u = u - np.linalg.solve(J, res)
        else:
            raise RuntimeError(f"reference Newton did not converge at t = {t}")
        self._guess = u
        return u

    def observe(self, t, z):
        """(force on the driven boundary along d, bar lengths) at time t."""
        x = self.positions(t, self.equilibrium(t, z))
        f, l, _ = self.nodal_forces(x, z)
        return -f[self.driven].sum(axis=0) @ self.d, l

    def solve(self, times, breaks, rtol=1e-11, atol=1e-13):
        """Force and states at ``times`` (sorted, from 0); ``breaks`` are the kinks of
        eps(t).  Returns (force (times,), states (times, bars, nz))."""
        law, nb = self.law, len(self.L0)
        z = law.init(self.L0)
        force, states = np.empty(len(times)), np.empty((len(times), nb, law.nz))
        force[0], _ = self.observe(0.0, z)
        states[0] = z
        stops = np.unique(np.r_[0.0, [b for b in breaks if 0 < b < times[-1]], times[-1]])
        t0 = 0.0
        for t1 in stops[1:]:
            for _ in range(100 * nb + 100):      # every piece ends at a switch or t1
                if t0 >= t1:
                    break
                t_prev = t0
                t0, z = self._piece(t0, t1, z, times, force, states, rtol, atol)
                if t0 <= t_prev:
                    raise RuntimeError(f"reference: no progress at t = {t0}")
            else:
                raise RuntimeError("reference: too many switches")
        return force, states

    def _modes(self, t, z):
        """Each porous bar's side of s = 0, taken from the rate it is about to follow:
        at s = 0 (a bar at rest, or one that has just crossed) the side that a tiny step
        with that side's c2 keeps.  A bar whose s stays zero either way (a bar moved
        rigidly) gets mode 0: its Pdot = c2 s is zero whatever c2 is."""
        _, l = self.observe(t, z)
        s = self.law.switch(l, self.L0, z)
        mode = np.sign(s)
        zero = np.abs(s) <= 1e-12
        if zero.any():
            h = 1e-6 * max(1.0, t)
            mode[zero] = 0.0
            for trial in (1.0, -1.0):
                m = np.where(zero, trial, mode)
                zn = z + h * self._rate(t, z, m)
                _, ln = self.observe(t + h, zn)
                sn = self.law.switch(ln, self.L0, zn)
                mode = np.where(zero & (mode == 0) & (trial * sn > 1e-14), trial, mode)
        return mode

    def _rate(self, t, z, mode):
        _, l = self.observe(t, z)
        return self.law.rate(l, self.L0, z, mode)

    def _piece(self, t0, t1, z0, times, force, states, rtol, atol):
        """Integrate from t0 with every bar's c2 held on its side until t1 or the first
        switch; record the output times passed.  Returns the time reached and z."""
        nb, nz = len(self.L0), self.law.nz
        mode = self._modes(t0, z0)
        fun = lambda t, y: self._rate(t, y.reshape(nb, nz), mode).ravel()
        events = []
        if (mode != 0).any():
            def crossing(t, y):
                _, l = self.observe(t, y.reshape(nb, nz))
                # the smallest signed distance to a switch: changes sign at the first
                s = self.law.switch(l, self.L0, y.reshape(nb, nz))
                return np.min(np.where(mode != 0, mode * s, np.inf))
            crossing.terminal, crossing.direction = True, -1
            events = [crossing]
        inside = (times > t0) & (times <= t1)
        sol = solve_ivp(fun, (t0, t1), z0.ravel(), method="Radau", rtol=rtol, atol=atol,
                        dense_output=True, events=events or None)
        t_end = sol.t[-1]
        for k in np.flatnonzero(inside & (times <= t_end)):
            zk = sol.sol(times[k]).reshape(nb, nz)
            force[k], _ = self.observe(times[k], zk)
            states[k] = zk
        return (t1 if t_end >= t1 else t_end), sol.y[:, -1].reshape(nb, nz)


def piecewise_linear(knots):
    """eps(t) interpolating ``[[t, eps], ...]``, held after the last knot; its kinks."""
    knots = np.asarray(knots, float)
    return (lambda t: np.interp(t, knots[:, 0], knots[:, 1])), list(knots[:, 0])


def from_scene(scene, law_table, knots, d=None):
    """A reference network on a daetissue scene's geometry and boundary sets (data only),
    with its own law built from ``law_table`` and strain knots."""
    strain, breaks = piecewise_linear(knots)
    g, b = scene.geometry, scene.boundary
    if d is None:
        d = np.eye(g.dim)[b.axis] * b.sign
    return Network(g.X, g.bars, b.fixed, b.driven, d, b.H, law(law_table), strain), breaks
