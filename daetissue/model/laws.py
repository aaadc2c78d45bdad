"""The bar laws of the thesis (model.md section 2), each written once in CasADi.

A law declares, for one bar, its internal states ``z``, its tension ``N(l, z)`` (force
units, positive in traction) and an implicit rate residual ``r(l, z, zdot) = 0``.
Everything else -- the DAE residual and its Jacobian for IDA, the Newton matrices and
static-condensation blocks of the theta-scheme, the linearisation used for frequency-
domain moduli -- is derived from these expressions by :mod:`daetissue.kernels`; there is
no second, hand-written copy of any law.

Symbols passed to :meth:`Law.expressions`:

``l``     current bar length
``L0``    initial (stress-free) bar length
``z``     the law's states (column, ``len(law.states)``)
``zd``    their time derivatives
``mode``  porosity-switch modes (column, ``law.n_switch``): +1 forces ``c2_plus``,
          -1 forces ``c2_minus``, 0 lets the sign of ``s`` decide (continuous treatment)
``p``     the law's parameters, a dict name -> SX scalar
"""

from dataclasses import dataclass, field
import math

import casadi as ca
import numpy as np

from ..errors import SceneError
from ..options import number

# A length (bar or resting) that falls to this fraction of its initial value stops the
# run: the strain measures divide by it, and no cell is compressed a thousandfold.
LENGTH_FLOOR = 1e-3


@dataclass(frozen=True)
class ParamSpec:
    """One numeric parameter of a law and the rule it must obey."""

    name: str
    rule: str                 # "positive" | "nonnegative" | "finite"
    default: float | None = None
    optional: bool = False    # absent means "feature off" (alpha, beta of maxwell)
    doc: str = ""


@dataclass
class LawExpressions:
    """What a law says about one bar, as CasADi SX expressions."""

    tension: ca.SX
    rate_residual: ca.SX
    switch: ca.SX
    bounds: ca.SX                     # admissible domain: every margin must stay >= 0
    bound_names: tuple
    fields: dict = field(default_factory=dict)


def _check_number(value, rule, source, key):
    return number(value, source, key, rule,
                  hint=" (negative rates and parameters are not physical)")


def _effective_stiffness(tension, l, resting_length):
    """dN/d(elastic strain) = resting length * dN/dl, by differentiation of N."""
    return resting_length * ca.jacobian(tension, l)


class Law:
    """Base class.  Subclasses set ``kind``, ``SPEC``, ``OPTIONS`` and the expressions."""

    kind = ""
    SPEC: tuple = ()
    OPTIONS: dict = {}        # structural (non-numeric) options: name -> allowed values
    states: tuple = ()
    n_switch = 0

    def __init__(self, params, options=None):
        self.params = dict(params)          # name -> float (present parameters only)
        self.options = dict(options or {})

    # -- construction from a scene table ------------------------------------------
    @classmethod
    def from_table(cls, table, source, prefix="law"):
        table = dict(table)
        table.pop("type", None)
        known = {s.name for s in cls.SPEC} | set(cls.OPTIONS)
        for key in table:
            if key not in known:
                owner = [k for k, law in LAWS.items()
                         if key in {s.name for s in law.SPEC} | set(law.OPTIONS)]
                hint = (f" (it belongs to the {', '.join(owner)} law)" if owner
                        else f" (allowed: {', '.join(sorted(known))})")
                raise SceneError(source, f"{prefix}.{key}",
                                 f"not a parameter of the {cls.kind} law{hint}")
        params = {}
        for spec in cls.SPEC:
            key = f"{prefix}.{spec.name}"
            if spec.name in table:
                params[spec.name] = _check_number(table[spec.name], spec.rule, source, key)
            elif spec.default is not None:
                params[spec.name] = float(spec.default)
            elif not spec.optional:
                needed = ", ".join(s.name for s in cls.SPEC
                                   if s.default is None and not s.optional)
                raise SceneError(source, key,
                                 f"missing (the {cls.kind} law needs {needed})")
        options = {}
        for name, allowed in cls.OPTIONS.items():
            value = table.get(name, allowed[0])
            if value not in allowed:
                raise SceneError(source, f"{prefix}.{name}",
                                 f"= {value!r}: must be one of {', '.join(map(repr, allowed))}")
            options[name] = value
        law = cls(params, options)
        law.validate(source, prefix)
        return law

    def validate(self, source, prefix):
        """Cross-parameter checks; the single-parameter rules are in SPEC."""

    # -- what the kernels need -------------------------------------------------------
    @property
    def param_names(self):
        return tuple(self.params)

    @property
    def param_values(self):
        return np.array([self.params[n] for n in self.params], dtype=float)

    def signature(self):
        """A key that changes whenever the expressions' structure changes."""
        return f"{self.kind}[{','.join(self.param_names)}|{sorted(self.options.items())}]"

    def initial_state(self, L0):
        """States of a bar at rest, shape (bars, len(states)); zero unless overridden."""
        return np.zeros((len(L0), len(self.states)))

    def expressions(self, l, L0, z, zd, mode, p):
        raise NotImplementedError

    @property
    def field_names(self):
        """Names of the per-bar fields, in kernel order (evaluated once symbolically)."""
        l, L0 = ca.SX.sym("l"), ca.SX.sym("L0")
        z, zd = ca.SX.sym("z", len(self.states)), ca.SX.sym("zd", len(self.states))
        mode = ca.SX.sym("m", self.n_switch)
        p = {n: ca.SX.sym(n) for n in self.param_names}
        return tuple(self.expressions(l, L0, z, zd, mode, p).fields)


