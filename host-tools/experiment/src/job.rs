//! One job: train one grid point in its folder, resuming from its checkpoint, and
//! write `result.json` last. This is what `a3 experiment job DIR --index K` runs,
//! as a child of the local executor or as a Slurm array task.
use crate::judge::JudgeRecord;
use crate::spec::{Data, SYNTHETIC_IMG};
use crate::sweep::{JobRef, Sweep};
use a3rnn_data::dataset::{compute_bounds, Dataset};
use a3rnn_data::fsutil::atomic_write_bytes;
use a3rnn_train::adam::AdamConfig;
use a3rnn_train::api::{AttnMetrics, LossTerms};
use a3rnn_train::metrics_log::read_csv;
use a3rnn_train::model::{synthetic_episodes, A3Model};
use a3rnn_train::trainer::{train, TrainOptions, CKPT_NAME};
use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Value of `result.json`'s `format`.
pub const RESULT_FORMAT: &str = "a3rnn-experiment-result/1";

/// `result.json`: what a finished job reports.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobResult {
    /// [`RESULT_FORMAT`].
    pub format: String,
    /// The job's id.
    pub id: String,
    /// Its grid index.
    pub index: usize,
    /// Variant name.
    pub variant: String,
    /// Seed.
    pub seed: u64,
    /// Epochs trained in all.
    pub epochs: u64,
    /// The last epoch's loss terms (`losses.csv`'s columns).
    pub loss: Loss,
    /// The last epoch's attention metrics.
    pub attn: Attn,
    /// Attempts it took (1 = never interrupted).
    pub attempts: u32,
    /// The epoch the last attempt resumed from (0 = from scratch).
    pub resumed_from_epoch: u64,
    /// Wall time of the last attempt, seconds (loading, training, checkpoints).
    pub wall_seconds: f64,
    /// CPU time (user + system) of the last attempt's process, seconds.
    pub cpu_seconds: f64,
    /// Cost of the whole job in core-seconds: the last attempt's CPU time plus the
    /// epoch times (`losses.csv`) of the epochs earlier attempts kept. A job trains
    /// on one thread, so an epoch's wall time is its core time; epochs a killed
    /// attempt lost after its last checkpoint are not counted.
    pub core_seconds: f64,
    /// Training throughput of the last attempt (sequence-ticks per second).
    pub seq_ticks_per_s: f64,
    /// Host the last attempt ran on.
    pub host: String,
    /// The matrix kernels its products ran (`a3rnn_train::arith`: a job resumed on a
    /// machine with other kernels continues on other bits).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gemm: Option<String>,
    /// The attention judge's findings, when the spec has a `[judge]` section.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub judge: Option<JobJudge>,
    /// The `quantize` step's figures (`after`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantized: Option<crate::after::QuantizeRecord>,
    /// The `eval` step's figures (`after`): the quantized controller in closed loop.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_loop: Option<crate::after::ClosedLoopRecord>,
}

/// What the judge found over a job's training (`[judge]`; every verdict is a row of
/// `judge_epochs.csv`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobJudge {
    /// Whether the last checkpoint's TD attention settled on the cube.
    pub settled: bool,
    /// Its share of reach-phase ticks within the radius.
    pub share_within: f64,
    /// Its mean nearest-TD-point distance to the cube, px.
    pub mean_nearest_px: f64,
    /// The first judged trained epoch (≥ 1) at which the attention settled (`None`:
    /// never). The untrained model is judged too (epoch 0) but does not count here.
    pub first_settled_epoch: Option<u64>,
    /// The judged epoch from which every later verdict settled, through the last
    /// (`None` when the last did not): "epochs to settle" as the paper's Fig. 4 shows it.
    #[serde(default)]
    pub settled_since_epoch: Option<u64>,
}

/// The loss terms of an epoch, by `losses.csv` name.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Loss {
    pub total: f32,
    pub body: f32,
    pub rec_per: f32,
    pub rec_fov_enc: f32,
    pub rec_fov_dec: f32,
    pub reg_coord: f32,
    pub reg_fov: f32,
    pub reg_move: f32,
    pub reg_bounds: f32,
}

