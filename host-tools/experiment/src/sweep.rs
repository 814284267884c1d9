//! The sweep folder `DIR`: the spec copied in, one folder per job, and what state
//! each job is in (read from its files alone, so `status` works from any shell and
//! after any crash).
//!
//! | path | written by | what |
//! |---|---|---|
//! | `spec.toml` | `run` (first) | the spec's text as given |
//! | `sweep.json` | `run` (first) | `{"format": "a3rnn-sweep/1", "spec": <resolved spec>, "jobs": [{index, id, variant, seed}]}`; a later `run` with a spec that resolves differently is refused, naming each differing key |
//! | `sweep.sbatch` | `run --executor slurm` | the job-array script (see `slurm`) |
//! | `slurm.json` | `run --executor slurm` | `{"submissions": [{"job_id", "indices", "unix"}]}` |
//! | `tasks/<K>` | `run` | relative symlink to `../jobs/<id>`: Slurm's `--output` names a task by its index |
//! | `jobs/<id>/ckpt.safetensors`, `losses.csv`, `losses.png` | the trainer | the run folder of `a3 train` |
//! | `jobs/<id>/attempt.json` | `job` at start | `{attempt, pid, host, unix, resume_epoch, slurm_job}` |
//! | `jobs/<id>/error.json` | `job` on failure | `{attempt, message}` |
//! | `jobs/<id>/job.log` | the executor | the job process's stderr and stdout, appended (a log stream: the one file not written atomically; nothing reads state from it) |
//! | `jobs/<id>/result.json` | `job`, last | the job's result ([`crate::job::JobResult`]); its presence means done |
//!
//! Every file but `job.log` is written through `a3rnn_data::fsutil` (atomic replace).
use crate::spec::{fnv1a64, Data, Order, Spec};
use a3rnn_runtime::config::Variant;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Value of `sweep.json`'s `format`.
pub const SWEEP_FORMAT: &str = "a3rnn-sweep/1";

/// One grid point.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JobRef {
    /// Position in the grid (variants outer, seeds inner): the Slurm array index.
    pub index: usize,
    /// Stable id: `<variant>-s<seed>-<hash>`.
    pub id: String,
    /// The variant.
    pub variant: Variant,
    /// The seed.
    pub seed: u64,
}

#[derive(Serialize, Deserialize)]
struct SweepFile {
    format: String,
    spec: Spec,
    jobs: Vec<JobRef>,
}

/// An opened sweep folder.
#[derive(Clone, Debug)]
pub struct Sweep {
    /// The folder (absolute).
    pub dir: PathBuf,
    /// The resolved spec.
    pub spec: Spec,
    /// Every job, by index.
    pub jobs: Vec<JobRef>,
}

/// The stable id of `(variant, seed)` under `spec`: `<variant>-s<seed>-<8 hex>`, the
/// hex the low 32 bits of FNV-1a 64 over the canonical JSON of everything the spec
/// says about the job (its model, recipe options as written, the Adam rate, epochs,
/// batch, checkpoint interval, the data's identity). Same spec → same id on any machine; another
/// recipe → another id (and folder).
pub fn job_id(spec: &Spec, variant: Variant, seed: u64) -> String {
    let key = serde_json::json!({
        "variant": variant.name(),
        "model": spec.model_config(variant),
        "recipe": spec.recipe,
        "lr": spec.lr,
        "seed": seed,
        "epochs": spec.epochs,
        "batch": spec.batch,
        "ckpt_every": spec.ckpt_every,
        "data": spec.data,
    });
    let h = fnv1a64(key.to_string().as_bytes());
    format!("{}-s{seed}-{:08x}", variant.name(), h as u32)
}

/// The grid of `spec`: variants outer, seeds inner, or (`order = "seeds"`) seeds outer,
/// so that a sweep stopped part-way has the same number of seeds in every variant.
pub fn grid(spec: &Spec) -> Vec<JobRef> {
    let pairs: Vec<(Variant, u64)> = match spec.order {
        Order::Variants => spec
            .variants
            .iter()
            .flat_map(|&v| spec.seeds.iter().map(move |&s| (v, s)))
            .collect(),
        Order::Seeds => spec
            .seeds
            .iter()
            .flat_map(|&s| spec.variants.iter().map(move |&v| (v, s)))
            .collect(),
    };
    pairs
        .into_iter()
        .enumerate()
        .map(|(index, (variant, seed))| JobRef {
            index,
            id: job_id(spec, variant, seed),
            variant,
            seed,
        })
        .collect()
}