class ElasticLaw(Law):
    """Linear spring on the initial length: N = k (l - L0)/L0, eq. (2.1)-(2.3)."""

    kind = "elastic"
    SPEC = (ParamSpec("k", "positive", doc="stiffness"),)

    def expressions(self, l, L0, z, zd, mode, p):
        strain = (l - L0) / L0
        N = p["k"] * strain
        return LawExpressions(
            tension=N, rate_residual=ca.SX(0, 1), switch=ca.SX(0, 1),
            bounds=ca.SX(0, 1), bound_names=(),
            fields={"elastic_strain": strain,
                    "effective_stiffness": _effective_stiffness(N, l, L0)})


class ActiveLaw(Law):
    """Evolving resting length L (eq. 3.24), with the Ch. 5 options.

    N = k ee with ee = (l - L)/L, or N = k ee|ee| with ``elasticity = "quadratic"``
    (model.md's reading of (5.9)).  Rate: Ldot = gamma L (ee - ec); with ec = 0 this is
    (3.24), Ldot = gamma (l - L); ec > 0 is the contractility of (5.8).
    """

    kind = "active"
    SPEC = (ParamSpec("k", "positive", doc="stiffness"),
            ParamSpec("gamma", "nonnegative", doc="remodelling rate (1/s)"),
            ParamSpec("ec", "finite", default=0.0, doc="contractility strain (5.8)"))
    OPTIONS = {"elasticity": ("linear", "quadratic")}
    states = ("L",)

    def initial_state(self, L0):
        return np.asarray(L0, float)[:, None].copy()

    def expressions(self, l, L0, z, zd, mode, p):
        L = z[0]
        ee = (l - L) / L
        if self.options.get("elasticity") == "quadratic":
            N = p["k"] * ee * ca.fabs(ee)
        else:
            N = p["k"] * ee
        rate = p["gamma"] * L * (ee - p["ec"])
        return LawExpressions(
            tension=N, rate_residual=zd[0] - rate, switch=ca.SX(0, 1),
            bounds=L / L0 - LENGTH_FLOOR, bound_names=(f"resting length L/L0 > {LENGTH_FLOOR:g}",),
            fields={"elastic_strain": ee,
                    "effective_stiffness": _effective_stiffness(N, l, L)})


