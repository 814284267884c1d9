//! The sweep spec (TOML): the grid of trainings and what each is trained on.
//!
//! | key | type | default | what |
//! |---|---|---|---|
//! | `name` | string | `"sweep"` | names the Slurm job (`a3-<name>`) and the report |
//! | `variants` | array of strings | required | Table II's models: `a3rnn`, `a2rnn`, `v1` … `v4` |
//! | `seeds` | array of integers | required | one job per variant × seed |
//! | `order` | `"variants"` or `"seeds"` | `"variants"` | the grid's outer axis: with `"seeds"` the jobs run seed by seed across the variants, so a sweep stopped part-way has as many seeds in every variant (Table I over several sittings). Not part of the job ids |
//! | `epochs` | integer | required | epochs each job trains (1..=100 000) |
//! | `batch` | integer | 5 | sequences per mini-batch (`a3 train --batch`) |
//! | `ckpt_every` | integer | 10 | a checkpoint every N epochs: what a killed job loses at most |
//! | `after` | array of strings | `[]` | steps after training: `["quantize"]` (the last checkpoint → `model.a3b`, calibrated on `data.demos` as `a3 quantize` does; `quantize.json`) or `["quantize", "eval"]` (then that blob's fixed-point step in closed loop, as `a3 eval --blob`; `eval.json`, `map.png`) |
//! | `eval.episodes`, `eval.held_out_episodes`, `eval.seed` | integers | 3, 2, 1 000 000 | the `eval` step's episodes at trained and held-out places and its first plant reset seed (`a3 eval`'s flags) |
//! | `eval.grid` | string | — | also one episode at each place of this grid, `"X0:X1:NX,Y0:Y1:NY"` (metres, `a3 eval --grid`; at most 1000 places); `map.png` is then the grid's success map and `result.json` has `closed_loop.grid_*` |
//! | `data.demos` | string | one of the two | demonstrations from `a3 collect` (relative to the spec's folder); the default model's dimensions |
//! | `data.first_episodes` | integer | all | train (and calibrate) on the first N episodes of `data.demos` only: a curve over the number of demonstrations from one recording (part of the job ids) |
//! | `data.synthetic` | table | one of the two | `{ episodes, ticks, seed }`: the trainer's synthetic set at 16 px and `tiny_config`'s dimensions (tests, cost checks) |
//! | `judge.demos` | string | — | judge each job's attention (Table I's rule, `a3 judge`) on these demonstrations (relative to the spec's folder; not the training set) every `judge.every` epochs; `judge.training_data = true` judges on the training data instead (tests) |
//! | `judge.every` | integer | 10 | epochs between judgements: the job trains in segments of this many epochs (resuming is bit-identical, so the bits are those of one run) and records each verdict, and the first epoch it settled |
//! | `recipe.*` | numbers, booleans | `a3 train`'s | `lr`, `alpha`, `beta`, `tau_td`, `tau_bu`, `learn_tau_td`, `blind_ticks`, `blind_frames`, `joint_only_epochs`, `tau_td_warm`, `tau_td_warm_epochs`, `joint_noise`, `image_noise`, `heatmap_sigma2`, `fovea_border` (`"zero"`/`"edge"`): the flags of `a3 train` of the same name (with `_` for `-`) |
//!
//! Unknown keys are refused (a typo would otherwise silently train the default),
//! and every value is checked by the same rule `a3 train` applies to its flag; a
//! refusal names the key (`recipe.alpha -0.5: a loss weight must be …`).
use a3rnn_runtime::config::{ModelConfig, Variant};
use a3rnn_train::api::TrainConfig;
use a3rnn_train::model::tiny_config;
use a3rnn_train::ops::bilinear::Border;
use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Most epochs a job trains (`a3 train --epochs`' bound).
pub const MAX_EPOCHS: u64 = 100_000;
/// Most jobs in one sweep: a Slurm array's default `MaxArraySize` is 1001.
pub const MAX_JOBS: usize = 1000;
/// Most sequences per batch (`a3 train --batch`' bound).
pub const MAX_BATCH: usize = 1000;

/// The grid's outer axis (`order`): the order the jobs are indexed and run in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Order {
    /// Every seed of the first variant, then the next variant.
    #[default]
    Variants,
    /// Every variant of the first seed, then the next seed.
    Seeds,
}

