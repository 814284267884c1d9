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
//! episodes play back to back. The metadata record `a3rnn.demos` is written when the
//! recording is finished and carries the episode count: it is the completeness
//! marker. The exact layout is in `ARCHITECTURE.md`.
//!
//! Writing goes through [`crate::fsutil::AtomicFile`]: `--out` is replaced only by a
//! finished recording. Reading ([`read_recording`]) takes what standard MCAP
//! writers produce (uncompressed, zstd or lz4 chunks; messages in any file order,
//! put in log-time order; any image row stride) and validates every value, naming
//! the episode and tick of the first bad one.
use super::{compute_bounds, validate_tick, Dataset, Episode, FRAME_BYTES};
use crate::mcap_out::{Channel, McapOut, Schema};
use a3rnn_runtime::config::cap;
use anyhow::{anyhow, bail, ensure, Context};
use foxglove::schemas::{
    points_annotation, Color, ImageAnnotations, JointState, JointStates, Point2, PointsAnnotation,
    Pose, PoseInFrame, Quaternion, RawImage, Timestamp, Vector3,
};
use foxglove::{Decode, Encode};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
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

/// Name of the MCAP metadata record of a recording.
pub const METADATA_NAME: &str = "a3rnn.demos";
/// Metadata keys the writer sets itself; [`DemosInfo::facts`] may not use them.
pub const RESERVED_KEYS: [&str; 3] = ["format_version", "tick_seconds", "episodes"];
/// Largest MCAP record the reader buffers (a record inside a chunk, or an
/// unchunked one): a corrupt length cannot make it allocate more. A camera
/// message is 12 KB.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// What the recording was made with; stored as the MCAP metadata record `a3rnn.demos`.
#[derive(Clone, Debug, PartialEq)]
pub struct DemosInfo {
    /// Seconds per tick.
    pub tick_seconds: f64,
    /// Free-form facts (plant software versions, controller gains…).
    pub facts: BTreeMap<String, String>,
}

/// A recording read back: its episodes and its metadata.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// The episodes, in log-time order.
    pub episodes: Vec<Episode>,
    /// `tick_seconds` and the other facts of the `a3rnn.demos` record (without
    /// the reserved keys).
    pub info: DemosInfo,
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

/// A foxglove timestamp of `ns` nanoseconds (MCAP log times are nanoseconds).
pub fn stamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// The protobuf bytes of a foxglove message.
pub fn encode<T: Encode>(m: &T) -> anyhow::Result<Vec<u8>> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(64));
    m.encode(&mut buf)
        .map_err(|e| anyhow!("protobuf encode: {e}"))?;
    Ok(buf)
}

/// The recording's channels, in file order (the reader's [`TOPICS`] names
/// the same topics with their schema names).
const CHANNELS: [Channel; 6] = [
    Channel {
        topic: TOPIC_CAMERA,
        schema: Schema::Foxglove(RawImage::get_schema),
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
        topic: TOPIC_CUBE_POSE,
        schema: Schema::Foxglove(PoseInFrame::get_schema),
    },
    Channel {
        topic: TOPIC_CUBE_PIXEL,
        schema: Schema::Foxglove(ImageAnnotations::get_schema),
    },
    Channel {
        topic: TOPIC_EPISODE,
        schema: Schema::Json {
            name: "a3rnn.Episode",
            schema: EPISODE_SCHEMA,
        },
    },
];

/// Writes episodes into a `demos.mcap` one at a time, into a temp file beside the
/// target; [`DemosWriter::finish`] writes the metadata record and renames it over
/// the target. Dropped unfinished (an error, a panic), it leaves the target as it was.
pub struct DemosWriter {
    out: McapOut,
    info: DemosInfo,
    tick_ns: u64,
    next: u32,
}

