"""What a representation knows of the ground truth: linear-probe R^2, GTC and KNN-MSE (pure numpy, CPU-cheap).

A representation ``Z: [N, d]`` of the ``N`` states of a test set is compared with their ground truth ``G: [N, k]``:

- **ridge R^2** (held out): a ridge regression from standardised ``Z`` to standardised ``G``, fitted on the train part
  of a fixed split (by rollout, :func:`split_rollouts`, where the states come from several rollouts; else by
  contiguous blocks of the one trajectory, :func:`split`), scored on the test part: ``R^2 = 1 - SSE / SST`` per
  component (SST around the test part's mean, as ``sklearn.metrics.r2_score``), overall = the mean over the
  components. The ridge strength is
  chosen per component from :data:`ALPHAS` by leave-one-rollout-out (or leave-one-block-out) cross-validation on the
  train part.
- **GTC** (ground-truth correlation, S-RL Toolbox, Raffin et al. 2019): per ground-truth component, the largest
  absolute Pearson correlation with any representation component, over all ``N`` states; ``gtc_mean`` their mean.
- **KNN-MSE** (Lesort et al. 2017, S-RL Toolbox): for each state its ``k = 5`` nearest neighbours in representation
  space (Euclidean, the state itself left out), the mean over them of the squared Euclidean distance of their ground
  truth to its own; averaged over the states. In the units of ``G`` (0: neighbours in Z are neighbours in G).

Ground-truth components that are constant over the test set (variance below :data:`CONSTANT`) have no R^2 or GTC:
they are reported as NaN and left out of the means.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

ALPHAS = tuple(10.0 ** np.arange(-3, 5))  # ridge strengths tried (on standardised features and targets)
BLOCKS = 20  # one trajectory: cut into this many contiguous blocks ...
TEST_BLOCKS = (1, 5, 9, 13, 17)  # ... these are held out (25 %), spread over the whole trajectory
GAP = 1  # steps of the train part next to a test block that are dropped (neighbouring steps are nearly equal)
TEST_EVERY = 3  # by rollout: rollouts 1, 4, 7, ... are held out (a third)
KNN_K = 5  # S-RL Toolbox
CONSTANT = 1e-10


def split(n: int, blocks: int = BLOCKS, test_blocks: Sequence[int] = TEST_BLOCKS, gap: int = GAP):
    """The fixed train/test split of a trajectory of ``n`` states: contiguous blocks (not single steps, which would
    leak through the trajectory's continuity), ``gap`` steps around each test block dropped from the train part.

    Returns (train indices, test indices, block id of each train index) as int arrays."""
    if n < 2 * blocks:
        raise ValueError(f"a probe needs at least {2 * blocks} states ({blocks} blocks), got {n}")
    bad = [b for b in test_blocks if not 0 <= b < blocks]
    if bad or not test_blocks:
        raise ValueError(f"test blocks {list(test_blocks)} must be a non-empty subset of 0..{blocks - 1}")
    block = np.minimum(np.arange(n) * blocks // n, blocks - 1)
    is_test = np.isin(block, test_blocks)
    near = np.zeros(n, bool)
    for i in np.flatnonzero(is_test):
        near[max(0, i - gap):i + gap + 1] = True
    train = np.flatnonzero(~is_test & ~near)
    return train, np.flatnonzero(is_test), block[train]


def split_rollouts(rollout: np.ndarray, every: int = TEST_EVERY):
    """The fixed train/test split of states from several rollouts (``rollout``: int[N], the rollout of each state):
    rollouts ``1, 1 + every, 1 + 2 every, ...`` are held out whole. Returns (train, test, rollout of each train
    index)."""
    ids = np.unique(rollout)
    if ids.size < 3:
        raise ValueError(f"a split by rollout needs at least 3 rollouts, got {ids.size}")
    is_test = np.isin(rollout, ids[1::every])
    train = np.flatnonzero(~is_test)
    return train, np.flatnonzero(is_test), np.asarray(rollout)[train]


def _standardise(x: np.ndarray, ref: np.ndarray):
    mu, sd = ref.mean(0), ref.std(0)
    sd = np.where(sd > math.sqrt(CONSTANT), sd, 1.0)  # a constant feature becomes 0
    return (x - mu) / sd


def _ridge_predictions(x_tr: np.ndarray, y_tr: np.ndarray, x_te: np.ndarray, alphas: Sequence[float]) -> np.ndarray:
    """Ridge on centred data (x_tr, y_tr centred by the caller): predictions ``[len(alphas), n_te, k]``."""
    u, s, vt = np.linalg.svd(x_tr, full_matrices=False)
    uty = u.T @ y_tr  # [r, k]
    a = np.asarray(alphas, np.float64)[:, None]
    shrink = s / (s**2 + a)  # [n_alpha, r]
    w = np.einsum("rd,ar,rk->adk", vt, shrink, uty)  # [n_alpha, d, k]
    return np.einsum("nd,adk->ank", x_te, w)


def ridge_r2(Z: np.ndarray, G: np.ndarray, train: np.ndarray, test: np.ndarray, groups: np.ndarray,
             alphas: Sequence[float] = ALPHAS) -> dict:
    """Held-out ridge R^2 of each column of ``G: [N, k]`` from ``Z: [N, d]``; ``groups``: the CV fold of each
    ``train`` index (leave one group out). Returns ``{'r2': [k], 'r2_mean', 'alpha': [k]}`` (NaN: constant)."""
    Z, G = np.asarray(Z, np.float64), np.asarray(G, np.float64)
    k = G.shape[1]
    folds = np.unique(groups)
    if folds.size < 2:
        raise ValueError("ridge_r2 needs at least 2 cross-validation groups in the train part")
    cv_err = np.zeros((len(alphas), k))
    for f in folds:
        tr, va = train[groups != f], train[groups == f]
        x_tr, x_va = _standardise(Z[tr], Z[tr]), _standardise(Z[va], Z[tr])
        y_tr, y_va = _standardise(G[tr], G[tr]), _standardise(G[va], G[tr])
        cv_err += np.sum((_ridge_predictions(x_tr, y_tr, x_va, alphas) - y_va) ** 2, axis=1)
    best = np.argmin(cv_err, axis=0)  # [k]
    x_tr, x_te = _standardise(Z[train], Z[train]), _standardise(Z[test], Z[train])
    y_tr, y_te = _standardise(G[train], G[train]), _standardise(G[test], G[train])
    pred = _ridge_predictions(x_tr, y_tr, x_te, alphas)[best, :, np.arange(k)].T  # [n_te, k]
    sst = np.sum((y_te - y_te.mean(0)) ** 2, 0)
    const = (G.var(0) < CONSTANT) | (sst < CONSTANT * len(test))
    r2 = np.where(const, np.nan, 1.0 - np.sum((pred - y_te) ** 2, 0) / np.where(const, 1.0, sst))
    return {"r2": r2, "r2_mean": _nanmean(r2), "alpha": np.asarray(alphas)[best]}


def gtc(Z: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Per column of ``G: [N, k]``, the largest |Pearson correlation| with a column of ``Z: [N, d]``; NaN for a
    constant column of G (a constant column of Z correlates with nothing: 0)."""
    Z, G = np.asarray(Z, np.float64), np.asarray(G, np.float64)
    zc, gc = Z - Z.mean(0), G - G.mean(0)
    zn, gn = np.sqrt(np.sum(zc**2, 0)), np.sqrt(np.sum(gc**2, 0))
    corr = (gc.T @ zc) / np.maximum(gn[:, None] * zn[None, :], 1e-300)
    corr = np.where(zn[None, :] > 0, corr, 0.0)
    out = np.max(np.abs(corr), axis=1) if Z.shape[1] else np.zeros(G.shape[1])
    return np.where(G.var(0) < CONSTANT, np.nan, np.minimum(out, 1.0))


def knn_mse(Z: np.ndarray, G: np.ndarray, k: int = KNN_K) -> float:
    """mean_i (1/k) sum_{j in kNN_Z(i)} |G_i - G_j|^2, the k nearest neighbours of state i in Z (itself excluded;
    ties broken by index)."""
    Z, G = np.asarray(Z, np.float64), np.asarray(G, np.float64)
    if not 1 <= k < Z.shape[0]:
        raise ValueError(f"knn_mse needs 1 <= k < N, got k={k}, N={Z.shape[0]}")
    sq = np.sum(Z**2, 1)
    d = sq[:, None] + sq[None, :] - 2.0 * Z @ Z.T
    np.fill_diagonal(d, np.inf)
    nn = np.argsort(d, axis=1, kind="stable")[:, :k]  # [N, k]
    return float(np.mean(np.sum((G[nn] - G[:, None, :]) ** 2, -1)))


def probe(Z: np.ndarray, G: np.ndarray, names: Sequence[str] | None = None, rollout: np.ndarray | None = None,
          split_args: dict | None = None) -> dict:
    """All three probes of ``Z: [N, d]`` against ``G: [N, k]``; rows: the states of the rollouts in order,
    ``rollout: int[N]`` the rollout of each (None: all of one trajectory). ``split_args``: of :func:`split`.

    Returns a JSON-ready dict: ``r2`` (overall), ``gtc`` (mean), ``knn_mse``, ``components`` (per ground-truth
    component: ``r2``, ``gtc``, ``alpha``), ``dim``, ``split``."""
    Z = np.asarray(Z, np.float64).reshape(len(Z), -1)
    G = np.asarray(G, np.float64)
    if Z.shape[0] != G.shape[0]:
        raise ValueError(f"representation has {Z.shape[0]} states, ground truth {G.shape[0]}")
    if not np.all(np.isfinite(Z)):
        raise ValueError("representation has NaN/inf entries")
    names = list(names) if names is not None else [str(i) for i in range(G.shape[1])]
    if len(names) != G.shape[1]:
        raise ValueError(f"{len(names)} component names for {G.shape[1]} ground-truth components")
    multi = rollout is not None and np.unique(rollout).size > 1
    train, test, groups = split_rollouts(np.asarray(rollout)) if multi else split(len(Z), **(split_args or {}))
    r = ridge_r2(Z, G, train, test, groups)
    g = gtc(Z, G)
    comps = {n: {"r2": _num(r["r2"][i]), "gtc": _num(g[i]), "alpha": float(r["alpha"][i])}
             for i, n in enumerate(names)}
    return {"r2": _num(r["r2_mean"]), "gtc": _num(_nanmean(g)), "knn_mse": knn_mse(Z, G), "dim": int(Z.shape[1]),
            "components": comps,
            "split": {"by": "rollout" if multi else "block", "train": int(train.size), "test": int(test.size)}}


def clock_features(n_states: int, rollouts: int = 1, seed: int = 0, features: int = 20) -> np.ndarray:
    """A representation that knows only the decision index ``t`` of each state (``rollouts`` rollouts of
    ``n_states`` states, in order): ``features`` random Fourier features of ``t`` (smooth, periods from 1/20 to 2
    rollout lengths): the richer floor beside the linear open-loop time, for what time alone explains."""
    rng = np.random.default_rng(seed)
    t = np.tile(np.arange(n_states, dtype=np.float64), rollouts)[:, None]
    w, ph = rng.uniform(0.5, 20, features // 2) / n_states, rng.uniform(0, 2 * np.pi, features // 2)
    return np.c_[np.sin(t * w + ph), np.cos(t * w + ph)]


def scalars(result: dict, prefix: str = "probe/") -> dict[str, float]:
    """A :func:`probe` result as flat scalars: ``probe/r2``, ``probe/gtc``, ``probe/knn_mse``,
    ``probe/r2/<component>``, ``probe/gtc/<component>`` (NaN components left out)."""
    out = {f"{prefix}{k}": float(result[k]) for k in ("r2", "gtc", "knn_mse") if result[k] is not None}
    for name, c in result["components"].items():
        for k in ("r2", "gtc"):
            if c[k] is not None:
                out[f"{prefix}{k}/{name}"] = float(c[k])
    return out


def table(results: dict[str, dict]) -> str:
    """A markdown table of several :func:`probe` results (one row per representation)."""
    names = list(next(iter(results.values()))["components"]) if results else []
    head = ["representation", "dim", "R^2", "GTC", "KNN-MSE"] + [f"R^2 {n}" for n in names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    fmt = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    for label, r in results.items():
        row = [label, str(r["dim"]), fmt(r["r2"]), fmt(r["gtc"]), fmt(r["knn_mse"])]
        row += [fmt(r["components"][n]["r2"]) for n in names]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _nanmean(x: np.ndarray) -> float:
    x = np.asarray(x, np.float64)
    return float(np.mean(x[np.isfinite(x)])) if np.any(np.isfinite(x)) else float("nan")


def _num(x) -> float | None:
    """JSON-safe: NaN -> None."""
    x = float(x)
    return None if math.isnan(x) else x
