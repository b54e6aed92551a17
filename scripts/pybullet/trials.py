#!/usr/bin/env python3
"""The grasp trial's protocol in PyBullet (the engine the paper labeled Letters in), for
`condex bench sim --pybullet`: throughput beside rapier and MuJoCo on the same objects and
grasps.

Reads one JSON job on stdin (written by condex-bench's sim.rs):
  {"config": {...the protocol's numbers...},
   "objects": [{"urdf": PATH, "position": [x, y, z], "quat_xyzw": [...],
                "grasps": [{"center": [x, y, z], "axis": [x, y, z], "width": w}, ...]}]}
and writes one JSON line on stdout: each trial's result and the seconds its trials took.

The same protocol as condex_sim::trial, in PyBullet's terms: the object from its URDF (one
link a part, each with its own inertial and PyBullet's <lateral_friction>), dropped 0.5 mm
and settled; a palm held by a fixed constraint that is moved along the path (the usual
PyBullet gripper, so the palm has a velocity the contacts see); two fingers on prismatic
joints in velocity control with the grasp force as the motor's limit. Frictions multiply
(Bullet's rule, as rapier's here). PyBullet steps at the config's physics.rate_hz, so the
rule's step counts are used as they are. The caller sends only grasps that pass the approach
check on the object as rapier settles it (the check is geometry); PyBullet does not check them
again on its own settled pose, as MuJoCo does. "Both fingers touch" is a finger within the
job's touch_distance_m of the object (getClosestPoints). PyBullet's own solver settings are
kept.
"""

import json
import math
import os
import sys
import time

import pybullet as p

SUCCESS, MISSED, DROPPED, TILTED = 0, 2, 3, 4


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_inv(q):
    return (-q[0], -q[1], -q[2], q[3])


def quat_angle(q):
    return 2.0 * math.acos(min(1.0, abs(q[3])))


def build_hand(c, center, yaw, offset):
    g = c["gripper"]
    half_t = g["finger_thickness_m"] / 2.0
    palm_z = g["finger_length_m"] + g["palm_extents_m"][2] / 2.0
    palm_shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[v / 2.0 for v in g["palm_extents_m"]])
    finger_shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half_t, g["pad_width_m"] / 2.0, g["finger_length_m"] / 2.0])
    z = g["finger_length_m"] / 2.0 - palm_z
    quat = p.getQuaternionFromEuler([0, 0, yaw])
    palm_pos = [center[0], center[1], center[2] + palm_z]
    hand = p.createMultiBody(
        baseMass=10.0,
        baseCollisionShapeIndex=palm_shape,
        basePosition=palm_pos,
        baseOrientation=quat,
        linkMasses=[g["finger_mass_kg"]] * 2,
        linkCollisionShapeIndices=[finger_shape] * 2,
        linkVisualShapeIndices=[-1, -1],
        linkPositions=[[0, 0, z], [0, 0, z]],
        linkOrientations=[[0, 0, 0, 1]] * 2,
        linkInertialFramePositions=[[0, 0, 0]] * 2,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
        linkParentIndices=[0, 0],
        linkJointTypes=[p.JOINT_PRISMATIC] * 2,
        linkJointAxis=[[-1, 0, 0], [1, 0, 0]],
    )
    for k in range(2):
        p.resetJointState(hand, k, offset)
        p.changeDynamics(hand, k, lateralFriction=g["finger_friction"], jointLowerLimit=half_t + 0.0005,
                         jointUpperLimit=g["max_opening_m"] / 2.0 + half_t)
    hold = p.createConstraint(hand, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], palm_pos, childFrameOrientation=quat)
    p.changeConstraint(hold, palm_pos, quat, maxForce=1e5)
    return hand, hold, palm_pos, quat


