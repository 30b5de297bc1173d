"""The PyBullet ensemble statistics of ``scripts/parity_torque.py``: envelopes and the cheetah's rest height.

The original runs PyBullet without ``deterministicOverlappingPairs``: after the first contact, repeats of the same
actions give different trajectories (spec 13). ``envelope`` measures an MJX trajectory against an ensemble of such
runs, on the same scale as the ensemble measures itself: for each run i, the envelope (per decision and qpos
component, min..max) of the other N - 1 runs; the fraction of decisions 1..h at which run i lies inside it
(``bullet_in_others``, the mean over i) and at which the MJX trajectory lies inside it (``mjx_in_ensemble``, the
mean over the same N envelopes). Both are reported per qpos component and for the root (rootx, rootz, rooty) and the
6 joints pooled. A value counts as inside within ``TOL`` of the envelope (before the first contact every run is
identical and the envelope has zero width).

Which of its trajectories the non-deterministic set-up gives depends on the process (the broadphase's pair order):
repeats in one process mostly give the same trajectory again, so ``parity_torque.nondeterminism`` runs each member of
the ensemble in a process of its own, as each run of the original is.
"""

from __future__ import annotations

import numpy as np

TOL = 1e-6  # inside = within [min - TOL, max + TOL]
ROOT = slice(0, 3)  # cheetah qpos: rootx, rootz, rooty, then the 6 joints
JOINTS = slice(3, None)


def _inside(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return (x >= lo - TOL) & (x <= hi + TOL)


def envelope(ensemble: np.ndarray, runs: dict[str, np.ndarray], horizons) -> dict:
    """``ensemble``: qpos of N PyBullet runs [N, T + 1, nq]; ``runs``: name -> qpos [T + 1, nq] of the same
    actions. Per horizon h (decisions 1..h): the inside fractions of the module docstring."""
    ens = np.asarray(ensemble, np.float64)
    n = len(ens)
    if n < 3:
        raise ValueError(f"an envelope needs >= 3 runs (each against the others); got {n}")
    out = {"runs": n, "tol": TOL}
    for h in horizons:
        s = slice(1, h + 1)
        self_in = np.zeros((n, ens.shape[-1]))
        run_in = {k: np.zeros((n, ens.shape[-1])) for k in runs}
        for i in range(n):
            others = np.delete(ens[:, s], i, axis=0)
            lo, hi = others.min(0), others.max(0)
            self_in[i] = _inside(ens[i, s], lo, hi).mean(0)
            for k, q in runs.items():
                run_in[k][i] = _inside(np.asarray(q, np.float64)[s], lo, hi).mean(0)

        def summary(frac):
            per = frac.mean(0)
            return {"per_qpos": per.tolist(), "root": float(per[ROOT].mean()), "joints": float(per[JOINTS].mean())}

        out[str(h)] = {"bullet_in_others": summary(self_in), **{f"{k}_in_ensemble": summary(v)
                                                                for k, v in run_in.items()}}
    return out


def returns(ensemble_rewards: np.ndarray, runs: dict[str, np.ndarray], horizons) -> dict:
    """Per horizon: the ensemble's return range and each run's return (rewards of decisions 1..h)."""
    ens = np.asarray(ensemble_rewards, np.float64)
    out = {}
    for h in horizons:
        r = ens[:, :h].sum(1)
        out[str(h)] = {"bullet_min": float(r.min()), "bullet_max": float(r.max()),
                       **{k: float(np.sum(v[:h])) for k, v in runs.items()}}
    return out


def rest_height(torso_z0: float, bullet_qpos: np.ndarray, runs: dict[str, np.ndarray], alive_z: float,
                at=(10, 50, 100, 250)) -> dict:
    """Zero action: the torso height (``torso_z0`` + rootz) of PyBullet and of each run at a few decisions, the
    largest |dz| against PyBullet over decisions 1..T and over 1..100, and the decisions with z <= ``alive_z``
    (counted as fallen)."""
    zb = torso_z0 + np.asarray(bullet_qpos, np.float64)[:, 1]
    out = {"bullet": {"z_at": {str(t): float(zb[t]) for t in at if t < len(zb)},
                      "fallen_decisions": int(np.sum(zb[1:] <= alive_z))}}
    for k, q in runs.items():
        z = torso_z0 + np.asarray(q, np.float64)[:, 1]
        dz = np.abs(z - zb)
        out[k] = {"z_at": {str(t): float(z[t]) for t in at if t < len(z)}, "max_abs_dz": float(dz[1:].max()),
                  "max_abs_dz_100": float(dz[1:101].max()), "fallen_decisions": int(np.sum(z[1:] <= alive_z)),
                  "first_decision_beyond_0.01": int(np.argmax(dz > 0.01)) if np.any(dz > 0.01) else None}
    return out


def markdown(report: dict) -> list[str]:
    """README rows: the envelope fractions (per sequence, at the longest horizon), the returns and the rest."""
    rows = []
    env_rep = report.get("bullet_envelope")
    if env_rep:
        h = str(report["horizons"][-1])
        rows += ["", f"| envelope of the PyBullet ensemble, h = {h} | root | joints | per qpos "
                 "(rootx rootz rooty bthigh bshin bfoot fthigh fshin ffoot) |", "|---|---|---|---|"]
        for seq, per in env_rep.items():
            for k, m in per[h].items():
                label = "one PyBullet run in the others'" if k == "bullet_in_others" else k.replace(
                    "_in_ensemble", "") + " in PyBullet's"
                rows.append(f"| {seq} ({per['runs']} runs): {label} | {100 * m['root']:.0f} % | "
                            f"{100 * m['joints']:.0f} % | " + " ".join(f"{100 * v:.0f}" for v in m["per_qpos"])
                            + " |")
    ret = report.get("bullet_ensemble_returns")
    if ret:
        h = str(report["horizons"][-1])
        names = [k for k in next(iter(ret.values()))[h] if not k.startswith("bullet_")]
        rows += ["", f"| return at h = {h} | PyBullet ensemble range | " + " | ".join(names) + " |",
                 "|---|---|" + "---|" * len(names)]
        for seq, per in ret.items():
            m = per[h]
            rows.append(f"| {seq} | {m['bullet_min']:.1f} .. {m['bullet_max']:.1f} | "
                        + " | ".join(f"{m[k]:.1f}" for k in names) + " |")
    rest = report.get("rest_height")
    if rest:
        ts = list(rest["bullet"]["z_at"])
        rows += ["", "| zero action, torso z (m) | " + " | ".join(f"decision {t}" for t in ts)
                 + " | max abs dz (1..100 / all) | decisions fallen |", "|---|" + "---|" * (len(ts) + 2)]
        for k, m in rest.items():
            dz = "-" if k == "bullet" else f"{m['max_abs_dz_100']:.3f} / {m['max_abs_dz']:.3f}"
            rows.append(f"| {k} | " + " | ".join(f"{m['z_at'][t]:.3f}" for t in ts) + f" | {dz} | "
                        f"{m['fallen_decisions']} |")
    return rows

