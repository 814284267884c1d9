//! The steps after training: `after = ["quantize"]` leaves the job's blob, which parses
//! and was quantized from the job's own checkpoint, with its fidelity in `result.json`
//! and the report; a job without `after` leaves none.
use a3rnn_data::blob_writer::AlignedBlob;
use a3rnn_experiment::after::{QuantizeRecord, BLOB_NAME, QUANTIZE_FILE};
use a3rnn_experiment::job::{run_job, JobResult};
use a3rnn_experiment::report::write_report;
use a3rnn_experiment::sweep::Sweep;
use a3rnn_train::checkpoint::Checkpoint;

const TINY: &str = r#"
name = "tiny-after"
variants = ["a3rnn"]
seeds = [0]
epochs = 2
batch = 2
ckpt_every = 1
after = ["quantize"]
[data]
synthetic = { episodes = 5, ticks = 10, seed = 1 }
"#;

#[test]
fn the_quantize_step_leaves_the_jobs_own_blob_and_its_fidelity() {
    let t = tempfile::tempdir().unwrap();
    let spec = t.path().join("spec.toml");
    std::fs::write(&spec, TINY).unwrap();
    let out = t.path().join("out");
    let sweep = Sweep::create(&spec, &out).unwrap();
    run_job(&out, 0).unwrap();
    let jd = sweep.job_dir(&sweep.jobs[0]);
    let r: JobResult =
        serde_json::from_slice(&std::fs::read(jd.join("result.json")).unwrap()).unwrap();
    let q = r
        .quantized
        .expect("the quantize step's figures in result.json");
    assert!(r.closed_loop.is_none(), "no eval step was asked for");
    let on_disk: QuantizeRecord =
        serde_json::from_slice(&std::fs::read(jd.join(QUANTIZE_FILE)).unwrap()).unwrap();
    assert_eq!(on_disk, q);
    let blob = AlignedBlob::read(&jd.join(BLOB_NAME)).unwrap();
    assert_eq!(q.flash_bytes, blob.bytes().len());
    let parsed = blob.parse().unwrap();
    let ckpt = Checkpoint::load(&jd.join("ckpt.safetensors")).unwrap();
    ckpt.ensure_blob_matches(&parsed, BLOB_NAME).unwrap();
    assert!(q.joint_rmse_pct.is_finite() && q.min_sqnr_db.is_finite());
    let md = write_report(&sweep).unwrap();
    assert!(md.contains("## After training"), "{md}");
    // A done job is not re-run: the blob stays as it was.
    let before = std::fs::read(jd.join(BLOB_NAME)).unwrap();
    run_job(&out, 0).unwrap();
    assert_eq!(std::fs::read(jd.join(BLOB_NAME)).unwrap(), before);
}

#[test]
fn a_sweep_without_after_leaves_no_blob() {
    let t = tempfile::tempdir().unwrap();
    let spec = t.path().join("spec.toml");
    std::fs::write(&spec, TINY.replace("after = [\"quantize\"]\n", "")).unwrap();
    let out = t.path().join("out");
    let sweep = Sweep::create(&spec, &out).unwrap();
    run_job(&out, 0).unwrap();
    let jd = sweep.job_dir(&sweep.jobs[0]);
    assert!(!jd.join(BLOB_NAME).exists());
    let md = write_report(&sweep).unwrap();
    assert!(!md.contains("## After training"), "{md}");
}

#[test]
fn the_report_shows_a_jobs_grid_figures_beside_its_trained_places() {
    let t = tempfile::tempdir().unwrap();
    let spec = t.path().join("spec.toml");
    std::fs::write(&spec, TINY).unwrap();
    let out = t.path().join("out");
    let sweep = Sweep::create(&spec, &out).unwrap();
    run_job(&out, 0).unwrap();
    // The eval step needs the simulator; its record, as it writes it, stands in here.
    let jd = sweep.job_dir(&sweep.jobs[0]);
    let path = jd.join("result.json");
    let mut r: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    r["closed_loop"] = serde_json::json!({
        "episodes": 3, "successes": 1, "held_out_episodes": 0, "held_out_successes": 0,
        "attention_settled": false, "attention_share_within": 0.0, "attention_mean_nearest_px": 8.0,
        "grid_episodes": 21, "grid_successes": 8, "grid_outside_region": 7, "grid_outside_successes": 5
    });
    std::fs::write(&path, serde_json::to_vec(&r).unwrap()).unwrap();
    let md = write_report(&sweep).unwrap();
    assert!(
        md.contains("| 1/3 | 0/0 | 8/21 (5/7) | no (0 %, 8.0 px) |"),
        "{md}"
    );
    // Without a grid the column says so.
    let mut r2 = r.clone();
    for k in [
        "grid_episodes",
        "grid_successes",
        "grid_outside_region",
        "grid_outside_successes",
    ] {
        r2["closed_loop"].as_object_mut().unwrap().remove(k);
    }
    std::fs::write(&path, serde_json::to_vec(&r2).unwrap()).unwrap();
    let md = write_report(&sweep).unwrap();
    assert!(md.contains("| 1/3 | 0/0 | – | no (0 %, 8.0 px) |"), "{md}");
}
