//! Table I over a sweep: every finished job is judged once (a second call reuses its
//! `judge.json`), unfinished jobs are not judged, and the report gets its Table I
//! section with the paper's figures beside the sweep's.
use a3rnn_experiment::job::{load_data, run_job};
use a3rnn_experiment::judge::{judge_sweep_on, read_judge, JUDGE_FILE};
use a3rnn_experiment::report::write_report;
use a3rnn_experiment::sweep::Sweep;
use a3rnn_train::judge::JudgeRule;
use std::path::Path;

const TINY: &str = r#"
name = "tiny-judge"
variants = ["a3rnn", "a2rnn"]
seeds = [0]
epochs = 2
batch = 2
ckpt_every = 1
[data]
synthetic = { episodes = 4, ticks = 10, seed = 1 }
"#;

#[test]
fn finished_jobs_are_judged_once_and_the_report_shows_table_i() {
    let t = tempfile::tempdir().unwrap();
    let spec = t.path().join("spec.toml");
    std::fs::write(&spec, TINY).unwrap();
    let out = t.path().join("out");
    let sweep = Sweep::create(&spec, &out).unwrap();
    // Job 0 (a3rnn) finishes; job 1 (a2rnn) never runs.
    run_job(&out, 0).unwrap();
    let demos = load_data(&sweep).unwrap();
    let label = Path::new("synthetic");
    let mut seen = Vec::new();
    let v = judge_sweep_on(&sweep, &demos, label, JudgeRule::default(), |k, _| {
        seen.push(k)
    })
    .unwrap();
    assert_eq!(seen, [0], "only the finished job is judged");
    assert_eq!(v.len(), 1);
    let dir0 = sweep.job_dir(&sweep.jobs[0]);
    let rec = read_judge(&dir0).unwrap();
    assert_eq!(rec.epoch, 2);
    assert_eq!(rec.curve.len(), 16);
    assert!(rec.share_within >= 0.0 && rec.share_within <= 1.0);
    assert!(read_judge(&sweep.job_dir(&sweep.jobs[1])).is_none());
    // Judged again: the record is reused, byte for byte.
    let before = std::fs::read(dir0.join(JUDGE_FILE)).unwrap();
    judge_sweep_on(&sweep, &demos, label, JudgeRule::default(), |_, _| {}).unwrap();
    assert_eq!(std::fs::read(dir0.join(JUDGE_FILE)).unwrap(), before);
    let md = write_report(&sweep).unwrap();
    assert!(md.contains("## Table I"), "{md}");
    assert!(
        md.contains("| a3rnn | ") && md.contains("| 100 % |"),
        "{md}"
    );
    assert!(
        md.contains("| a2rnn | 0 of 0 judged (–) | 66.7 % |"),
        "{md}"
    );
}

#[test]
fn a_sweep_with_nothing_judged_says_how_to_judge_it() {
    let t = tempfile::tempdir().unwrap();
    let spec = t.path().join("spec.toml");
    std::fs::write(&spec, TINY).unwrap();
    let out = t.path().join("out");
    let sweep = Sweep::create(&spec, &out).unwrap();
    let md = write_report(&sweep).unwrap();
    assert!(
        md.contains("No job judged yet: `a3 experiment judge"),
        "{md}"
    );
}

const JUDGED: &str = r#"
name = "tiny-judged"
variants = ["a3rnn"]
seeds = [5]
epochs = 3
batch = 2
ckpt_every = 1
[data]
synthetic = { episodes = 4, ticks = 10, seed = 1 }
[judge]
training_data = true
every = 1
"#;

fn tensors(p: &Path) -> Vec<Vec<u32>> {
    a3rnn_train::checkpoint::Checkpoint::load(p)
        .unwrap()
        .params
        .values
        .iter()
        .map(|v| v.iter().map(|x| x.to_bits()).collect())
        .collect()
}

