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
