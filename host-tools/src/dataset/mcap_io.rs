//! `demos.mcap` (format v1): episodes as foxglove-schema channels, so a recording
//! opens in Foxglove, and read back into [`Dataset`] for the trainer.
//!
//! Channels (protobuf, foxglove schemas, except `/episode`):
//! - `/camera/agentview` `foxglove.RawImage`: `rgb8`, 64×64, row 0 = top.
//! - `/joint_states` `foxglove.JointStates`: `panda_joint1..7` (rad), `gripper`
//!   (recorded value 0…1), `finger_1`, `finger_2` (m).
//! - `/joint_targets` `foxglove.JointStates`: `panda_joint1..7` targets (rad),
//!   `gripper` command (0/1): the command issued at that tick.
//! - `/cube/pose` `foxglove.PoseInFrame` in frame `world`.
//! - `/cube/pixel` `foxglove.ImageAnnotations`: one point at the cube centre, in
//!   Foxglove's image convention (origin at the top-left *corner*), i.e.
//!   [`Episode::cube_px`] + 0.5.
//! - `/episode` JSON (`a3rnn.Episode`): a `begin` message at the first tick and an
//!   `end` message at the last, with place, cube (x, y), seed, ticks.
//!
//! Episode `e`, tick `t` is logged at `e·EPISODE_SPAN + t·tick` nanoseconds, so the
//! episodes play back to back. The exact layout is in `ARCHITECTURE.md`.
use super::{compute_bounds, Dataset, Episode, FRAME_BYTES};
use a3rnn_runtime::config::cap;
use anyhow::{anyhow, bail, ensure, Context};
use foxglove::schemas::{
    points_annotation, Color, ImageAnnotations, JointState, JointStates, Point2, PointsAnnotation,
    Pose, PoseInFrame, Quaternion, RawImage, Timestamp, Vector3,
};
use foxglove::{Decode, Encode};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

/// Format version of `demos.mcap`, in the `/episode` messages and the file metadata.
pub const FORMAT_VERSION: u32 = 1;
/// Topic of the camera frames.
pub const TOPIC_CAMERA: &str = "/camera/agentview";
/// Topic of the measured joint state.
pub const TOPIC_JOINTS: &str = "/joint_states";
/// Topic of the commanded targets.
pub const TOPIC_TARGETS: &str = "/joint_targets";
/// Topic of the cube pose.
pub const TOPIC_CUBE_POSE: &str = "/cube/pose";
/// Topic of the cube's image point.
pub const TOPIC_CUBE_PIXEL: &str = "/cube/pixel";
/// Topic of the episode boundaries.
pub const TOPIC_EPISODE: &str = "/episode";
/// Names of the arm joints, in order.
pub const ARM_JOINT_NAMES: [&str; 7] = [
    "panda_joint1",
    "panda_joint2",
    "panda_joint3",
    "panda_joint4",
    "panda_joint5",
    "panda_joint6",
    "panda_joint7",
];
/// Log-time gap between the starts of consecutive episodes: 1000 s, more than any
/// episode lasts.
pub const EPISODE_SPAN_NS: u64 = 1_000_000_000_000;

/// What the recording was made with; stored as the MCAP metadata record `a3rnn.demos`.
#[derive(Clone, Debug, PartialEq)]
pub struct DemosInfo {
    /// Seconds per tick.
    pub tick_seconds: f64,
    /// Free-form facts (plant software versions, controller gains…).
    pub facts: BTreeMap<String, String>,
}

/// One `/episode` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMark {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// `begin` or `end`.
    pub event: String,
    /// Index of the episode in the file.
    pub episode: u32,
    /// Cube place index.
    pub place: u32,
    /// Cube (x, y) at reset, metres.
    pub cube_xy: [f32; 2],
    /// Seed of the demonstration.
    pub seed: u64,
    /// Ticks in the episode.
    pub ticks: u32,
}

const EPISODE_SCHEMA: &str = r#"{"title":"a3rnn.Episode","type":"object","properties":{
"format_version":{"type":"integer"},"event":{"type":"string","enum":["begin","end"]},
"episode":{"type":"integer"},"place":{"type":"integer"},
"cube_xy":{"type":"array","items":{"type":"number"}},"seed":{"type":"integer"},
"ticks":{"type":"integer"}}}"#;

