"""The cheetah's zero-action rest under MuJoCo settings (BENCHMARKS.md, "Parity"): C MuJoCo on the env's own model
file, 250 decisions (16 sub-steps each) from the srl start, PyBullet's link damping emulated per sub-step as
``envs_mjx.physics.damping_xfrc`` computes it (from the sub-step's own forward pass). Prints, per setting and start
(the file's, then N(0, 1e-6) perturbations of the joint angles), the torso height at decision 250 and the
decisions at or below the alive threshold (0.3 m). PyBullet's cheetah rests at 0.304 m, never fallen.

    python scripts/cheetah_rest_sweep.py            # about 3 minutes on a CPU core
"""

from __future__ import annotations

import itertools
import os

import mujoco
import numpy as np

XML = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "envs_mjx", "assets", "cheetah.xml")
DECISIONS, SUBSTEPS_PER_DECISION, ALIVE = 250, 16, 0.3


def damping(m: mujoco.MjModel, d: mujoco.MjData, k: float) -> np.ndarray:
    """envs_mjx.physics.damping_xfrc in numpy (after mj_fwdPosition and mj_fwdVelocity)."""
    rot, lin = d.cvel[:, :3], d.cvel[:, 3:]
    v = lin + np.cross(rot, d.xipos - d.subtree_com[m.body_rootid])
    ximat = d.ximat.reshape(-1, 3, 3)
    w = np.einsum("bji,bj->bi", ximat, rot)
    f = -m.body_mass[:, None] * v * (k + k * np.linalg.norm(v, axis=-1, keepdims=True))
    tq = -np.einsum("bij,bj->bi", ximat, m.body_inertia * w * (k + k * np.linalg.norm(w, axis=-1, keepdims=True)))
    x = np.concatenate([f, tq], -1)
    x[0] = 0.0
    return x


def rest(setting: dict, seed: int | None, k: float = 0.04) -> np.ndarray:
    """Torso heights after each of the DECISIONS zero-action decisions under ``setting`` (MjOption fields, or
    ``solref`` for every geom)."""
    m = mujoco.MjModel.from_xml_path(XML)
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
    for key, value in setting.items():
        if key == "solref":
            m.geom_solref[:] = value
        else:
            setattr(m.opt, key, value)
    d = mujoco.MjData(m)
    if seed is not None:
        d.qpos[3:] += np.random.default_rng(seed).normal(0, 1e-6, 6)
    mujoco.mj_forward(m, d)
    z = []
    for t in range(DECISIONS * SUBSTEPS_PER_DECISION):
        if k > 0:
            mujoco.mj_fwdPosition(m, d)
            mujoco.mj_fwdVelocity(m, d)
            d.xfrc_applied[:] = damping(m, d, k)
        mujoco.mj_step(m, d)
        if t % SUBSTEPS_PER_DECISION == SUBSTEPS_PER_DECISION - 1:
            z.append(d.xpos[1][2])
    return np.array(z)


def settings() -> dict[str, dict]:
    out = {"the file's (Newton, 4 iterations)": {}}
    out.update({f"Newton, {it} iterations": {"iterations": it, "ls_iterations": max(8, it)} for it in (10, 50, 100)})
    out["Newton, 100 iterations, tolerance 1e-10"] = {"iterations": 100, "ls_iterations": 50, "tolerance": 1e-10}
    out["PGS, 50 iterations"] = {"solver": mujoco.mjtSolver.mjSOL_PGS, "iterations": 50}
    out["CG, 50 iterations"] = {"solver": mujoco.mjtSolver.mjSOL_CG, "iterations": 50}
    out["implicitfast"] = {"integrator": mujoco.mjtIntegrator.mjINT_IMPLICITFAST}
    out["RK4"] = {"integrator": mujoco.mjtIntegrator.mjINT_RK4}
    out.update({f"contact solref ({tc}, {dr})": {"solref": [tc, dr]}
                for tc, dr in itertools.product((0.02, 0.01, 0.005), (1.0, 2.0, 4.0))})
    return out


def main() -> None:
    for label, setting in settings().items():
        cells = []
        for seed in (None, 1, 2):
            z = rest(setting, seed)
            cells.append(f"{z[-1]:.3f} / {int(np.sum(z <= ALIVE))}")
        print(f"{label:42s} z at 250 / decisions fallen, 3 starts: " + "  ".join(cells), flush=True)


if __name__ == "__main__":
    main()