/// The spec as written (every optional key an `Option`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    name: Option<String>,
    variants: Vec<String>,
    seeds: Vec<u64>,
    #[serde(default)]
    order: Order,
    epochs: u64,
    batch: Option<usize>,
    ckpt_every: Option<u64>,
    #[serde(default)]
    after: Vec<String>,
    data: DataFile,
    #[serde(default)]
    recipe: Recipe,
    judge: Option<JudgeFile>,
    eval: Option<EvalFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EvalFile {
    episodes: Option<usize>,
    held_out_episodes: Option<usize>,
    seed: Option<u64>,
    grid: Option<String>,
}

/// The closed loop of `after = ["quantize", "eval"]` (`[eval]`, `a3 eval`'s flags of the
/// same names and defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSpec {
    /// Episodes at the trained places.
    pub episodes: usize,
    /// Episodes at held-out places.
    pub held_out_episodes: usize,
    /// First plant reset seed.
    pub seed: u64,
    /// A grid of cube places run besides (`"X0:X1:NX,Y0:Y1:NY"`, `a3 eval --grid`): one
    /// episode each, reset seeds from `seed` as `a3 eval --grid --seed` gives them; its
    /// success map is the job's `map.png`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<String>,
}

impl EvalSpec {
    /// The grid's places (none without a grid).
    pub fn grid_places(&self) -> Result<Vec<[f32; 2]>> {
        match &self.grid {
            Some(g) => a3rnn_loop::places::parse_grid(g, MAX_EVAL_EPISODES)
                .map_err(|e| anyhow::anyhow!("eval.grid: {e}")),
            None => Ok(Vec::new()),
        }
    }
}

/// Most closed-loop episodes of each kind per job.
pub const MAX_EVAL_EPISODES: usize = 1000;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct JudgeFile {
    demos: Option<PathBuf>,
    training_data: Option<bool>,
    every: Option<u64>,
}

/// What each job is judged on, and how often (`[judge]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct JudgeSpec {
    /// The demonstrations (with their fingerprint), or `None`: the training data.
    pub demos: Option<Data>,
    /// Epochs between judgements.
    pub every: u64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DataFile {
    demos: Option<PathBuf>,
    first_episodes: Option<usize>,
    synthetic: Option<Synthetic>,
}

/// The trainer's synthetic demonstration set (`synthetic_episodes` at 16 px).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Synthetic {
    /// Episodes.
    pub episodes: usize,
    /// Ticks per episode.
    pub ticks: usize,
    /// Seed of the set.
    pub seed: u64,
}

/// Image side of the synthetic set: `tiny_config`'s.
pub const SYNTHETIC_IMG: usize = 16;

/// What every job trains on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Data {
    /// A demonstrations file (absolute path), with its size and content hash so
    /// a job refuses a file that changed after the sweep was started.
    Demos {
        /// Absolute path.
        path: PathBuf,
        /// Bytes.
        bytes: u64,
        /// FNV-1a 64 of the content, hex.
        fnv: String,
        /// Train on the file's first N episodes only (`data.first_episodes`: a curve over
        /// the number of demonstrations from one recording); `None`: all.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        first_episodes: Option<usize>,
    },
    /// The synthetic set.
    Synthetic(Synthetic),
}

/// The recipe options of `a3 train`, each optional (absent = `a3 train`'s default).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    /// `--lr`.
    pub lr: Option<f32>,
    /// `--alpha`.
    pub alpha: Option<f32>,
    /// `--beta`.
    pub beta: Option<f32>,
    /// `--tau-td`.
    pub tau_td: Option<f32>,
    /// `--tau-bu`.
    pub tau_bu: Option<f32>,
    /// `--learn-tau-td`.
    pub learn_tau_td: Option<bool>,
    /// `--blind-ticks`.
    pub blind_ticks: Option<usize>,
    /// `--blind-frames`.
    pub blind_frames: Option<bool>,
    /// `--joint-only-epochs`.
    pub joint_only_epochs: Option<u64>,
    /// `--tau-td-warm`.
    pub tau_td_warm: Option<f32>,
    /// `--tau-td-warm-epochs`.
    pub tau_td_warm_epochs: Option<u64>,
    /// `--joint-noise`.
    pub joint_noise: Option<f32>,
    /// `--image-noise`.
    pub image_noise: Option<f32>,
    /// `--heatmap-sigma2`.
    pub heatmap_sigma2: Option<f32>,
    /// `a3 train --fovea-border`: `"zero"` or `"edge"`. Left out of the
    /// serialized spec when absent, so the ids of sweeps written before the
    /// option existed do not change.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fovea_border: Option<Border>,
}

