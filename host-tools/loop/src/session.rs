//! `session.mcap` (format v1): what `a3 verify` recorded of a closed-loop run
//! of the firmware, so that `a3 replay` can feed the same frames to a fresh
//! firmware and compare every command, and so that Foxglove shows where the
//! controller looked.
//!
//! Channels:
//! - `/camera/agentview` `foxglove.RawImage` (`rgb8`, 64×64): the frame the
//!   firmware was sent — byte for byte what replay sends again.
//! - `/a3/observation` JSON ([`ObservationRec`]): episode, link tick, the
//!   joints as the link's integers (µrad, Q15 gripper).
//! - `/a3/command` JSON ([`CommandRec`]): the firmware's whole command
//!   (targets, gripper, points, status, counters, saturations, tick cost).
//! - `/a3/command_f32` JSON ([`F32Rec`]): the checkpoint's f32 model on the
//!   same observation (radians, points in `[0, 1]`).
//! - `/attention` `foxglove.ImageAnnotations`: the fixed-point TD points (red)
//!   and BU points (cyan), and the f32 TD points (yellow), in image pixels —
//!   shown over the camera in an Image panel.
//! - `/joint_states` (measured), `/joint_targets` (firmware), `/joint_targets_f32`
//!   `foxglove.JointStates`, radians: for Plot panels.
//! - `/a3/episode` JSON ([`EpisodeRec`]) at each episode's end: place, seed,
//!   held out, ticks, when it lifted.
//!
//! Episode `e`, link tick `k` (1, 2, …) is logged at
//! `e·EPISODE_SPAN_NS + (k − 1)·tick`, so episodes play back to back. The
//! metadata record `a3rnn.session` ([`SessionInfo`]) is written last, with the
//! episode and tick counts: a session without it did not finish and is refused.
use crate::plant::protocol::ARM_JOINTS;
use a3rnn_data::dataset::mcap_io::{
    by_log_time, encode, read_channels, read_metadata, stamp, Msg, ARM_JOINT_NAMES,
    EPISODE_SPAN_NS, TOPIC_CAMERA,
};
use a3rnn_data::mcap_out::{Channel, McapOut, Schema};
use a3rnn_firmware_sim::link::{Command, IMAGE_BYTES, JOINTS};
use a3rnn_runtime::config::cap;
use anyhow::{anyhow, bail, ensure, Context, Result};
use foxglove::schemas::{
    points_annotation, Color, ImageAnnotations, JointState, JointStates, Point2, PointsAnnotation,
    RawImage,
};
use foxglove::{Decode, Encode};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Format version of `session.mcap`.
pub const FORMAT_VERSION: u32 = 1;
/// Name of the metadata record (the completeness marker).
pub const METADATA_NAME: &str = "a3rnn.session";
/// Topic of the observations' integers.
pub const TOPIC_OBSERVATION: &str = "/a3/observation";
/// Topic of the firmware's commands.
pub const TOPIC_COMMAND: &str = "/a3/command";
/// Topic of the f32 model's commands.
pub const TOPIC_COMMAND_F32: &str = "/a3/command_f32";
/// Topic of the attention points over the image.
pub const TOPIC_ATTENTION: &str = "/attention";
/// Topics shared with the demonstrations (one home: `dataset::mcap_io`): the measured
/// joints, and the joint targets (here the firmware's), so one Foxglove layout shows both.
pub use a3rnn_data::dataset::mcap_io::{TOPIC_JOINTS, TOPIC_TARGETS};
/// Topic of the f32 model's joint targets.
pub const TOPIC_TARGETS_F32: &str = "/joint_targets_f32";
/// Topic of the episode records.
pub const TOPIC_EPISODE: &str = "/a3/episode";

/// What a session was recorded with (the `a3rnn.session` metadata record).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionInfo {
    /// Seconds per tick (log-time spacing).
    pub tick_seconds: f64,
    /// The firmware's link version.
    pub link_version: u16,
    /// Where the firmware ran (`host` or `qemu-m7`).
    pub target: String,
    /// CRC-32 of the blob the firmware booted (from its hello).
    pub blob_crc: u32,
    /// Bytes of that blob.
    pub blob_len: u32,
    /// Unit of the commands' `tick_cost` (`ns` on the host, `insns` under QEMU).
    pub tick_cost_unit: String,
}

