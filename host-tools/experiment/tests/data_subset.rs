//! `data.first_episodes`: a sweep trains on the first N episodes of its recording, as if
//! the file held only those (bounds included); N is part of the job ids, and more
//! episodes than the file holds is refused with both counts.
use a3rnn_data::dataset::mcap_io::DemosInfo;
use a3rnn_data::dataset::{compute_bounds, write_mcap, Episode, FRAME_BYTES};
use a3rnn_experiment::job::load_data;
use a3rnn_experiment::sweep::Sweep;
use std::collections::BTreeMap;

fn episode(k: usize) -> Episode {
    let n = 4;
    // Joints that differ per episode, so the bounds of a subset differ from the whole's.
    let j = [0.1 * k as f32, 0.1, 0.0, -2.0, 0.0, 2.0, 0.7, 0.0];
    Episode {
        images: vec![k as u8; n * FRAME_BYTES],
        joints: vec![j; n],
        targets: vec![j; n],
        cube_px: vec![[30.0, 30.0]; n],
        cube_pose: vec![[0.0, 0.0, 0.82, 0.0, 0.0, 0.0, 1.0]; n],
        fingers: vec![[0.04, -0.04]; n],
        cube_xy: [0.0, 0.01 * k as f32],
        place: k as u32,
        seed: k as u64,
    }
}

fn spec(first: Option<usize>) -> String {
    let first = first.map_or(String::new(), |n| format!("first_episodes = {n}\n"));
    format!(
        "name = \"subset\"\nvariants = [\"a3rnn\"]\nseeds = [0]\nepochs = 1\n[data]\ndemos = \"demos.mcap\"\n{first}"
    )
}

#[test]
fn a_sweep_trains_on_the_first_episodes_of_its_recording() {
    let t = tempfile::tempdir().unwrap();
    let eps: Vec<Episode> = (0..5).map(episode).collect();
    let info = DemosInfo {
        tick_seconds: 0.1,
        facts: BTreeMap::new(),
    };
    write_mcap(&t.path().join("demos.mcap"), &eps, &info).unwrap();
    let open = |first: Option<usize>, name: &str| {
        let p = t.path().join(format!("{name}.toml"));
        std::fs::write(&p, spec(first)).unwrap();
        Sweep::create(&p, &t.path().join(name))
    };
    let all = open(None, "all").unwrap();
    let two = open(Some(2), "two").unwrap();
    assert_eq!(load_data(&all).unwrap().episodes.len(), 5);
    let d = load_data(&two).unwrap();
    assert_eq!(d.episodes.len(), 2);
    assert_eq!(
        d.episodes[1].cube_xy, eps[1].cube_xy,
        "the first ones, in order"
    );
    assert_eq!(d.bounds, compute_bounds(&eps[..2]));
    assert_ne!(d.bounds, compute_bounds(&eps));
    assert_ne!(
        all.jobs[0].id, two.jobs[0].id,
        "another training set is another job"
    );
    // More than the file holds: refused when the data are read, with both counts.
    let six = open(Some(6), "six").unwrap();
    let err = format!("{:#}", load_data(&six).unwrap_err());
    assert!(
        err.contains("first_episodes 6") && err.contains("only 5"),
        "{err}"
    );
    let zero = open(Some(0), "zero").unwrap_err();
    assert!(
        format!("{zero:#}").contains("data.first_episodes 0"),
        "{zero:#}"
    );
}