impl From<LossTerms> for Loss {
    fn from(l: LossTerms) -> Loss {
        Loss {
            total: l.total,
            body: l.body,
            rec_per: l.rec_per,
            rec_fov_enc: l.rec_fov_enc,
            rec_fov_dec: l.rec_fov_dec,
            reg_coord: l.reg_coord,
            reg_fov: l.reg_fov,
            reg_move: l.reg_move,
            reg_bounds: l.reg_bounds,
        }
    }
}

/// The attention metrics the trainer logs, by `losses.csv` name.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Attn {
    pub td_px_dist: f32,
    pub td_within_3px: f32,
    pub td_entropy: f32,
    pub bu_px_dist: f32,
}

impl From<AttnMetrics> for Attn {
    fn from(a: AttnMetrics) -> Attn {
        Attn {
            td_px_dist: a.td_px_dist,
            td_within_3px: a.td_within_3px,
            td_entropy: a.td_entropy,
            bu_px_dist: a.bu_px_dist,
        }
    }
}

/// `attempt.json`: who is (or was last) running the job.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Attempt {
    /// 1, 2, …
    pub attempt: u32,
    /// Process id of `a3 experiment job`.
    pub pid: u32,
    /// Host name.
    pub host: String,
    /// Start, seconds since the Unix epoch.
    pub unix: u64,
    /// The checkpoint's epoch it resumed from (0 = from scratch).
    pub resume_epoch: u64,
    /// `$SLURM_ARRAY_JOB_ID_$SLURM_ARRAY_TASK_ID` under Slurm.
    pub slurm_job: Option<String>,
}

/// `error.json`: why the last attempt failed.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobError {
    /// The attempt that failed.
    pub attempt: u32,
    /// The error, with its causes.
    pub message: String,
}

/// What [`run_job`] did.
#[derive(Debug)]
pub enum Outcome {
    /// `result.json` was already there: nothing ran.
    AlreadyDone(JobResult),
    /// This call trained (or finished) the job.
    Trained(JobResult),
}

/// This host's name (`/proc/sys/kernel/hostname`, the short name Slurm uses).
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// CPU time (user + system, every thread) of this process so far, seconds, from
/// `/proc/self/stat` (fields 14 and 15, in clock ticks of 1/100 s: Linux's
/// `USER_HZ` is 100 on every architecture it exposes to user space). 0 elsewhere.
pub fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    // The command name (field 2) may hold spaces: count fields after its ')'.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
        return 0.0;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    (ticks(11) + ticks(12)) as f64 / 100.0
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Option<T> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str(&text).ok()
}

/// `result.json` of a job folder, if the job is done.
pub fn read_result(job_dir: &Path) -> Option<JobResult> {
    read_json(&job_dir.join("result.json"))
}

/// `attempt.json` of a job folder, if the job was ever started.
pub fn read_attempt(job_dir: &Path) -> Option<Attempt> {
    read_json(&job_dir.join("attempt.json"))
}

/// `error.json` of a job folder, if its last attempt failed with an error.
pub fn read_error(job_dir: &Path) -> Option<JobError> {
    read_json(&job_dir.join("error.json"))
}

/// The dataset of the sweep: the demonstrations (checked against the fingerprint
/// taken when the sweep started) or the synthetic set.
pub fn load_data(sweep: &Sweep) -> Result<Dataset> {
    load(&sweep.spec.data)
}

/// The demonstrations the sweep's jobs are judged on (`[judge]`; `None` without one).
pub fn load_judge_data(sweep: &Sweep) -> Result<Option<Dataset>> {
    Ok(match &sweep.spec.judge {
        Some(j) => Some(match &j.demos {
            Some(d) => load(d)?,
            None => load_data(sweep)?,
        }),
        None => None,
    })
}

