#!/usr/bin/env python3
"""Test data for `a3 import`: real robosuite and robomimic HDF5 files of given commands.

Used by host-tools/a3/tests/import_cli.rs (not by `a3` itself). Run with the plant's venv:

    python make_hdf5.py COMMANDS.json OUT_DIR [--robosuite-only]

COMMANDS.json: {"episodes": [{"seed": S, "cube_xy": [x, y], "commands": [[7 targets, gripper 0..1], ...]}]},
the per-tick commands of an `a3 collect` recording. Writes into OUT_DIR:

- demo.hdf5: robosuite's own format, made by robosuite's own code: the plant's environment
  (plant.Plant, the exact env `a3 collect` runs) wrapped in robosuite's DataCollectionWrapper,
  reset the way the plant resets (seeded RNG, cube put at the place), each command held for
  STEPS_PER_TICK env steps as JOINT_POSITION absolute targets, then robosuite's
  `gather_demonstrations_as_hdf5` (imported from robosuite.scripts.collect_human_demonstrations).
- robomimic.hdf5 / robomimic-states.hdf5: robomimic's layout (data/demo_k/{states, actions,
  obs/agentview_image, obs/robot0_joint_pos, obs/robot0_gripper_qpos}, data attr env_args JSON)
  of the same episodes, with and without the obs group. The images are the plant's renders of
  the states stored bottom row first, as robosuite's default "opengl" image convention (which
  robomimic's datasets were rendered with) stores them.
- bad-*.hdf5: one defect each, for the importer's refusals.

--robosuite-only writes demo.hdf5 alone (a training set, not the tests' files).
"""

import json
import os
import shutil
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import plant as plant_mod  # noqa: E402  (swaps stdout to stderr: our prints go there)

import h5py  # noqa: E402
import numpy as np  # noqa: E402
from robosuite.scripts.collect_human_demonstrations import gather_demonstrations_as_hdf5  # noqa: E402
from robosuite.wrappers import DataCollectionWrapper, Wrapper  # noqa: E402

STEPS_PER_TICK = 2  # host-tools/loop/src/demo: one tick = one command held for 2 control steps


class PlacedReset(Wrapper):
    """The plant's reset (`Plant.reset`): seeded RNG, `env.reset()`, the cube at the place.

    Sits inside the DataCollectionWrapper, so the state it captures at the start of an
    episode is the placed one (the wrapper then reloads the model from XML and restores it).
    """

    def __init__(self, env, plant):
        super().__init__(env)
        self.plant = plant
        self.next = None

    def reset(self):
        seed, (x, y) = self.next
        env = self.env
        env.rng = np.random.default_rng(seed)
        ret = env.reset()
        z = self.plant.table_z + self.plant.cube_half[2]
        env.sim.data.set_joint_qpos(self.plant.cube_joint, np.array([x, y, z, 1.0, 0.0, 0.0, 0.0]))
        env.sim.data.set_joint_qvel(self.plant.cube_joint, np.zeros(6))
        env.sim.forward()
        return ret


def make_demo_hdf5(episodes, out_dir):
    p = plant_mod.Plant()
    raw = tempfile.mkdtemp(prefix="a3-dcw-")
    placed = PlacedReset(p.env, p)
    env = DataCollectionWrapper(placed, raw)
    for ep in episodes:
        placed.next = (ep["seed"], ep["cube_xy"])
        env.reset()
        for c in ep["commands"]:
            action = np.array(c[:7] + [2.0 * c[7] - 1.0])
            for _ in range(STEPS_PER_TICK):
                env.step(action)
    env.close()  # flushes the last episode
    # What collect_human_demonstrations.py writes as env_info: json.dumps of its make() config.
    env_info = json.dumps({"env_name": "Lift", "robots": ["Panda"], "controller_configs": p.controller_config})
    gather_demonstrations_as_hdf5(raw, out_dir, env_info)
    shutil.rmtree(raw)


def demos_of(f):
    return sorted(f["data"].keys(), key=lambda k: int(k.split("_")[1]))


def make_robomimic(src, out_dir):
    p = plant_mod.Plant()
    with h5py.File(src, "r") as f:
        env_args = {
            "env_name": "Lift",
            "type": 1,
            "env_kwargs": {"robots": ["Panda"], "control_freq": 20, "camera_names": ["agentview"], "camera_heights": 64, "camera_widths": 64},
        }
        for name, with_obs in [("robomimic.hdf5", True), ("robomimic-states.hdf5", False)]:
            with h5py.File(os.path.join(out_dir, name), "w") as g:
                data = g.create_group("data")
                data.attrs["env_args"] = json.dumps(env_args)
                total = 0
                for k, demo in enumerate(demos_of(f)):
                    s = f["data"][demo]
                    states, actions, xml = s["states"][()], s["actions"][()], s.attrs["model_file"]
                    d = data.create_group(f"demo_{k}")
                    d.attrs["model_file"] = xml
                    d.attrs["num_samples"] = len(states)
                    d.create_dataset("states", data=states)
                    d.create_dataset("actions", data=actions)
                    total += len(states)
                    if not with_obs:
                        continue
                    p.load_model(xml)
                    imgs, q, fingers = [], [], []
                    for st in states:
                        p.set_state(st)
                        img = p.env.sim.render(width=plant_mod.IMG, height=plant_mod.IMG, camera_name=plant_mod.CAMERA)
                        imgs.append(np.ascontiguousarray(img))  # OpenGL order: bottom row first
                        q.append(p.d.qpos[p.qpos_idx].copy())
                        fingers.append(p.d.qpos[p.finger_idx].copy())
                    o = d.create_group("obs")
                    o.create_dataset("agentview_image", data=np.array(imgs, dtype=np.uint8))
                    o.create_dataset("robot0_joint_pos", data=np.array(q))
                    o.create_dataset("robot0_gripper_qpos", data=np.array(fingers))
                data.attrs["total"] = total


def make_bad(src, out_dir):
    def variant(name, edit):
        path = os.path.join(out_dir, name)
        shutil.copy(src, path)
        with h5py.File(path, "r+") as f:
            edit(f)

    variant("bad-no-data.hdf5", lambda f: f.move("data", "demos"))
    variant("bad-task.hdf5", lambda f: f["data"].attrs.__setitem__("env", "Stack"))

    def robot(f):
        info = json.loads(f["data"].attrs["env_info"])
        info["robots"] = ["Sawyer"]
        f["data"].attrs["env_info"] = json.dumps(info)

    variant("bad-robot.hdf5", robot)

    def nan(f):
        s = f["data/demo_2/states"]
        a = s[()]
        a[7, 3] = np.nan
        s[...] = a

    variant("bad-nan.hdf5", nan)

    def short(f):
        d = f["data/demo_1"]
        for k in ("states", "actions"):
            a = d[k][()][:20]
            del d[k]
            d.create_dataset(k, data=a)

    variant("bad-short.hdf5", short)

    def no_states(f):
        del f["data/demo_2/states"]

    variant("bad-no-states.hdf5", no_states)


def main():
    cmds, out_dir = sys.argv[1], sys.argv[2]
    with open(cmds) as f:
        episodes = json.load(f)["episodes"]
    make_demo_hdf5(episodes, out_dir)
    if "--robosuite-only" in sys.argv[3:]:
        return 0
    src = os.path.join(out_dir, "demo.hdf5")
    make_robomimic(src, out_dir)
    make_bad(src, out_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