fn stamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn encode<T: Encode>(m: &T) -> anyhow::Result<Vec<u8>> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(64));
    m.encode(&mut buf)
        .map_err(|e| anyhow!("protobuf encode: {e}"))?;
    Ok(buf)
}

struct Channels {
    camera: u16,
    joints: u16,
    targets: u16,
    pose: u16,
    pixel: u16,
    episode: u16,
}

/// Writes episodes into a `demos.mcap` one at a time.
pub struct DemosWriter {
    w: mcap::Writer<BufWriter<std::fs::File>>,
    ch: Channels,
    tick_ns: u64,
    next: u32,
    seq: u32,
}

impl DemosWriter {
    /// Create (truncate) `path` and write the header, schemas, channels and metadata.
    pub fn create(path: &Path, info: &DemosInfo) -> anyhow::Result<DemosWriter> {
        let f =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = mcap::Writer::new(BufWriter::new(f))?;
        let mut schema = |s: Option<foxglove::Schema>| -> anyhow::Result<u16> {
            let s = s.ok_or_else(|| anyhow!("foxglove type without a schema"))?;
            Ok(w.add_schema(&s.name, &s.encoding, &s.data)?)
        };
        let raw = schema(RawImage::get_schema())?;
        let js = schema(JointStates::get_schema())?;
        let pose = schema(PoseInFrame::get_schema())?;
        let ann = schema(ImageAnnotations::get_schema())?;
        let ep = w.add_schema("a3rnn.Episode", "jsonschema", EPISODE_SCHEMA.as_bytes())?;
        let none = BTreeMap::new();
        let ch = Channels {
            camera: w.add_channel(raw, TOPIC_CAMERA, "protobuf", &none)?,
            joints: w.add_channel(js, TOPIC_JOINTS, "protobuf", &none)?,
            targets: w.add_channel(js, TOPIC_TARGETS, "protobuf", &none)?,
            pose: w.add_channel(pose, TOPIC_CUBE_POSE, "protobuf", &none)?,
            pixel: w.add_channel(ann, TOPIC_CUBE_PIXEL, "protobuf", &none)?,
            episode: w.add_channel(ep, TOPIC_EPISODE, "json", &none)?,
        };
        let mut meta = info.facts.clone();
        meta.insert("format_version".into(), FORMAT_VERSION.to_string());
        meta.insert("tick_seconds".into(), info.tick_seconds.to_string());
        w.write_metadata(&mcap::records::Metadata {
            name: "a3rnn.demos".into(),
            metadata: meta,
        })?;
        Ok(DemosWriter {
            w,
            ch,
            tick_ns: (info.tick_seconds * 1e9).round() as u64,
            next: 0,
            seq: 0,
        })
    }