/// The demonstrations `data` names (refusing a file changed since the sweep started).
pub fn load(data: &Data) -> Result<Dataset> {
    match data {
        Data::Demos {
            path,
            bytes,
            fnv,
            first_episodes,
        } => {
            let raw = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            let now = format!("{:016x}", crate::spec::fnv1a64(&raw));
            ensure!(
                raw.len() as u64 == *bytes && &now == fnv,
                "{} changed since the sweep started ({} bytes, FNV {fnv} then; {} bytes, FNV {now} \
                 now): its jobs would train on other data; restore the file or start another sweep",
                path.display(),
                bytes,
                raw.len()
            );
            let mut ds = Dataset::load_mcap(path)?;
            if let Some(n) = *first_episodes {
                ensure!(
                    n <= ds.episodes.len(),
                    "data.first_episodes {n}: {} holds only {} episodes",
                    path.display(),
                    ds.episodes.len()
                );
                // As if the file held only these episodes: bounds from them too.
                ds.episodes.truncate(n);
                ds.bounds = compute_bounds(&ds.episodes);
            }
            Ok(ds)
        }
        Data::Synthetic(s) => {
            let episodes = synthetic_episodes(SYNTHETIC_IMG, s.ticks, s.episodes, s.seed);
            Ok(Dataset {
                bounds: compute_bounds(&episodes),
                episodes,
            })
        }
    }
}

/// Run job `index` of the sweep in `dir`: nothing if `result.json` exists, else train
/// (resuming from the job's checkpoint when there is one) on one thread and write
/// `result.json` last. A failure writes `error.json` and returns the error.
pub fn run_job(dir: &Path, index: usize) -> Result<Outcome> {
    let sweep = Sweep::open(dir)?;
    let job = sweep.job(index)?.clone();
    let jd = sweep.job_dir(&job);
    if let Some(r) = read_result(&jd) {
        return Ok(Outcome::AlreadyDone(r));
    }
    std::fs::create_dir_all(&jd).with_context(|| format!("creating {}", jd.display()))?;
    let attempt = read_attempt(&jd).map_or(1, |a| a.attempt + 1);
    match train_job(&sweep, &job, &jd, attempt) {
        Ok(r) => Ok(Outcome::Trained(r)),
        Err(e) => {
            let err = JobError {
                attempt,
                message: format!("{e:#}"),
            };
            // Best effort: the error itself is what the caller reports.
            let _ = serde_json::to_string_pretty(&err)
                .map_err(anyhow::Error::from)
                .and_then(|t| atomic_write_bytes(jd.join("error.json"), t.as_bytes()));
            Err(e.context(format!("job {} (index {index})", job.id)))
        }
    }
}