/// One `/a3/observation` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationRec {
    /// Episode index in the session.
    pub episode: u32,
    /// Link tick (1 at an episode's first observation).
    pub tick: u32,
    /// 7 arm joints (µrad) + gripper (Q15), as sent.
    pub joints: [i32; JOINTS],
}

/// One `/a3/command` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandRec {
    /// Episode index in the session.
    pub episode: u32,
    /// The firmware's command, as it came over the link.
    pub command: Command,
}

/// One `/a3/command_f32` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct F32Rec {
    /// Episode index in the session.
    pub episode: u32,
    /// Link tick of the observation.
    pub tick: u32,
    /// Joint targets, radians.
    pub targets: [f32; ARM_JOINTS],
    /// Gripper command, 0 or 1.
    pub gripper: f32,
    /// TD points, `[0, 1]`.
    pub td_points: Vec<[f32; 2]>,
    /// BU points, `[0, 1]`.
    pub bu_points: Vec<[f32; 2]>,
}

/// One `/a3/episode` message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRec {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Episode index in the session.
    pub episode: u32,
    /// Cube (x, y) at reset, metres.
    pub cube_xy: [f32; 2],
    /// Whether the place was held out of training.
    pub held_out: bool,
    /// Plant reset seed.
    pub seed: u64,
    /// Ticks the firmware ran.
    pub ticks: u32,
    /// Tick at which the success flag came up.
    pub lifted_at: Option<u32>,
}

/// One tick as [`SessionWriter::tick`] takes it.
#[derive(Clone, Copy, Debug)]
pub struct TickRec<'a> {
    /// The camera frame sent.
    pub image: &'a [u8],
    /// The joints sent (integers).
    pub joints: &'a [i32; JOINTS],
    /// The measured arm joints, radians (for the plots).
    pub measured: &'a [f32; ARM_JOINTS],
    /// The firmware's command.
    pub command: &'a Command,
    /// The f32 model's decision on the same observation (its `episode` and
    /// `tick` are set by the writer).
    pub f32: Option<&'a F32Rec>,
}

/// The points of one set, as an annotation in image pixels.
fn points_ann(points: &[[f32; 2]], rgb: [f64; 3], size: f64) -> PointsAnnotation {
    PointsAnnotation {
        r#type: points_annotation::Type::Points as i32,
        points: points
            .iter()
            .map(|&p| {
                let [x, y] = crate::control::firmware::image_px(p);
                Point2 {
                    x: x as f64,
                    y: y as f64,
                }
            })
            .collect(),
        outline_color: Some(Color {
            r: rgb[0],
            g: rgb[1],
            b: rgb[2],
            a: 1.0,
        }),
        thickness: size,
        ..Default::default()
    }
}

fn joint_states(ts: u64, names: &[&str], values: &[f32]) -> JointStates {
    JointStates {
        timestamp: Some(stamp(ts)),
        joints: names
            .iter()
            .zip(values)
            .map(|(n, &v)| JointState {
                name: (*n).into(),
                position: Some(v as f64),
                ..Default::default()
            })
            .collect(),
    }
}

/// A JSON channel's schema: any object (the records' Rust types are the spec).
const fn json(name: &'static str) -> Schema {
    Schema::Json {
        name,
        schema: r#"{"type":"object"}"#,
    }
}

/// The session's channels, in file order.
const CHANNELS: [Channel; 9] = [
    Channel {
        topic: TOPIC_CAMERA,
        schema: Schema::Foxglove(RawImage::get_schema),
    },
    Channel {
        topic: TOPIC_OBSERVATION,
        schema: json("a3rnn.Observation"),
    },
    Channel {
        topic: TOPIC_COMMAND,
        schema: json("a3rnn.Command"),
    },
    Channel {
        topic: TOPIC_COMMAND_F32,
        schema: json("a3rnn.CommandF32"),
    },
    Channel {
        topic: TOPIC_ATTENTION,
        schema: Schema::Foxglove(ImageAnnotations::get_schema),
    },
    Channel {
        topic: TOPIC_JOINTS,
        schema: Schema::Foxglove(JointStates::get_schema),
    },
    Channel {
        topic: TOPIC_TARGETS,
        schema: Schema::Foxglove(JointStates::get_schema),
    },
    Channel {
        topic: TOPIC_TARGETS_F32,
        schema: Schema::Foxglove(JointStates::get_schema),
    },
    Channel {
        topic: TOPIC_EPISODE,
        schema: json("a3rnn.SessionEpisode"),
    },
];