    fn put(&mut self, channel: u16, t: u64, data: &[u8]) -> anyhow::Result<()> {
        self.seq += 1;
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: self.seq,
                log_time: t,
                publish_time: t,
            },
            data,
        )?;
        Ok(())
    }

    /// Append one episode; every per-tick field must have `len` entries.
    pub fn write_episode(&mut self, e: &Episode) -> anyhow::Result<()> {
        let n = e.len();
        ensure!(n > 0, "episode {} has no ticks", self.next);
        ensure!(
            e.images.len() == n * FRAME_BYTES
                && e.targets.len() == n
                && e.cube_px.len() == n
                && e.cube_pose.len() == n
                && e.fingers.len() == n,
            "episode {}: per-tick fields disagree in length ({} ticks)",
            self.next,
            n
        );
        let base = self.next as u64 * EPISODE_SPAN_NS;
        let mark = |event: &str| EpisodeMark {
            format_version: FORMAT_VERSION,
            event: event.into(),
            episode: self.next,
            place: e.place,
            cube_xy: e.cube_xy,
            seed: e.seed,
            ticks: n as u32,
        };
        let begin = serde_json::to_vec(&mark("begin"))?;
        let end = serde_json::to_vec(&mark("end"))?;
        self.put(self.ch.episode, base, &begin)?;
        for t in 0..n {
            let ns = base + t as u64 * self.tick_ns;
            let ts = Some(stamp(ns));
            let img = RawImage {
                timestamp: ts,
                frame_id: "agentview".into(),
                width: cap::IMG as u32,
                height: cap::IMG as u32,
                encoding: "rgb8".into(),
                step: (cap::IMG * cap::IMG_C) as u32,
                data: e.frame(t).to_vec().into(),
            };
            self.put(self.ch.camera, ns, &encode(&img)?)?;
            let joint = |name: &str, v: f32| JointState {
                name: name.into(),
                position: Some(v as f64),
                ..Default::default()
            };
            let mut js: Vec<JointState> = (0..7)
                .map(|i| joint(ARM_JOINT_NAMES[i], e.joints[t][i]))
                .collect();
            js.push(joint("gripper", e.joints[t][7]));
            js.push(joint("finger_1", e.fingers[t][0]));
            js.push(joint("finger_2", e.fingers[t][1]));
            let states = JointStates {
                timestamp: ts,
                joints: js,
            };
            self.put(self.ch.joints, ns, &encode(&states)?)?;
            let mut tg: Vec<JointState> = (0..7)
                .map(|i| joint(ARM_JOINT_NAMES[i], e.targets[t][i]))
                .collect();
            tg.push(joint("gripper", e.targets[t][7]));
            let targets = JointStates {
                timestamp: ts,
                joints: tg,
            };
            self.put(self.ch.targets, ns, &encode(&targets)?)?;
            let p = e.cube_pose[t];
            let pose = PoseInFrame {
                timestamp: ts,
                frame_id: "world".into(),
                pose: Some(Pose {
                    position: Some(Vector3 {
                        x: p[0] as f64,
                        y: p[1] as f64,
                        z: p[2] as f64,
                    }),
                    orientation: Some(Quaternion {
                        x: p[3] as f64,
                        y: p[4] as f64,
                        z: p[5] as f64,
                        w: p[6] as f64,
                    }),
                }),
            };
            self.put(self.ch.pose, ns, &encode(&pose)?)?;
            let px = e.cube_px[t];
            let ann = ImageAnnotations {
                timestamp: ts,
                points: vec![PointsAnnotation {
                    timestamp: ts,
                    r#type: points_annotation::Type::Points as i32,
                    points: vec![Point2 {
                        x: px[0] as f64 + 0.5,
                        y: px[1] as f64 + 0.5,
                    }],
                    outline_color: Some(Color {
                        r: 0.0,
                        g: 1.0,
                        b: 0.2,
                        a: 1.0,
                    }),
                    thickness: 3.0,
                    ..Default::default()
                }],
                ..Default::default()
            };
            self.put(self.ch.pixel, ns, &encode(&ann)?)?;
        }
        self.put(self.ch.episode, base + (n as u64 - 1) * self.tick_ns, &end)?;
        self.next += 1;
        Ok(())
    }

    /// Write the summary and close the file.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.w.finish()?;
        Ok(())
    }
}

/// Write `episodes` to `path` in one go.
pub fn write_mcap(path: &Path, episodes: &[Episode], info: &DemosInfo) -> anyhow::Result<()> {
    let mut w = DemosWriter::create(path, info)?;
    for e in episodes {
        w.write_episode(e)?;
    }
    w.finish()
}

fn joint_positions(m: &JointStates, names: &[&str]) -> anyhow::Result<Vec<f32>> {
    ensure!(
        m.joints.len() == names.len(),
        "expected {} joints, got {}",
        names.len(),
        m.joints.len()
    );
    m.joints
        .iter()
        .zip(names)
        .map(|(j, want)| {
            ensure!(
                j.name == *want,
                "joint {:?} where {want:?} was expected",
                j.name
            );
            j.position
                .map(|p| p as f32)
                .ok_or_else(|| anyhow!("joint {want} has no position"))
        })
        .collect()
}

impl Dataset {
    /// Read a `demos.mcap` written by `a3 collect`; bounds come from its episodes.
    pub fn load_mcap(path: impl AsRef<Path>) -> anyhow::Result<Dataset> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let episodes = read_episodes(&bytes).with_context(|| format!("in {}", path.display()))?;
        let bounds = compute_bounds(&episodes);
        Ok(Dataset { episodes, bounds })
    }
}