fn train_job(sweep: &Sweep, job: &JobRef, jd: &Path, attempt: u32) -> Result<JobResult> {
    let started = Instant::now();
    let cpu0 = cpu_seconds();
    let spec = &sweep.spec;
    let ckpt = jd.join(CKPT_NAME);
    // The checkpoint's epoch is in its metadata; loading it whole is cheap next to
    // an epoch, and proves it readable before the attempt is recorded.
    let resume_epoch = if ckpt.exists() {
        a3rnn_train::checkpoint::Checkpoint::load(&ckpt)
            .with_context(|| format!("the job's checkpoint {}", ckpt.display()))?
            .epoch
    } else {
        0
    };
    let host = host_name();
    let slurm_job = match (
        std::env::var("SLURM_ARRAY_JOB_ID"),
        std::env::var("SLURM_ARRAY_TASK_ID"),
    ) {
        (Ok(j), Ok(t)) => Some(format!("{j}_{t}")),
        _ => std::env::var("SLURM_JOB_ID").ok(),
    };
    let a = Attempt {
        attempt,
        pid: std::process::id(),
        host: host.clone(),
        unix: unix_now(),
        resume_epoch,
        slurm_job,
    };
    atomic_write_bytes(
        jd.join("attempt.json"),
        serde_json::to_string_pretty(&a)?.as_bytes(),
    )?;
    let _ = std::fs::remove_file(jd.join("error.json"));

    let data = load_data(sweep)?;
    let cfg = spec.train_config(job.variant);
    let mut model = A3Model::new(cfg.model, cfg.learn_tau_td);
    // One thread per job: the executors run one job per core, and a job's bits
    // depend on its thread count (resume is bit-identical at the same count).
    model.threads = 1;
    model.blind_ticks = cfg.blind_ticks;
    model.blind_frames = cfg.blind_frames;
    let opts = TrainOptions {
        epochs: spec.epochs,
        batch: spec.batch,
        seed: job.seed,
        threads: 1,
        ckpt_every: spec.ckpt_every,
        snapshots: None,
        out_dir: jd.to_path_buf(),
        adam: AdamConfig {
            lr: spec.lr,
            ..Default::default()
        },
        resume: ckpt.exists().then(|| ckpt.clone()),
        init_from: None,
        progress: false,
        // Killed before its first checkpoint, a job may have left a losses.csv:
        // without a checkpoint there is nothing to resume, so it starts over.
        force: !ckpt.exists(),
    };
    eprintln!(
        "job {} (index {}), attempt {attempt} on {host}: {} from epoch {resume_epoch} to {}",
        job.id,
        job.index,
        job.variant.name(),
        spec.epochs
    );
    let judge_data = match &spec.judge {
        Some(j) => Some(match &j.demos {
            Some(d) => load(d)?,
            None => data.clone(),
        }),
        None => None,
    };
    let (out, judge) = match (&spec.judge, &judge_data) {
        (Some(j), Some(demos)) => {
            // The judge record names the file the spec names (not the absolute
            // path: the report is read on other machines).
            let label = match &j.demos {
                Some(Data::Demos { path, .. }) => path.file_name().map(PathBuf::from),
                _ => None,
            };
            let label = label.unwrap_or_else(|| PathBuf::from("the synthetic judge set"));
            let judge = (demos, label.as_path());
            train_judged(&model, &data, &cfg, opts, j.every, judge, jd, resume_epoch)?
        }
        _ => (train(&model, &data, &cfg, &opts)?, None),
    };
    // Calibrated on the training data, as `a3 quantize --calib` on it.
    let after = crate::after::run_after(spec, jd, &data)?;
    let rows = read_csv(&jd.join("losses.csv"))?;
    let last = rows.last().copied().unwrap_or_default();
    let earlier: f64 = rows
        .iter()
        .filter(|r| r.epoch <= resume_epoch)
        .map(|r| r.seconds)
        .sum();
    let cpu = cpu_seconds() - cpu0;
    let r = JobResult {
        format: RESULT_FORMAT.into(),
        id: job.id.clone(),
        index: job.index,
        variant: job.variant.name().into(),
        seed: job.seed,
        epochs: out.summary.epochs,
        loss: last.loss.into(),
        attn: last.attn.into(),
        attempts: attempt,
        resumed_from_epoch: resume_epoch,
        wall_seconds: started.elapsed().as_secs_f64(),
        cpu_seconds: cpu,
        core_seconds: cpu + earlier,
        seq_ticks_per_s: out.summary.seq_ticks_per_s,
        host,
        gemm: Some(a3rnn_train::arith::GemmKernels::detect().name().to_string()),
        judge,
        quantized: after.quantized,
        closed_loop: after.closed_loop,
    };
    // Last: its presence means done.
    atomic_write_bytes(
        jd.join("result.json"),
        serde_json::to_string_pretty(&r)?.as_bytes(),
    )?;
    Ok(r)
}