impl DemosWriter {
    /// Start a recording that will replace `path` when finished: writes the
    /// header, schemas and channels to `<path>.tmp-<pid>`. Refuses reserved keys
    /// in `info.facts` and a tick length that is not a positive number.
    pub fn create(path: &Path, info: &DemosInfo) -> anyhow::Result<DemosWriter> {
        ensure!(
            info.tick_seconds.is_finite() && info.tick_seconds > 0.0,
            "tick_seconds must be a positive number of seconds, got {}",
            info.tick_seconds
        );
        if let Some(k) = RESERVED_KEYS.iter().find(|k| info.facts.contains_key(**k)) {
            bail!("metadata key `{k}` is set by the writer itself");
        }
        Ok(DemosWriter {
            out: McapOut::create(path, &CHANNELS)?,
            info: info.clone(),
            tick_ns: (info.tick_seconds * 1e9).round() as u64,
            next: 0,
        })
    }

    /// Add facts to the metadata record (written by [`DemosWriter::finish`]), for facts
    /// known only once the episodes are written (`a3 import`'s source). Refuses reserved keys.
    pub fn add_facts(&mut self, facts: BTreeMap<String, String>) -> anyhow::Result<()> {
        if let Some(k) = RESERVED_KEYS.iter().find(|k| facts.contains_key(**k)) {
            bail!("metadata key `{k}` is set by the writer itself");
        }
        self.info.facts.extend(facts);
        Ok(())
    }

    /// Episodes written so far.
    pub fn episodes(&self) -> u32 {
        self.next
    }

    /// Append one episode; every per-tick field must have `len` entries and
    /// every value must pass the reader's checks ([`super::validate_tick`]), so
    /// the writer never stores what the reader would refuse.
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
        ensure!(
            e.cube_xy.iter().all(|v| v.is_finite()),
            "episode {}: cube place {:?} is not finite",
            self.next,
            e.cube_xy
        );
        for t in 0..n {
            validate_tick(e, t).with_context(|| format!("episode {}, tick {t}", self.next))?;
        }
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
        self.out.put(TOPIC_EPISODE, base, &begin)?;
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
            self.out.put(TOPIC_CAMERA, ns, &encode(&img)?)?;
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
            self.out.put(TOPIC_JOINTS, ns, &encode(&states)?)?;
            let mut tg: Vec<JointState> = (0..7)
                .map(|i| joint(ARM_JOINT_NAMES[i], e.targets[t][i]))
                .collect();
            tg.push(joint("gripper", e.targets[t][7]));
            let targets = JointStates {
                timestamp: ts,
                joints: tg,
            };
            self.out.put(TOPIC_TARGETS, ns, &encode(&targets)?)?;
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
            self.out.put(TOPIC_CUBE_POSE, ns, &encode(&pose)?)?;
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
            self.out.put(TOPIC_CUBE_PIXEL, ns, &encode(&ann)?)?;
        }
        self.out
            .put(TOPIC_EPISODE, base + (n as u64 - 1) * self.tick_ns, &end)?;
        self.next += 1;
        Ok(())
    }

    /// Write the metadata record (with the episode count, the completeness
    /// marker) and the summary, then replace the target with the finished file.
    pub fn finish(self) -> anyhow::Result<()> {
        let mut meta = self.info.facts.clone();
        meta.insert("format_version".into(), FORMAT_VERSION.to_string());
        meta.insert("tick_seconds".into(), self.info.tick_seconds.to_string());
        meta.insert("episodes".into(), self.next.to_string());
        self.out.finish(METADATA_NAME, meta)
    }
}

/// Write `episodes` to `path` in one go (atomically).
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
            let p = j
                .position
                .ok_or_else(|| anyhow!("joint {want} has no position"))?;
            // An f64 beyond f32's range would become ±inf: say so with the value.
            ensure!(
                p.is_finite() && p.abs() <= f32::MAX as f64,
                "joint {want} = {p} is not a finite number"
            );
            // Unused by training, but a NaN there says the recording is broken.
            for (what, v) in [("velocity", j.velocity), ("effort", j.effort)] {
                if let Some(v) = v {
                    ensure!(
                        v.is_finite(),
                        "joint {want} {what} = {v} is not a finite number"
                    );
                }
            }
            Ok(p as f32)
        })
        .collect()
}

impl Dataset {
    /// Read a `demos.mcap` written by `a3 collect` (or any MCAP writer following
    /// the same layout); bounds come from its episodes.
    pub fn load_mcap(path: impl AsRef<Path>) -> anyhow::Result<Dataset> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let episodes = read_episodes(&bytes).with_context(|| format!("in {}", path.display()))?;
        let bounds = compute_bounds(&episodes);
        Ok(Dataset { episodes, bounds })
    }
}

