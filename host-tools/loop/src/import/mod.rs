//! `a3 import`: demonstrations recorded elsewhere, as dataset episodes.
//!
//! Two HDF5 layouts: robosuite's `demo.hdf5` (what its `DataCollectionWrapper` and
//! `collect_human_demonstrations.py` record: per episode `data/demo_K/states`, the
//! flattened MuJoCo states, `actions`, and attribute `model_file`, the model XML) and
//! robomimic's datasets (the same plus `obs/agentview_image`, `obs/robot0_joint_pos`,
//! `obs/robot0_gripper_qpos`). The plant process reads the file (h5py, plant protocol v2
//! ops `h5_*`): no HDF5 library in Rust.
//!
//! Each episode is replayed in the plant: its model XML loaded, then each tick's state set
//! (`set_state_from_flattened` + `forward`) and observed exactly as `a3 collect` observes
//! (the same renderer, camera, joints, fingers and ground-truth cube pixel). A robomimic
//! episode with observations takes its frames (resized to 64×64, rows put top first),
//! joints and fingers from them instead, and still replays its states, without rendering,
//! for the cube's pose and pixel: both ways give the same episode on the same states.
//!
//! Per tick, as `a3 collect` records it: the observation at the tick's state
//! ([`resample`]: every `stride`-th state), the gripper command `g` of the tick's action
//! (robosuite's −1 open … 1 closed as 0 … 1), the recorded gripper value smoothed from
//! the commands (`demo::smooth_gripper`, from 0), and the joint targets ([`source::Targets`]:
//! the action itself for absolute joint-position actions, else the next tick's joints).
//! The episode's `cube_xy` is the cube's (x, y) at tick 0, `seed` the source number `K` of
//! `demo_K`, `place` 0 (an imported set has no place plan; the trainer finds the places from
//! `cube_xy`).
pub mod frames;
pub mod resample;
pub mod source;

use crate::demo::smooth_gripper;
use crate::plant::protocol::{H5Array, H5Data, ModelInfo, ARM_JOINTS};
use crate::plant::{Observation, Plant};
use a3rnn_data::dataset::{validate_tick, Episode, FRAME_BYTES};
use a3rnn_runtime::config::cap;
use anyhow::{anyhow, bail, ensure, Context};
use serde::Deserialize;
use serde_json::Value;
pub use source::{Layout, SourceEnv, Targets};

/// Rows read per request: as many as fill half the protocol's frame limit (a reply is
/// sent whole; 84×84 frames are 21 KB a row), at least one.
fn rows_per_read(n: &Node) -> u32 {
    let elems: u64 = n.shape.iter().skip(1).product::<u64>().max(1);
    let width = if n.dtype == "uint8" { 1 } else { 8 };
    let rows = (crate::plant::protocol::MAX_FRAME as u64 / 2) / (elems * width);
    rows.clamp(1, 1 << 16) as u32
}

/// How to import.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportOptions {
    /// Ticks per episode (every episode of a dataset has one length).
    pub ticks: usize,
    /// Seconds per tick (`a3 collect`'s).
    pub tick_s: f64,
    /// Hold the last state of an episode shorter than `ticks` instead of refusing it.
    pub pad_end: bool,
    /// robomimic: replay the states for the frames even when observations are stored.
    pub replay_images: bool,
}

/// One node of the file's tree, as the plant lists it.
#[derive(Clone, Debug, Deserialize)]
pub struct Node {
    /// Path from the root, without the leading `/` (`""` = the root).
    pub path: String,
    /// `group` or `dataset`.
    pub kind: String,
    /// A dataset's shape.
    #[serde(default)]
    pub shape: Vec<u64>,
    /// A dataset's numpy dtype.
    #[serde(default)]
    pub dtype: String,
    /// Its attributes' names.
    #[serde(default)]
    pub attrs: Vec<String>,
}

/// An HDF5 file opened through the plant.
pub struct H5File<'p> {
    plant: &'p mut Plant,
    path: String,
    nodes: Vec<Node>,
}

