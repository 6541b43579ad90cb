"""A small (mu/mu_w, lambda)-CMA-ES (Hansen, "The CMA Evolution Strategy: A Tutorial",
2016, default parameters) for noisy, low-dimensional costs, with box bounds.

Minimises ``f(x) -> float``. Bounds: a sample outside the box is evaluated at its
projection into the box plus a quadratic penalty on the distance (Hansen's repair-and-
penalise), so the search never renders poses outside it. ``rng`` fixes the sampling.
``should_stop()`` is asked once per generation (cancel flags, clocks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class CmaResult:
    x: np.ndarray          # best point seen (inside the box)
    f: float               # its cost
    evaluations: int
    generations: int
    sigma: float           # final step size
    stop: str              # why it ended: "tolx", "tolfun", "max_evals", "stopped"


def cmaes_minimize(f: Callable[[np.ndarray], float], x0, sigma0: float, *, lower, upper,
                   max_evals: int, rng: np.random.Generator, popsize: int | None = None,
                   tol_x: float = 1e-3, tol_fun: float = 1e-5, penalty: float = 1e-3,
                   should_stop: Callable[[], bool] | None = None) -> CmaResult:
    """Minimise ``f`` from ``x0`` with initial step ``sigma0`` (same units as ``x``).

    ``tol_x``: stop when every coordinate's standard deviation is below it; ``tol_fun``:
    stop when the best costs of the last 10 generations and the current one span less.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    n = x0.size
    lam = int(popsize or 4 + int(3 * math.log(n)))
    mu = lam // 2
    w = math.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1.0 / float(w @ w)
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    cs = (mueff + 2) / (n + mueff + 5)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    chin = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))

    mean, sigma = np.clip(x0, lo, hi), float(sigma0)
    C, B, D = np.eye(n), np.eye(n), np.ones(n)
    pc, ps = np.zeros(n), np.zeros(n)
    best_x, best_f = mean.copy(), math.inf
    evals = gen = 0
    history: list[float] = []
    stop = "max_evals"
    while evals + lam <= max_evals:
        if should_stop is not None and should_stop():
            stop = "stopped"
            break
        z = rng.standard_normal((lam, n))
        y = (z * D) @ B.T
        x = mean + sigma * y
        xin = np.clip(x, lo, hi)
        cost = np.empty(lam)
        for k in range(lam):
            fk = float(f(xin[k]))
            cost[k] = fk + penalty * float(np.sum((x[k] - xin[k]) ** 2))
            if fk < best_f:
                best_f, best_x = fk, xin[k].copy()
        evals += lam
        gen += 1
        order = np.argsort(cost)
        ysel = y[order[:mu]]
        yw = w @ ysel
        mean = mean + sigma * yw
        # C^(-1/2) y_w = B diag(1/D) B^T y_w
        ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * (B @ ((B.T @ yw) / D))
        hsig = (np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * gen)) / chin
                < 1.4 + 2 / (n + 1))
        pc = (1 - cc) * pc + hsig * math.sqrt(cc * (2 - cc) * mueff) * yw
        C = ((1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (not hsig) * cc * (2 - cc) * C)
             + cmu * (ysel.T * w) @ ysel)
        sigma *= math.exp((cs / damps) * (np.linalg.norm(ps) / chin - 1))
        C = np.triu(C) + np.triu(C, 1).T
        evals_d, B = np.linalg.eigh(C)
        D = np.sqrt(np.maximum(evals_d, 1e-20))
        history.append(float(cost[order[0]]))
        if sigma * math.sqrt(float(np.max(np.diag(C)))) < tol_x:
            stop = "tolx"
            break
        if len(history) > 10 and max(history[-11:]) - min(history[-11:]) < tol_fun:
            stop = "tolfun"
            break
    return CmaResult(best_x, float(best_f), evals, gen, float(sigma), stop)