/// Writes a session into a temp file beside the target; [`SessionWriter::finish`]
/// writes the metadata record and renames it over the target, so an
/// interrupted run never leaves a session that looks finished.
pub struct SessionWriter {
    out: McapOut,
    info: SessionInfo,
    tick_ns: u64,
    episode: u32,
    ticks: u64,
}

impl SessionWriter {
    /// Start a session that will replace `path` when finished.
    pub fn create(path: &Path, info: &SessionInfo) -> Result<SessionWriter> {
        ensure!(
            info.tick_seconds.is_finite() && info.tick_seconds > 0.0,
            "tick_seconds must be a positive number of seconds, got {}",
            info.tick_seconds
        );
        Ok(SessionWriter {
            out: McapOut::create(path, &CHANNELS)?,
            info: info.clone(),
            tick_ns: (info.tick_seconds * 1e9).round() as u64,
            episode: 0,
            ticks: 0,
        })
    }

    fn log_time(&self, tick: u32) -> u64 {
        self.episode as u64 * EPISODE_SPAN_NS + tick.saturating_sub(1) as u64 * self.tick_ns
    }

    /// Append one tick of the current episode.
    pub fn tick(&mut self, r: &TickRec<'_>) -> Result<()> {
        ensure!(
            r.image.len() == IMAGE_BYTES,
            "a session frame is {IMAGE_BYTES} bytes, this one {}",
            r.image.len()
        );
        let c = r.command;
        let ns = self.log_time(c.tick);
        let ts = Some(stamp(ns));
        let img = RawImage {
            timestamp: ts,
            frame_id: "agentview".into(),
            width: cap::IMG as u32,
            height: cap::IMG as u32,
            encoding: "rgb8".into(),
            step: (cap::IMG * cap::IMG_C) as u32,
            data: r.image.to_vec().into(),
        };
        self.out.put(TOPIC_CAMERA, ns, &encode(&img)?)?;
        let obs = ObservationRec {
            episode: self.episode,
            tick: c.tick,
            joints: *r.joints,
        };
        self.out
            .put(TOPIC_OBSERVATION, ns, &serde_json::to_vec(&obs)?)?;
        let cmd = CommandRec {
            episode: self.episode,
            command: *c,
        };
        self.out
            .put(TOPIC_COMMAND, ns, &serde_json::to_vec(&cmd)?)?;
        let fixed = crate::control::firmware::action_of(c);
        let mut anns = vec![
            points_ann(&fixed.td_points, [1.0, 0.15, 0.1], 4.0),
            points_ann(&fixed.bu_points, [0.1, 0.9, 1.0], 3.0),
        ];
        let mut names: Vec<&str> = ARM_JOINT_NAMES.to_vec();
        names.push("gripper");
        let mut tg = fixed.targets.to_vec();
        tg.push(fixed.gripper);
        self.out
            .put(TOPIC_TARGETS, ns, &encode(&joint_states(ns, &names, &tg))?)?;
        let js = joint_states(ns, &ARM_JOINT_NAMES, r.measured);
        self.out.put(TOPIC_JOINTS, ns, &encode(&js)?)?;
        if let Some(f) = r.f32 {
            anns.push(points_ann(&f.td_points, [1.0, 0.9, 0.1], 2.0));
            // The writer numbers the episodes, here as in the other records.
            let f = F32Rec {
                episode: self.episode,
                tick: c.tick,
                ..f.clone()
            };
            self.out
                .put(TOPIC_COMMAND_F32, ns, &serde_json::to_vec(&f)?)?;
            let mut tg = f.targets.to_vec();
            tg.push(f.gripper);
            let js = joint_states(ns, &names, &tg);
            self.out.put(TOPIC_TARGETS_F32, ns, &encode(&js)?)?;
        }
        let ann = ImageAnnotations {
            points: anns
                .into_iter()
                .map(|mut a| {
                    a.timestamp = ts;
                    a
                })
                .collect(),
            ..Default::default()
        };
        self.out.put(TOPIC_ATTENTION, ns, &encode(&ann)?)?;
        self.ticks += 1;
        Ok(())
    }