/// A checked spec with every default filled in: what `sweep.json` stores and what a
/// second `run` into the same folder is compared with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spec {
    /// Sweep name.
    pub name: String,
    /// Variants, in the spec's order (the grid's outer axis).
    pub variants: Vec<Variant>,
    /// Seeds, in the spec's order.
    pub seeds: Vec<u64>,
    /// The grid's outer axis.
    #[serde(default)]
    pub order: Order,
    /// Epochs per job.
    pub epochs: u64,
    /// Sequences per batch.
    pub batch: usize,
    /// Checkpoint every N epochs.
    pub ckpt_every: u64,
    /// Steps after training, in order: `quantize`, then optionally `eval`.
    pub after: Vec<String>,
    /// The data.
    pub data: Data,
    /// The recipe options as written.
    pub recipe: Recipe,
    /// Adam's learning rate in force.
    pub lr: f32,
    /// How each job's attention is judged while it trains (`None`: not judged; it does
    /// not change what a job trains, so it is not part of the job ids).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub judge: Option<JudgeSpec>,
    /// The closed loop of the `eval` step (present exactly when `after` has it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval: Option<EvalSpec>,
}

/// `--flag-name` → `recipe.flag_name` in the trainer's messages, so a refusal
/// names the spec's key rather than a flag the user never typed.
fn flags_to_keys(msg: &str) -> String {
    let mut out = String::new();
    let mut rest = msg;
    while let Some(i) = rest.find("--") {
        out.push_str(&rest[..i]);
        let tail = &rest[i + 2..];
        let end = tail
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
            .unwrap_or(tail.len());
        if end == 0 {
            out.push_str("--");
        } else {
            out.push_str("recipe.");
            out.push_str(&tail[..end].replace('-', "_"));
        }
        rest = &tail[end..];
    }
    out.push_str(rest);
    out
}

/// FNV-1a 64: a hash that is the same on every machine and Rust release
/// (`std`'s `DefaultHasher` is not), for job ids and the data's fingerprint.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// A demonstrations file named by `key`, relative to `base`, with its fingerprint.
fn demos_file(key: &str, p: PathBuf, base: &Path) -> Result<Data> {
    let path = if p.is_absolute() { p } else { base.join(p) };
    let bytes =
        std::fs::read(&path).with_context(|| format!("{key}: reading {}", path.display()))?;
    let path = path
        .canonicalize()
        .with_context(|| format!("{key} {}", path.display()))?;
    Ok(Data::Demos {
        path,
        bytes: bytes.len() as u64,
        fnv: format!("{:016x}", fnv1a64(&bytes)),
        first_episodes: None,
    })
}

