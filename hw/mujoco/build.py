"""The cell compiled into an ``MjModel``: the Panda, the cell, the wrist sensors, the servos, the grasp weld, the light."""

from __future__ import annotations

import mujoco
import numpy as np

from hw import panda
from hw.mujoco.model import (
    MjSceneConfig,
    add_panda,
    build_cell,
)
from hw.mujoco.settings import MjBackendConfig, mj_enum
from taskctl.core.errors import HardwareError


def build_model(cfg: MjBackendConfig, scene: MjSceneConfig) -> tuple[mujoco.MjModel, dict[str, object]]:
    """Compile the cell (``scene``: the built one, the draw applied) into an MjModel."""
    ph = scene.physics
    spec = mujoco.MjSpec()
    spec.modelname = "gear_cell"
    spec.compiler.degree = False  # angles in radians, as the URDF and the config give them
    opt = spec.option
    opt.timestep = ph.time_step
    opt.gravity = [0.0, 0.0, -ph.gravity]
    opt.solver = mj_enum("solver", ph.solver)
    opt.cone = mj_enum("cone", ph.cone)
    opt.integrator = mj_enum("integrator", ph.integrator)
    opt.iterations = ph.iterations
    opt.impratio = ph.impratio
    opt.noslip_iterations = ph.noslip_iterations
    if not ph.multiccd:  # on by default in MuJoCo 4
        opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_MULTICCD)
    spec.stat.extent = 1.0  # so that the clip planes below are in metres
    spec.stat.center = [0.4, 0.0, 0.2]
    vis = spec.visual
    vis.global_.offwidth, vis.global_.offheight = 1280, 960
    vis.headlight.active = 0
    vis.map.znear, vis.map.zfar = cfg.camera.near, cfg.camera.far
    vis.quality.shadowsize = 0
    add_panda(spec, cfg.panda.render_robot, 1.0, ph.contact)
    info = build_cell(spec, scene)
    hand = spec.body(panda.HAND_LINK)
    # the wrench's reference point: the hand link's inertial origin (URDF: 40 mm down the hand's
    # axis from the flange), where pybullet's hand-joint reaction reports it (measured: a 2 N
    # side push at the gear's bottom reads 2 N x 75.9 mm there, 115.9 mm below the flange): the
    # same sensor in both engines, so the torques a touch policy reads mean the same
    hand.add_site(name="ft_site", pos=[float(v) for v in hand.ipos])
    spec.add_sensor(name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE,
                    objname="ft_site")
    spec.add_sensor(name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE, objtype=mujoco.mjtObj.mjOBJ_SITE,
                    objname="ft_site")
    limits = panda.limits()
    pc = cfg.panda
    for name, effort in zip(panda.ARM_JOINTS, limits.effort, strict=True):
        a = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_AFFINE
        a.gainprm = [pc.kp] + [0.0] * 9
        a.biasprm = [0.0, -pc.kp, -pc.kv] + [0.0] * 7
        a.forcelimited, a.forcerange = mujoco.mjtLimited.mjLIMITED_TRUE, [-float(effort), float(effort)]
    for name in panda.FINGER_JOINTS:
        a = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_AFFINE
        a.gainprm = [pc.finger_kp] + [0.0] * 9
        a.biasprm = [0.0, -pc.finger_kp, -pc.finger_kv] + [0.0] * 7
        a.forcelimited, a.forcerange = mujoco.mjtLimited.mjLIMITED_TRUE, [-pc.finger_force, pc.finger_force]
    weld = spec.add_equality(name="grasp", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                             name1=panda.HAND_LINK, name2="gear")
    weld.active = False
    # the weld: MuJoCo's default impedance in translation (it cushions an impact as a grip does: a
    # rigid one gave 100-235 N contact peaks at 8 mm/s), stiff in rotation (WELD_TORQUESCALE): with
    # torquescale 1 the gear tilted 0.11-0.16 deg in the hand on the peg's top (26 um of the play)
    weld.solref = [2 * ph.time_step, 1.0]
    look = scene.look
    light = spec.worldbody.add_light(name="sun", pos=[0.4, 0.0, 2.0])
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    d = np.array(look.light_direction, dtype=float)
    light.dir = (-d / np.linalg.norm(d)).tolist()
    light.castshadow = False
    light.ambient, light.diffuse, light.specular = [look.ambient] * 3, [look.diffuse] * 3, [look.specular] * 3
    spec.worldbody.add_camera(name="render_cam", pos=[0, 0, 1])
    try:
        model = spec.compile()
    except ValueError as exc:
        raise HardwareError(f"mujoco backend: the cell's model does not compile ({exc})") from None
    return model, info