impl<'p> H5File<'p> {
    /// List the file's tree; refused (with the plant's reason) when it is not HDF5.
    pub fn open(plant: &'p mut Plant, path: &std::path::Path) -> anyhow::Result<H5File<'p>> {
        let abs = std::path::absolute(path)
            .with_context(|| format!("{}: cannot resolve the path", path.display()))?;
        let path = abs
            .to_str()
            .with_context(|| format!("{}: the path is not UTF-8", abs.display()))?
            .to_string();
        let json = plant.h5_tree(&path).map_err(|e| match e {
            crate::plant::PlantError::Refused { reason, .. } => anyhow!("{reason}"),
            e => anyhow!(e),
        })?;
        let nodes: Vec<Node> =
            serde_json::from_str(&json).context("the plant's HDF5 tree is not JSON")?;
        Ok(H5File { plant, path, nodes })
    }

    /// The node at `path`, if any.
    pub fn node(&self, path: &str) -> Option<&Node> {
        self.nodes.iter().find(|n| n.path == path)
    }

    /// Attribute `name` of `node` as JSON, `None` when the node lacks it.
    pub fn attr(&mut self, node: &str, name: &str) -> anyhow::Result<Option<Value>> {
        if !self
            .node(node)
            .is_some_and(|n| n.attrs.iter().any(|a| a == name))
        {
            return Ok(None);
        }
        let json = self.plant.h5_attr(&self.path, node, name)?;
        Ok(Some(serde_json::from_str(&json).with_context(|| {
            format!("attribute {name} of /{node}: the plant's JSON")
        })?))
    }

    /// A whole dataset, read in slices.
    pub fn read(&mut self, node: &str) -> anyhow::Result<H5Array> {
        let n = self
            .node(node)
            .filter(|n| n.kind == "dataset")
            .with_context(|| format!("no dataset /{node}"))?;
        let rows = n.shape.first().copied().unwrap_or(1) as u32;
        let per_read = rows_per_read(n);
        let mut shape: Option<Vec<u32>> = None;
        let mut data: Option<H5Data> = None;
        let mut start = 0u32;
        while start < rows.max(1) {
            let part = self.plant.h5_read(&self.path, node, start, per_read)?;
            match (&mut data, part.data) {
                (None, d) => data = Some(d),
                (Some(H5Data::F64(a)), H5Data::F64(b)) => a.extend(b),
                (Some(H5Data::U8(a)), H5Data::U8(b)) => a.extend(b),
                _ => bail!("/{node}: the element type changed between slices"),
            }
            let got = part.shape.first().copied().unwrap_or(1);
            let scalar = part.shape.is_empty();
            shape = Some(match shape {
                None => part.shape,
                Some(mut s) => {
                    s[0] += got;
                    s
                }
            });
            if got == 0 || scalar {
                break;
            }
            start += got;
        }
        Ok(H5Array {
            shape: shape.unwrap_or_default(),
            data: data.unwrap_or(H5Data::F64(Vec::new())),
        })
    }
}

/// A float dataset as rows of `cols`, refused (naming `what`) when it is not 2-D, not
/// numbers, or holds a non-finite value.
fn float_rows(a: H5Array, what: &str) -> anyhow::Result<(Vec<f64>, usize)> {
    let H5Data::F64(v) = a.data else {
        bail!("{what} holds bytes, not numbers");
    };
    ensure!(
        a.shape.len() == 2,
        "{what} has shape {:?}, expected (steps, numbers)",
        a.shape
    );
    let cols = a.shape[1] as usize;
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        bail!(
            "{what}: step {} has a non-finite number ({}) at column {}",
            i / cols.max(1),
            v[i],
            i % cols.max(1)
        );
    }
    Ok((v, cols))
}

/// Observations stored in a robomimic episode.
struct StoredObs {
    frames: Vec<u8>,
    w: usize,
    h: usize,
    joints: Vec<f64>,
    fingers: Vec<f64>,
}

