//! `a3 train`: train a variant on the demonstrations, writing the run folder
//! (`ckpt.safetensors`, `losses.csv`, `losses.png`, snapshots).
use a3rnn_data::dataset::Dataset;
use a3rnn_runtime::config::{ModelConfig, Variant};
use a3rnn_train::adam::AdamConfig;
use a3rnn_train::api::{TrainConfig, Trainable};
use a3rnn_train::model::A3Model;
use a3rnn_train::ops::bilinear::Border;
use a3rnn_train::snapshot::SnapshotPlan;
use a3rnn_train::trainer::{is_run_folder, train, TrainOptions, TrainSummary};
use anyhow::{Context, Result};
use std::path::PathBuf;

/// Arguments of `a3 train`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Example (the recipe of the committed model, 300 epochs):\n  a3 train --data runs/demos.mcap --variant a3rnn --epochs 300 --seed 0 --out runs/a3rnn-look-s0 \\\n      --blind-ticks 40 --blind-frames --batch 1 --alpha 0 --beta 0 --threads 1 --json"
)]
pub struct TrainArgs {
    /// Demonstrations recorded by `a3 collect`.
    #[arg(long)]
    pub data: PathBuf,
    /// Which model of Table II: a3rnn, a2rnn, v1, v2, v3, v4.
    #[arg(long, default_value = "a3rnn", value_parser = parse_variant)]
    pub variant: Variant,
    /// Train until this many epochs are done.
    #[arg(long, value_parser = crate::limits::epochs)]
    pub epochs: u64,
    /// Seed of initialisation, shuffle and input noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run folder (created): checkpoint, losses.csv, plots, snapshots. A folder
    /// that already holds a run is refused unless --resume continues it or
    /// --force starts over in it.
    #[arg(long)]
    pub out: PathBuf,
    /// Start a new run in an --out folder that already holds one (its files
    /// are replaced as the new run writes them).
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// Sequences per mini-batch.
    #[arg(long, default_value_t = 5, value_parser = crate::limits::batch)]
    pub batch: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f32,
    /// Weight α of the reconstruction terms.
    #[arg(long, default_value_t = 0.1)]
    pub alpha: f32,
    /// Weight β of the regularisation terms.
    #[arg(long, default_value_t = 1.0)]
    pub beta: f32,
    /// TD attention temperature τ_TD (default: the model config's).
    #[arg(long)]
    pub tau_td: Option<f32>,
    /// BU spatial-softmax temperature τ_BU (default: the model config's).
    #[arg(long)]
    pub tau_bu: Option<f32>,
    /// Learn log τ_TD, starting at --tau-td (a named option; off = the paper).
    #[arg(long)]
    pub learn_tau_td: bool,
    /// Ticks 1..N of each episode feed the model its own previous joint
    /// prediction instead of the measured joints, so the early joint loss can
    /// only fall by looking at the cube (a named option; 0 = the paper's teacher
    /// forcing). `a3 eval` follows the checkpoint's value.
    #[arg(long, default_value_t = 0, value_parser = crate::limits::tick_index)]
    pub blind_ticks: usize,
    /// During the blind ticks, also show the model the episode's first frame
    /// instead of the live one (a named option): the demonstration's moving arm
    /// then cannot tell the place either, only the cube can.
    #[arg(long, requires = "blind_ticks")]
    pub blind_frames: bool,
    /// Train the first N epochs on the joint loss alone (α = β = 0), then on
    /// the whole loss (a named option, a schedule of the loss weights; 0 = the
    /// paper). On this task the reconstruction and regularisation terms pull
    /// the BU maps off the cube early on; with the joint loss alone the joint
    /// prediction learns to read the cube's place from the image.
    #[arg(long, default_value_t = 0, value_parser = crate::limits::epochs)]
    pub joint_only_epochs: u64,
    /// Start τ_TD at this warm value and lower it geometrically to --tau-td
    /// over --tau-td-warm-epochs epochs (a named option, a schedule of the TD
    /// temperature; off = the paper's fixed τ_TD). A warm TD map is near
    /// uniform and passes the loss a gradient to the TD query; the cold end is
    /// the peaked map the runtime runs. Not with --learn-tau-td.
    #[arg(long, requires = "tau_td_warm_epochs", conflicts_with = "learn_tau_td")]
    pub tau_td_warm: Option<f32>,
    /// Epochs of the --tau-td-warm schedule; from the next epoch on τ_TD = --tau-td.
    #[arg(long, requires = "tau_td_warm", value_parser = crate::limits::epochs)]
    pub tau_td_warm_epochs: Option<u64>,
    /// Joint input noise std, as a fraction of the normalised range.
    #[arg(long, default_value_t = 0.1)]
    pub joint_noise: f32,
    /// Image input noise std, in `[0, 1]` pixel units.
    #[arg(long, default_value_t = 0.0)]
    pub image_noise: f32,
    /// σ² of the peripheral heatmaps, in `[0, 1]` units.
    #[arg(long, default_value_t = 0.1)]
    pub heatmap_sigma2: f32,
    /// What the foveal cuts read beyond the image's edge (features and target
    /// patch alike): `zero`, as the paper's, or `edge`, the nearest border
    /// pixel (a named option). With zeros a TD point in a corner has mostly
    /// zeros to reconstruct, which makes the corner the cheapest place to look.
    #[arg(long, default_value = "zero", value_parser = parse_border)]
    pub fovea_border: Border,
    /// Write the checkpoint every N epochs (always at the end too); 0 = end only.
    #[arg(long, default_value_t = 50, value_parser = crate::limits::epochs)]
    pub ckpt_every: u64,
    /// Continue from this checkpoint: every recipe flag, --lr, --seed and
    /// --batch must be the checkpoint's (each difference is named).
    #[arg(long, conflicts_with = "init_from")]
    pub resume: Option<PathBuf>,
    /// Start from this checkpoint's parameter values with this run's recipe
    /// (fresh Adam, epoch 0): fine-tune a model with other flags. Same variant
    /// and dimensions.
    #[arg(long)]
    pub init_from: Option<PathBuf>,
    /// Epochs after which to write Fig. 3/4 snapshots, e.g. 0,10,100,500.
    #[arg(long, value_delimiter = ',', value_parser = crate::limits::epochs)]
    pub snapshot_epochs: Vec<u64>,
    /// Episode of the dataset the snapshots look at.
    #[arg(long, default_value_t = 0)]
    pub snapshot_episode: usize,
    /// Ticks drawn in each snapshot (default: first, quarters, last).
    #[arg(long, value_delimiter = ',', value_parser = crate::limits::tick_index)]
    pub snapshot_frames: Vec<usize>,
    /// Worker threads (default: all cores). A run is reproducible for a given seed and thread count.
    #[arg(long, value_parser = crate::limits::threads)]
    pub threads: Option<usize>,
    /// End with one JSON summary line on stdout.
    #[arg(long)]
    pub json: bool,
}