    /// Close the current episode with its record; the next ticks belong to the next one.
    pub fn end_episode(&mut self, mut e: EpisodeRec) -> Result<()> {
        e.format_version = FORMAT_VERSION;
        e.episode = self.episode;
        let ns = self.log_time(e.ticks.max(1));
        self.out.put(TOPIC_EPISODE, ns, &serde_json::to_vec(&e)?)?;
        self.episode += 1;
        Ok(())
    }

    /// Write the metadata record (with the counts) and replace the target.
    pub fn finish(self) -> Result<()> {
        let mut meta = BTreeMap::new();
        meta.insert("format_version".to_string(), FORMAT_VERSION.to_string());
        meta.insert("episodes".to_string(), self.episode.to_string());
        meta.insert("ticks".to_string(), self.ticks.to_string());
        meta.insert("info".to_string(), serde_json::to_string(&self.info)?);
        self.out.finish(METADATA_NAME, meta)
    }
}

/// One recorded tick, as replay needs it.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionTick {
    /// The camera frame sent.
    pub image: Vec<u8>,
    /// The joints sent.
    pub joints: [i32; JOINTS],
    /// The command the firmware answered (its `tick` is the link tick).
    pub command: Command,
}

/// One recorded episode.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionEpisode {
    /// Its record.
    pub record: EpisodeRec,
    /// Its ticks, in order.
    pub ticks: Vec<SessionTick>,
}

/// A session read back.
#[derive(Clone, Debug, PartialEq)]
pub struct Session {
    /// What it was recorded with.
    pub info: SessionInfo,
    /// The episodes, in order.
    pub episodes: Vec<SessionEpisode>,
}

impl Session {
    /// Ticks over all episodes.
    pub fn ticks(&self) -> usize {
        self.episodes.iter().map(|e| e.ticks.len()).sum()
    }
}

const READ_TOPICS: [(&str, &str, &str); 6] = [
    (TOPIC_EPISODE, "a3rnn.SessionEpisode", "json"),
    (TOPIC_OBSERVATION, "a3rnn.Observation", "json"),
    (TOPIC_COMMAND, "a3rnn.Command", "json"),
    (TOPIC_CAMERA, "foxglove.RawImage", "protobuf"),
    (TOPIC_TARGETS, "foxglove.JointStates", "protobuf"),
    (TOPIC_ATTENTION, "foxglove.ImageAnnotations", "protobuf"),
];

/// What a person sees in Foxglove must be the command it is drawn from: `/joint_targets`
/// (the targets and the gripper) and the first two annotation sets of `/attention` (the
/// TD and BU points) are derived from `/a3/command` when written, and compared with it
/// when read, so a session whose pictures disagree with what replay checks is refused.
fn check_displayed(at: &str, c: &Command, targets: &[u8], attention: &[u8]) -> Result<()> {
    let fixed = crate::control::firmware::action_of(c);
    let js = JointStates::decode(targets).map_err(|e| anyhow!("{at}: {TOPIC_TARGETS}: {e}"))?;
    let mut want: Vec<f32> = fixed.targets.to_vec();
    want.push(fixed.gripper);
    let shown: Vec<Option<f64>> = js.joints.iter().map(|j| j.position).collect();
    let expect: Vec<Option<f64>> = want.iter().map(|&v| Some(v as f64)).collect();
    ensure!(
        shown == expect,
        "{at}: {TOPIC_TARGETS} shows {shown:?}, but the recorded command's targets and gripper are {expect:?}"
    );
    let ann =
        ImageAnnotations::decode(attention).map_err(|e| anyhow!("{at}: {TOPIC_ATTENTION}: {e}"))?;
    for (k, (what, pts)) in [("TD", &fixed.td_points), ("BU", &fixed.bu_points)]
        .into_iter()
        .enumerate()
    {
        let want = points_ann(pts, [0.0; 3], 0.0).points;
        let got = ann.points.get(k).map(|a| &a.points);
        ensure!(
            got == Some(&want),
            "{at}: {TOPIC_ATTENTION} draws {what} points {got:?}, but the recorded command's are {want:?}"
        );
    }
    Ok(())
}