/// Episodes of a `demos.mcap` held in memory (see [`read_recording`]).
pub fn read_episodes(bytes: &[u8]) -> anyhow::Result<Vec<Episode>> {
    read_recording(bytes).map(|r| r.episodes)
}

/// The channels the reader takes, in a fixed order.
const TOPICS: [(&str, &str, &str); 6] = [
    (TOPIC_EPISODE, "a3rnn.Episode", "json"),
    (TOPIC_CAMERA, "foxglove.RawImage", "protobuf"),
    (TOPIC_JOINTS, "foxglove.JointStates", "protobuf"),
    (TOPIC_TARGETS, "foxglove.JointStates", "protobuf"),
    (TOPIC_CUBE_POSE, "foxglove.PoseInFrame", "protobuf"),
    (TOPIC_CUBE_PIXEL, "foxglove.ImageAnnotations", "protobuf"),
];

/// One message of a known topic: (log time, file position, payload).
pub type Msg = (u64, usize, Vec<u8>);

/// Every message of the known topics, per topic, in file order.
fn read_messages(bytes: &[u8]) -> anyhow::Result<[Vec<Msg>; 6]> {
    let v = read_channels(bytes, &TOPICS)?;
    v.try_into()
        .map_err(|_| anyhow!("internal: one message list per topic"))
}

/// Every message of the `topics` (topic, schema name, message encoding), one
/// list per topic in file order; other channels are skipped. Reads from the
/// slice through the sans-io reader so every buffer is capped at [`MAX_RECORD_BYTES`].
pub fn read_channels(bytes: &[u8], topics: &[(&str, &str, &str)]) -> anyhow::Result<Vec<Vec<Msg>>> {
    use mcap::sans_io::{LinearReaderOptions, MessageReadEvent, MessageReader};
    let mut reader = MessageReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(MAX_RECORD_BYTES)
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(true),
    );
    let mut out: Vec<Vec<Msg>> = vec![Vec::new(); topics.len()];
    let mut pos = 0usize;
    let mut order = 0usize;
    while let Some(event) = reader.next_event() {
        match event.context("not a readable MCAP file (truncated or corrupt?)")? {
            MessageReadEvent::ReadRequest(need) => {
                let n = need.min(bytes.len() - pos);
                reader.insert(n).copy_from_slice(&bytes[pos..pos + n]);
                reader.notify_read(n);
                pos += n;
            }
            MessageReadEvent::Message(m) => {
                order += 1;
                let topic = m.channel.topic.as_str();
                let Some(k) = topics.iter().position(|(t, _, _)| *t == topic) else {
                    continue; // other channels are for people, not this reader
                };
                let (_, schema, encoding) = topics[k];
                ensure!(
                    m.channel.message_encoding == encoding,
                    "channel {topic} is encoded as {:?}, this reader takes {encoding:?}",
                    m.channel.message_encoding
                );
                if let Some(s) = &m.channel.schema {
                    ensure!(
                        s.name == schema,
                        "channel {topic} carries schema {:?}, this reader takes {schema:?}",
                        s.name
                    );
                }
                out[k].push((m.log_time, order, m.data.into_owned()));
            }
        }
    }
    Ok(out)
}

/// The metadata record called `name`, if the file has one; refuses two, and
/// (first) a file the streaming reader could not read safely.
pub fn read_metadata(bytes: &[u8], name: &str) -> anyhow::Result<Option<BTreeMap<String, String>>> {
    let mut found: Option<BTreeMap<String, String>> = None;
    let unreadable = "not a readable MCAP file (truncated or corrupt?)";
    for rec in mcap::read::LinearReader::new(bytes).context(unreadable)? {
        match rec.context(unreadable)? {
            mcap::records::Record::Chunk { header, data } if header.compression.is_empty() => {
                check_chunk_records(&data)?;
            }
            mcap::records::Record::Metadata(m) if m.name == name => {
                ensure!(
                    found.is_none(),
                    "two `{name}` metadata records (two recordings joined?)"
                );
                found = Some(m.metadata);
            }
            mcap::records::Record::DataEnd(_) => break,
            _ => {}
        }
    }
    Ok(found)
}

