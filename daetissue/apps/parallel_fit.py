"""Fits in parallel (issue 15): a finite-difference Jacobian's columns, multi-start fits,
and several data files fitted jointly or each separately.

    daetissue fit SCENE DATA [DATA ...] --parameters NAME ... [--separately]
                  [--starts N] [--jobs N | --scheduler ADDRESS] ...

One fit (one data set or a joint fit, one start) runs here and sends the runs of each
Jacobian to the workers at once (``fit(..., executor=)``: p runs in parallel for forward
differences, 2p for central ones).  Several fits (``--separately``, ``--starts``) are
each sent whole to a worker, which runs them serially: one level of parallelism, never
a pool inside a pool.
"""

import contextlib
from pathlib import Path

import numpy as np

from .fitting import FitError, _parameters, as_data, fit
from .sweep import _connect, local_pool


def start_points(scene, parameters, bounds=None, x0=None, starts=1, seed=0):
    """The start vectors of a multi-start fit: the given (or the scene's) start first,
    then ``starts - 1`` drawn from ``numpy.random.default_rng(seed)``.

    Each drawn parameter is uniform between its bounds when both are finite, else
    log-uniform over a decade either side of its start when the start is > 0 and the
    lower bound >= 0 (rates and stiffnesses), else uniform within 10 |start| (1 at 0)
    of the start; always clipped to the bounds.

    Returns
    -------
    list of dict
        Parameter name -> start value, one per start.
    """
    names, start, lo, hi = _parameters(scene, parameters, bounds, x0)
    rng = np.random.default_rng(seed)
    out = [dict(zip(names, map(float, start)))]
    for _ in range(starts - 1):
        x = np.empty(len(names))
        for i, (s, a, b) in enumerate(zip(start, lo, hi)):
            if np.isfinite(a) and np.isfinite(b):
                x[i] = rng.uniform(a, b)
            elif s > 0 and a >= 0:
                x[i] = s * 10.0 ** rng.uniform(-1, 1)
            else:
                w = 10 * abs(s) if s != 0 else 1.0
                x[i] = rng.uniform(s - w, s + w)
        out.append(dict(zip(names, map(float, np.clip(x, lo, hi)))))
    return out


def _fit(scene, datas, parameters, x0, options):
    """fit() of one data set (series named ``force``), or of several jointly (named
    ``force[0]``, ``force[1]``, ...)."""
    if len(datas) == 1:
        return fit(scene, datas[0], parameters, x0=x0, **options)
    return fit([scene] * len(datas), datas, parameters, x0=x0, **options)


def _one_fit(scene, datas, parameters, x0, options):
    """A whole fit on a worker; a start whose model cannot run gives its message."""
    try:
        return _fit(scene, datas, parameters, x0, options)
    except FitError as exc:
        return str(exc)


@contextlib.contextmanager
def _executor(jobs=None, client=None, executor=None, scheduler=None):
    if executor is not None:
        yield executor
    elif client is not None:
        yield client.get_executor(pure=False)
    elif scheduler is not None:
        with _connect(scheduler) as c:
            yield c.get_executor(pure=False)
    elif jobs is None or jobs == 1:
        yield None                       # serial, in this process, as before
    else:
        pool = local_pool(jobs)
        try:
            yield pool
        finally:
            pool.shutdown(cancel_futures=True)


def fit_parallel(scene, data, parameters, *, separately=False, starts=1, seed=0,
                 jobs=None, client=None, executor=None, scheduler=None, **options):
    """Fit ``parameters`` of ``scene`` to one or several data sets, in parallel.

    Parameters
    ----------
    scene : Scene or str or Path
    data : list
        Data sets (CSV paths, Data, or mappings of arrays; see :func:`fitting.fit`).
    parameters : list of str
        Law parameter names.
    separately : bool
        One fit per data set instead of one joint fit of all of them.
    starts : int
        Fits from this many start vectors (:func:`start_points`); the one with the
        smallest residual is kept, the others are listed in its notes.
    seed : int
        Seed of the drawn starts.
    jobs, client, executor, scheduler
        Where the runs go: ``jobs`` local processes (None or 1: serially here), a Dask
        ``distributed.Client``, any ``concurrent.futures.Executor``, or the address
        of a Dask scheduler.
    **options
        ``bounds``, ``x0`` and the keywords of :func:`fitting.fit`.

    Returns
    -------
    list of FitResult
        One (joint) or one per data set (``separately``), in the order of ``data``.
    """
    from ..scene import load_scene

    if isinstance(scene, (str, Path)):
        scene = load_scene(scene)
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise FitError(f"starts = {starts!r}: must be an integer >= 1")
    datas = [as_data(d) for d in data]                  # bad files refused here
    if not datas:
        raise FitError("give at least one data set")
    groups = [[d] for d in datas] if separately else [datas]
    x0 = options.pop("x0", None)
    points = start_points(scene, parameters, options.get("bounds"), x0, starts, seed)
    tasks = [(g, p) for g in groups for p in points]
    with _executor(jobs, client, executor, scheduler) as ex:
        if len(tasks) == 1:         # one fit: its Jacobians' runs go to the workers
            [(g, p)] = tasks
            results = [_fit(scene, g, parameters, p, {**options, "executor": ex})]
        elif ex is None:
            results = [_one_fit(scene, g, parameters, p, options) for g, p in tasks]
        else:
            # (a progress line is this process's: not the workers')
            futures = [ex.submit(_one_fit, scene, g, parameters, p,
                                 {**options, "progress": False}) for g, p in tasks]
            results = [f.result() for f in futures]
    best = []
    for j, group in enumerate(groups):
        mine = results[j * starts:(j + 1) * starts]
        fits = [r for r in mine if not isinstance(r, str)]
        if not fits:
            raise FitError(f"{group[0].source}: no start gave a fit ({mine[0]})")
        chosen = min(fits, key=lambda r: r.residual_rms)
        if starts > 1:
            rms = ", ".join(f"{r.residual_rms:.4g}" if not isinstance(r, str) else
                            "failed" for r in mine)
            chosen.notes.append(f"best of {starts} starts (seed {seed}); residual RMS "
                                f"of each: {rms}")
            chosen.options["starts"] = [
                {**p, "residual_rms": None if isinstance(r, str) else r.residual_rms}
                for p, r in zip(points, mine)]
        best.append(chosen)
    return best


def cli_fits(scene, args):
    """The fits of ``daetissue fit`` and, for each, the data label and the directory of
    its fit.json: ``--out`` (joint) or ``--out/<data file stem>`` (``--separately``)."""
    out = Path(args.out) if args.out else Path("runs") / f"{scene.name}-fit"
    data = list(args.data)
    if getattr(args, "columns", None):            # header names, units, a sigma column
        from .fit_data import read_measured
        data = [read_measured(d, args.columns) for d in data]
    results = fit_parallel(
        scene, data, args.parameters, separately=args.separately, starts=args.starts,
        seed=args.seed, jobs=args.jobs, scheduler=args.scheduler,
        bounds=dict(args.bounds or ()), x0=dict(args.x0 or ()), weights=args.weights,
        sigma=getattr(args, "sigma", "rescaled"), jac=args.jac, diff_step=args.diff_step,
        rtol=args.rtol, atol=args.atol, max_nfev=args.max_nfev,
        jacobian=getattr(args, "jacobian", None), profile=getattr(args, "profile", False),
        progress=not getattr(args, "quiet", True))
    if args.separately and len(args.data) > 1:
        return [(d, r, out / Path(d).stem) for d, r in zip(args.data, results)]
    return [(", ".join(args.data), results[0], out)]
