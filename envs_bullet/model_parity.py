"""Both engines' reading of the shared MJCF files (``envs_mjx/assets/{name}.xml``): PyBullet (the original's
engine, through ``envs_bullet.torque.TorqueBulletEnv``) against MuJoCo/MJX, compared to 1e-6."""

from __future__ import annotations

import numpy as np
import pybullet as p

from envs_bullet.torque import TorqueBulletEnv, asset_path

PARITY_TOL = 1e-6  # PyBullet parses the MJCF numbers as float32 (relative error <= 6e-8), MuJoCo as float64


def _mat(quat_xyzw) -> np.ndarray:
    return np.asarray(p.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)


def _capsule_distance(point: np.ndarray, pos: np.ndarray, mat: np.ndarray, size: np.ndarray) -> float:
    """Distance from ``point`` to the surface of a MuJoCo capsule (radius size[0], half-length size[1])."""
    local = mat.T @ (point - pos)
    z = np.clip(local[2], -size[1], size[1])
    return float(np.linalg.norm(local - np.array([0.0, 0.0, z])) - size[0])


def view_to_pose(view) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and frame (columns x right, y up, z back: MuJoCo's cam_xmat) of an OpenGL view matrix."""
    v = np.asarray(view, np.float64).reshape(4, 4, order="F")  # pybullet matrices are column-major
    rot = v[:3, :3].T
    return -rot @ v[:3, 3], rot


def model_parity(name: str, num_configs: int = 3, seed: int = 0) -> dict:
    """Both engines' reading of ``envs_mjx/assets/{name}.xml``, compared.

    Returns ``{"checks": {check: {"max_abs_err", "n", "ok"}}, "ok": bool, "tol": PARITY_TOL, "notes": [...]}``.
    Everything is compared at the reset state and at ``num_configs`` random configurations: body masses,
    inertias and inertial frames; joint types, ranges, damping, friction, armature, stiffness, world axes and
    anchors; body frames; geoms (PyBullet's visual sizes and frames; the collision shapes through exact
    closest-point distances to probe spheres, which also covers ``fromto`` capsules, whose frame PyBullet's
    API does not report); actuator gains, joints and control range; timestep and gravity; floor friction
    (Bullet multiplies, MuJoCo's floor has priority) and height; the tracking camera's pose and field of view
    (MJX env's ``camera`` against the original's view and projection matrices).
    """
    import mujoco
    from mujoco import mjx

    import envs_mjx

    env = TorqueBulletEnv(name, render=False)
    pb, robot = env.client, env.robot
    m = mujoco.MjModel.from_xml_path(asset_path(name))
    d = mujoco.MjData(m)
    menv = envs_mjx.make(name)
    rng = np.random.RandomState(seed)
    errs: dict[str, list[float]] = {}
    notes: list[str] = []

    def add(key, a, b):
        err = np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))
        errs.setdefault(key, []).append(float(err.max()) if err.size else 0.0)

    def mj_name(obj, i):
        return mujoco.mj_id2name(m, obj, i)

    links = env._link_index
    # ---- bodies: masses, inertias, inertial frames (PyBullet links with the body's name)
    for b in range(1, m.nbody):
        bn = mj_name(mujoco.mjtObj.mjOBJ_BODY, b)
        info = pb.getDynamicsInfo(robot, links[bn])
        add("body_mass", info[0], m.body_mass[b])
        add("body_inertia", info[2], m.body_inertia[b])
        add("body_inertial_pos", info[3], m.body_ipos[b])
        iq = m.body_iquat[b]
        add("body_inertial_rot", _mat(info[4]), _mat([iq[1], iq[2], iq[3], iq[0]]))
    bullet_mass = sum(pb.getDynamicsInfo(robot, j)[0] for j in range(-1, env.num_links))
    add("total_mass", bullet_mass, m.body_mass.sum())
    # ---- joints
    jtype = {int(mujoco.mjtJoint.mjJNT_SLIDE): p.JOINT_PRISMATIC, int(mujoco.mjtJoint.mjJNT_HINGE): p.JOINT_REVOLUTE}
    for j in range(m.njnt):
        jn = mj_name(mujoco.mjtObj.mjOBJ_JOINT, j)
        info = pb.getJointInfo(robot, env._joint_index[jn])
        add("joint_type", info[2] != jtype[int(m.jnt_type[j])], 0)
        lo, hi = info[8], info[9]
        if m.jnt_limited[j]:
            add("joint_range", (lo, hi), m.jnt_range[j])
        else:
            add("joint_range", lo <= hi, 0)  # PyBullet: lower > upper = no limit
        dof = m.jnt_dofadr[j]
        add("joint_damping", info[6], m.dof_damping[dof])
        add("joint_friction", info[7], m.dof_frictionloss[dof])
        add("joint_armature", 0.0, m.dof_armature[dof])  # PyBullet has no armature
        add("joint_stiffness", 0.0, m.jnt_stiffness[j])  # nor joint springs
    # ---- actuators: the original's torque control against the MJCF motors
    for k in range(m.nu):
        add("actuator_joint", mj_name(mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[k, 0]) != env.spec.actuated[k], 0)
        add("actuator_gain", m.actuator_gear[k, 0], env.gains[k])
        add("actuator_ctrlrange", m.actuator_ctrlrange[k], (-1.0, 1.0))
    add("actuator_count", m.nu, env.action_size)
    # ---- physics options
    params = pb.getPhysicsEngineParameters()
    add("timestep", menv.mj_model.opt.timestep * menv.config.substeps, params["fixedTimeStep"])
    add("substeps", menv.config.substeps, params["numSubSteps"])
    add("gravity", m.opt.gravity, [params[f"gravityAcceleration{a}"] for a in "XYZ"])
    # ---- friction against the floor: Bullet multiplies the two, MuJoCo takes the floor's (priority)
    floor_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    floor_mu = pb.getDynamicsInfo(env.floor, -1)[1]
    contact_geoms = [g for g in range(m.ngeom) if g != floor_geom
                     and (m.geom_contype[g] & m.geom_conaffinity[floor_geom]
                          or m.geom_conaffinity[g] & m.geom_contype[floor_geom])]
    for g in contact_geoms:
        bn = mj_name(mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
        mu_mj = (m.geom_friction[floor_geom, 0] if m.geom_priority[floor_geom] > m.geom_priority[g]
                 else max(m.geom_friction[floor_geom, 0], m.geom_friction[g, 0]))
        add("floor_friction", pb.getDynamicsInfo(robot, links[bn])[1] * floor_mu, mu_mj)
    if not contact_geoms:
        notes.append("no geom collides with the floor in MuJoCo (contype/conaffinity 0): friction not compared")
    # ---- probes for closest-point distances
    sphere = pb.createCollisionShape(p.GEOM_SPHERE, radius=0.01)
    probe = pb.createMultiBody(0, sphere, basePosition=[0, 0, 5])
    probe_r = 0.01

    def bullet_distance(body, link, point):
        pb.resetBasePositionAndOrientation(probe, point.tolist(), [0, 0, 0, 1])
        cps = pb.getClosestPoints(body, probe, 2.0, link, -1)
        return min(c[8] for c in cps) + probe_r if cps else np.inf

    # floor: plane at z = 0 in both
    for x, y in rng.uniform(-3, 3, (3, 2)):
        pt = np.array([x, y, 0.3])
        add("floor_height", bullet_distance(env.floor, -1, pt), pt[2] - m.geom_pos[floor_geom, 2])
    # ---- configurations
    nq = m.nq
    configs = [env.init_qpos_qvel()[0]]
    for _ in range(num_configs):
        q = np.zeros(nq)
        for j in range(m.njnt):
            adr = m.jnt_qposadr[j]
            if m.jnt_limited[j]:
                q[adr] = rng.uniform(*m.jnt_range[j])
            else:
                q[adr] = rng.uniform(-np.pi, np.pi) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE \
                    else rng.uniform(-1.0, 1.0)
        configs.append(q)
    vis_by_body: dict[str, list] = {}
    for vs in pb.getVisualShapeData(robot):
        vis_by_body.setdefault(pb.getJointInfo(robot, vs[1])[12].decode(), []).append(vs)
    for s in env.statics:
        vis_by_body[pb.getBodyInfo(s)[0].decode()] = list(pb.getVisualShapeData(s))
    static_ids = {pb.getBodyInfo(s)[0].decode(): s for s in env.statics}
    for q in configs:
        env.set_state(q, np.zeros(nq))
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        for b in range(1, m.nbody):
            ls = pb.getLinkState(robot, links[mj_name(mujoco.mjtObj.mjOBJ_BODY, b)], computeForwardKinematics=1)
            add("body_frame_pos", ls[4], d.xpos[b])
            add("body_frame_rot", _mat(ls[5]), d.xmat[b].reshape(3, 3))
            add("body_com", ls[0], d.xipos[b])
        for j in range(m.njnt):
            idx = env._joint_index[mj_name(mujoco.mjtObj.mjOBJ_JOINT, j)]
            ls = pb.getLinkState(robot, idx, computeForwardKinematics=1)
            axis = _mat(ls[5]) @ np.asarray(pb.getJointInfo(robot, idx)[13])
            add("joint_axis_world", axis, d.xaxis[j])
            anchor = np.asarray(ls[4])  # PyBullet: the child link frame, after the joint's motion
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE:  # MuJoCo: the anchor before the slide's displacement
                anchor = anchor - axis * q[m.jnt_qposadr[j]]
            add("joint_anchor_world", anchor, d.xanchor[j])
        # geoms
        count: dict[str, int] = {}
        for g in range(m.ngeom):
            if g == floor_geom:
                continue
            if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
                notes.append(f"geom {mj_name(mujoco.mjtObj.mjOBJ_GEOM, g)}: only capsules are compared")
                continue
            b = m.geom_bodyid[g]
            if b == 0:  # a worldbody geom: PyBullet makes it a static body of its own (named after the geom)
                owner = mj_name(mujoco.mjtObj.mjOBJ_GEOM, g)
                body, link = static_ids[owner], -1
                frame_pos, frame_rot = np.zeros(3), np.eye(3)
                same = [g]
            else:
                owner = mj_name(mujoco.mjtObj.mjOBJ_BODY, b)
                body, link = robot, links[owner]
                ls = pb.getLinkState(robot, link, computeForwardKinematics=1)
                frame_pos, frame_rot = np.asarray(ls[4]), _mat(ls[5])
                same = [h for h in range(m.ngeom) if m.geom_bodyid[h] == b]
            k = count.get(owner, 0)
            count[owner] = k + 1
            vs = vis_by_body[owner][k]
            pos, mat, size = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
            add("geom_size", (vs[3][0], vs[3][1]), (2 * size[1], size[0]))  # PyBullet: (length, radius)
            local_pos, local_rot = np.asarray(vs[5]), _mat(vs[6])
            if np.allclose(local_pos, 0) and np.allclose(local_rot, np.eye(3)) and not (
                    np.allclose(m.geom_pos[g], 0) and np.allclose(m.geom_quat[g], [1, 0, 0, 0])):
                # a fromto capsule: PyBullet keeps its end points inside the shape (btMultiSphereShape), the
                # visual frame is the body frame; its pose is checked by the probe distances below
                pass
            else:
                if b and not np.allclose(m.body_ipos[b], 0):
                    notes.append(f"geom {mj_name(mujoco.mjtObj.mjOBJ_GEOM, g)}: visual frame convention "
                                 "(link or inertial frame) not distinguishable")
                add("geom_visual_pos", frame_pos + frame_rot @ local_pos, pos)
                add("geom_visual_rot", frame_rot @ local_rot, mat)
            # closest-point distances from probe points around the geom (to the link's nearest capsule)
            offsets = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (0.7, 0, 0.5),
                       (-0.6, 0.3, -0.6)]
            for off in offsets:
                off = np.asarray(off, np.float64)
                local = off * np.array([size[0], size[0], size[1] + size[0]]) + 0.03 * off / np.linalg.norm(off)
                pt = pos + mat @ local
                want = min(_capsule_distance(pt, d.geom_xpos[h], d.geom_xmat[h].reshape(3, 3), m.geom_size[h])
                           for h in same)
                add("geom_surface_distance", bullet_distance(body, link, pt), want)
        # camera: the MJX env's tracking camera against the original's view matrix
        mdata = mjx.put_data(menv.mj_model, d)
        cam_pos, cam_mat = (np.asarray(x, np.float64) for x in menv.camera(mdata))
        eye, rot = view_to_pose(env.view_matrix())
        add("camera_pos", eye, cam_pos)
        add("camera_rot", rot, cam_mat)
    proj = np.asarray(env.projection_matrix(), np.float64).reshape(4, 4, order="F")
    for fovy in (m.cam_fovy[0], menv.config.fovy):  # the focal length 1 / tan(fovy / 2) of both
        add("camera_focal", proj[1, 1], 1 / np.tan(np.radians(fovy) / 2))
    add("camera_aspect", proj[0, 0], proj[1, 1])
    add("render_size", env.render_size, menv.config.render_size)
    add("image_size", env.image_size, menv.config.image_size)
    pb.removeBody(probe)
    env.close()
    checks = {k: {"max_abs_err": max(v), "n": len(v), "ok": bool(max(v) <= PARITY_TOL)} for k, v in errs.items()}
    return {"checks": checks, "ok": all(c["ok"] for c in checks.values()), "tol": PARITY_TOL,
            "notes": sorted(set(notes))}