def trial(c, obj, rest, grasp):
    g, t = c["gripper"], c["trial"]
    dt = 1.0 / c["rate_hz"]
    axis = grasp["axis"]
    yaw = math.atan2(axis[1], axis[0])
    opening = min(grasp["width"] + 2.0 * g["approach_clearance_m"], g["max_opening_m"])
    half_t = g["finger_thickness_m"] / 2.0
    state = p.saveState()
    hand, hold, palm_pos, quat = build_hand(c, grasp["center"], yaw, opening / 2.0 + half_t)
    steps = 0
    try:
        for k in range(2):
            p.setJointMotorControl2(hand, k, p.VELOCITY_CONTROL, targetVelocity=-g["close_speed_m_s"], force=g["grasp_force_n"])
        start, still_needed, still = 5, 4, 0
        for k in range(math.ceil(t["close_time_s"] / dt)):
            p.stepSimulation()
            steps += 1
            speed = max(abs(p.getJointState(hand, j)[1]) for j in range(2))
            if k > start and speed < 0.003:
                still += 1
                if still >= still_needed:
                    break
            else:
                still = 0
        gap = max(0.0, p.getJointState(hand, 0)[0] + p.getJointState(hand, 1)[0] - 2.0 * half_t)
        if gap < 0.002:
            return MISSED, steps
        _, palm_q0 = p.getBasePositionAndOrientation(hand)
        _, obj_q0 = p.getBasePositionAndOrientation(obj)
        rel0 = quat_mul(quat_inv(palm_q0), obj_q0)
        lift, hold_n, shake_n = (math.ceil(t[k] / dt) for k in ("lift_time_s", "hold_time_s", "shake_time_s"))
        every = 8
        total = lift + hold_n + shake_n
        ey = (-math.sin(yaw), math.cos(yaw))
        for k in range(1, total + 1):
            s = min(1.0, k / lift)
            smooth = s * s * (3.0 - 2.0 * s)
            shake = t["shake_amplitude_m"] * math.sin(2 * math.pi * t["shake_frequency_hz"] * max(0, k - lift - hold_n) * dt)
            target = [palm_pos[0] + ey[0] * shake, palm_pos[1] + ey[1] * shake, palm_pos[2] + t["lift_height_m"] * smooth]
            p.changeConstraint(hold, target, quat, maxForce=1e5)
            p.stepSimulation()
            steps += 1
            if k % every == 0 or k == total:
                _, palm_q = p.getBasePositionAndOrientation(hand)
                obj_pos, obj_q = p.getBasePositionAndOrientation(obj)
                tilt = quat_angle(quat_mul(quat_mul(quat_inv(palm_q), obj_q), quat_inv(rel0)))
                if tilt > math.radians(t["max_tilt_deg"]):
                    return TILTED, steps
                if k > lift // 2 and obj_pos[2] - rest < 0.25 * t["lift_height_m"] * smooth:
                    return DROPPED, steps
        obj_z = p.getBasePositionAndOrientation(obj)[0][2]
        reach = c["touch_distance_m"]
        held = all(len(p.getClosestPoints(bodyA=hand, bodyB=obj, distance=reach, linkIndexA=j)) > 0 for j in range(2))
        return (SUCCESS if held and obj_z - rest >= 0.5 * t["lift_height_m"] else DROPPED), steps
    finally:
        p.removeBody(hand)
        p.restoreState(state)
        p.removeState(state)


def main():
    job = json.load(sys.stdin)
    # Bullet's C code may print to fd 1: keep the real stdout for the reply alone.
    reply = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    c = job["config"]
    p.connect(p.DIRECT)
    results, seconds, steps = [], 0.0, 0
    for o in job["objects"]:
        p.resetSimulation()
        p.setGravity(0, 0, -9.81)
        p.setTimeStep(1.0 / c["rate_hz"])
        table = p.createMultiBody(0, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.5, 0.5, 0.025]), basePosition=[0, 0, -0.025])
        p.changeDynamics(table, -1, lateralFriction=c["table_friction"])
        pos = list(o["position"])
        pos[2] += 0.0005
        obj = p.loadURDF(o["urdf"], pos, o["quat_xyzw"])
        for _ in range(c["settle_max_steps"]):
            p.stepSimulation()
        rest = p.getBasePositionAndOrientation(obj)[0][2]
        started = time.perf_counter()
        for grasp in o["grasps"]:
            r, n = trial(c, obj, rest, grasp)
            results.append(r)
            steps += n
        seconds += time.perf_counter() - started
    json.dump({"results": results, "trial_seconds": seconds, "steps": steps, "pybullet": p.getAPIVersion()}, reply)
    reply.write("\n")
    reply.flush()


if __name__ == "__main__":
    main()