/// Episodes of a `demos.mcap` held in memory.
pub fn read_episodes(bytes: &[u8]) -> anyhow::Result<Vec<Episode>> {
    let mut episodes: Vec<Episode> = Vec::new();
    let mut open: Option<(EpisodeMark, Episode)> = None;
    let names_state: Vec<&str> = ARM_JOINT_NAMES
        .iter()
        .copied()
        .chain(["gripper", "finger_1", "finger_2"])
        .collect();
    let names_target: Vec<&str> = ARM_JOINT_NAMES.iter().copied().chain(["gripper"]).collect();
    for msg in mcap::MessageStream::new(bytes)? {
        let msg = msg?;
        let topic = msg.channel.topic.as_str();
        if topic == TOPIC_EPISODE {
            let mark: EpisodeMark =
                serde_json::from_slice(&msg.data).context("parsing an /episode message")?;
            ensure!(
                mark.format_version == FORMAT_VERSION,
                "demos.mcap format v{} (this reader knows v{FORMAT_VERSION})",
                mark.format_version
            );
            match (mark.event.as_str(), open.take()) {
                ("begin", None) => {
                    let e = Episode {
                        cube_xy: mark.cube_xy,
                        place: mark.place,
                        seed: mark.seed,
                        ..Episode::default()
                    };
                    open = Some((mark, e));
                }
                ("end", Some((begin, e))) => {
                    ensure!(
                        begin.episode == mark.episode,
                        "episode end without its begin"
                    );
                    let n = begin.ticks as usize;
                    ensure!(
                        e.joints.len() == n
                            && e.images.len() == n * FRAME_BYTES
                            && e.targets.len() == n
                            && e.cube_px.len() == n
                            && e.cube_pose.len() == n,
                        "episode {}: expected {n} ticks on every channel (joints {}, images {}, targets {}, pixels {}, poses {})",
                        begin.episode,
                        e.joints.len(),
                        e.images.len() / FRAME_BYTES,
                        e.targets.len(),
                        e.cube_px.len(),
                        e.cube_pose.len()
                    );
                    episodes.push(e);
                }
                (ev, _) => bail!("unexpected /episode {ev:?} (begin/end out of order)"),
            }
            continue;
        }
        let Some((_, e)) = open.as_mut() else {
            bail!("message on {topic} outside an episode");
        };
        let data = &msg.data[..];
        match topic {
            TOPIC_CAMERA => {
                let m = RawImage::decode(data)?;
                ensure!(
                    m.width as usize == cap::IMG
                        && m.height as usize == cap::IMG
                        && m.encoding == "rgb8"
                        && m.data.len() == FRAME_BYTES,
                    "camera frame is {}×{} {} ({} bytes); expected 64×64 rgb8",
                    m.width,
                    m.height,
                    m.encoding,
                    m.data.len()
                );
                e.images.extend_from_slice(&m.data);
            }
            TOPIC_JOINTS => {
                let v = joint_positions(&JointStates::decode(data)?, &names_state)?;
                let mut j = [0f32; cap::JOINTS];
                j.copy_from_slice(&v[..cap::JOINTS]);
                e.joints.push(j);
                e.fingers.push([v[8], v[9]]);
            }
            TOPIC_TARGETS => {
                let v = joint_positions(&JointStates::decode(data)?, &names_target)?;
                let mut j = [0f32; cap::JOINTS];
                j.copy_from_slice(&v);
                e.targets.push(j);
            }
            TOPIC_CUBE_POSE => {
                let m = PoseInFrame::decode(data)?;
                let p = m.pose.unwrap_or_default();
                let (a, q) = (
                    p.position.unwrap_or_default(),
                    p.orientation.unwrap_or_default(),
                );
                e.cube_pose.push([
                    a.x as f32, a.y as f32, a.z as f32, q.x as f32, q.y as f32, q.z as f32,
                    q.w as f32,
                ]);
            }
            TOPIC_CUBE_PIXEL => {
                let m = ImageAnnotations::decode(data)?;
                let pt = m
                    .points
                    .first()
                    .and_then(|p| p.points.first())
                    .ok_or_else(|| anyhow!("/cube/pixel message without a point"))?;
                e.cube_px.push([(pt.x - 0.5) as f32, (pt.y - 0.5) as f32]);
            }
            _ => {} // other channels are for people, not the trainer
        }
    }
    ensure!(
        open.is_none(),
        "the last episode has no end marker (truncated file?)"
    );
    Ok(episodes)
}
