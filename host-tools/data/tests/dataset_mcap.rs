//! demos.mcap: write episodes, read them back exactly, with foxglove schemas on the channels.
use a3rnn_data::dataset::mcap_io::{read_episodes, DemosInfo, FORMAT_VERSION};
use a3rnn_data::dataset::{compute_bounds, write_mcap, Dataset, Episode, FRAME_BYTES};
use std::collections::BTreeMap;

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

fn info() -> DemosInfo {
    let mut facts = BTreeMap::new();
    facts.insert("plant".to_string(), "test".to_string());
    DemosInfo {
        tick_seconds: 0.1,
        facts,
    }
}

#[test]
fn episodes_written_to_mcap_read_back_bit_for_bit_with_bounds_from_them() {
    let eps = vec![episode(0, 5), episode(1, 7), episode(2, 3)];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demos.mcap");
    write_mcap(&path, &eps, &info()).unwrap();
    let ds = Dataset::load_mcap(&path).unwrap();
    assert_eq!(ds.episodes, eps);
    assert_eq!(ds.bounds, compute_bounds(&eps));
    assert_eq!(
        ds.bounds.max[0],
        0.1 * 7.0 * 2.0,
        "joint 1 max comes from episode 1's last tick"
    );
}

#[test]
fn channels_carry_foxglove_schemas_so_foxglove_can_open_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demos.mcap");
    write_mcap(&path, &[episode(0, 2)], &info()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let mut seen = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let s = m.channel.schema.as_ref().unwrap();
        seen.insert(
            m.channel.topic.clone(),
            (s.name.clone(), m.channel.message_encoding.clone()),
        );
    }
    let want = [
        ("/camera/agentview", "foxglove.RawImage", "protobuf"),
        ("/joint_states", "foxglove.JointStates", "protobuf"),
        ("/joint_targets", "foxglove.JointStates", "protobuf"),
        ("/cube/pose", "foxglove.PoseInFrame", "protobuf"),
        ("/cube/pixel", "foxglove.ImageAnnotations", "protobuf"),
        ("/episode", "a3rnn.Episode", "json"),
    ];
    assert_eq!(seen.len(), want.len(), "{seen:?}");
    for (topic, schema, enc) in want {
        assert_eq!(
            seen[topic],
            (schema.to_string(), enc.to_string()),
            "{topic}"
        );
    }
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let idx = &summary.metadata_indexes[0];
    let meta = mcap::read::metadata(&bytes, idx).unwrap();
    assert_eq!(meta.name, "a3rnn.demos");
    assert_eq!(meta.metadata["format_version"], FORMAT_VERSION.to_string());
}

#[test]
fn an_episode_with_mismatched_per_tick_fields_is_refused_by_the_writer() {
    let mut e = episode(0, 4);
    e.targets.pop();
    let dir = tempfile::tempdir().unwrap();
    let err = write_mcap(&dir.path().join("x.mcap"), &[e], &info()).unwrap_err();
    assert!(err.to_string().contains("disagree"), "{err}");
}

#[test]
fn a_truncated_recording_is_an_error_not_a_short_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demos.mcap");
    write_mcap(&path, &[episode(0, 4), episode(1, 4)], &info()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let cut = &bytes[..bytes.len() * 2 / 3];
    assert!(read_episodes(cut).is_err());
}