impl Spec {
    /// Parse and check a spec's text. `base` is the folder relative data paths
    /// are taken from (the spec file's); a demonstrations file is read once here
    /// for its fingerprint.
    pub fn parse(text: &str, base: &Path) -> Result<Spec> {
        let f: SpecFile = toml::from_str(text).map_err(|e| anyhow::anyhow!("{e}"))?;
        let name = f.name.unwrap_or_else(|| "sweep".into());
        ensure!(
            !name.is_empty()
                && name.len() <= 64
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'),
            "name `{name}`: 1 to 64 of A-Z a-z 0-9 - _ (it names the Slurm job)"
        );
        ensure!(!f.variants.is_empty(), "variants: name at least one");
        let mut variants = Vec::new();
        for v in &f.variants {
            let var = Variant::from_name(v).with_context(|| {
                let names: Vec<&str> = Variant::ALL.iter().map(|v| v.name()).collect();
                format!(
                    "variants: unknown variant `{v}`; one of {}",
                    names.join(", ")
                )
            })?;
            ensure!(!variants.contains(&var), "variants: `{v}` is listed twice");
            variants.push(var);
        }
        ensure!(!f.seeds.is_empty(), "seeds: name at least one");
        for (i, s) in f.seeds.iter().enumerate() {
            ensure!(!f.seeds[..i].contains(s), "seeds: {s} is listed twice");
        }
        let jobs = variants.len() * f.seeds.len();
        ensure!(
            jobs <= MAX_JOBS,
            "variants × seeds is {jobs} jobs: at most {MAX_JOBS} (a Slurm array's default MaxArraySize)"
        );
        ensure!(
            (1..=MAX_EPOCHS).contains(&f.epochs),
            "epochs {}: must be in 1..={MAX_EPOCHS}",
            f.epochs
        );
        let batch = f.batch.unwrap_or(5);
        ensure!(
            (1..=MAX_BATCH).contains(&batch),
            "batch {batch}: must be in 1..={MAX_BATCH}"
        );
        let ckpt_every = f.ckpt_every.unwrap_or(10);
        ensure!(
            ckpt_every <= MAX_EPOCHS,
            "ckpt_every {ckpt_every}: must be in 0..={MAX_EPOCHS} (0 = at the end only)"
        );
        let steps: Vec<&str> = f.after.iter().map(String::as_str).collect();
        ensure!(
            matches!(steps[..], [] | ["quantize"] | ["quantize", "eval"]),
            "after = {:?}: the steps are `quantize` (the last checkpoint → model.a3b, with its \
             fidelity) and then `eval` (that blob in closed loop): write [], [\"quantize\"] or \
             [\"quantize\", \"eval\"]",
            f.after
        );
        let data = match (f.data.demos, f.data.synthetic) {
            (Some(p), None) => match (demos_file("data.demos", p, base)?, f.data.first_episodes) {
                (
                    Data::Demos {
                        path, bytes, fnv, ..
                    },
                    Some(n),
                ) => {
                    ensure!(
                        (1..=10_000).contains(&n),
                        "data.first_episodes {n}: must be in 1..=10000"
                    );
                    Data::Demos {
                        path,
                        bytes,
                        fnv,
                        first_episodes: Some(n),
                    }
                }
                (d, _) => d,
            },
            (None, Some(s)) => {
                ensure!(
                    (1..=10_000).contains(&s.episodes),
                    "data.synthetic.episodes {}: must be in 1..=10000",
                    s.episodes
                );
                ensure!(
                    (2..=10_000).contains(&s.ticks),
                    "data.synthetic.ticks {}: must be in 2..=10000 (a step predicts the next tick)",
                    s.ticks
                );
                Data::Synthetic(s)
            }
            (Some(_), Some(_)) => bail!("data: give `demos` or `synthetic`, not both"),
            (None, None) => bail!("data: give `demos = \"FILE\"` or `synthetic = {{ .. }}`"),
        };
        let judge = match f.judge {
            None => None,
            Some(j) => {
                let every = j.every.unwrap_or(10);
                ensure!(
                    (1..=MAX_EPOCHS).contains(&every),
                    "judge.every {every}: must be in 1..={MAX_EPOCHS}"
                );
                let demos = match (j.demos, j.training_data.unwrap_or(false)) {
                    (Some(p), false) => Some(demos_file("judge.demos", p, base)?),
                    (None, true) => None,
                    (Some(_), true) => {
                        bail!("judge: give `demos` or `training_data = true`, not both")
                    }
                    (None, false) => bail!(
                        "judge: give `demos = \"FILE\"` (demonstrations the jobs do not train on) \
                         or `training_data = true`"
                    ),
                };
                Some(JudgeSpec { demos, every })
            }
        };
        let has_eval = steps.last() == Some(&"eval");
        ensure!(
            has_eval || f.eval.is_none(),
            "[eval] is the `eval` step's: add `after = [\"quantize\", \"eval\"]` or leave it out"
        );
        let eval = match (has_eval, f.eval) {
            (false, _) => None,
            (true, e) => {
                let e = e.unwrap_or(EvalFile {
                    episodes: None,
                    held_out_episodes: None,
                    seed: None,
                    grid: None,
                });
                let ev = EvalSpec {
                    episodes: e.episodes.unwrap_or(3),
                    held_out_episodes: e.held_out_episodes.unwrap_or(2),
                    seed: e.seed.unwrap_or(1_000_000),
                    grid: e.grid,
                };
                ev.grid_places()?;
                for (k, n) in [
                    ("eval.episodes", ev.episodes),
                    ("eval.held_out_episodes", ev.held_out_episodes),
                ] {
                    ensure!(
                        n <= MAX_EVAL_EPISODES,
                        "{k} {n}: must be in 0..={MAX_EVAL_EPISODES}"
                    );
                }
                ensure!(
                    ev.episodes + ev.held_out_episodes > 0,
                    "[eval]: episodes and held_out_episodes are both 0: nothing would run"
                );
                ensure!(
                    ev.seed.checked_add(2 * MAX_EVAL_EPISODES as u64).is_some(),
                    "eval.seed {}: episode seeds (seed + k) would wrap",
                    ev.seed
                );
                Some(ev)
            }
        };
        ensure!(
            !has_eval || matches!(data, Data::Demos { .. }),
            "after: `eval` runs the model in the simulator, which renders the default model's \
             frames: it needs `data.demos`, not the synthetic set"
        );
        let spec = Spec {
            eval,
            judge,
            name,
            variants,
            seeds: f.seeds,
            order: f.order,
            epochs: f.epochs,
            batch,
            ckpt_every,
            after: f.after,
            data,
            lr: f.recipe.lr.unwrap_or(1e-3),
            recipe: f.recipe,
        };
        spec.check()?;
        Ok(spec)
    }