/// clap value parser for `--variant`.
pub fn parse_variant(s: &str) -> Result<Variant, String> {
    Variant::from_name(s).ok_or_else(|| {
        let names: Vec<&str> = Variant::ALL.iter().map(|v| v.name()).collect();
        format!("unknown variant `{s}`; one of {}", names.join(", "))
    })
}

/// clap value parser for `--fovea-border`.
pub fn parse_border(s: &str) -> Result<Border, String> {
    [Border::Zero, Border::Edge]
        .into_iter()
        .find(|b| b.name() == s)
        .ok_or_else(|| format!("unknown border `{s}`; one of zero, edge"))
}

impl TrainArgs {
    /// The model and loss recipe these flags ask for, checked
    /// ([`TrainConfig::check`]: every number finite and in range, the flag named).
    pub fn train_config(&self) -> Result<TrainConfig> {
        let base = ModelConfig::default();
        let model = ModelConfig {
            variant: self.variant,
            tau_td: self.tau_td.unwrap_or(base.tau_td),
            tau_bu: self.tau_bu.unwrap_or(base.tau_bu),
            ..base
        };
        if let Some(w) = self.tau_td_warm {
            anyhow::ensure!(
                w.is_finite() && w > 0.0,
                "--tau-td-warm must be a positive temperature, got {w}"
            );
            anyhow::ensure!(
                self.tau_td_warm_epochs.unwrap_or(0) > 0,
                "--tau-td-warm-epochs must be at least 1 for the schedule to run"
            );
        }
        let cfg = TrainConfig {
            model,
            losses: self.variant.losses(),
            alpha: self.alpha,
            beta: self.beta,
            joint_noise: self.joint_noise,
            image_noise: self.image_noise,
            heatmap_sigma2: self.heatmap_sigma2,
            learn_tau_td: self.learn_tau_td,
            blind_ticks: self.blind_ticks,
            blind_frames: self.blind_frames,
            joint_only_epochs: self.joint_only_epochs,
            tau_td_warm: self.tau_td_warm.unwrap_or(0.0),
            tau_td_warm_epochs: self.tau_td_warm_epochs.unwrap_or(0),
            fovea_border: self.fovea_border,
        };
        cfg.check()?;
        Ok(cfg)
    }