/// Train in segments of `every` epochs, judging the untrained model (epoch 0) and the
/// checkpoint after each segment (the trainer resumes bit-identically, so the bits are
/// those of one uninterrupted run), keeping every verdict in `judge_epochs.csv` and
/// `judge_epochs.jsonl` (the whole record: Fig. 3's similarities, Fig. 4's points; rows
/// after `resume_epoch` from a killed attempt dropped) and the last in `judge.json`.
#[allow(clippy::too_many_arguments)]
fn train_judged(
    model: &A3Model,
    data: &Dataset,
    cfg: &a3rnn_train::api::TrainConfig,
    mut opts: TrainOptions,
    every: u64,
    (demos, label): (&Dataset, &Path),
    jd: &Path,
    resume_epoch: u64,
) -> Result<(a3rnn_train::trainer::TrainOutcome, Option<JobJudge>)> {
    use crate::judge::{judge_checkpoint, JUDGE_HISTORY_FILE};
    let total = opts.epochs;
    let mut rows: Vec<JudgeRecord> = read_judge_history(&jd.join(JUDGE_HISTORY_FILE))
        .into_iter()
        .filter(|r| r.epoch <= resume_epoch)
        .collect();
    let ckpt = jd.join(CKPT_NAME);
    let mut done = resume_epoch;
    let mut untrained = done == 0 && !rows.iter().any(|r| r.epoch == 0);
    let mut last = None;
    while untrained || done < total || last.is_none() {
        let next = match untrained {
            true => 0,
            false => ((done / every + 1) * every).min(total),
        };
        untrained = false;
        opts.epochs = next;
        opts.resume = ckpt.exists().then(|| ckpt.clone());
        opts.force = !ckpt.exists();
        let out = train(model, data, cfg, &opts)?;
        let rec = judge_checkpoint(&ckpt, demos, label)?;
        rows.retain(|r| r.epoch < rec.epoch);
        rows.push(rec.clone());
        write_judge_history(jd, &rows)?;
        atomic_write_bytes(
            jd.join(crate::judge::JUDGE_FILE),
            serde_json::to_string_pretty(&rec)?.as_bytes(),
        )?;
        done = next;
        last = Some((out, rec));
    }
    let (out, rec) = last.expect("the loop ran at least once");
    let verdicts: Vec<(u64, bool)> = rows.iter().map(|r| (r.epoch, r.settled)).collect();
    let (first_settled_epoch, settled_since_epoch) = epochs_to_settle(&verdicts);
    let judge = JobJudge {
        settled: rec.settled,
        share_within: rec.share_within,
        mean_nearest_px: rec.mean_nearest_px,
        first_settled_epoch,
        settled_since_epoch,
    };
    Ok((out, Some(judge)))
}

/// From `(epoch, settled)` verdicts in epoch order: the first trained epoch (≥ 1) that
/// settled, and the epoch from which every verdict through the last settled.
pub fn epochs_to_settle(verdicts: &[(u64, bool)]) -> (Option<u64>, Option<u64>) {
    let first = verdicts.iter().find(|v| v.0 >= 1 && v.1).map(|v| v.0);
    let since = verdicts.iter().rposition(|v| !v.1).map_or(0, |k| k + 1);
    (first, verdicts.get(since).map(|v| v.0))
}

/// Write a job's judged history: `judge_epochs.jsonl` (every record) and its summary
/// table `judge_epochs.csv`, both atomically.
fn write_judge_history(jd: &Path, rows: &[JudgeRecord]) -> Result<()> {
    use crate::judge::{JUDGE_EPOCHS_FILE, JUDGE_HISTORY_FILE};
    let mut csv = String::from("epoch,settled,share_within,mean_nearest_px,query_bu_cos\n");
    let mut jsonl = String::new();
    for r in rows {
        let cos: Vec<String> = r.query_bu_cos.iter().map(|c| format!("{c:.4}")).collect();
        csv.push_str(&format!(
            "{},{},{},{},{}\n",
            r.epoch,
            u8::from(r.settled),
            r.share_within,
            r.mean_nearest_px,
            cos.join(";")
        ));
        jsonl.push_str(&serde_json::to_string(r)?);
        jsonl.push('\n');
    }
    atomic_write_bytes(jd.join(JUDGE_EPOCHS_FILE), csv.as_bytes())?;
    atomic_write_bytes(jd.join(JUDGE_HISTORY_FILE), jsonl.as_bytes())?;
    Ok(())
}

/// The records of `judge_epochs.jsonl` in epoch order (none when it is missing; an
/// unreadable line, e.g. from an older format, is skipped).
pub fn read_judge_history(path: &Path) -> Vec<JudgeRecord> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    text.lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The rows of `judge_epochs.csv` (none when it is missing or unreadable).
pub fn read_judge_rows(path: &Path) -> Vec<(u64, bool, f64, f64)> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((
                f.first()?.parse().ok()?,
                *f.get(1)? == "1",
                f.get(2)?.parse().ok()?,
                f.get(3)?.parse().ok()?,
            ))
        })
        .collect()
}