#[test]
fn a_job_judged_while_it_trains_records_every_verdict_and_keeps_the_unjudged_bits() {
    let t = tempfile::tempdir().unwrap();
    let spec = t.path().join("judged.toml");
    std::fs::write(&spec, JUDGED).unwrap();
    let out = t.path().join("judged");
    let sweep = Sweep::create(&spec, &out).unwrap();
    let r = match run_job(&out, 0).unwrap() {
        a3rnn_experiment::job::Outcome::Trained(r) => r,
        other => panic!("{other:?}"),
    };
    let g = r.judge.expect("the spec judges");
    let jd = sweep.job_dir(&sweep.jobs[0]);
    let rows = a3rnn_experiment::job::read_judge_rows(&jd.join("judge_epochs.csv"));
    // The untrained model is judged too (epoch 0), then every epoch.
    assert_eq!(rows.iter().map(|r| r.0).collect::<Vec<_>>(), [0, 1, 2, 3]);
    assert_eq!(
        g.first_settled_epoch,
        rows.iter().find(|r| r.0 >= 1 && r.1).map(|r| r.0)
    );
    // The whole records: Fig. 3's per-head similarity and Fig. 4's points at each epoch.
    let hist = a3rnn_experiment::job::read_judge_history(&jd.join("judge_epochs.jsonl"));
    assert_eq!(
        hist.iter().map(|r| r.epoch).collect::<Vec<_>>(),
        [0, 1, 2, 3]
    );
    let heads = a3rnn_train::model::tiny_config(a3rnn_runtime::config::Variant::A3rnn).n_td;
    for r in &hist {
        assert_eq!(
            r.query_bu_cos.len(),
            heads as usize,
            "one similarity per head"
        );
        assert!(r.query_bu_cos.iter().all(|c| (-1.0..=1.0).contains(c)));
        let snap = r.snapshot.as_ref().expect("a snapshot per judged epoch");
        assert!(!snap.ticks.is_empty());
        for t in &snap.ticks {
            assert_eq!(t.td_points.len(), heads as usize);
            assert!(!t.bu_points.is_empty(), "A³RNN has BU points");
        }
    }
    // Training moved the points: the snapshots of epoch 0 and 3 differ.
    assert_ne!(hist[0].snapshot, hist[3].snapshot);
    // The report draws Fig. 3 and Fig. 4 from them, and Table I at every judged epoch.
    let md = write_report(&sweep).unwrap();
    assert!(md.contains("## Fig. 3 analogue"), "{md}");
    assert!(md.contains("| variant | 0 | 1 | 2 | 3 |"), "{md}");
    assert!(md.contains("### a3rnn, seed 5 (typical"), "{md}");
    assert!(md.contains("Rows: epochs 0, 1, 2, 3."), "{md}");
    let fig3 = image::open(out.join("report/fig3-query-bu-cos.png")).unwrap();
    assert!(fig3.width() > 0);
    let fig4 = image::open(out.join("report/fig4-a3rnn-s5.png"))
        .unwrap()
        .to_rgb8();
    // Four epochs by as many ticks as the snapshot holds, 16 px frames upscaled 4× with a gap.
    let ticks = hist[0].snapshot.as_ref().unwrap().ticks.len() as u32;
    assert_eq!(fig4.dimensions(), (ticks * (64 + 4), 4 * (64 + 4)));
    // Not blank: the frames are drawn, with the TD circles' colours among them.
    assert!(fig4.pixels().any(|p| p.0 == [0, 160, 255]));
    assert_eq!(read_judge(&jd).unwrap().epoch, 3);
    // The same job without [judge] (another sweep, the same job id): the same bits.
    let plain = t.path().join("plain.toml");
    let text = JUDGED.split("[judge]").next().unwrap();
    std::fs::write(&plain, text).unwrap();
    let out2 = t.path().join("plain");
    let sweep2 = Sweep::create(&plain, &out2).unwrap();
    assert_eq!(
        sweep2.jobs[0].id, sweep.jobs[0].id,
        "judging is not part of the id"
    );
    run_job(&out2, 0).unwrap();
    let jd2 = sweep2.job_dir(&sweep2.jobs[0]);
    assert!(tensors(&jd.join("ckpt.safetensors")) == tensors(&jd2.join("ckpt.safetensors")));
    assert!(!jd2.join("judge_epochs.csv").exists());
}

#[test]
fn epochs_to_settle_counts_trained_epochs_and_the_run_that_lasts() {
    use a3rnn_experiment::job::epochs_to_settle;
    // Untrained settled, left, came back at 20 and stayed.
    let v = [(0, true), (10, false), (20, true), (30, true)];
    assert_eq!(epochs_to_settle(&v), (Some(20), Some(20)));
    // Settled at 10, left at the end: the first counts, nothing lasts.
    let v = [(0, false), (10, true), (20, false)];
    assert_eq!(epochs_to_settle(&v), (Some(10), None));
    // Settled throughout: since the untrained model; first trained epoch 10.
    let v = [(0, true), (10, true)];
    assert_eq!(epochs_to_settle(&v), (Some(10), Some(0)));
    assert_eq!(epochs_to_settle(&[]), (None, None));
}
