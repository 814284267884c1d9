//! demos.mcap as other MCAP writers produce it: zstd and lz4 chunks, messages in
//! any file order, padded image rows; and every way a recording is refused
//! (format version, unfinished, bad values), each with its reason.
use a3rnn_data::dataset::mcap_io::{
    read_recording, DemosInfo, TOPIC_CAMERA, TOPIC_CUBE_PIXEL, TOPIC_JOINTS,
};
use a3rnn_data::dataset::{write_mcap, Episode, FRAME_BYTES};
use foxglove::{Decode, Encode};
use mcap::{records::MessageHeader, Compression, WriteOptions};
use std::collections::BTreeMap;
use std::io::Cursor;

fn episode(k: u32, ticks: usize) -> Episode {
    let mut e = Episode {
        cube_xy: [0.01 * k as f32, -0.1 + 0.1 * k as f32],
        place: k,
        seed: 1000 + k as u64,
        ..Episode::default()
    };
    for t in 0..ticks {
        let f = (t as f32 + 1.0) * (k as f32 + 1.0);
        e.images
            .extend((0..FRAME_BYTES).map(|i| ((i as u32 * 31 + t as u32 * 7 + k) % 256) as u8));
        e.joints.push([
            0.1 * f,
            -0.2,
            0.3,
            -2.6 + 0.01 * f,
            0.0,
            2.9,
            0.78,
            (t % 2) as f32 * 0.5,
        ]);
        e.targets.push([
            0.1 * f + 0.01,
            -0.2,
            0.3,
            -2.6,
            0.0,
            2.9,
            0.78,
            (t > 2) as u8 as f32,
        ]);
        e.cube_px.push([20.25 + f, 40.5 - f]);
        e.cube_pose
            .push([0.0, 0.1, 0.82 + 0.001 * f, 0.0, 0.0, 0.0, 1.0]);
        e.fingers.push([0.04 - 0.001 * f, -0.04 + 0.001 * f]);
    }
    e
}

fn episodes() -> Vec<Episode> {
    vec![episode(0, 4), episode(1, 5), episode(2, 3)]
}

fn ours(eps: &[Episode]) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demos.mcap");
    let mut facts = BTreeMap::new();
    facts.insert("plant".to_string(), "test".to_string());
    let info = DemosInfo {
        tick_seconds: 0.1,
        facts,
    };
    write_mcap(&path, eps, &info).unwrap();
    std::fs::read(&path).unwrap()
}

/// How to rewrite a recording with the `mcap` crate.
struct Rewrite {
    compression: Option<Compression>,
    /// Reverse the messages' file order (log times unchanged).
    reverse: bool,
    chunk_size: Option<u64>,
    /// Edit the `a3rnn.demos` metadata; `false` drops the record.
    meta: fn(&mut BTreeMap<String, String>) -> bool,
    /// Edit one message (topic, payload); `false` drops it.
    msg: fn(&str, &mut Vec<u8>, &mut u64) -> bool,
}

impl Default for Rewrite {
    fn default() -> Self {
        Rewrite {
            compression: None,
            reverse: false,
            chunk_size: None,
            meta: |_| true,
            msg: |_, _, _| true,
        }
    }
}