fn absolute(dir: &Path) -> Result<PathBuf> {
    Ok(if dir.is_absolute() {
        dir.to_path_buf()
    } else {
        std::env::current_dir()?.join(dir)
    })
}

impl Sweep {
    /// Start (or re-open for another `run`) the sweep of `spec_path` in `dir`:
    /// checks the spec, refuses a folder holding another sweep (each differing key
    /// named), writes `spec.toml`, `sweep.json`, `jobs/` and `tasks/`.
    pub fn create(spec_path: &Path, dir: &Path) -> Result<Sweep> {
        let spec = Spec::load(spec_path)?;
        let text = std::fs::read(spec_path)?;
        let dir = absolute(dir)?;
        if dir.join("sweep.json").exists() {
            let old = Sweep::open(&dir)?;
            let diff = old.spec.differences(&spec);
            if !diff.is_empty() {
                bail!(
                    "{} holds another sweep; {} differs from its spec.toml in:\n  {}\n\
                     use another --out, or the same spec to continue this sweep",
                    dir.display(),
                    spec_path.display(),
                    diff.join("\n  ")
                );
            }
            old.make_folders()?;
            return Ok(old);
        }
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let jobs = grid(&spec);
        let sweep = Sweep { dir, spec, jobs };
        let file = SweepFile {
            format: SWEEP_FORMAT.into(),
            spec: sweep.spec.clone(),
            jobs: sweep.jobs.clone(),
        };
        a3rnn_data::fsutil::atomic_write_bytes(sweep.dir.join("spec.toml"), &text)?;
        sweep.make_folders()?;
        // Last: a folder with sweep.json is a sweep.
        a3rnn_data::fsutil::atomic_write_bytes(
            sweep.dir.join("sweep.json"),
            serde_json::to_string_pretty(&file)?.as_bytes(),
        )?;
        Ok(sweep)
    }

    fn make_folders(&self) -> Result<()> {
        std::fs::create_dir_all(self.dir.join("tasks"))?;
        for j in &self.jobs {
            let jd = self.job_dir(j);
            std::fs::create_dir_all(&jd).with_context(|| format!("creating {}", jd.display()))?;
            let link = self.dir.join("tasks").join(j.index.to_string());
            if std::fs::symlink_metadata(&link).is_err() {
                std::os::unix::fs::symlink(Path::new("../jobs").join(&j.id), &link)
                    .with_context(|| format!("linking {}", link.display()))?;
            }
        }
        Ok(())
    }

    /// Open the sweep in `dir` (its `sweep.json`).
    pub fn open(dir: &Path) -> Result<Sweep> {
        let dir = absolute(dir)?;
        let path = dir.join("sweep.json");
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "reading {}: is {} a sweep folder (made by `a3 experiment run`)?",
                path.display(),
                dir.display()
            )
        })?;
        let f: SweepFile =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        if f.format != SWEEP_FORMAT {
            bail!(
                "{}: format `{}`, this build reads `{SWEEP_FORMAT}`",
                path.display(),
                f.format
            );
        }
        Ok(Sweep {
            dir,
            spec: f.spec,
            jobs: f.jobs,
        })
    }

    /// `DIR/jobs/<id>`.
    pub fn job_dir(&self, j: &JobRef) -> PathBuf {
        self.dir.join("jobs").join(&j.id)
    }

    /// The job at `index`, or an error naming the range.
    pub fn job(&self, index: usize) -> Result<&JobRef> {
        self.jobs.get(index).with_context(|| {
            format!(
                "--index {index}: this sweep has jobs 0..={}",
                self.jobs.len().saturating_sub(1)
            )
        })
    }

    /// The demonstrations file, if the sweep trains on one.
    pub fn demos(&self) -> Option<&Path> {
        match &self.spec.data {
            Data::Demos { path, .. } => Some(path),
            Data::Synthetic(_) => None,
        }
    }
}