/// The `a3rnn.demos` metadata record (format version, tick length, episode count).
fn read_info(bytes: &[u8]) -> anyhow::Result<(DemosInfo, u64)> {
    let found = read_metadata(bytes, METADATA_NAME)?;
    let mut meta = found.ok_or_else(|| {
        anyhow!(
            "no `{METADATA_NAME}` metadata record: not a demos.mcap, or its recording did not \
             finish (a3 collect writes the record, with the episode count, last)"
        )
    })?;
    let version = meta
        .remove("format_version")
        .ok_or_else(|| anyhow!("metadata `{METADATA_NAME}` has no `format_version`"))?;
    ensure!(
        version == FORMAT_VERSION.to_string(),
        "demos.mcap format_version {version:?} (this reader knows {FORMAT_VERSION})"
    );
    let tick_seconds: f64 = meta
        .remove("tick_seconds")
        .ok_or_else(|| anyhow!("metadata `{METADATA_NAME}` has no `tick_seconds`"))?
        .parse()
        .context("metadata `tick_seconds`")?;
    ensure!(
        tick_seconds.is_finite() && tick_seconds > 0.0,
        "metadata `tick_seconds` = {tick_seconds}, expected a positive number of seconds"
    );
    let episodes: u64 = meta
        .remove("episodes")
        .ok_or_else(|| {
            anyhow!(
                "metadata `{METADATA_NAME}` has no `episodes` count: the recording was not \
                 finished (or was written before a3 collect marked finished recordings); \
                 record it again with `a3 collect`"
            )
        })?
        .parse()
        .context("metadata `episodes`")?;
    Ok((
        DemosInfo {
            tick_seconds,
            facts: meta,
        },
        episodes,
    ))
}

/// The records of an uncompressed chunk must tile it exactly: the `mcap`
/// crate's streaming reader (0.26) overflows on an inner record longer than
/// what is left of its chunk, so such a file is refused here, before it runs.
fn check_chunk_records(data: &[u8]) -> anyhow::Result<()> {
    let mut pos = 0usize;
    while pos < data.len() {
        ensure!(
            data.len() - pos >= 9,
            "not a readable MCAP file: a chunk ends inside a record header (corrupt?)"
        );
        let len = u64::from_le_bytes(data[pos + 1..pos + 9].try_into().expect("8 bytes"));
        ensure!(
            len <= (data.len() - pos - 9) as u64,
            "not a readable MCAP file: a record of {len} bytes runs past the end of its chunk \
             (corrupt?)"
        );
        pos += 9 + len as usize;
    }
    Ok(())
}

/// Sort by log time, file order among equal times.
pub fn by_log_time(v: &mut [Msg]) {
    v.sort_by_key(|(t, order, _)| (*t, *order));
}

