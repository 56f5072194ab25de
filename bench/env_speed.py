"""Policy steps per second of DualArmPegInHole-v0 vs a bare PyBullet loop, per action space.

The bare loop has the same two arms (same generated URDFs, same base poses), the same control laws
(the same pure functions from envs.controllers, at the same physics rate and solver substeps), and
nothing else: no observation, goal, reward, contact query, validation or recording. The ratio
env / bare is the share of the env's speed its Python bookkeeping leaves; the goal is >= 0.7.

    .venv/bin/python bench/env_speed.py [--steps 2000] [--repeats 3]

Both loops run in this one process, alternately, and the best of ``--repeats`` is kept for each.
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np
import pybullet

import envs
from envs import controllers as ctl
from envs.assets import ARM_JOINTS, EE_LINK, PegHoleGeometry, hole_urdf, peg_urdf
from envs.dual_arm_env import BASE_SEPARATION_M, BASE_YAW, PROFILES, Q_HOME
from envs.sim import CachedBulletClient
from envs.rotations import orientation_error, quat_to_matrix, rotvec_to_matrix


EPISODE = 400  # both loops start over from the home pose every 400 steps, as the env's TimeLimit does


def random_actions(action_space: str, steps: int, seed: int) -> np.ndarray:
    """The one action sequence both loops replay, (steps, 2, arm_dim) in [-1, 1]."""
    arm_dim = ctl.arm_action_dim(action_space, fixed_orientation=False)
    return np.random.default_rng(seed).uniform(-1, 1, size=(steps, 2, arm_dim))


def env_loop(action_space: str, actions: np.ndarray) -> float:
    # initial_offset=0: every episode starts at the home pose, like the bare loop.
    env = gym.make(envs.ENV_ID, action_space=action_space, clearance_mm=2.0, initial_offset=0.0)
    flat = actions.reshape(len(actions), -1).astype(np.float32)
    env.reset(seed=0)
    start = time.perf_counter()
    for t, a in enumerate(flat):
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated or (t + 1) % EPISODE == 0:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return len(flat) / elapsed


def bare_loop(action_space: str, actions: np.ndarray) -> float:
    """The same arms, physics settings and control laws, written straight against pybullet."""
    profile = PROFILES["sim"]
    c = CachedBulletClient(connection_mode=pybullet.DIRECT)
    c.setGravity(0, 0, -9.81)
    c.setPhysicsEngineParameter(fixedTimeStep=profile.dt, numSubSteps=profile.solver_substeps)
    import pybullet_data

    c.loadURDF(pybullet_data.getDataPath() + "/plane.urdf", useFixedBase=True)
    geometry = PegHoleGeometry(clearance_mm=2.0)
    quat = c.getQuaternionFromEuler([0, 0, BASE_YAW])
    bodies, base_rots = [], []
    for urdf, x, q0 in ((peg_urdf(geometry), -BASE_SEPARATION_M / 2, Q_HOME[0]), (hole_urdf(geometry), BASE_SEPARATION_M / 2, Q_HOME[1])):
        b = c.loadURDF(str(urdf), [x, 0, 0], quat, useFixedBase=True, flags=c.URDF_USE_IMPLICIT_CYLINDER)
        c.setJointMotorControlArray(b, ARM_JOINTS, c.VELOCITY_CONTROL, forces=[0.0] * 7)
        for j in ARM_JOINTS:
            c.changeDynamics(b, j, maxJointVelocity=float(10 * ctl.PANDA_VELOCITY_LIMITS[j]))
        bodies.append(b)
        base_rots.append(quat_to_matrix(quat))
    start_state = c.saveState()

    def reset() -> None:
        c.restoreState(start_state)
        for b, q0 in zip(bodies, Q_HOME):
            for j in ARM_JOINTS:
                c.resetJointState(b, j, q0[j], 0.0)

    reset()
    steps = len(actions)
    tau_max = ctl.PANDA_TORQUE_LIMITS
    zeros = [0.0] * 7
    jp, ci = ctl.JointPositionController, ctl.CartesianImpedanceController
    kp_j, kv_j = jp.omega**2, 2 * jp.omega
    kp_c = np.array([ci.kp_pos] * 3 + [ci.kp_ori] * 3)
    low = np.array([ctl.VariableImpedanceController.kp_pos_range[0]] * 3 + [ctl.VariableImpedanceController.kp_ori_range[0]] * 3)
    high = np.array([ctl.VariableImpedanceController.kp_pos_range[1]] * 3 + [ctl.VariableImpedanceController.kp_ori_range[1]] * 3)

    def read(b):
        js = c.getJointStates(b, ARM_JOINTS)
        q = np.array([s[0] for s in js])
        qd = np.array([s[1] for s in js])
        ls = c.getLinkState(b, EE_LINK, computeLinkVelocity=1, computeForwardKinematics=1)
        return q, qd, np.array(ls[4]), quat_to_matrix(ls[5]), np.concatenate([ls[6], ls[7]])

    start = time.perf_counter()
    for t in range(steps):
        targets = []
        for i, b in enumerate(bodies):
            q, qd, pos, rot, vel = read(b)
            a = actions[t, i]
            if action_space == "joint_position":
                targets.append(q + jp.dq_max * a)
            else:
                kp = kp_c if action_space == "cartesian_impedance" else scale(a[6:], low, high)
                targets.append((pos + ci.dp_max * a[:3], rotvec_to_matrix(ci.drot_max * a[3:6]) @ rot, kp))
        for k in range(4):
            for i, b in enumerate(bodies):
                if action_space == "joint_position" and k > 0:  # joint control reads the joints only, as the env does
                    js = c.getJointStates(b, ARM_JOINTS)
                    q, qd = np.array([s[0] for s in js]), np.array([s[1] for s in js])
                else:
                    q, qd, pos, rot, vel = read(b)
                qs = q.tolist()
                g = np.array(c.calculateInverseDynamics(b, qs, zeros, zeros))
                m = np.array(c.calculateMassMatrix(b, qs))
                if action_space == "joint_position":
                    tau = ctl.mass_weighted_pd_torque(m, q, qd, targets[i], kp_j, kv_j, g)
                else:
                    jl, ja = c.calculateJacobian(b, EE_LINK, [0, 0, 0], qs, zeros, zeros)
                    jac = np.vstack([base_rots[i] @ np.array(jl), base_rots[i] @ np.array(ja)])
                    p_des, r_des, kp = targets[i]
                    dx = np.concatenate([p_des - pos, orientation_error(r_des, rot)])
                    minv_jt = np.linalg.solve(m, jac.T)
                    lam = ctl.operational_space_inertia(jac, m, minv_jt=minv_jt)
                    ns = ctl.nullspace_torque(jac, m, lam, q, qd, Q_HOME[i], ci.kp_null, ci.kv_null, minv_jt=minv_jt)
                    tau = ctl.cartesian_impedance_torque(jac, lam, dx, vel, kp, ctl.critical_damping(kp), g, ns)
                c.setJointMotorControlArray(b, ARM_JOINTS, c.TORQUE_CONTROL, forces=np.clip(tau, -tau_max, tau_max).tolist())
            c.stepSimulation()
        if (t + 1) % EPISODE == 0:
            reset()
    elapsed = time.perf_counter() - start
    c.disconnect()
    return steps / elapsed


def scale(a, low, high):
    return ctl.scale_unit_to_range(a, low, high)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="policy steps per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per loop; the best is kept")
    args = parser.parse_args()
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()} pybullet {pybullet.getAPIVersion()}")
    print(f"{'action_space':<22}{'env steps/s':>12}{'bare steps/s':>14}{'env/bare':>10}")
    worst = np.inf
    for action_space in envs.ACTION_SPACES:
        env_best = bare_best = 0.0
        actions = random_actions(action_space, args.steps, seed=0)
        for _ in range(args.repeats):
            env_best = max(env_best, env_loop(action_space, actions))
            bare_best = max(bare_best, bare_loop(action_space, actions))
        ratio = env_best / bare_best
        worst = min(worst, ratio)
        print(f"{action_space:<22}{env_best:>12.0f}{bare_best:>14.0f}{ratio:>10.2f}")
    print(f"worst ratio {worst:.2f} (goal >= 0.70): {'met' if worst >= 0.7 else 'NOT met'}")


if __name__ == "__main__":
    main()