/// What an import gave, for the recording's metadata and the printout.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportReport {
    /// The source episodes, in import order (`demo_1`, …).
    pub names: Vec<String>,
    /// The checked recording environment.
    pub env: SourceEnv,
    /// The sources' control period, seconds (the first episode's).
    pub period_s: f64,
    /// Source states per tick.
    pub stride: usize,
    /// Ticks held at the ends (`pad_end`), all episodes.
    pub padded: usize,
    /// Where the frames came from: `replayed states` or `stored observations`.
    pub frames: String,
    /// robomimic observations: whether their rows were flipped (bottom row first in the file).
    pub flipped: Option<bool>,
    /// The cube's half sizes in the first episode's model, metres (Lift samples them per model).
    pub cube_half: Option<[f32; 3]>,
}

/// The episode groups of `data`, `demo_K` in the order of `K`.
fn episode_names(file: &H5File) -> anyhow::Result<Vec<String>> {
    let mut demos: Vec<(u64, String)> = file
        .nodes
        .iter()
        .filter(|n| n.kind == "group")
        .filter_map(|n| {
            let name = n.path.strip_prefix("data/")?;
            let k = name.strip_prefix("demo_")?.parse().ok()?;
            (!name.contains('/')).then(|| (k, name.to_string()))
        })
        .collect();
    demos.sort();
    ensure!(
        !demos.is_empty(),
        "the group `data` holds no episodes (groups data/demo_K)"
    );
    Ok(demos.into_iter().map(|(_, n)| n).collect())
}

/// Import every episode of the file at `path`, handing each to `put` as it is made (so the
/// caller writes it without holding the whole set). Any refusal names the episode.
pub fn import(
    plant: &mut Plant,
    path: &std::path::Path,
    layout: Layout,
    opts: &ImportOptions,
    mut progress: impl FnMut(usize, usize, &str),
    mut put: impl FnMut(Episode) -> anyhow::Result<()>,
) -> anyhow::Result<ImportReport> {
    let mut file = H5File::open(plant, path)?;
    ensure!(
        file.node("data").is_some_and(|n| n.kind == "group"),
        "no group `data`: not a {} demonstration file (its episodes are data/demo_K)",
        layout.name()
    );
    let names = episode_names(&file)?;
    let all = match names.len() {
        1 => names[0].clone(),
        n => format!("{} … {} (all {n} episodes)", names[0], names[n - 1]),
    };
    let mut attrs = std::collections::BTreeMap::new();
    for a in ["env", "env_info", "env_args"] {
        if let Some(v) = file.attr("data", a)? {
            attrs.insert(a, v);
        }
    }
    let env = SourceEnv::check(layout, |k| attrs.get(k).cloned(), &all)?;
    let mut report = ImportReport {
        names: names.clone(),
        env: env.clone(),
        period_s: 0.0,
        stride: 0,
        padded: 0,
        frames: "replayed states".into(),
        flipped: None,
        cube_half: None,
    };
    for (k, name) in names.iter().enumerate() {
        progress(k, names.len(), name);
        let ep = import_episode(&mut file, name, layout, &env, opts, &mut report)
            .with_context(|| format!("episode {name}"))?;
        put(ep)?;
    }
    Ok(report)
}