    /// Every flag that can be checked without the data, before anything is
    /// read or written: the recipe ([`TrainArgs::train_config`]), `--lr` in
    /// (0, 1], `--batch` and `--threads` ≥ 1, and `--out` not an existing run
    /// folder unless `--resume` or `--force`. (The data-dependent ones,
    /// `--snapshot-episode`, `--snapshot-frames`, `--blind-ticks` against the
    /// episode length, are checked by the trainer before it writes anything.)
    pub fn check(&self) -> Result<TrainConfig> {
        let cfg = self.train_config()?;
        anyhow::ensure!(
            self.lr.is_finite() && self.lr > 0.0 && self.lr <= 1.0,
            "--lr {}: a learning rate must be a number in (0, 1]",
            self.lr
        );
        anyhow::ensure!(self.batch >= 1, "--batch must be at least 1");
        crate::limits::list_len("--snapshot-epochs", &self.snapshot_epochs)?;
        crate::limits::list_len("--snapshot-frames", &self.snapshot_frames)?;
        anyhow::ensure!(
            self.threads != Some(0),
            "--threads must be at least 1 (leave it out for all cores)"
        );
        if let Some(resume) = &self.resume {
            // A resumed run continues in its own folder: resuming B's checkpoint into
            // folder A would turn run A into B's continuation (and A's losses.csv would
            // skip epochs).
            let folder = match resume.parent() {
                Some(p) if !p.as_os_str().is_empty() => p,
                _ => std::path::Path::new("."),
            };
            let same = match (std::fs::metadata(folder), std::fs::metadata(&self.out)) {
                (Ok(a), Ok(b)) => {
                    use std::os::unix::fs::MetadataExt;
                    a.dev() == b.dev() && a.ino() == b.ino()
                }
                _ => false,
            };
            anyhow::ensure!(
                same,
                "--resume {} is not in --out {}: a run resumes in its own folder \
                 (pass --out {}, or use --init-from to start a new run from its weights)",
                resume.display(),
                self.out.display(),
                folder.display()
            );
        }
        let ckpt_out = self.out.join(a3rnn_train::trainer::CKPT_NAME);
        let mut inputs = vec![("--data", self.data.as_path())];
        if let Some(p) = &self.init_from {
            inputs.push(("--init-from", p.as_path()));
        }
        a3rnn_data::fsutil::check_output("--out's checkpoint", &ckpt_out, &inputs)?;
        if self.resume.is_none() && !self.force && is_run_folder(&self.out) {
            anyhow::bail!(
                "{} already holds a run (a checkpoint or losses.csv): pass --resume {} to \
                 continue it, --force to start over in it, or another --out",
                self.out.display(),
                self.out.join(a3rnn_train::trainer::CKPT_NAME).display()
            );
        }
        Ok(cfg)
    }

    /// How to drive the run, given the dataset (for the snapshot frames).
    pub fn options(&self, data: &Dataset) -> TrainOptions {
        let snapshots = (!self.snapshot_epochs.is_empty()).then(|| SnapshotPlan {
            epochs: self.snapshot_epochs.clone(),
            episode: self.snapshot_episode,
            frames: if self.snapshot_frames.is_empty() {
                let len = data
                    .episodes
                    .get(self.snapshot_episode)
                    .map_or(0, |e| e.len());
                SnapshotPlan::default_frames(len)
            } else {
                self.snapshot_frames.clone()
            },
        });
        TrainOptions {
            epochs: self.epochs,
            batch: self.batch,
            seed: self.seed,
            threads: self
                .threads
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
            ckpt_every: self.ckpt_every,
            snapshots,
            out_dir: self.out.clone(),
            adam: AdamConfig {
                lr: self.lr,
                ..Default::default()
            },
            resume: self.resume.clone(),
            init_from: self.init_from.clone(),
            progress: !self.json,
            force: self.force,
        }
    }
}

/// Train `model` with these flags on `data` and print the report.
pub fn run_with<M: Trainable + Sync>(
    model: &M,
    args: &TrainArgs,
    data: &Dataset,
) -> Result<TrainSummary> {
    let cfg = args.check()?;
    let opts = args.options(data);
    let out = train(model, data, &cfg, &opts)?;
    let s = out.summary;
    if args.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        println!(
            "{} epochs ({} this run) in {:.1} s, {:.0} sequence-ticks/s; body {:.3e}, total {:.3e}, \
             TD {:.1} px from the cube ({:.0}% within 3 px); checkpoint {}",
            s.epochs,
            s.epochs_this_run,
            s.seconds,
            s.seq_ticks_per_s,
            s.body,
            s.total,
            s.td_px_dist,
            100.0 * s.td_within_3px,
            s.checkpoint.display()
        );
    }
    Ok(s)
}