/// Read a `demos.mcap` held in memory: zstd, lz4 or uncompressed chunks,
/// messages in any file order (they are put in log-time order), validated.
///
/// Refused, each with its reason: a file that is not MCAP or is cut off; no
/// `a3rnn.demos` metadata record, another `format_version`, or an episode count
/// other than the episodes found (an unfinished recording); `/episode` markers
/// that do not pair up as begin/end of episodes 0, 1, … in log-time order; a
/// message outside every episode; a channel whose tick count or log times
/// differ from the camera's; and any tick whose values fail
/// [`super::validate_tick`] (named by episode and tick).
pub fn read_recording(bytes: &[u8]) -> anyhow::Result<Recording> {
    let (info, count) = read_info(bytes)?;
    let [mut marks, mut camera, mut joints, mut targets, mut poses, mut pixels] =
        read_messages(bytes)?;
    by_log_time(&mut marks);

    // Episode boundaries: begin/end pairs of episodes 0, 1, … in log-time order.
    let mut spans: Vec<(u64, u64, EpisodeMark)> = Vec::new();
    let mut open: Option<(u64, EpisodeMark)> = None;
    for (t, _, data) in &marks {
        let mark: EpisodeMark =
            serde_json::from_slice(data).context("parsing an /episode message")?;
        ensure!(
            mark.format_version == FORMAT_VERSION,
            "demos.mcap format v{} in the /episode marker of episode {} (this reader knows v{FORMAT_VERSION})",
            mark.format_version,
            mark.episode
        );
        match (mark.event.as_str(), open.take()) {
            ("begin", None) => {
                let want = spans.len() as u32;
                ensure!(
                    mark.episode == want,
                    "episode {} begins where episode {want} was expected",
                    mark.episode
                );
                ensure!(mark.ticks > 0, "episode {} has no ticks", mark.episode);
                ensure!(
                    mark.cube_xy.iter().all(|v| v.is_finite()),
                    "episode {}: cube place {:?} is not finite",
                    mark.episode,
                    mark.cube_xy
                );
                open = Some((*t, mark));
            }
            ("end", Some((t0, begin))) => {
                ensure!(
                    begin.episode == mark.episode
                        && begin.ticks == mark.ticks
                        && begin.place == mark.place
                        && begin.seed == mark.seed,
                    "episode {}'s end marker does not match its begin marker",
                    begin.episode
                );
                spans.push((t0, *t, begin));
            }
            (ev, _) => bail!(
                "unexpected /episode {ev:?} marker of episode {} (begin/end out of order)",
                mark.episode
            ),
        }
    }
    if let Some((_, m)) = open {
        bail!("episode {} has no end marker (truncated file?)", m.episode);
    }
    ensure!(
        spans.len() as u64 == count,
        "the recording holds {} episodes, its metadata says {count}: it did not finish",
        spans.len()
    );

    // Put every message into the episode whose [begin, end] log times hold it.
    let n_ep = spans.len();
    let split = |msgs: &mut Vec<Msg>, topic: &str| -> anyhow::Result<Vec<Vec<Msg>>> {
        let mut per: Vec<Vec<Msg>> = vec![Vec::new(); n_ep];
        for m in msgs.drain(..) {
            let i = spans.partition_point(|(t0, _, _)| *t0 <= m.0);
            ensure!(
                i > 0 && m.0 <= spans[i - 1].1,
                "a message on {topic} at log time {} ns lies outside every episode",
                m.0
            );
            per[i - 1].push(m);
        }
        for v in &mut per {
            by_log_time(v);
        }
        Ok(per)
    };
    let camera = split(&mut camera, TOPIC_CAMERA)?;
    let joints = split(&mut joints, TOPIC_JOINTS)?;
    let targets = split(&mut targets, TOPIC_TARGETS)?;
    let poses = split(&mut poses, TOPIC_CUBE_POSE)?;
    let pixels = split(&mut pixels, TOPIC_CUBE_PIXEL)?;

    let names_state: Vec<&str> = ARM_JOINT_NAMES
        .iter()
        .copied()
        .chain(["gripper", "finger_1", "finger_2"])
        .collect();
    let names_target: Vec<&str> = ARM_JOINT_NAMES.iter().copied().chain(["gripper"]).collect();
    let mut episodes = Vec::with_capacity(n_ep);
    for (k, (_, _, mark)) in spans.iter().enumerate() {
        let n = mark.ticks as usize;
        let chans = [
            (TOPIC_CAMERA, &camera[k]),
            (TOPIC_JOINTS, &joints[k]),
            (TOPIC_TARGETS, &targets[k]),
            (TOPIC_CUBE_POSE, &poses[k]),
            (TOPIC_CUBE_PIXEL, &pixels[k]),
        ];
        for (topic, msgs) in chans {
            ensure!(
                msgs.len() == n,
                "episode {k}: {n} ticks, but {} messages on {topic} (truncated or merged recording?)",
                msgs.len()
            );
            for t in 0..n {
                ensure!(
                    msgs[t].0 == camera[k][t].0,
                    "episode {k}, tick {t}: {topic} is logged at {} ns, the camera frame at {} ns",
                    msgs[t].0,
                    camera[k][t].0
                );
                ensure!(
                    t == 0 || msgs[t].0 > msgs[t - 1].0,
                    "episode {k}, ticks {} and {t}: two {topic} messages at log time {} ns",
                    t - 1,
                    msgs[t].0
                );
            }
        }
        let mut e = Episode {
            cube_xy: mark.cube_xy,
            place: mark.place,
            seed: mark.seed,
            images: Vec::with_capacity(n * FRAME_BYTES),
            ..Episode::default()
        };
        for t in 0..n {
            let at = || format!("episode {k}, tick {t}");
            decode_tick(
                &mut e,
                [
                    &camera[k][t].2,
                    &joints[k][t].2,
                    &targets[k][t].2,
                    &poses[k][t].2,
                    &pixels[k][t].2,
                ],
                &names_state,
                &names_target,
            )
            .with_context(at)?;
            validate_tick(&e, t).with_context(at)?;
        }
        episodes.push(e);
    }
    Ok(Recording { episodes, info })
}