fn import_episode(
    file: &mut H5File,
    name: &str,
    layout: Layout,
    env: &SourceEnv,
    opts: &ImportOptions,
    report: &mut ImportReport,
) -> anyhow::Result<Episode> {
    let g = format!("data/{name}");
    let need = |file: &H5File, what: &str, why: &str| -> anyhow::Result<()> {
        ensure!(
            file.node(&format!("{g}/{what}")).is_some(),
            "no dataset `{what}` ({why})"
        );
        Ok(())
    };
    need(
        file,
        "states",
        "the simulator states, which the frames and the cube's pixel are replayed from",
    )?;
    need(file, "actions", "the gripper commands")?;
    let xml = match file.attr(&g, "model_file")? {
        Some(Value::String(s)) => s,
        Some(_) => bail!("attribute model_file is not a string"),
        None => bail!("no attribute `model_file` (the model XML its states belong to)"),
    };
    let (states, dim) = float_rows(file.read(&format!("{g}/states"))?, "states")?;
    let (actions, adim) = float_rows(file.read(&format!("{g}/actions"))?, "actions")?;
    let n = states.len() / dim.max(1);
    ensure!(
        actions.len() / adim.max(1) == n,
        "{} actions for {n} states: robosuite pairs each state with the action taken in it",
        actions.len() / adim.max(1)
    );
    ensure!(
        adim >= 1,
        "actions have no columns (the last one is the gripper)"
    );
    if env.targets == Targets::Actions {
        ensure!(
            adim == ARM_JOINTS + 1,
            "absolute joint-position actions of a Panda have {} numbers (7 targets + gripper), \
             these have {adim}",
            ARM_JOINTS + 1
        );
    }
    let info: ModelInfo = file.plant.load_model(&xml).map_err(|e| match e {
        crate::plant::PlantError::Refused { reason, .. } => anyhow!(
            "its model XML is not one the plant can replay (a {} {} scene): {reason}",
            source::TASK,
            source::ROBOT
        ),
        e => anyhow!(e),
    })?;
    ensure!(
        dim == info.state_len(),
        "its states have {dim} numbers, the model's flattened state {} (time, {} qpos, {} qvel): \
         not the states of this model",
        info.state_len(),
        info.nq,
        info.nv
    );
    report.cube_half.get_or_insert(info.cube_half);
    let times: Vec<f64> = states.chunks_exact(dim).map(|s| s[0]).collect();
    let plan = resample::plan(name, &times, opts.tick_s, opts.ticks, opts.pad_end)?;
    if report.stride == 0 {
        report.period_s = plan.period_s;
        report.stride = plan.stride;
    }
    report.padded += plan.padded();

    let stored = if layout == Layout::Robomimic && !opts.replay_images {
        stored_obs(file, &g, n)?
    } else {
        None
    };
    let state = |i: usize| &states[i * dim..(i + 1) * dim];
    let mut obs: Vec<Observation> = Vec::with_capacity(opts.ticks);
    let mut flip = report.flipped;
    for (t, &i) in plan.index.iter().enumerate() {
        // Padded ticks repeat the last state: observe it once.
        if t > 0 && i == plan.index[t - 1] {
            let o = obs[t - 1].clone();
            obs.push(o);
            continue;
        }
        let render = stored.is_none() || (t == 0 && flip.is_none());
        let mut o = file.plant.set_state(state(i), render)?;
        if let Some(s) = &stored {
            if flip.is_none() {
                let rendered = o.image.as_ref().context("the plant rendered no frame")?;
                let fb = s.w * s.h * 3;
                let (f, _, _) = frames::orientation(&s.frames[..fb], s.w, s.h, &rendered.data)
                    .map_err(|e| anyhow!("{e}"))?;
                flip = Some(f);
            }
            let fb = s.w * s.h * 3;
            let frame = frames::to_model_frame(
                &s.frames[i * fb..(i + 1) * fb],
                s.w,
                s.h,
                flip == Some(true),
            );
            o.image = Some(crate::plant::Image {
                w: frames::SIDE as u16,
                h: frames::SIDE as u16,
                data: frame,
            });
            for (j, v) in o.joints.iter_mut().enumerate() {
                *v = s.joints[i * ARM_JOINTS + j] as f32;
            }
            for (j, v) in o.fingers.iter_mut().enumerate() {
                *v = s.fingers[i * 2 + j] as f32;
            }
        }
        obs.push(o);
    }
    if stored.is_some() {
        report.frames = "stored observations".into();
        report.flipped = flip;
    }

    let mut e = Episode {
        cube_xy: [obs[0].cube_pos[0], obs[0].cube_pos[1]],
        place: 0,
        seed: name
            .strip_prefix("demo_")
            .and_then(|k| k.parse().ok())
            .unwrap_or(0),
        ..Episode::default()
    };
    let mut gripper_state = 0.0f32;
    for (t, (&i, o)) in plan.index.iter().zip(&obs).enumerate() {
        let a = &actions[i * adim..(i + 1) * adim];
        let g = ((a[adim - 1] + 1.0) / 2.0).clamp(0.0, 1.0) as f32;
        let mut target = [0.0f32; cap::JOINTS];
        match env.targets {
            Targets::Actions => {
                for (d, s) in target.iter_mut().zip(a) {
                    *d = *s as f32;
                }
            }
            Targets::NextJoints => {
                let next = obs.get(t + 1).unwrap_or(o);
                target[..ARM_JOINTS].copy_from_slice(&next.joints);
            }
        }
        target[ARM_JOINTS] = g;
        let img = o.image.as_ref().context("no frame")?;
        ensure!(
            img.data.len() == FRAME_BYTES,
            "tick {t}: frame of {} bytes",
            img.data.len()
        );
        e.images.extend_from_slice(&img.data);
        let mut j = [0.0f32; cap::JOINTS];
        j[..ARM_JOINTS].copy_from_slice(&o.joints);
        j[ARM_JOINTS] = gripper_state;
        e.joints.push(j);
        e.targets.push(target);
        e.cube_px.push(o.cube_px);
        let (p, q) = (o.cube_pos, o.cube_quat);
        e.cube_pose.push([p[0], p[1], p[2], q[0], q[1], q[2], q[3]]);
        e.fingers.push(o.fingers);
        gripper_state = smooth_gripper(gripper_state, g);
        validate_tick(&e, t).with_context(|| format!("tick {t} (state {i})"))?;
    }
    Ok(e)
}