class PorousLaw(Law):
    """Resting length L and porosity P (eqs. 4.10-4.14, with 4.11 and 4.13; model.md 8).

    N = k (1 - c1 (P - P0)/P0) (l - L)/L;   Ldot = gamma0 P (l - L);
    Pdot = c2(s) s,  s = P0 - P (L0/L)^c3,  c2 = c2_plus if s > 0 else c2_minus.
    """

    kind = "porous"
    SPEC = (ParamSpec("k", "positive", doc="stiffness"),
            ParamSpec("gamma0", "nonnegative", doc="remodelling rate per porosity (1/s)"),
            ParamSpec("c1", "nonnegative", doc="damage coefficient"),
            ParamSpec("c2_plus", "nonnegative", doc="porosity rate while P rises (1/s)"),
            ParamSpec("c2_minus", "nonnegative", doc="porosity rate while P falls (1/s)"),
            ParamSpec("c3", "nonnegative", doc="resting-length exponent"),
            ParamSpec("P0", "positive", doc="homeostatic porosity"))
    states = ("L", "P")
    n_switch = 1

    def validate(self, source, prefix):
        if self.params["c2_minus"] > self.params["c2_plus"]:
            raise SceneError(source, f"{prefix}.c2_minus",
                             f"= {self.params['c2_minus']:g} exceeds c2_plus = "
                             f"{self.params['c2_plus']:g} (the model needs "
                             f"c2_plus >= c2_minus)")

    @property
    def porosity_max(self):
        """Upper end of the admissible porosity P0 (1 + c1)/c1 (stiffness factor >= 0)."""
        c1 = self.params["c1"]
        return math.inf if c1 == 0 else self.params["P0"] * (1 + c1) / c1

    def initial_state(self, L0):
        L0 = np.asarray(L0, float)
        return np.column_stack([L0, np.full_like(L0, self.params["P0"])])

    def expressions(self, l, L0, z, zd, mode, p):
        L, P = z[0], z[1]
        ee = (l - L) / L
        stiffness_factor = 1 - p["c1"] * (P - p["P0"]) / p["P0"]       # 1 - D, (4.2)
        N = p["k"] * stiffness_factor * ee                               # (4.11)
        s = p["P0"] - P * (L0 / L) ** p["c3"]                            # (4.14)
        by_sign = ca.if_else(s > 0, p["c2_plus"], p["c2_minus"])
        c2 = ca.if_else(mode[0] > 0, p["c2_plus"],
                        ca.if_else(mode[0] < 0, p["c2_minus"], by_sign))
        rate = ca.vertcat(zd[0] - p["gamma0"] * P * (l - L),             # (4.13)
                          zd[1] - c2 * s)                                # (4.14)
        return LawExpressions(
            tension=N, rate_residual=rate, switch=s,
            bounds=ca.vertcat(P / p["P0"], stiffness_factor, L / L0 - LENGTH_FLOOR),
            bound_names=("porosity P >= 0",
                         "porosity P <= P0 (1 + c1)/c1 (stiffness factor 1 - D >= 0)",
                         f"resting length L/L0 > {LENGTH_FLOOR:g}"),
            fields={"elastic_strain": ee, "stiffness_factor": stiffness_factor,
                    "effective_stiffness": _effective_stiffness(N, l, L), "s": s})


class MaxwellLaw(Law):
    """Spring and dashpot in series on the bar axis, state ev (eqs. 3.1-3.23).

    ee = (l - L0)/L0 - ev;  N = sigma_e(ee) = k ee, or k0 ee exp(-alpha ee^2) when
    ``alpha`` is given (3.19, ``k`` is then k0);  rate: eta(ev) evdot = sigma_e(ee) with
    eta = eta, or eta0 exp(-beta ev^2) when ``beta`` is given (3.23, ``eta`` is eta0).
    """

    kind = "maxwell"
    SPEC = (ParamSpec("k", "positive", doc="stiffness (k0 with alpha)"),
            ParamSpec("eta", "positive", doc="viscosity (eta0 with beta)"),
            ParamSpec("alpha", "nonnegative", optional=True, doc="exponential elasticity"),
            ParamSpec("beta", "nonnegative", optional=True, doc="exponential viscosity"))
    states = ("ev",)

    def expressions(self, l, L0, z, zd, mode, p):
        ev = z[0]
        ee = (l - L0) / L0 - ev
        N = p["k"] * ee
        if "alpha" in p:
            N = N * ca.exp(-p["alpha"] * ee**2)                         # (3.19)
        viscosity = p["eta"]
        if "beta" in p:
            viscosity = viscosity * ca.exp(-p["beta"] * ev**2)          # (3.23)
        return LawExpressions(
            tension=N, rate_residual=viscosity * zd[0] - N, switch=ca.SX(0, 1),
            bounds=ca.SX(0, 1), bound_names=(),
            fields={"elastic_strain": ee, "viscous_strain": ev,
                    "effective_stiffness": _effective_stiffness(N, l, L0),
                    "effective_viscosity": viscosity})


