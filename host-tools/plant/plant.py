#!/usr/bin/env python3
"""The a3rnn-edge plant: one robosuite Lift environment behind a binary protocol.

Thin on purpose (system.md, "Contracts"): it owns the simulator and nothing
else. The demonstrator, IK, timing and metrics live in Rust
(host-tools/loop/src/plant, host-tools/loop/src/demo). The protocol is documented in
host-tools/plant/README.md and ARCHITECTURE.md ("Plant protocol v1"); the
Rust side is host-tools/loop/src/plant/protocol.rs. Keep the three in step.

Frames on stdin/stdout: u32 little-endian payload length, then the payload.
stdout carries protocol frames only: everything robosuite prints goes to
stderr (we swap the file descriptors before importing it).
"""

import os
import struct
import sys

PROTOCOL_VERSION = 1
MAGIC = b"A3PL"

OP_RESET = 1
OP_STEP = 2
OP_OBSERVE = 3
OP_QUIT = 4

STATUS_OK = 0
STATUS_ERR = 1

FLAG_RENDER = 1

IMG = 64
CAMERA = "agentview"
CONTROL_FREQ = 20
KP = 150.0

# Keep the real stdout for frames; point fd 1 at stderr so stray prints from
# robosuite/mujoco can never corrupt the byte stream.
_OUT = os.fdopen(os.dup(1), "wb", buffering=0)
os.dup2(2, 1)
sys.stdout = sys.stderr
_IN = os.fdopen(os.dup(0), "rb", buffering=0)


def _read_exact(n):
    buf = bytearray()
    while len(buf) < n:
        chunk = _IN.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def _read_frame():
    head = _read_exact(4)
    if head is None:
        return None
    (n,) = struct.unpack("<I", head)
    body = _read_exact(n)
    if body is None:
        return None
    return body


def _write_frame(payload):
    _OUT.write(struct.pack("<I", len(payload)) + payload)


def _ok(payload):
    _write_frame(bytes([STATUS_OK]) + payload)


def _err(msg):
    _write_frame(bytes([STATUS_ERR]) + msg.encode("utf-8", "replace"))


def _fatal_hello(msg):
    """Tell the host why start-up failed (it reads a hello frame first)."""
    _write_frame(MAGIC + struct.pack("<H", PROTOCOL_VERSION) + bytes([STATUS_ERR]) + msg.encode("utf-8", "replace"))


try:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    import numpy as np
    import mujoco
    import robosuite
    import robosuite.macros as macros
    from robosuite.controllers import load_part_controller_config
    from robosuite.controllers.composite.composite_controller_factory import refactor_composite_controller_config
except Exception as e:  # noqa: BLE001 - any import failure is reported to the host
    _fatal_hello(f"import failed: {type(e).__name__}: {e}")
    raise SystemExit(3)