    /// Read and parse the spec file at `path`.
    pub fn load(path: &Path) -> Result<Spec> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let base = if base.as_os_str().is_empty() {
            Path::new(".")
        } else {
            base
        };
        Spec::parse(&text, base).with_context(|| format!("spec {}", path.display()))
    }

    /// The checks that need the whole recipe: each variant's [`TrainConfig::check`]
    /// (names rewritten to the spec's keys), the learning rate, the blind ticks
    /// against a synthetic set's length.
    fn check(&self) -> Result<()> {
        ensure!(
            self.lr.is_finite() && self.lr > 0.0 && self.lr <= 1.0,
            "recipe.lr {}: a learning rate must be a number in (0, 1]",
            self.lr
        );
        let r = &self.recipe;
        ensure!(
            r.tau_td_warm.is_some() == r.tau_td_warm_epochs.is_some(),
            "recipe.tau_td_warm and recipe.tau_td_warm_epochs go together: give both or neither"
        );
        ensure!(
            !(r.tau_td_warm.is_some() && r.learn_tau_td == Some(true)),
            "recipe.tau_td_warm is a schedule of a fixed τ_TD: not with recipe.learn_tau_td"
        );
        for &v in &self.variants {
            self.train_config(v)
                .check()
                .map_err(|e| anyhow::anyhow!("{}", flags_to_keys(&format!("{e:#}"))))?;
        }
        if let Data::Synthetic(s) = self.data {
            let b = r.blind_ticks.unwrap_or(0);
            ensure!(
                b < s.ticks,
                "recipe.blind_ticks {b} but data.synthetic.ticks is {}",
                s.ticks
            );
        }
        Ok(())
    }

    /// The model of `variant` on this spec's data: the default model's dimensions
    /// for demonstrations, `tiny_config`'s for the synthetic set.
    pub fn model_config(&self, variant: Variant) -> ModelConfig {
        let base = match self.data {
            Data::Demos { .. } => ModelConfig {
                variant,
                ..ModelConfig::default()
            },
            Data::Synthetic(_) => tiny_config(variant),
        };
        ModelConfig {
            tau_td: self.recipe.tau_td.unwrap_or(base.tau_td),
            tau_bu: self.recipe.tau_bu.unwrap_or(base.tau_bu),
            ..base
        }
    }

    /// The trainer's recipe for `variant`: `a3 train`'s defaults under the spec's options.
    pub fn train_config(&self, variant: Variant) -> TrainConfig {
        let p = TrainConfig::paper(self.model_config(variant));
        let r = &self.recipe;
        TrainConfig {
            alpha: r.alpha.unwrap_or(p.alpha),
            beta: r.beta.unwrap_or(p.beta),
            joint_noise: r.joint_noise.unwrap_or(p.joint_noise),
            image_noise: r.image_noise.unwrap_or(p.image_noise),
            heatmap_sigma2: r.heatmap_sigma2.unwrap_or(p.heatmap_sigma2),
            learn_tau_td: r.learn_tau_td.unwrap_or(false),
            blind_ticks: r.blind_ticks.unwrap_or(0),
            blind_frames: r.blind_frames.unwrap_or(false),
            joint_only_epochs: r.joint_only_epochs.unwrap_or(0),
            tau_td_warm: r.tau_td_warm.unwrap_or(0.0),
            tau_td_warm_epochs: r.tau_td_warm_epochs.unwrap_or(0),
            fovea_border: r.fovea_border.unwrap_or(p.fovea_border),
            ..p
        }
    }

    /// Every field where `other` differs from `self`, as `key: A vs B` lines
    /// (keys in `sweep.json`'s spelling), empty when they are the same sweep.
    pub fn differences(&self, other: &Spec) -> Vec<String> {
        let a = serde_json::to_value(self).unwrap_or_default();
        let b = serde_json::to_value(other).unwrap_or_default();
        let mut out = Vec::new();
        diff_values("", &a, &b, &mut out);
        out
    }
}

