"""The Unitree Go1 as a MuJoCo model built with ``mujoco.MjSpec``: offline, primitives only, MJX-ready.

Why generate it rather than load a package's file: MuJoCo Menagerie is not on PyPI (its PyPI
namesake downloads at run time and fails offline), ``robot-descriptions`` clones git at import, and
MuJoCo Playground's Go1 loads Menagerie by ``git clone`` (its ``registry.load`` fails offline).
The physical figures are few, so we write them here, each with its source, and build the model in
code: nothing to download, no mesh files, and exactly the contacts MJX needs.

Figures and sources
- Kinematics, masses, inertias (per link ``<inertial>``: pos, quat, mass, diaginertia), joint axes and
  ranges (abduction ±0.863, hip [-0.686, 4.501], knee [-2.818, -0.888] rad), torque limits
  (23.7 / 23.7 / 35.55 N m), hip offsets (±0.1881, ±0.04675), thigh offset ±0.08, thigh and calf
  0.213 m, foot sphere radius 0.023 m at (0, 0, -0.213) of the calf, foot friction (0.8, 0.02, 0.01),
  foot solimp (0.015, 1, 0.023), joint armature 0.01 and frictionloss 0.2, the "home" standing pose
  (0, 0.9, -1.8) per leg (Menagerie's trunk height 0.27 m sinks the feet; we use the touching height): MuJoCo Menagerie ``unitree_go1/go1.xml`` and MuJoCo
  Playground ``locomotion/go1/xmls/go1_mjx_feetonly.xml`` (both derived from Unitree's URDF,
  BSD-3 / Apache-2.0); numbers only, no file copied.
- Solver options iterations 1, ls_iterations 5, eulerdamp off: Playground's feet-only Go1 XML.
  Integrator: semi-implicit Euler (ours). Playground's ``implicitfast`` blew up in MJX 3.17 here: with
  random actions at batch 64 for 100 control steps, 88 env-steps reached |qvel| > 200 (up to 1e16) with
  implicitfast, 7 with implicitfast + 4 iterations, 0 with Euler (max |qvel| 42). Timestep 0.004 s, Kp 35, Kd 0.5 (as joint damping, Playground joystick sets
  ``dof_damping[6:] = Kd`` and ``gainprm/biasprm`` to Kp): Playground ``go1/joystick.py``
  (``sim_dt``, ``Kp``, ``Kd``).
- Ours: pyramidal friction cone with condim 3 (MJX does not implement condim 1 with the elliptic cone
  that Menagerie uses); the floor is the only other colliding geom; trunk / leg capsules are
  visual-only (contype = conaffinity = 0), so the only contact pairs are the four foot–floor pairs.

Joint / actuator order (qpos[7:], ctrl): FR (hip, thigh, calf), FL, RR, RL, as in Menagerie.
Position actuators: force = Kp (ctrl − q) clipped to the torque limit; damping −Kd q̇ comes from the
joint's damping (explicit with Euler; Kd dt / armature-inclusive inertia is small enough).

``go1_model()`` returns the cached ``mujoco.MjModel``; ``put_go1(model)`` the ``mjx.Model``.
``mjx`` is imported only inside functions, with stdout sent to stderr (its warp probe prints to
stdout, which would corrupt a stdio MCP stream).
"""

from __future__ import annotations

import contextlib
import functools
import sys

import numpy as np

LEGS = ("FR", "FL", "RR", "RL")
HIP_POS = {"FR": (0.1881, -0.04675), "FL": (0.1881, 0.04675), "RR": (-0.1881, -0.04675),
           "RL": (-0.1881, 0.04675)}
THIGH_OFFSET = 0.08  # lateral offset hip -> thigh joint (sign: + left legs)
THIGH_LEN = 0.213
CALF_LEN = 0.213
FOOT_RADIUS = 0.023
ABDUCTION_RANGE = (-0.863, 0.863)
HIP_RANGE = (-0.686, 4.501)
KNEE_RANGE = (-2.818, -0.888)
TORQUE_LIMITS = (23.7, 23.7, 35.55)
STAND_JOINTS = (0.0, 0.9, -1.8)
STAND_QPOS = np.array(STAND_JOINTS * 4, np.float32)
# Trunk height at which the standing pose's feet just touch the floor (1 mm clearance). Menagerie's
# "home" keyframe puts the trunk at 0.27 m, which sinks the feet 1.8 cm into the floor; with the stiff
# foot solimp that launches the robot, so we start from the touching height instead.
STAND_HEIGHT = float(THIGH_LEN * np.cos(STAND_JOINTS[1]) + CALF_LEN * np.cos(STAND_JOINTS[1] + STAND_JOINTS[2])
                     + FOOT_RADIUS + 0.001)