fn rewrite(bytes: &[u8], r: Rewrite) -> Vec<u8> {
    let mut w = WriteOptions::new()
        .compression(r.compression)
        .chunk_size(r.chunk_size)
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let mut channels: BTreeMap<u16, u16> = BTreeMap::new();
    let mut msgs = Vec::new();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        let id = *channels.entry(m.channel.id).or_insert_with(|| {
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
        let mut log_time = m.log_time;
        if (r.msg)(&m.channel.topic, &mut data, &mut log_time) {
            msgs.push((id, m.sequence, log_time, data));
        }
    }
    if r.reverse {
        msgs.reverse();
    }
    for (id, seq, t, data) in msgs {
        let h = MessageHeader {
            channel_id: id,
            sequence: seq,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&h, &data).unwrap();
    }
    for rec in mcap::read::LinearReader::new(bytes).unwrap() {
        if let mcap::records::Record::Metadata(mut m) = rec.unwrap() {
            if (r.meta)(&mut m.metadata) {
                w.write_metadata(&m).unwrap();
            }
        }
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

fn err_of(bytes: &[u8]) -> String {
    format!("{:#}", read_recording(bytes).unwrap_err())
}

#[test]
fn zstd_and_lz4_chunks_and_any_message_order_read_back_equal() {
    let eps = episodes();
    let plain = ours(&eps);
    assert_eq!(read_recording(&plain).unwrap().episodes, eps);
    for compression in [Some(Compression::Zstd), Some(Compression::Lz4)] {
        for reverse in [false, true] {
            let bytes = rewrite(
                &plain,
                Rewrite {
                    compression,
                    reverse,
                    chunk_size: Some(20_000),
                    ..Default::default()
                },
            );
            let rec = read_recording(&bytes).unwrap();
            assert_eq!(rec.episodes, eps, "{compression:?} reversed {reverse}");
            assert_eq!(rec.info.tick_seconds, 0.1);
            assert_eq!(rec.info.facts["plant"], "test");
        }
    }
    // The zstd file really is compressed (the frames are repetitive).
    let z = rewrite(
        &plain,
        Rewrite {
            compression: Some(Compression::Zstd),
            ..Default::default()
        },
    );
    assert!(z.len() < plain.len() / 2, "{} vs {}", z.len(), plain.len());
}

#[test]
fn the_image_row_stride_is_honoured() {
    let eps = episodes();
    let padded = rewrite(
        &ours(&eps),
        Rewrite {
            msg: |topic, data, _| {
                if topic == TOPIC_CAMERA {
                    let mut m = foxglove::schemas::RawImage::decode(&data[..]).unwrap();
                    let mut rows = Vec::new();
                    for r in m.data.chunks(192) {
                        rows.extend_from_slice(r);
                        rows.extend_from_slice(&[0xEE; 8]);
                    }
                    m.step = 200;
                    m.data = rows.into();
                    data.clear();
                    m.encode(data).unwrap();
                }
                true
            },
            ..Default::default()
        },
    );
    assert_eq!(read_recording(&padded).unwrap().episodes, eps);
    let short = rewrite(
        &ours(&eps),
        Rewrite {
            msg: |topic, data, _| {
                if topic == TOPIC_CAMERA {
                    let mut m = foxglove::schemas::RawImage::decode(&data[..]).unwrap();
                    m.step = 100;
                    data.clear();
                    m.encode(data).unwrap();
                }
                true
            },
            ..Default::default()
        },
    );
    let err = err_of(&short);
    assert!(
        err.contains("episode 0, tick 0") && err.contains("stride 100"),
        "{err}"
    );
}

#[test]
fn another_format_version_is_refused() {
    let bytes = rewrite(
        &ours(&episodes()),
        Rewrite {
            meta: |m| {
                m.insert("format_version".into(), "2".into());
                true
            },
            ..Default::default()
        },
    );
    let err = err_of(&bytes);
    assert!(err.contains("format_version \"2\""), "{err}");
}

#[test]
fn an_unfinished_recording_is_refused_not_read_short() {
    let plain = ours(&episodes());
    let no_meta = rewrite(
        &plain,
        Rewrite {
            meta: |_| false,
            ..Default::default()
        },
    );
    let err = err_of(&no_meta);
    assert!(err.contains("did not finish"), "{err}");
    let more = rewrite(
        &plain,
        Rewrite {
            meta: |m| {
                m.insert("episodes".into(), "15".into());
                true
            },
            ..Default::default()
        },
    );
    let err = err_of(&more);
    assert!(
        err.contains("holds 3 episodes, its metadata says 15"),
        "{err}"
    );
    let legacy = rewrite(
        &plain,
        Rewrite {
            meta: |m| m.remove("episodes").is_some(),
            ..Default::default()
        },
    );
    let err = err_of(&legacy);
    assert!(err.contains("no `episodes` count"), "{err}");
    // A joint message lost from the middle of episode 1.
    let lost = rewrite(
        &plain,
        Rewrite {
            msg: |topic, _, t| !(topic == TOPIC_JOINTS && *t == 1_000_000_000_000 + 200_000_000),
            ..Default::default()
        },
    );
    let err = err_of(&lost);
    assert!(
        err.contains("episode 1: 5 ticks, but 4 messages on /joint_states"),
        "{err}"
    );
}

#[test]
fn out_of_range_values_are_refused_naming_episode_and_tick() {
    let mut eps = episodes();
    eps[1].joints[3][1] = 1e30;
    // Our writer refuses to store it…
    let dir = tempfile::tempdir().unwrap();
    let info = DemosInfo {
        tick_seconds: 0.1,
        facts: BTreeMap::new(),
    };
    let err = write_mcap(&dir.path().join("x.mcap"), &eps, &info).unwrap_err();
    assert!(format!("{err:#}").contains("episode 1, tick 3"), "{err:#}");
    assert!(!dir.path().join("x.mcap").exists());
    // …and the reader refuses a file another writer stored it in.
    fn edit(topic: &str, data: &mut Vec<u8>, t: &mut u64) -> bool {
        if topic == TOPIC_JOINTS && *t == 1_000_000_000_000 + 300_000_000 {
            let mut m = foxglove::schemas::JointStates::decode(&data[..]).unwrap();
            m.joints[1].position = Some(1e30);
            data.clear();
            m.encode(data).unwrap();
        }
        true
    }
    let bytes = rewrite(
        &ours(&episodes()),
        Rewrite {
            msg: edit,
            ..Default::default()
        },
    );
    let err = err_of(&bytes);
    assert!(
        err.contains("episode 1, tick 3") && err.contains("panda_joint2 = 1e30"),
        "{err}"
    );
    let nan = rewrite(
        &ours(&episodes()),
        Rewrite {
            msg: |topic, data, t| {
                if topic == TOPIC_JOINTS && *t == 2_000_000_000_000 {
                    let mut m = foxglove::schemas::JointStates::decode(&data[..]).unwrap();
                    m.joints[7].position = Some(f64::NAN);
                    data.clear();
                    m.encode(data).unwrap();
                }
                true
            },
            ..Default::default()
        },
    );
    let err = err_of(&nan);
    assert!(
        err.contains("episode 2, tick 0") && err.contains("gripper"),
        "{err}"
    );
}

#[test]
fn nan_velocities_and_efforts_and_an_off_image_cube_pixel_are_refused() {
    fn velocity(topic: &str, data: &mut Vec<u8>, t: &mut u64) -> bool {
        if topic == TOPIC_JOINTS && *t == 1_000_000_000_000 + 200_000_000 {
            let mut m = foxglove::schemas::JointStates::decode(&data[..]).unwrap();
            m.joints[0].velocity = Some(f64::NAN);
            data.clear();
            m.encode(data).unwrap();
        }
        true
    }
    fn effort(topic: &str, data: &mut Vec<u8>, t: &mut u64) -> bool {
        if topic == TOPIC_JOINTS && *t == 1_000_000_000_000 {
            let mut m = foxglove::schemas::JointStates::decode(&data[..]).unwrap();
            m.joints[2].effort = Some(f64::INFINITY);
            data.clear();
            m.encode(data).unwrap();
        }
        true
    }
    fn pixel(topic: &str, data: &mut Vec<u8>, t: &mut u64) -> bool {
        if topic == TOPIC_CUBE_PIXEL && *t == 2_000_000_000_000 + 100_000_000 {
            let mut m = foxglove::schemas::ImageAnnotations::decode(&data[..]).unwrap();
            m.points[0].points[0].x = 200.0;
            data.clear();
            m.encode(data).unwrap();
        }
        true
    }
    let plain = ours(&episodes());
    for (edit, want) in [
        (
            velocity as fn(&str, &mut Vec<u8>, &mut u64) -> bool,
            "episode 1, tick 2",
        ),
        (effort, "episode 1, tick 0"),
        (pixel, "episode 2, tick 1"),
    ] {
        let bytes = rewrite(
            &plain,
            Rewrite {
                msg: edit,
                ..Default::default()
            },
        );
        let err = err_of(&bytes);
        assert!(err.contains(want), "{want}: {err}");
    }
    let err = err_of(&rewrite(
        &plain,
        Rewrite {
            msg: velocity,
            ..Default::default()
        },
    ));
    assert!(err.contains("velocity = NaN"), "{err}");
    let err = err_of(&rewrite(
        &plain,
        Rewrite {
            msg: effort,
            ..Default::default()
        },
    ));
    assert!(err.contains("effort = inf"), "{err}");
    let err = err_of(&rewrite(
        &plain,
        Rewrite {
            msg: pixel,
            ..Default::default()
        },
    ));
    assert!(err.contains("not on the 64×64 image"), "{err}");
}

#[test]
fn a_message_outside_every_episode_is_refused() {
    let bytes = rewrite(
        &ours(&episodes()),
        Rewrite {
            msg: |topic, _, t| {
                if topic == TOPIC_CAMERA && *t == 0 {
                    *t = 500_000_000_000;
                }
                true
            },
            ..Default::default()
        },
    );
    let err = err_of(&bytes);
    assert!(err.contains("outside every episode"), "{err}");
}

#[test]
fn a_failed_write_leaves_the_previous_recording_intact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demos.mcap");
    let info = DemosInfo {
        tick_seconds: 0.1,
        facts: BTreeMap::new(),
    };
    write_mcap(&path, &episodes(), &info).unwrap();
    let good = std::fs::read(&path).unwrap();
    let mut eps = episodes();
    eps[2].targets.pop();
    assert!(write_mcap(&path, &eps, &info).is_err());
    assert_eq!(std::fs::read(&path).unwrap(), good);
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["demos.mcap"]);
}