class GeneralizedLaw(Law):
    """A spring k_spring (l - L0)/L0 in parallel with branches (Ch. 5, Fig. 5.3, 5.6).

    Each ``[[law.branch]]`` table is a law of its own (active, maxwell, porous or
    elastic) with its own parameters and states; the tension is the sum, the states and
    rate residuals are the branches' in order.  Branch states, parameters and fields are
    named with their branch index: ``0_L``, ``1_ev``, ``0_tension``; parameters ``0.k``.
    The law's own ``effective_stiffness`` is that of the whole bar, L0 dN/dl.
    """

    kind = "generalized"
    SPEC = (ParamSpec("k_spring", "nonnegative", default=0.0, doc="parallel spring"),)

    def __init__(self, params, options=None, branches=()):
        super().__init__(params, options)
        self.branches = list(branches)
        for i, branch in enumerate(self.branches):
            for name, value in branch.params.items():
                self.params[f"{i}.{name}"] = value
        self.states = tuple(f"{i}_{s}" for i, b in enumerate(self.branches)
                            for s in b.states)
        self.n_switch = sum(b.n_switch for b in self.branches)

    @classmethod
    def from_table(cls, table, source, prefix="law"):
        table = dict(table)
        raw = table.pop("branch", [])
        if not isinstance(raw, list) or not all(isinstance(b, dict) for b in raw):
            raise SceneError(source, f"{prefix}.branch",
                             "must be an array of tables ([[law.branch]])")
        branch_keys = set().union(*({s.name for s in LAWS[k].SPEC} | set(LAWS[k].OPTIONS)
                                    for k in BRANCH_LAWS))
        for key in table:
            if key in branch_keys and key not in {s.name for s in cls.SPEC}:
                # a branch parameter written on the law itself: say where it goes
                raise SceneError(source, f"{prefix}.{key}",
                                 f"not a parameter of the generalized law (it takes "
                                 f"k_spring and [[law.branch]] tables: put {key} in a "
                                 f"branch)")
        branches = []
        for i, b in enumerate(raw):
            key = f"{prefix}.branch[{i}]"
            kind = b.get("type")
            if kind not in BRANCH_LAWS:
                raise SceneError(source, f"{key}.type",
                                 f"= {kind!r}: a branch must be one of "
                                 f"{', '.join(BRANCH_LAWS)}" if kind is not None else
                                 f"missing (one of {', '.join(BRANCH_LAWS)})")
            branches.append(LAWS[kind].from_table(b, source, key))
        base = super().from_table(table, source, prefix)
        law = cls(base.params, base.options, branches)
        if not branches and law.params["k_spring"] == 0:
            raise SceneError(source, prefix, "a generalized law needs a spring "
                                             "(k_spring > 0) or at least one [[law.branch]]")
        return law

    def signature(self):
        return f"generalized[{';'.join(b.signature() for b in self.branches)}]"

    def initial_state(self, L0):
        parts = [b.initial_state(L0) for b in self.branches]
        return np.hstack(parts) if parts else np.zeros((len(L0), 0))

    def expressions(self, l, L0, z, zd, mode, p):
        N = p["k_spring"] * (l - L0) / L0
        rates, switches, bounds, names, fields = [], [], [], [], {}
        at, at_mode = 0, 0
        for i, b in enumerate(self.branches):
            nz, nsw = len(b.states), b.n_switch
            pb = {name: p[f"{i}.{name}"] for name in b.params}
            ex = b.expressions(l, L0, z[at:at + nz], zd[at:at + nz],
                               mode[at_mode:at_mode + nsw], pb)
            at, at_mode = at + nz, at_mode + nsw
            N = N + ex.tension
            rates.append(ex.rate_residual)
            switches.append(ex.switch)
            bounds.append(ex.bounds)
            names += [f"branch {i}: {n}" for n in ex.bound_names]
            fields.update({f"{i}_{name}": v for name, v in ex.fields.items()})
            fields[f"{i}_tension"] = ex.tension
        # The bar's tangent dN/d eps, eps = (l - L0)/L0 its apparent strain.  Summing the
        # branches' own fields would add dN/d ee of strains measured on different
        # lengths (L of an active branch, L0 of a Maxwell one).
        fields = {"effective_stiffness": _effective_stiffness(N, l, L0), **fields}
        return LawExpressions(
            tension=N, rate_residual=ca.vertcat(*rates) if rates else ca.SX(0, 1),
            switch=ca.vertcat(*switches) if switches else ca.SX(0, 1),
            bounds=ca.vertcat(*bounds) if bounds else ca.SX(0, 1),
            bound_names=tuple(names), fields=fields)


LAWS = {law.kind: law for law in (ElasticLaw, ActiveLaw, PorousLaw, MaxwellLaw,
                                  GeneralizedLaw)}
BRANCH_LAWS = ("active", "maxwell", "porous", "elastic")


def law_from_table(table, source, prefix="law"):
    """Build and validate the law described by a ``[law]`` table."""
    if not isinstance(table, dict):
        raise SceneError(source, prefix, "must be a table")
    kind = table.get("type")
    if kind is None:
        raise SceneError(source, f"{prefix}.type", f"missing (one of {', '.join(LAWS)})")
    if not isinstance(kind, str) or kind not in LAWS:        # [] or {} are unhashable
        raise SceneError(source, f"{prefix}.type",
                         f"= {kind!r}: unknown law (one of {', '.join(LAWS)})")
    return LAWS[kind].from_table(table, source, prefix)