JOINT_LOW = np.array((ABDUCTION_RANGE[0], HIP_RANGE[0], KNEE_RANGE[0]) * 4, np.float32)
JOINT_HIGH = np.array((ABDUCTION_RANGE[1], HIP_RANGE[1], KNEE_RANGE[1]) * 4, np.float32)
TIMESTEP = 0.004
KP = 35.0
KD = 0.5
ARMATURE = 0.01
FRICTIONLOSS = 0.2

TRUNK_INERTIAL = dict(pos=(0.0223, 0.002, -0.0005), quat=(-0.00342088, 0.705204, 0.000106698, 0.708996),
                      mass=5.204, diaginertia=(0.0716565, 0.0630105, 0.0168101))
# Right legs; the left legs mirror y (and the quaternion accordingly), as in Menagerie.
HIP_INERTIAL = {
    "FR": dict(pos=(-0.0049166, 0.00762615, -8.865e-05), quat=(0.507341, 0.514169, 0.495027, 0.482891)),
    "FL": dict(pos=(-0.0049166, -0.00762615, -8.865e-05), quat=(0.482891, 0.495027, 0.514169, 0.507341)),
    "RR": dict(pos=(0.0049166, 0.00762615, -8.865e-05), quat=(0.495027, 0.482891, 0.507341, 0.514169)),
    "RL": dict(pos=(0.0049166, -0.00762615, -8.865e-05), quat=(0.514169, 0.507341, 0.482891, 0.495027)),
}
HIP_MASS, HIP_DIAG = 0.68, (0.000734064, 0.000468438, 0.000398719)
THIGH_RIGHT = dict(pos=(-0.00304722, 0.019315, -0.0305004), quat=(0.65243, -0.0272313, 0.0775126, 0.753383))
THIGH_LEFT = dict(pos=(-0.00304722, -0.019315, -0.0305004), quat=(0.753383, 0.0775126, -0.0272313, 0.65243))
THIGH_MASS, THIGH_DIAG = 1.009, (0.00478717, 0.00460903, 0.000709268)
CALF_INERTIAL = dict(pos=(0.00429862, 0.000976676, -0.146197), quat=(0.691246, 0.00357467, 0.00511118, 0.722592))
CALF_MASS, CALF_DIAG = 0.195862, (0.00149767, 0.00148468, 3.58427e-05)


def _inertial(body, spec_inertial: dict, mass: float, diag) -> None:
    body.ipos = spec_inertial["pos"]
    body.iquat = spec_inertial["quat"]
    body.mass = mass
    body.inertia = diag
    body.explicitinertial = True


def _visual_capsule(body, fromto, radius: float) -> None:
    import mujoco

    g = body.add_geom()
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = fromto
    g.size = (radius, 0.0, 0.0)
    g.contype = 0
    g.conaffinity = 0
    g.group = 2