fn meta_value<'m>(m: &'m BTreeMap<String, String>, key: &str) -> Result<&'m str> {
    m.get(key)
        .map(String::as_str)
        .ok_or_else(|| anyhow!("metadata `{METADATA_NAME}` has no `{key}`"))
}

/// Read a session file in memory, validating every record replay needs: the
/// metadata (format, counts), each tick's frame, joints and command at the
/// same log time, ticks increasing within an episode.
pub fn read_session(bytes: &[u8]) -> Result<Session> {
    let meta = read_metadata(bytes, METADATA_NAME)?.ok_or_else(|| {
        anyhow!(
            "no `{METADATA_NAME}` metadata record: not a session.mcap, or its recording did \
             not finish (a3 verify writes the record last)"
        )
    })?;
    let version = meta_value(&meta, "format_version")?;
    ensure!(
        version == FORMAT_VERSION.to_string(),
        "session.mcap format_version {version:?} (this reader knows {FORMAT_VERSION})"
    );
    let info: SessionInfo =
        serde_json::from_str(meta_value(&meta, "info")?).context("metadata `info`")?;
    let n_episodes: usize = meta_value(&meta, "episodes")?
        .parse()
        .context("metadata `episodes`")?;
    let n_ticks: usize = meta_value(&meta, "ticks")?
        .parse()
        .context("metadata `ticks`")?;
    let v = read_channels(bytes, &READ_TOPICS)?;
    let [mut marks, mut obs, mut cmds, mut cams, mut shown, mut attn]: [Vec<Msg>; 6] = v
        .try_into()
        .map_err(|_| anyhow!("internal: one message list per topic"))?;
    for l in [
        &mut marks, &mut obs, &mut cmds, &mut cams, &mut shown, &mut attn,
    ] {
        by_log_time(l);
    }
    ensure!(
        obs.len() == cmds.len()
            && obs.len() == cams.len()
            && obs.len() == shown.len()
            && obs.len() == attn.len(),
        "the session has {} observations, {} commands, {} camera frames, {} {TOPIC_TARGETS} and {} \
         {TOPIC_ATTENTION} messages: they must pair up",
        obs.len(),
        cmds.len(),
        cams.len(),
        shown.len(),
        attn.len()
    );
    ensure!(
        obs.len() == n_ticks && marks.len() == n_episodes,
        "the session holds {} ticks in {} episodes, its metadata says {n_ticks} in {n_episodes}",
        obs.len(),
        marks.len()
    );
    let mut episodes: Vec<SessionEpisode> = Vec::with_capacity(n_episodes);
    for (_, _, data) in &marks {
        let record: EpisodeRec =
            serde_json::from_slice(data).context("parsing an /a3/episode message")?;
        ensure!(
            record.episode as usize == episodes.len(),
            "episode record {} where {} was expected",
            record.episode,
            episodes.len()
        );
        episodes.push(SessionEpisode {
            record,
            ticks: Vec::new(),
        });
    }
    for ((((o, c), im), tg), at_msg) in obs.iter().zip(&cmds).zip(&cams).zip(&shown).zip(&attn) {
        let o_rec: ObservationRec =
            serde_json::from_slice(&o.2).context("parsing an /a3/observation message")?;
        let c_rec: CommandRec =
            serde_json::from_slice(&c.2).context("parsing an /a3/command message")?;
        let at = format!("episode {}, tick {}", o_rec.episode, o_rec.tick);
        ensure!(
            o.0 == c.0 && o.0 == im.0 && o.0 == tg.0 && o.0 == at_msg.0,
            "{at}: its observation, command, frame and displayed channels are not at one log time"
        );
        check_displayed(&at, &c_rec.command, &tg.2, &at_msg.2)?;
        ensure!(
            c_rec.episode == o_rec.episode && c_rec.command.tick == o_rec.tick,
            "{at}: the command at its log time answers episode {}, tick {}",
            c_rec.episode,
            c_rec.command.tick
        );
        let img =
            RawImage::decode(im.2.as_slice()).map_err(|e| anyhow!("{at}: camera frame: {e}"))?;
        ensure!(
            img.encoding == "rgb8"
                && img.width as usize == cap::IMG
                && img.height as usize == cap::IMG
                && img.step as usize == cap::IMG * cap::IMG_C
                && img.data.len() == IMAGE_BYTES,
            "{at}: the camera frame is {}×{} {} (step {}, {} bytes), replay takes 64×64 rgb8",
            img.width,
            img.height,
            img.encoding,
            img.step,
            img.data.len()
        );
        let Some(ep) = episodes.get_mut(o_rec.episode as usize) else {
            bail!("{at}: no record for that episode");
        };
        if let Some(last) = ep.ticks.last() {
            ensure!(
                o_rec.tick > last.command.tick,
                "{at}: ticks must increase within an episode (after {})",
                last.command.tick
            );
        }
        ep.ticks.push(SessionTick {
            image: img.data.to_vec(),
            joints: o_rec.joints,
            command: c_rec.command,
        });
    }
    for e in &episodes {
        ensure!(
            e.ticks.len() == e.record.ticks as usize,
            "episode {} holds {} ticks, its record says {}",
            e.record.episode,
            e.ticks.len(),
            e.record.ticks
        );
    }
    Ok(Session { info, episodes })
}

