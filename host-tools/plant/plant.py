#!/usr/bin/env python3
"""The a3rnn-edge plant: one robosuite Lift environment behind a binary protocol.

Thin on purpose (system.md, "Contracts"): it owns the simulator and nothing
else. The demonstrator, IK, timing and metrics live in Rust
(host-tools/loop/src/plant, host-tools/loop/src/demo). The protocol is documented in
host-tools/plant/README.md and ARCHITECTURE.md ("Plant protocol v2"); the
Rust side is host-tools/loop/src/plant/protocol.rs. Keep the three in step.

Frames on stdin/stdout: u32 little-endian payload length, then the payload.
stdout carries protocol frames only: everything robosuite prints goes to
stderr (we swap the file descriptors before importing it).
"""

import json
import os
import struct
import sys

PROTOCOL_VERSION = 2
MAGIC = b"A3PL"

OP_RESET = 1
OP_STEP = 2
OP_OBSERVE = 3
OP_QUIT = 4
# v2: reading HDF5 demonstrations (robosuite's demo.hdf5, robomimic) and replaying their states.
OP_H5_TREE = 5
OP_H5_ATTR = 6
OP_H5_READ = 7
OP_LOAD_MODEL = 8
OP_SET_STATE = 9

DTYPE_F64 = 0
DTYPE_U8 = 1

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
        self.controller_config = ctrl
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
        self._bind_sim()

    def _bind_sim(self, loaded=False):
        """Cheap rendering and the ids the observation reads, for the env's current sim.

        Run again whenever the sim is rebuilt (`load_model`): robosuite makes a new MjSim
        and render context from the XML, which has neither our render settings nor the old ids.
        """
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
        if loaded:
            # A loaded model carries its own cube (Lift samples the size per model).
            cube_geom = next(g for g in range(m.ngeom) if m.geom_bodyid[g] == self.cube_body)
            self.cube_half = np.array(m.geom_size[cube_geom], dtype=np.float64)
        else:
            self.cube_half = np.array(self.env.cube.size, dtype=np.float64)
        self.table_z = float(self.env.table_offset[2])
        self.cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        if self.cam_id < 0:
            raise ValueError(f"the model has no camera named {CAMERA}")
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

    def load_model(self, xml):
        """Rebuild the sim from a demonstration's model XML, as robosuite's playback does
        (`edit_model_xml`, `reset_from_xml_string`, `sim.reset`); returns nq, nv, na."""
        env = self.env
        env.reset_from_xml_string(env.edit_model_xml(xml))
        env.sim.reset()
        self._bind_sim(loaded=True)
        return self.m.nq, self.m.nv, self.m.na

    def set_state(self, flat):
        """Put the sim in a flattened MuJoCo state (`[time, qpos, qvel]`, robosuite's
        `sim.get_state().flatten()`) and recompute what follows from it."""
        n = 1 + self.m.nq + self.m.nv
        if self.m.na != 0 or len(flat) != n:
            raise ValueError(
                f"a flattened state of this model has {n} numbers (time, nq {self.m.nq}, nv {self.m.nv}), got {len(flat)}"
            )
        self.env.sim.set_state_from_flattened(np.asarray(flat, dtype=np.float64))
        self.env.sim.forward()

    def project(self, p):
        """World point -> (column, row) of the upright image, pixel centres at integers.

        A pinhole with MuJoCo's camera conventions (looks along -z, y up, vertical
        field of view `cam_fovy`); the optical axis meets the image at
        ((W-1)/2, (H-1)/2). Done here rather than with robosuite.utils.camera_utils,
        which imported h5py when h5py was not among the pinned requirements (it is since
        `a3 import`; this stays, so recorded pixels stay the same).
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


class H5:
    """Read-only access to one HDF5 file at a time, for the host's importer.

    Generic on purpose: the host walks the tree and decides what is a demonstration; this
    only lists nodes, returns attributes as JSON and rows of datasets as bytes.
    """

    def __init__(self):
        self.path = None
        self.f = None

    def open(self, path):
        import h5py

        if self.path != path:
            if self.f is not None:
                self.f.close()
                self.f, self.path = None, None
            if not os.path.isfile(path):
                raise ValueError(f"{path}: no such file")
            if not h5py.is_hdf5(path):
                raise ValueError(f"{path} is not an HDF5 file")
            self.f = h5py.File(path, "r")
            self.path = path
        return self.f

    def tree(self, path):
        import h5py

        f = self.open(path)
        nodes = [{"path": "", "kind": "group", "attrs": sorted(f.attrs.keys())}]

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                nodes.append({"path": name, "kind": "dataset", "shape": list(obj.shape), "dtype": str(obj.dtype), "attrs": sorted(obj.attrs.keys())})
            else:
                nodes.append({"path": name, "kind": "group", "attrs": sorted(obj.attrs.keys())})

        f.visititems(visit)
        return json.dumps(nodes).encode()

    def attr(self, path, node, name):
        f = self.open(path)
        v = (f[node] if node else f).attrs[name]
        if isinstance(v, bytes):
            v = v.decode("utf-8", "replace")
        elif isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        return json.dumps(v).encode()

    def read(self, path, node, start, count):
        f = self.open(path)
        ds = f[node]
        rows = ds[start : start + count] if ds.ndim > 0 else ds[()]
        a = np.asarray(rows)
        if a.dtype == np.uint8:
            code, a = DTYPE_U8, np.ascontiguousarray(a)
        else:
            code, a = DTYPE_F64, np.ascontiguousarray(a, dtype="<f8")
        return struct.pack("<BB", code, a.ndim) + struct.pack(f"<{a.ndim}I", *a.shape) + a.tobytes()


def _strings(body, n):
    """`n` UTF-8 strings, each `u32` length + bytes, then the rest of the body."""
    out = []
    for _ in range(n):
        (k,) = struct.unpack("<I", body[:4])
        if len(body) < 4 + k:
            raise struct.error("string runs past the request")
        out.append(body[4 : 4 + k].decode("utf-8"))
        body = body[4 + k :]
    return out, body


def main():
    try:
        plant = Plant()
    except Exception as e:  # noqa: BLE001
        import traceback

        traceback.print_exc()
        _fatal_hello(f"environment creation failed: {type(e).__name__}: {e}")
        return 4
    _write_frame(plant.hello())
    h5 = H5()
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
            elif op == OP_H5_TREE:
                (path,), _ = _strings(req[1:], 1)
                _ok(h5.tree(path))
            elif op == OP_H5_ATTR:
                (path, node, name), _ = _strings(req[1:], 3)
                _ok(h5.attr(path, node, name))
            elif op == OP_H5_READ:
                (path, node), rest = _strings(req[1:], 2)
                start, count = struct.unpack("<II", rest)
                _ok(h5.read(path, node, start, count))
            elif op == OP_LOAD_MODEL:
                (xml,), _ = _strings(req[1:], 1)
                nq, nv, na = plant.load_model(xml)
                _ok(struct.pack("<III3f", nq, nv, na, *plant.cube_half.tolist()))
            elif op == OP_SET_STATE:
                flags = req[1]
                rest = req[2:]
                if len(rest) % 8:
                    raise struct.error("state is not a whole number of f64")
                flat = np.frombuffer(rest, dtype="<f8")
                if not np.all(np.isfinite(flat)):
                    _err("set_state: non-finite number in the state")
                    continue
                plant.set_state(flat)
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