def build_spec():
    """The Go1 + floor scene as an ``mujoco.MjSpec`` (see the module docstring for every figure)."""
    import mujoco

    spec = mujoco.MjSpec()
    spec.modelname = "go1_feet_only"
    spec.compiler.degree = False  # every angle here is in radians
    opt = spec.option
    opt.timestep = TIMESTEP
    opt.iterations = 1
    opt.ls_iterations = 5
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP

    floor = spec.worldbody.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = (0.0, 0.0, 0.05)
    floor.contype = 1
    floor.conaffinity = 0
    floor.condim = 3

    trunk = spec.worldbody.add_body()
    trunk.name = "trunk"
    trunk.pos = (0.0, 0.0, 0.445)
    _inertial(trunk, TRUNK_INERTIAL, TRUNK_INERTIAL["mass"], TRUNK_INERTIAL["diaginertia"])
    trunk.add_freejoint().name = "root"
    box = trunk.add_geom()
    box.type = mujoco.mjtGeom.mjGEOM_BOX
    box.size = (0.125, 0.04, 0.057)
    box.contype = 0
    box.conaffinity = 0
    box.group = 2

    for leg in LEGS:
        side = 1.0 if leg[1] == "L" else -1.0
        hip = trunk.add_body()
        hip.name = f"{leg}_hip"
        hip.pos = (*HIP_POS[leg], 0.0)
        _inertial(hip, HIP_INERTIAL[leg], HIP_MASS, HIP_DIAG)
        thigh = hip.add_body()
        thigh.name = f"{leg}_thigh"
        thigh.pos = (0.0, side * THIGH_OFFSET, 0.0)
        _inertial(thigh, THIGH_LEFT if side > 0 else THIGH_RIGHT, THIGH_MASS, THIGH_DIAG)
        _visual_capsule(thigh, (0, 0, 0, 0, 0, -THIGH_LEN), 0.015)
        calf = thigh.add_body()
        calf.name = f"{leg}_calf"
        calf.pos = (0.0, 0.0, -THIGH_LEN)
        _inertial(calf, CALF_INERTIAL, CALF_MASS, CALF_DIAG)
        _visual_capsule(calf, (0, 0, 0, 0, 0, -CALF_LEN), 0.01)
        foot = calf.add_geom()
        foot.name = f"{leg}_foot"
        foot.type = mujoco.mjtGeom.mjGEOM_SPHERE
        foot.size = (FOOT_RADIUS, 0.0, 0.0)
        foot.pos = (0.0, 0.0, -CALF_LEN)
        foot.contype = 0
        foot.conaffinity = 1
        foot.condim = 3
        foot.priority = 1
        foot.friction = (0.8, 0.02, 0.01)
        foot.solimp = (0.015, 1.0, 0.023, 0.5, 2.0)

        for body, part, axis, rng, torque in (
                (hip, "hip", (1, 0, 0), ABDUCTION_RANGE, TORQUE_LIMITS[0]),
                (thigh, "thigh", (0, 1, 0), HIP_RANGE, TORQUE_LIMITS[1]),
                (calf, "calf", (0, 1, 0), KNEE_RANGE, TORQUE_LIMITS[2])):
            j = body.add_joint()
            j.name = f"{leg}_{part}_joint"
            j.type = mujoco.mjtJoint.mjJNT_HINGE
            j.axis = axis
            j.range = rng
            j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            j.damping = (KD, 0.0, 0.0)
            j.armature = ARMATURE
            j.frictionloss = FRICTIONLOSS
            a = spec.add_actuator()
            a.name = f"{leg}_{part}"
            a.target = j.name
            a.trntype = mujoco.mjtTrn.mjTRN_JOINT
            a.set_to_position(kp=KP)
            a.ctrlrange = rng
            a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            a.forcerange = (-torque, torque)
            a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE

    key = spec.add_key()
    key.name = "home"
    key.qpos = [0.0, 0.0, STAND_HEIGHT, 1.0, 0.0, 0.0, 0.0, *STAND_QPOS.tolist()]
    key.ctrl = STAND_QPOS.tolist()
    return spec


@functools.lru_cache(maxsize=1)
def go1_model():
    """The compiled Go1 + floor ``mujoco.MjModel`` (built once per process)."""
    return build_spec().compile()


@contextlib.contextmanager
def stdout_to_stderr():
    """Send writes to stdout (Python and file descriptor 1) to stderr for the duration."""
    sys.stdout.flush()
    saved_fd = None
    try:
        import os

        saved_fd = os.dup(1)
        os.dup2(2, 1)
    except OSError:
        saved_fd = None
    saved = sys.stdout
    sys.stdout = sys.stderr
    try:
        yield
    finally:
        sys.stdout = saved
        if saved_fd is not None:
            import os

            sys.stderr.flush()
            os.dup2(saved_fd, 1)
            os.close(saved_fd)


def import_mjx():
    """``mujoco.mjx``, imported with its stdout chatter redirected to stderr."""
    with stdout_to_stderr():
        from mujoco import mjx
    return mjx


@functools.lru_cache(maxsize=1)
def _put_cached():
    return import_mjx().put_model(go1_model())


def put_go1(model=None):
    """The ``mjx.Model`` of ``model`` (default: the cached Go1, whose device copy is cached too)."""
    if model is None:
        return _put_cached()
    return import_mjx().put_model(model)