/// Load the demonstrations named by `--data`.
pub fn load_data(args: &TrainArgs) -> Result<Dataset> {
    Dataset::load_mcap(&args.data)
        .with_context(|| format!("loading demonstrations {}", args.data.display()))
}

/// `a3 train`: load the demonstrations, build the variant's model, train.
pub fn run(args: &TrainArgs) -> Result<()> {
    let cfg = args.check()?;
    let data = load_data(args)?;
    let mut model = A3Model::new(cfg.model, cfg.learn_tau_td);
    model.threads = args.options(&data).threads;
    model.blind_ticks = cfg.blind_ticks;
    model.blind_frames = cfg.blind_frames;
    run_with(&model, args, &data).map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: TrainArgs,
    }

    fn parse(extra: &[&str]) -> Result<TrainArgs, clap::Error> {
        if extra.contains(&"--out") {
            let base = ["a3", "--data", "d.mcap", "--epochs", "7"];
            return Cli::try_parse_from(base.iter().chain(extra)).map(|c| c.args);
        }
        let base = ["a3", "--data", "d.mcap", "--epochs", "7", "--out", "runs/x"];
        Cli::try_parse_from(base.iter().chain(extra)).map(|c| c.args)
    }

    #[test]
    fn flags_become_the_model_and_recipe() {
        let a = parse(&[
            "--variant",
            "v3",
            "--tau-td",
            "0.05",
            "--learn-tau-td",
            "--alpha",
            "0.2",
            "--snapshot-epochs",
            "0,10,100",
            "--lr",
            "3e-4",
            "--blind-ticks",
            "40",
            "--blind-frames",
            "--joint-only-epochs",
            "30",
        ])
        .unwrap();
        let c = a.train_config().unwrap();
        assert_eq!(
            (c.blind_ticks, c.blind_frames, c.joint_only_epochs),
            (40, true, 30)
        );
        assert_eq!(c.model.variant, Variant::V3);
        assert_eq!(c.model.tau_td, 0.05);
        assert_eq!(c.losses, Variant::V3.losses());
        assert!(c.learn_tau_td);
        assert_eq!((c.alpha, c.beta), (0.2, 1.0));
        assert_eq!(a.snapshot_epochs, [0, 10, 100]);
        let data = Dataset {
            episodes: vec![a3rnn_data::dataset::Episode {
                joints: vec![[0.0; 8]; 120],
                ..Default::default()
            }],
            bounds: a3rnn_data::dataset::compute_bounds(&[]),
        };
        let o = a.options(&data);
        assert_eq!(o.adam.lr, 3e-4);
        assert_eq!(o.adam.eps, 1e-7);
        assert_eq!(o.snapshots.unwrap().frames, [0, 29, 59, 89, 119]);
    }

    #[test]
    fn tau_td_schedule_flags_go_together_and_not_with_a_learned_temperature() {
        let c = parse(&["--tau-td-warm", "1", "--tau-td-warm-epochs", "50"])
            .unwrap()
            .train_config()
            .unwrap();
        assert_eq!((c.tau_td_warm, c.tau_td_warm_epochs), (1.0, 50));
        assert_eq!(c.at_epoch(51).model.tau_td, c.model.tau_td);
        let off = parse(&[]).unwrap().train_config().unwrap();
        assert_eq!((off.tau_td_warm, off.tau_td_warm_epochs), (0.0, 0));
        assert!(parse(&["--tau-td-warm", "1"]).is_err());
        assert!(parse(&["--tau-td-warm-epochs", "5"]).is_err());
        assert!(parse(&[
            "--tau-td-warm",
            "1",
            "--tau-td-warm-epochs",
            "5",
            "--learn-tau-td"
        ])
        .is_err());
        for (w, e) in [("0", "5"), ("nan", "5"), ("1", "0")] {
            let err = parse(&["--tau-td-warm", w, "--tau-td-warm-epochs", e])
                .unwrap()
                .train_config()
                .unwrap_err()
                .to_string();
            assert!(err.contains("--tau-td-warm"), "{err}");
        }
    }

    #[test]
    fn unknown_variant_names_the_choices() {
        let err = parse(&["--variant", "a4rnn"]).err().unwrap().to_string();
        assert!(
            err.contains("a3rnn, a2rnn") || err.contains("a2rnn, v1"),
            "{err}"
        );
    }

    #[test]
    fn every_bad_numeric_flag_is_refused_by_name_before_any_file_is_touched() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        let cases: &[(&[&str], &str)] = &[
            (&["--image-noise", "nan"], "--image-noise NaN"),
            (&["--image-noise", "2"], "--image-noise 2"),
            (&["--heatmap-sigma2", "inf"], "--heatmap-sigma2 inf"),
            (&["--heatmap-sigma2", "0"], "--heatmap-sigma2 0"),
            (&["--lr", "1e39"], "--lr inf"),
            (&["--lr=-1"], "--lr -1"),
            (&["--lr", "0"], "--lr 0"),
            (&["--alpha=-0.5"], "--alpha -0.5"),
            (&["--beta", "NaN"], "--beta NaN"),
            (&["--joint-noise", "inf"], "--joint-noise inf"),
            (&["--tau-td", "nan"], "--tau-td NaN"),
            (&["--tau-bu", "1e39"], "--tau-bu inf"),
            (
                &["--tau-td-warm", "inf", "--tau-td-warm-epochs", "3"],
                "--tau-td-warm",
            ),
            (&["--batch", "0"], "--batch"),
            (&["--threads", "0"], "--threads"),
        ];
        for (flags, want) in cases {
            let mut argv = vec!["--out", out.to_str().unwrap()];
            argv.extend_from_slice(flags);
            // Bounds are refused by the parser, with the flag named.
            let a = match parse(&argv) {
                Ok(a) => a,
                Err(e) => {
                    assert!(e.to_string().contains(want), "{flags:?}: {e}");
                    continue;
                }
            };
            // --data d.mcap does not exist: a refusal that names the flag came
            // before the data was read.
            let err = format!("{:#}", run(&a).unwrap_err());
            assert!(err.contains(want), "{flags:?}: {err}");
            assert!(!out.exists(), "{flags:?}: the run folder was created");
        }
    }

    #[test]
    fn out_at_an_existing_run_folder_needs_resume_or_force() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("losses.csv"), "epoch\n").unwrap();
        let out = dir.path().to_str().unwrap();
        let err = parse(&["--out", out])
            .unwrap()
            .check()
            .unwrap_err()
            .to_string();
        assert!(err.contains("already holds a run"), "{err}");
        assert!(err.contains("--resume") && err.contains("--force"), "{err}");
        parse(&["--out", out, "--force"]).unwrap().check().unwrap();
        let own = dir.path().join("ckpt.safetensors");
        parse(&["--out", out, "--resume", own.to_str().unwrap()])
            .unwrap()
            .check()
            .unwrap();
        assert!(parse(&["--out", out, "--force", "--resume", "x"]).is_err());
    }

    #[test]
    fn resume_from_another_runs_folder_is_refused_and_both_runs_kept() {
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        std::fs::write(a.path().join("losses.csv"), "epoch\n1\n").unwrap();
        std::fs::write(b.path().join("ckpt.safetensors"), b"run b").unwrap();
        let other = b.path().join("ckpt.safetensors");
        let err = parse(&[
            "--out",
            a.path().to_str().unwrap(),
            "--resume",
            other.to_str().unwrap(),
        ])
        .unwrap()
        .check()
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("is not in --out") && err.contains("--init-from"),
            "{err}"
        );
        assert_eq!(
            std::fs::read(a.path().join("losses.csv")).unwrap(),
            b"epoch\n1\n"
        );
        assert_eq!(std::fs::read(&other).unwrap(), b"run b");
    }

    #[test]
    fn count_flags_past_their_bounds_are_refused_by_the_parser() {
        for (flags, want) in [
            (&["--threads", "100000"][..], "--threads"),
            (&["--epochs", "18446744073709551615"][..], "--epochs"),
            (&["--batch", "1001"][..], "--batch"),
            (&["--blind-ticks", "10001"][..], "--blind-ticks"),
            (&["--snapshot-epochs", "1,100001"][..], "--snapshot-epochs"),
        ] {
            let mut argv = vec!["--out", "runs/x"];
            argv.extend_from_slice(flags);
            let err = parse(&argv)
                .err()
                .unwrap_or_else(|| panic!("{flags:?} was accepted"));
            assert!(err.to_string().contains(want), "{flags:?}: {err}");
        }
    }

    #[test]
    fn a_bad_temperature_is_refused_before_training() {
        let a = parse(&["--tau-td", "0"]).unwrap();
        assert!(a.train_config().is_err());
    }
}