/// robomimic's stored observations of an episode, `None` when it has none.
fn stored_obs(file: &mut H5File, g: &str, n: usize) -> anyhow::Result<Option<StoredObs>> {
    let key = |k: &str| format!("{g}/obs/{k}");
    let names = ["agentview_image", "robot0_joint_pos", "robot0_gripper_qpos"];
    let present: Vec<bool> = names.iter().map(|k| file.node(&key(k)).is_some()).collect();
    if present.iter().all(|p| !p) {
        return Ok(None);
    }
    if let Some(k) = present.iter().position(|p| !p) {
        bail!(
            "obs/{} is missing while obs/{} is stored: import needs all of {names:?} (or none: \
             then the states are replayed)",
            names[k],
            names[present.iter().position(|p| *p).unwrap_or(0)]
        );
    }
    let img = file.read(&key("agentview_image"))?;
    let H5Data::U8(frames) = img.data else {
        bail!("obs/agentview_image is not uint8 RGB");
    };
    ensure!(
        img.shape.len() == 4 && img.shape[3] == 3 && img.shape[0] as usize == n,
        "obs/agentview_image has shape {:?}, expected ({n}, height, width, 3)",
        img.shape
    );
    let (h, w) = (img.shape[1] as usize, img.shape[2] as usize);
    let (joints, jc) = float_rows(file.read(&key("robot0_joint_pos"))?, "obs/robot0_joint_pos")?;
    let (fingers, fc) = float_rows(
        file.read(&key("robot0_gripper_qpos"))?,
        "obs/robot0_gripper_qpos",
    )?;
    ensure!(
        jc == ARM_JOINTS && joints.len() == n * jc,
        "obs/robot0_joint_pos: expected ({n}, {ARM_JOINTS})"
    );
    ensure!(
        fc == 2 && fingers.len() == n * 2,
        "obs/robot0_gripper_qpos: expected ({n}, 2)"
    );
    Ok(Some(StoredObs {
        frames,
        w,
        h,
        joints,
        fingers,
    }))
}