/// Read a session file.
pub fn load(path: &Path) -> Result<Session> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    read_session(&bytes).with_context(|| format!("in {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use a3rnn_firmware_sim::link::Status;

    fn command(tick: u32) -> Command {
        let mut c = Command {
            tick,
            joint_targets: [tick as i32 * 1000; ARM_JOINTS],
            gripper_closed: tick.is_multiple_of(2),
            td_points: Default::default(),
            n_td: 2,
            bu_points: Default::default(),
            n_bu: 1,
            status: Status::CLAMPED_RATE,
            faults: Default::default(),
            saturations: tick,
            tick_cost: 12_345 + tick as u64,
        };
        c.td_points[1] = (100, -3);
        c.faults.accepted = tick + 2;
        c
    }

    fn info() -> SessionInfo {
        SessionInfo {
            tick_seconds: 0.1,
            link_version: 1,
            target: "host".into(),
            blob_crc: 0xdead_beef,
            blob_len: 1234,
            tick_cost_unit: "ns".into(),
        }
    }

    fn write(path: &Path, episodes: &[u32], finish: bool) {
        let mut w = SessionWriter::create(path, &info()).unwrap();
        for (e, &n) in episodes.iter().enumerate() {
            for k in 1..=n {
                let image = vec![(e as u8).wrapping_mul(31).wrapping_add(k as u8); IMAGE_BYTES];
                let joints = [k as i32; JOINTS];
                let c = command(k);
                let f = F32Rec {
                    episode: e as u32,
                    tick: k,
                    targets: [0.5; ARM_JOINTS],
                    gripper: 1.0,
                    td_points: vec![[0.25, 0.75]],
                    bu_points: vec![],
                };
                w.tick(&TickRec {
                    image: &image,
                    joints: &joints,
                    measured: &[0.1; ARM_JOINTS],
                    command: &c,
                    f32: Some(&f),
                })
                .unwrap();
            }
            w.end_episode(EpisodeRec {
                format_version: 0,
                episode: 0,
                cube_xy: [0.0, 0.1],
                held_out: e == 1,
                seed: 7 + e as u64,
                ticks: n,
                lifted_at: None,
            })
            .unwrap();
        }
        if finish {
            w.finish().unwrap();
        }
    }

    #[test]
    fn a_session_reads_back_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.mcap");
        write(&p, &[3, 2], true);
        let s = load(&p).unwrap();
        assert_eq!(s.info, info());
        assert_eq!(s.episodes.len(), 2);
        assert_eq!(s.ticks(), 5);
        assert!(s.episodes[1].record.held_out);
        assert_eq!(s.episodes[1].record.episode, 1);
        let t = &s.episodes[1].ticks[1];
        assert_eq!(t.command, command(2));
        assert_eq!(t.joints, [2; JOINTS]);
        assert_eq!(t.image[0], 31 + 2);
    }

    /// `bytes` with one message of `topic` (the `k`-th in file order) replaced by `edit`'s.
    fn with_edited(
        bytes: &[u8],
        topic: &str,
        k: usize,
        edit: impl Fn(&[u8]) -> Vec<u8>,
    ) -> Vec<u8> {
        let mut w = mcap::WriteOptions::new()
            .create(std::io::Cursor::new(Vec::new()))
            .unwrap();
        let mut ids = BTreeMap::new();
        let mut seen = 0;
        for m in mcap::MessageStream::new(bytes).unwrap() {
            let m = m.unwrap();
            let id = *ids.entry(m.channel.id).or_insert_with(|| {
                let s = m.channel.schema.as_ref().unwrap();
                let sid = w.add_schema(&s.name, &s.encoding, &s.data).unwrap();
                w.add_channel(
                    sid,
                    &m.channel.topic,
                    &m.channel.message_encoding,
                    &m.channel.metadata,
                )
                .unwrap()
            });
            let mut data = m.data.into_owned();
            if m.channel.topic == topic {
                if seen == k {
                    data = edit(&data);
                }
                seen += 1;
            }
            let h = mcap::records::MessageHeader {
                channel_id: id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            };
            w.write_to_known_channel(&h, &data).unwrap();
        }
        for rec in mcap::read::LinearReader::new(bytes).unwrap() {
            if let mcap::records::Record::Metadata(m) = rec.unwrap() {
                w.write_metadata(&m).unwrap();
            }
        }
        w.finish().unwrap();
        w.into_inner().into_inner()
    }

    #[test]
    fn displayed_channels_that_disagree_with_the_command_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.mcap");
        write(&p, &[3], true);
        let bytes = std::fs::read(&p).unwrap();
        // Unchanged, the rewrite reads back: the test's rewriting loses nothing.
        read_session(&with_edited(&bytes, TOPIC_TARGETS, 1, |d| d.to_vec())).unwrap();
        let moved = with_edited(&bytes, TOPIC_TARGETS, 1, |d| {
            let mut m = JointStates::decode(d).unwrap();
            m.joints[3].position = Some(m.joints[3].position.unwrap() + 0.01);
            encode(&m).unwrap()
        });
        let err = format!("{:#}", read_session(&moved).unwrap_err());
        assert!(
            err.contains("episode 0, tick 2") && err.contains(TOPIC_TARGETS),
            "{err}"
        );
        let drawn = with_edited(&bytes, TOPIC_ATTENTION, 2, |d| {
            let mut m = ImageAnnotations::decode(d).unwrap();
            m.points[0].points[1].x += 1.0;
            encode(&m).unwrap()
        });
        let err = format!("{:#}", read_session(&drawn).unwrap_err());
        assert!(
            err.contains("episode 0, tick 3") && err.contains("TD points"),
            "{err}"
        );
        assert_eq!(
            std::fs::read(&p).unwrap(),
            bytes,
            "the session file is untouched"
        );
    }

    #[test]
    fn an_unfinished_or_damaged_session_is_refused_with_its_reason() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.mcap");
        write(&p, &[2], false);
        assert!(
            !p.exists(),
            "an unfinished session never replaces the target"
        );
        write(&p, &[2], true);
        let bytes = std::fs::read(&p).unwrap();
        let err = read_session(&bytes[..bytes.len() / 2]).unwrap_err();
        assert!(format!("{err:#}").contains("MCAP"), "{err:#}");
        let err = read_session(b"not an mcap").unwrap_err();
        assert!(format!("{err:#}").contains("MCAP"), "{err:#}");
    }
}