class Plant:
    """One Lift environment with cheap rendering and explicit cube placement."""

    def __init__(self):
        macros.IMAGE_CONVENTION = "opencv"
        arm = load_part_controller_config(default_controller="JOINT_POSITION")
        arm["input_type"] = "absolute"
        arm["kp"] = KP
        ctrl = refactor_composite_controller_config(arm, "Panda", ["right"])
        self.env = robosuite.make(
            "Lift",
            robots="Panda",
            controller_configs=ctrl,
            has_renderer=False,
            has_offscreen_renderer=True,
            use_camera_obs=False,  # we render ourselves, only on ticks that ask for it
            use_object_obs=True,
            camera_names=CAMERA,
            camera_heights=IMG,
            camera_widths=IMG,
            control_freq=CONTROL_FREQ,
            hard_reset=False,
            ignore_done=True,
            horizon=100000,
            seed=0,
        )
        self.env.reset()
        sim = self.env.sim
        m = sim.model._model
        # Cheap render settings: no MSAA, a 64×64 offscreen buffer, no shadows or reflections.
        m.vis.quality.offsamples = 0
        m.vis.global_.offwidth = IMG
        m.vis.global_.offheight = IMG
        ctx = sim._render_context_offscreen
        ctx.con.free()
        ctx._set_mujoco_context_and_buffers()
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0

        self.robot = self.env.robots[0]
        self.m = m
        self.d = sim.data._data
        self.qpos_idx = np.array(self.robot._ref_joint_pos_indexes)
        self.qvel_idx = np.array(self.robot._ref_joint_vel_indexes)
        self.finger_idx = np.array(self.robot._ref_gripper_joint_pos_indexes["right"])
        self.site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, self.robot.gripper["right"].important_sites["grip_site"])
        self.cube_body = sim.model.body_name2id(self.env.cube.root_body)
        self.cube_joint = self.env.cube.joints[0]
        self.cube_half = np.array(self.env.cube.size, dtype=np.float64)
        self.table_z = float(self.env.table_offset[2])
        self.cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        self.ticks = 0

    def hello(self):
        return (
            MAGIC
            + struct.pack("<H", PROTOCOL_VERSION)
            + bytes([STATUS_OK])
            + struct.pack(
                "<HHfff3fI",
                IMG,
                IMG,
                float(CONTROL_FREQ),
                KP,
                self.table_z,
                *self.cube_half.tolist(),
                len(self.qpos_idx),
            )
            + f"robosuite {robosuite.__version__} mujoco {mujoco.__version__} MUJOCO_GL={os.environ['MUJOCO_GL']}".encode()
        )

    def reset(self, x, y, yaw, seed):
        env = self.env
        env.rng = np.random.default_rng(seed)
        env.reset()
        # Place the cube exactly where the host asked, resting on the table.
        z = self.table_z + self.cube_half[2]
        quat_wxyz = [np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)]
        env.sim.data.set_joint_qpos(self.cube_joint, np.array([x, y, z, *quat_wxyz]))
        env.sim.data.set_joint_qvel(self.cube_joint, np.zeros(6))
        env.sim.forward()
        self.ticks = 0

    def step(self, targets, gripper, repeat):
        action = np.concatenate([targets, [2.0 * gripper - 1.0]])
        for _ in range(repeat):
            self.env.step(action)
        self.ticks += 1

    def project(self, p):
        """World point -> (column, row) of the upright image, pixel centres at integers.

        A pinhole with MuJoCo's camera conventions (looks along -z, y up, vertical
        field of view `cam_fovy`); the optical axis meets the image at
        ((W-1)/2, (H-1)/2). Done here rather than with robosuite.utils.camera_utils,
        which imports h5py (not among the pinned requirements).
        """
        d = self.d
        rot = d.cam_xmat[self.cam_id].reshape(3, 3)  # columns: camera axes in world
        pc = rot.T @ (np.asarray(p) - d.cam_xpos[self.cam_id])
        f = 0.5 * IMG / np.tan(np.deg2rad(self.m.cam_fovy[self.cam_id]) / 2.0)
        depth = -pc[2]
        col = (IMG - 1) / 2.0 + f * pc[0] / depth
        row = (IMG - 1) / 2.0 - f * pc[1] / depth
        return (float(col), float(row))

    def observe(self, render):
        m, d = self.m, self.d
        q = d.qpos[self.qpos_idx]
        qd = d.qvel[self.qvel_idx]
        fingers = d.qpos[self.finger_idx]
        cube_pos = d.xpos[self.cube_body]
        cube_q = d.xquat[self.cube_body]  # w x y z
        px = self.project(cube_pos)
        jacp = np.zeros((3, m.nv))
        jacr = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, jacr, self.site_id)
        jac = np.vstack([jacp[:, self.qvel_idx], jacr[:, self.qvel_idx]])
        ee_pos = d.site_xpos[self.site_id]
        ee_rot = d.site_xmat[self.site_id]
        success = 1 if self.env._check_success() else 0
        body = struct.pack(
            "<Id7f7f2f3f4f2f3f9f42fB",
            self.ticks,
            float(d.time),
            *q.tolist(),
            *qd.tolist(),
            *fingers.tolist(),
            *cube_pos.tolist(),
            cube_q[1], cube_q[2], cube_q[3], cube_q[0],
            *px,
            *ee_pos.tolist(),
            *ee_rot.tolist(),
            *jac.reshape(-1).tolist(),
            success,
        )
        if render:
            img = self.env.sim.render(width=IMG, height=IMG, camera_name=CAMERA)
            img = np.ascontiguousarray(img[::-1])  # OpenGL rows are bottom-up: flip to row 0 = top
            body += struct.pack("<HH", IMG, IMG) + img.tobytes()
        else:
            body += struct.pack("<HH", 0, 0)
        return body


def main():
    try:
        plant = Plant()
    except Exception as e:  # noqa: BLE001
        import traceback

        traceback.print_exc()
        _fatal_hello(f"environment creation failed: {type(e).__name__}: {e}")
        return 4
    _write_frame(plant.hello())
    while True:
        req = _read_frame()
        if req is None:
            return 0
        if not req:
            _err("empty request")
            continue
        op = req[0]
        try:
            if op == OP_RESET:
                x, y, yaw, seed, flags = struct.unpack("<fffQB", req[1:])
                plant.reset(x, y, yaw, seed)
                _ok(plant.observe(flags & FLAG_RENDER))
            elif op == OP_STEP:
                vals = struct.unpack("<8fHB", req[1:])
                targets = np.array(vals[:7], dtype=np.float64)
                if not np.all(np.isfinite(targets)) or not np.isfinite(vals[7]):
                    _err("step: non-finite joint target or gripper command")
                    continue
                if vals[8] == 0:
                    _err("step: repeat must be at least 1")
                    continue
                plant.step(targets, min(max(vals[7], 0.0), 1.0), vals[8])
                _ok(plant.observe(vals[9] & FLAG_RENDER))
            elif op == OP_OBSERVE:
                (flags,) = struct.unpack("<B", req[1:])
                _ok(plant.observe(flags & FLAG_RENDER))
            elif op == OP_QUIT:
                _ok(b"")
                return 0
            else:
                _err(f"unknown op {op}")
        except struct.error as e:
            _err(f"malformed request for op {op}: {e}")
        except Exception as e:  # noqa: BLE001 - report, keep serving
            import traceback

            traceback.print_exc()
            _err(f"op {op} failed: {type(e).__name__}: {e}")


if __name__ == "__main__":
    sys.exit(main())