fn diff_values(key: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let sub = if key.is_empty() {
                    k.clone()
                } else {
                    format!("{key}.{k}")
                };
                diff_values(
                    &sub,
                    x.get(k).unwrap_or(&Value::Null),
                    y.get(k).unwrap_or(&Value::Null),
                    out,
                );
            }
        }
        _ if a != b => out.push(format!("{key}: {} vs {}", show(a), show(b))),
        _ => {}
    }
}

/// A value for a difference line: an f32 recipe number as the f32 it is (`0.2`,
/// not the f64 `0.20000000298023224` serde_json widened it to).
fn show(v: &serde_json::Value) -> String {
    match v.as_f64() {
        Some(x) if v.is_f64() && (x as f32) as f64 == x => format!("{}", x as f32),
        _ => v.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const TINY: &str = r#"
name = "tiny"
variants = ["a3rnn", "a2rnn"]
seeds = [0, 1]
epochs = 2
batch = 2
ckpt_every = 1
[data]
synthetic = { episodes = 4, ticks = 6, seed = 1 }
[recipe]
alpha = 0.2
"#;

    fn parse(text: &str) -> Result<Spec> {
        Spec::parse(text, Path::new("."))
    }

    #[test]
    fn a_spec_parses_with_defaults_filled_in() {
        let s = parse(TINY).unwrap();
        assert_eq!(s.variants, [Variant::A3rnn, Variant::A2rnn]);
        assert_eq!((s.epochs, s.batch, s.ckpt_every, s.lr), (2, 2, 1, 1e-3));
        let c = s.train_config(Variant::A2rnn);
        assert_eq!((c.alpha, c.beta, c.model.img), (0.2, 1.0, 16));
        assert_eq!(c.losses, Variant::A2rnn.losses());
    }

    #[test]
    fn bad_specs_are_refused_by_field() {
        let cases: &[(&str, &str, &str)] = &[
            ("epochs = 2", "epochs = 0", "epochs 0"),
            ("epochs = 2", "epochs = 100001", "epochs 100001"),
            ("batch = 2", "batch = 0", "batch 0"),
            ("\"a2rnn\"]", "\"a4rnn\"]", "unknown variant `a4rnn`"),
            ("\"a2rnn\"]", "\"a3rnn\"]", "`a3rnn` is listed twice"),
            ("seeds = [0, 1]", "seeds = []", "seeds: name at least one"),
            (
                "seeds = [0, 1]",
                "seeds = [1, 1]",
                "seeds: 1 is listed twice",
            ),
            ("alpha = 0.2", "alpha = -0.5", "recipe.alpha -0.5"),
            (
                "alpha = 0.2",
                "heatmap_sigma2 = 0.0",
                "recipe.heatmap_sigma2 0",
            ),
            ("alpha = 0.2", "lr = 2.0", "recipe.lr 2"),
            ("alpha = 0.2", "alpah = 0.2", "unknown field `alpah`"),
            ("alpha = 0.2", "blind_frames = true", "recipe.blind_ticks"),
            ("alpha = 0.2", "blind_ticks = 6", "recipe.blind_ticks 6"),
            (
                "alpha = 0.2",
                "tau_td_warm = 1.0",
                "recipe.tau_td_warm_epochs",
            ),
            ("alpha = 0.2", "tau_td = 0.0", "recipe.tau_td 0"),
            ("ticks = 6", "ticks = 1", "data.synthetic.ticks 1"),
            ("ticks = 6", "tick = 6", "unknown field `tick`"),
            ("name = \"tiny\"", "name = \"a b\"", "name `a b`"),
            (
                "name = \"tiny\"",
                "after = [\"eval\"]",
                "after = [\"eval\"]: the steps are",
            ),
            (
                "name = \"tiny\"",
                "after = [\"quantize\", \"quantize\"]",
                "the steps are",
            ),
            (
                "name = \"tiny\"",
                "after = [\"quantize\", \"eval\"]",
                "it needs `data.demos`",
            ),
            (
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }",
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }\n[eval]\nepisodes = 1",
                "[eval] is the `eval` step's",
            ),
            ("epochs = 2", "epochs = \"2\"", "epochs"),
            (
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }",
                "",
                "data: give",
            ),
            (
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }",
                "demos = \"/nonexistent/demos.mcap\"",
                "data.demos: reading /nonexistent/demos.mcap",
            ),
            (
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }",
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }\n[judge]\nevery = 5",
                "judge: give `demos",
            ),
            (
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }",
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }\n[judge]\ntraining_data = true\nevery = 0",
                "judge.every 0",
            ),
            (
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }",
                "synthetic = { episodes = 4, ticks = 6, seed = 1 }\n[judge]\ndemos = \"/nonexistent/j.mcap\"",
                "judge.demos: reading /nonexistent/j.mcap",
            ),
        ];
        for (from, to, want) in cases {
            assert!(TINY.contains(from), "{from}");
            let text = TINY.replacen(from, to, 1);
            let err = format!("{:#}", parse(&text).unwrap_err());
            assert!(err.contains(want), "{to}: want `{want}` in: {err}");
        }
        // The negative twin: the unedited spec passes.
        parse(TINY).unwrap();
    }

    #[test]
    fn the_quantize_step_is_accepted_and_the_eval_defaults_filled_in() {
        let s = parse(&TINY.replacen(
            "name = \"tiny\"",
            "name = \"tiny\"\nafter = [\"quantize\"]",
            1,
        ))
        .unwrap();
        assert_eq!(s.after, ["quantize"]);
        assert_eq!(s.eval, None);
        // The eval step's table, checked (its data must be demonstrations: the
        // refusal above; here the bounds are checked before the data is read).
        let t = TINY.replacen(
            "name = \"tiny\"",
            "name = \"tiny\"\nafter = [\"quantize\", \"eval\"]",
            1,
        );
        let t = format!("{t}\n[eval]\nepisodes = 0\nheld_out_episodes = 0\n");
        let err = format!("{:#}", parse(&t).unwrap_err());
        assert!(err.contains("nothing would run"), "{err}");
        let t = t.replace("held_out_episodes = 0", "held_out_episodes = 1001");
        let err = format!("{:#}", parse(&t).unwrap_err());
        assert!(err.contains("eval.held_out_episodes 1001"), "{err}");
        // A grid is read as `a3 eval --grid` reads it, and refused by its key.
        let g = t.replace(
            "held_out_episodes = 1001",
            "held_out_episodes = 1\ngrid = \"-0.05:0.05:3,-0.1:0.1:5\"",
        );
        // (The synthetic set refuses `eval` itself, after the grid is read.)
        let err = format!("{:#}", parse(&g).unwrap_err());
        assert!(err.contains("needs `data.demos`"), "{err}");
        let e = EvalSpec {
            episodes: 1,
            held_out_episodes: 1,
            seed: 0,
            grid: Some("-0.05:0.05:3,-0.1:0.1:5".into()),
        };
        let places = e.grid_places().unwrap();
        assert_eq!(places.len(), 15);
        assert_eq!((places[0], places[14]), ([-0.05, -0.1], [0.05, 0.1]));
        for bad in ["\"0:1:2,0:0.1:2\"", "\"0:0.1\"", "\"0:0.1:0,0:0.1:2\""] {
            let b = g.replace("\"-0.05:0.05:3,-0.1:0.1:5\"", bad);
            let err = format!("{:#}", parse(&b).unwrap_err());
            assert!(err.contains("eval.grid"), "{bad}: {err}");
        }
    }

    #[test]
    fn differences_name_each_field() {
        let a = parse(TINY).unwrap();
        let b = parse(
            &TINY
                .replace("alpha = 0.2", "alpha = 0.3")
                .replace("epochs = 2", "epochs = 3"),
        )
        .unwrap();
        assert_eq!(
            a.differences(&b),
            ["epochs: 2 vs 3", "recipe.alpha: 0.2 vs 0.3"]
        );
        assert!(a.differences(&a.clone()).is_empty());
    }

    #[test]
    fn flag_names_become_spec_keys() {
        assert_eq!(
            flags_to_keys("--blind-frames needs --blind-ticks ≥ 1 -- ok"),
            "recipe.blind_frames needs recipe.blind_ticks ≥ 1 -- ok"
        );
    }
}