/// Decode one tick's five messages (camera, joints, targets, pose, pixel) onto `e`.
fn decode_tick(
    e: &mut Episode,
    [camera, joints, targets, pose, pixel]: [&[u8]; 5],
    names_state: &[&str],
    names_target: &[&str],
) -> anyhow::Result<()> {
    let m = RawImage::decode(camera).map_err(|x| anyhow!("{TOPIC_CAMERA}: {x}"))?;
    let row = cap::IMG * cap::IMG_C;
    let step = m.step as usize;
    ensure!(
        m.width as usize == cap::IMG && m.height as usize == cap::IMG && m.encoding == "rgb8",
        "camera frame is {}×{} {:?}; expected 64×64 rgb8",
        m.width,
        m.height,
        m.encoding
    );
    ensure!(
        step >= row && m.data.len() >= step * (cap::IMG - 1) + row,
        "camera frame has row stride {step} and {} bytes; 64×64 rgb8 needs a stride of at \
         least {row} and {} bytes",
        m.data.len(),
        step.max(row) * (cap::IMG - 1) + row
    );
    for r in 0..cap::IMG {
        e.images
            .extend_from_slice(&m.data[r * step..r * step + row]);
    }
    let v = joint_positions(
        &JointStates::decode(joints).map_err(|x| anyhow!("{TOPIC_JOINTS}: {x}"))?,
        names_state,
    )
    .with_context(|| TOPIC_JOINTS.to_string())?;
    let mut j = [0f32; cap::JOINTS];
    j.copy_from_slice(&v[..cap::JOINTS]);
    e.joints.push(j);
    e.fingers.push([v[8], v[9]]);
    let v = joint_positions(
        &JointStates::decode(targets).map_err(|x| anyhow!("{TOPIC_TARGETS}: {x}"))?,
        names_target,
    )
    .with_context(|| TOPIC_TARGETS.to_string())?;
    let mut j = [0f32; cap::JOINTS];
    j.copy_from_slice(&v);
    e.targets.push(j);
    let m = PoseInFrame::decode(pose).map_err(|x| anyhow!("{TOPIC_CUBE_POSE}: {x}"))?;
    let p = m
        .pose
        .ok_or_else(|| anyhow!("{TOPIC_CUBE_POSE} message without a pose"))?;
    let (a, q) = (
        p.position.unwrap_or_default(),
        p.orientation.unwrap_or_default(),
    );
    let pose = [
        a.x as f32, a.y as f32, a.z as f32, q.x as f32, q.y as f32, q.z as f32, q.w as f32,
    ];
    ensure!(
        pose.iter().all(|v| v.is_finite()),
        "{TOPIC_CUBE_POSE}: the cube's pose {pose:?} is not finite"
    );
    e.cube_pose.push(pose);
    let m = ImageAnnotations::decode(pixel).map_err(|x| anyhow!("{TOPIC_CUBE_PIXEL}: {x}"))?;
    let pt = m
        .points
        .first()
        .and_then(|p| p.points.first())
        .ok_or_else(|| anyhow!("{TOPIC_CUBE_PIXEL} message without a point"))?;
    // Foxglove's pixel convention: the image spans [0, IMG] (pixel centres at k + 0.5).
    let side = cap::IMG as f64;
    ensure!(
        (0.0..=side).contains(&pt.x) && (0.0..=side).contains(&pt.y),
        "{TOPIC_CUBE_PIXEL}: the cube's pixel ({}, {}) is not on the {n}×{n} image",
        pt.x,
        pt.y,
        n = cap::IMG
    );
    e.cube_px.push([(pt.x - 0.5) as f32, (pt.y - 0.5) as f32]);
    Ok(())
}
