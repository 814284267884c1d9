//! Training checkpoints as safetensors (format `a3rnn-ckpt/1`, documented in
//! ARCHITECTURE.md, "Checkpoints (safetensors)").
//!
//! Tensors, all little-endian `F32`:
//! - every parameter under its [`ParamStore`] name (`a3rnn_runtime::params`
//!   names for the control path, `rec.` for the reconstruction decoders,
//!   `attn.` for learned temperatures), PyTorch shapes;
//! - Adam's moments under `adam.m.<name>` and `adam.v.<name>`.
//!
//! Metadata (string → string; the values are JSON): `format`, `param_names`
//! (the `ParamStore` order, which safetensors does not keep), `epoch`
//! (completed epochs), `adam` (config and step), `model_config`, `train_config`,
//! `bounds` (joint normalisation), `run` (seed, batch, threads), `places`
//! (the training set's cube places).
//! Everything `--resume` and `a3 eval` need is in the one file.
use super::adam::{Adam, AdamConfig};
use super::api::{ParamStore, TrainConfig};
use super::ops::bilinear::Border;
use a3rnn_runtime::config::{JointBounds, LossSwitches, ModelConfig};
use anyhow::{bail, ensure, Context, Result};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// Value of the `format` metadata key.
pub const FORMAT: &str = "a3rnn-ckpt/1";
/// Prefix of Adam's first moments.
pub const ADAM_M: &str = "adam.m.";
/// Prefix of Adam's second moments.
pub const ADAM_V: &str = "adam.v.";

/// How the run was driven (needed to resume it bit-identically).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunInfo {
    /// Training seed.
    pub seed: u64,
    /// Sequences per mini-batch.
    pub batch: usize,
    /// Worker threads.
    pub threads: usize,
    /// The kernels the matrix products ran ([`crate::arith`]); `None` in checkpoints
    /// written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gemm: Option<crate::arith::GemmKernels>,
}

/// Everything a checkpoint holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// Parameter values (gradients are not stored; they load as zeros).
    pub params: ParamStore,
    /// Optimizer state.
    pub adam: Adam,
    /// Completed epochs.
    pub epoch: u64,
    /// Model, loss weights and recipe.
    pub train: TrainConfig,
    /// Joint normalisation bounds of the training set.
    pub bounds: JointBounds,
    /// Seed, batch, threads.
    pub run: RunInfo,
    /// The distinct cube places `(x, y)` (metres) of the training episodes, in
    /// first-seen order: `a3 eval` tests these and the places between them.
    pub places: Vec<[f32; 2]>,
}

/// Serde mirror of [`LossSwitches`] (the runtime type stays serde-free).
#[derive(Serialize, Deserialize)]
struct SwitchesRepr {
    body: bool,
    peripheral: bool,
    foveal: bool,
    consistency: bool,
    spatial: bool,
}

/// Serde mirror of [`TrainConfig`] minus the model (stored on its own).
#[derive(Serialize, Deserialize)]
struct RecipeRepr {
    losses: SwitchesRepr,
    alpha: f32,
    beta: f32,
    joint_noise: f32,
    image_noise: f32,
    heatmap_sigma2: f32,
    learn_tau_td: bool,
    /// Absent in checkpoints written before the option existed: 0 (off).
    #[serde(default)]
    blind_ticks: usize,
    #[serde(default)]
    blind_frames: bool,
    #[serde(default)]
    joint_only_epochs: u64,
    #[serde(default)]
    tau_td_warm: f32,
    #[serde(default)]
    tau_td_warm_epochs: u64,
    /// Omitted when it is the paper's (zero), so a checkpoint of the default
    /// recipe keeps the bytes older versions wrote.
    #[serde(default, skip_serializing_if = "is_zero_border")]
    fovea_border: Border,
}

fn is_zero_border(b: &Border) -> bool {
    *b == Border::Zero
}

#[derive(Serialize, Deserialize)]
struct AdamRepr {
    config: AdamConfig,
    step: u64,
}

fn recipe_of(t: &TrainConfig) -> RecipeRepr {
    let l = t.losses;
    RecipeRepr {
        losses: SwitchesRepr {
            body: l.body,
            peripheral: l.peripheral,
            foveal: l.foveal,
            consistency: l.consistency,
            spatial: l.spatial,
        },
        alpha: t.alpha,
        beta: t.beta,
        joint_noise: t.joint_noise,
        image_noise: t.image_noise,
        heatmap_sigma2: t.heatmap_sigma2,
        learn_tau_td: t.learn_tau_td,
        blind_ticks: t.blind_ticks,
        blind_frames: t.blind_frames,
        joint_only_epochs: t.joint_only_epochs,
        tau_td_warm: t.tau_td_warm,
        tau_td_warm_epochs: t.tau_td_warm_epochs,
        fovea_border: t.fovea_border,
    }
}

fn train_of(model: ModelConfig, r: RecipeRepr) -> TrainConfig {
    TrainConfig {
        model,
        losses: LossSwitches {
            body: r.losses.body,
            peripheral: r.losses.peripheral,
            foveal: r.losses.foveal,
            consistency: r.losses.consistency,
            spatial: r.losses.spatial,
        },
        alpha: r.alpha,
        beta: r.beta,
        joint_noise: r.joint_noise,
        image_noise: r.image_noise,
        heatmap_sigma2: r.heatmap_sigma2,
        learn_tau_td: r.learn_tau_td,
        blind_ticks: r.blind_ticks,
        blind_frames: r.blind_frames,
        joint_only_epochs: r.joint_only_epochs,
        tau_td_warm: r.tau_td_warm,
        tau_td_warm_epochs: r.tau_td_warm_epochs,
        fovea_border: r.fovea_border,
    }
}

/// The path (`key.field[i]…`) of the first `null` in `v`, if any.
fn find_null(v: &serde_json::Value, at: &str) -> Option<String> {
    match v {
        serde_json::Value::Null => Some(at.to_string()),
        serde_json::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| find_null(x, &format!("{at}[{i}]"))),
        serde_json::Value::Object(o) => o
            .iter()
            .find_map(|(k, x)| find_null(x, &format!("{at}.{k}"))),
        _ => None,
    }
}

/// `safetensors::serialize` writes its JSON header from hash maps, in a random order,
/// so the same checkpoint came out as different bytes each time. Rewrite the header with
/// its keys sorted (serde_json's map is ordered), padded to its length: the file's bytes
/// then depend on its content only. The data offsets are relative to the data section,
/// which does not move.
fn canonical_header(mut bytes: Vec<u8>) -> Result<Vec<u8>> {
    let n = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .map(u64::from_le_bytes)
        .context("safetensors wrote no header length")? as usize;
    let header = bytes
        .get(8..8 + n)
        .context("safetensors header past the end")?;
    let v: serde_json::Value = serde_json::from_slice(header)?;
    let sorted = serde_json::to_vec(&v)?;
    ensure!(
        sorted.len() <= n,
        "the sorted safetensors header is longer than the written one"
    );
    bytes[8..8 + sorted.len()].copy_from_slice(&sorted);
    bytes[8 + sorted.len()..8 + n].fill(b' ');
    Ok(bytes)
}

fn le_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn tensor_f32(st: &SafeTensors, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    let t = st
        .tensor(name)
        .with_context(|| format!("checkpoint has no tensor `{name}`"))?;
    ensure!(
        t.dtype() == Dtype::F32,
        "tensor `{name}` is {:?}, expected F32",
        t.dtype()
    );
    ensure!(
        t.shape() == shape,
        "tensor `{name}` has shape {:?}, expected {shape:?}",
        t.shape()
    );
    // The file's data need not be 4-byte aligned, so decode instead of casting.
    Ok(t.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

impl Checkpoint {
    /// How `blob` differs from what `a3 quantize` makes of this checkpoint, one line per
    /// difference (empty: it could be this checkpoint's blob). Compared: the variant,
    /// every dimension, the joint bounds (bit for bit: the quantizer copies them) and
    /// the recipe the step follows (blind ticks and frames). Not compared: the weights
    /// (the blob holds no hash of them), so two seeds of one recipe on one data set
    /// are not told apart.
    pub fn blob_differences(&self, blob: &a3rnn_runtime::blob::Blob<'_>) -> Vec<String> {
        let mut out = Vec::new();
        let (c, b) = (&self.train.model, blob.config());
        if c.variant != b.variant {
            out.push(format!(
                "variant: checkpoint {}, blob {}",
                c.variant.name(),
                b.variant.name()
            ));
        }
        for ((name, x), y) in a3rnn_runtime::config::DIM_NAMES
            .iter()
            .zip(c.dims())
            .zip(b.dims())
        {
            if x != y {
                out.push(format!("{name}: checkpoint {x}, blob {y}"));
            }
        }
        let bb = blob.bounds();
        for d in 0..self.bounds.min.len() {
            let (lo, hi) = (self.bounds.min[d], self.bounds.max[d]);
            if lo.to_bits() != bb.min[d].to_bits() || hi.to_bits() != bb.max[d].to_bits() {
                out.push(format!(
                    "joint {d} bounds: checkpoint [{lo}, {hi}], blob [{}, {}]",
                    bb.min[d], bb.max[d]
                ));
            }
        }
        let r = blob.recipe();
        if r.blind_ticks as usize != self.train.blind_ticks.min(u16::MAX as usize)
            || r.blind_frames != self.train.blind_frames
        {
            out.push(format!(
                "recipe: checkpoint blind ticks {} (frames {}), blob {} (frames {})",
                self.train.blind_ticks, self.train.blind_frames, r.blind_ticks, r.blind_frames
            ));
        }
        out
    }

    /// Refuse a blob that is not this checkpoint's (see [`Checkpoint::blob_differences`]),
    /// naming every difference; `what` names the blob in the message.
    pub fn ensure_blob_matches(
        &self,
        blob: &a3rnn_runtime::blob::Blob<'_>,
        what: &str,
    ) -> Result<()> {
        let d = self.blob_differences(blob);
        ensure!(
            d.is_empty(),
            "{what} was not quantized from this checkpoint: {}. Quantize the checkpoint \
             (`a3 quantize`) and flash that blob, or pass the checkpoint it was made from",
            d.join("; ")
        );
        Ok(())
    }

    /// Write the checkpoint (through [`a3rnn_data::fsutil::atomic_write_bytes`]: a
    /// crash or a full disk mid-write leaves the previous file as it was).
    /// Refuses, writing nothing, a checkpoint that fails [`Checkpoint::validate`]
    /// or whose metadata would hold a `null` (serde_json's non-finite float).
    pub fn save(&self, path: &Path) -> Result<()> {
        let p = &self.params;
        ensure!(
            self.adam.m.len() == p.values.len() && self.adam.v.len() == p.values.len(),
            "optimizer state has {} tensors, params {}",
            self.adam.m.len(),
            p.values.len()
        );
        self.validate()
            .with_context(|| format!("refusing to write checkpoint {}", path.display()))?;
        let bytes = self
            .encode()
            .with_context(|| format!("encoding checkpoint {}", path.display()))?;
        a3rnn_data::fsutil::atomic_write_bytes(path, &bytes)
            .with_context(|| format!("writing checkpoint {}", path.display()))
    }

    /// The safetensors bytes of the checkpoint, without [`Checkpoint::validate`]
    /// (only the `null` check): for [`Checkpoint::save`], and for tests that need
    /// a file the reader must refuse.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let p = &self.params;
        let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for i in 0..p.names.len() {
            ensure!(
                !p.names[i].starts_with("adam."),
                "parameter name `{}` collides with the optimizer prefix",
                p.names[i]
            );
            let shape = p.shapes[i].clone();
            bufs.push((p.names[i].clone(), shape.clone(), le_bytes(&p.values[i])));
            bufs.push((
                format!("{ADAM_M}{}", p.names[i]),
                shape.clone(),
                le_bytes(&self.adam.m[i]),
            ));
            bufs.push((
                format!("{ADAM_V}{}", p.names[i]),
                shape,
                le_bytes(&self.adam.v[i]),
            ));
        }
        let views = bufs
            .iter()
            .map(|(n, s, b)| Ok((n.clone(), TensorView::new(Dtype::F32, s.clone(), b)?)))
            .collect::<Result<Vec<_>>>()?;
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("param_names".into(), serde_json::to_string(&p.names)?);
        meta.insert("epoch".into(), self.epoch.to_string());
        meta.insert(
            "adam".into(),
            serde_json::to_string(&AdamRepr {
                config: self.adam.cfg,
                step: self.adam.step,
            })?,
        );
        meta.insert(
            "model_config".into(),
            serde_json::to_string(&self.train.model)?,
        );
        meta.insert(
            "train_config".into(),
            serde_json::to_string(&recipe_of(&self.train))?,
        );
        meta.insert("bounds".into(), serde_json::to_string(&self.bounds)?);
        meta.insert("run".into(), serde_json::to_string(&self.run)?);
        meta.insert("places".into(), serde_json::to_string(&self.places)?);
        // serde_json writes a non-finite float as `null`: refuse rather than store
        // a number no reader can load.
        for (k, v) in &meta {
            if let Ok(json) = serde_json::from_str::<serde_json::Value>(v) {
                if let Some(at) = find_null(&json, k) {
                    bail!("metadata `{at}` is not a finite number");
                }
            }
        }
        canonical_header(safetensors::serialize(views, Some(meta))?)
    }

    /// The checks [`Checkpoint::save`] and [`Checkpoint::from_bytes`] both apply:
    /// every parameter and Adam moment finite, bounds finite with min ≤ max,
    /// places finite, the recipe's numbers in range, Adam's settings valid.
    pub fn validate(&self) -> Result<()> {
        let p = &self.params;
        for (i, name) in p.names.iter().enumerate() {
            let tensors = [
                (name.clone(), &p.values[i]),
                (format!("{ADAM_M}{name}"), &self.adam.m[i]),
                (format!("{ADAM_V}{name}"), &self.adam.v[i]),
            ];
            for (n, v) in tensors {
                if let Some((k, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
                    bail!(
                        "tensor `{n}` element {k} is {x}: a checkpoint holds finite numbers only"
                    );
                }
            }
        }
        let b = &self.bounds;
        for d in 0..b.min.len() {
            ensure!(
                b.min[d].is_finite() && b.max[d].is_finite() && b.min[d] <= b.max[d],
                "joint bounds of dimension {d}: min {} max {} (need finite, min ≤ max)",
                b.min[d],
                b.max[d]
            );
        }
        ensure!(
            self.places.iter().flatten().all(|v| v.is_finite()),
            "cube places {:?} are not finite",
            self.places
        );
        self.train
            .check()
            .context("recipe (`train_config`, `model_config`)")?;
        let a = self.adam.cfg;
        ensure!(
            a.lr.is_finite() && a.lr > 0.0,
            "Adam lr {} is not a positive number",
            a.lr
        );
        ensure!(
            (0.0..1.0).contains(&a.beta1) && (0.0..1.0).contains(&a.beta2),
            "Adam betas {} {} are not in [0, 1)",
            a.beta1,
            a.beta2
        );
        ensure!(
            a.eps.is_finite() && a.eps > 0.0,
            "Adam eps {} is not a positive number",
            a.eps
        );
        Ok(())
    }

    /// Read a checkpoint written by [`Checkpoint::save`].
    pub fn load(path: &Path) -> Result<Checkpoint> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading checkpoint {}", path.display()))?;
        Self::from_bytes(&bytes).with_context(|| format!("checkpoint {}", path.display()))
    }

    /// Parse a checkpoint from the bytes of a safetensors file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Checkpoint> {
        let (_, header) = SafeTensors::read_metadata(bytes).context("not a safetensors file")?;
        let meta = header
            .metadata()
            .clone()
            .context("safetensors file has no metadata; not an a3 checkpoint")?;
        let get = |k: &str| {
            meta.get(k)
                .with_context(|| format!("metadata key `{k}` missing"))
        };
        let format = get("format")?;
        if format != FORMAT {
            bail!("checkpoint format `{format}`, this build reads `{FORMAT}`");
        }
        let names: Vec<String> =
            serde_json::from_str(get("param_names")?).context("metadata `param_names`")?;
        for (i, n) in names.iter().enumerate() {
            ensure!(
                !names[..i].contains(n),
                "metadata `param_names` names `{n}` twice"
            );
        }
        let epoch: u64 = get("epoch")?.parse().context("metadata `epoch`")?;
        let adam: AdamRepr = serde_json::from_str(get("adam")?).context("metadata `adam`")?;
        let model: ModelConfig =
            serde_json::from_str(get("model_config")?).context("metadata `model_config`")?;
        let recipe: RecipeRepr =
            serde_json::from_str(get("train_config")?).context("metadata `train_config`")?;
        let bounds: JointBounds =
            serde_json::from_str(get("bounds")?).context("metadata `bounds`")?;
        let run: RunInfo = serde_json::from_str(get("run")?).context("metadata `run`")?;
        let places: Vec<[f32; 2]> =
            serde_json::from_str(get("places")?).context("metadata `places`")?;

        let st = SafeTensors::deserialize(bytes).context("safetensors body")?;
        let mut params = ParamStore::default();
        let (mut m, mut v) = (Vec::new(), Vec::new());
        for name in &names {
            let shape = st
                .tensor(name)
                .with_context(|| format!("checkpoint has no tensor `{name}`"))?
                .shape()
                .to_vec();
            params.add(name, &shape, tensor_f32(&st, name, &shape)?);
            m.push(tensor_f32(&st, &format!("{ADAM_M}{name}"), &shape)?);
            v.push(tensor_f32(&st, &format!("{ADAM_V}{name}"), &shape)?);
        }
        let expected = 3 * names.len();
        ensure!(
            st.len() == expected,
            "checkpoint has {} tensors, its metadata names {expected}",
            st.len()
        );
        let c = Checkpoint {
            params,
            adam: Adam {
                cfg: adam.config,
                step: adam.step,
                m,
                v,
            },
            epoch,
            train: train_of(model, recipe),
            bounds,
            run,
            places,
        };
        c.validate()?;
        Ok(c)
    }

    /// Copy the stored values into a freshly initialised store of the same
    /// model, refusing a checkpoint of another architecture.
    pub fn load_values_into(&self, fresh: &mut ParamStore) -> Result<()> {
        ensure!(
            fresh.names == self.params.names,
            "checkpoint tensors {:?} do not match the model's {:?}",
            self.params.names,
            fresh.names
        );
        ensure!(
            fresh.shapes == self.params.shapes,
            "checkpoint tensor shapes do not match the model's"
        );
        fresh.values.clone_from(&self.params.values);
        fresh.zero_grad();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use a3rnn_runtime::config::{cap, Variant};

    fn sample() -> Checkpoint {
        let mut params = ParamStore::default();
        params.add(
            "cnn.trunk1.weight",
            &[2, 1, 3, 3],
            (0..18).map(|i| i as f32 * 0.1 - 0.7).collect(),
        );
        params.add("rec.per.bias", &[3], vec![1.5, -0.0, f32::MIN_POSITIVE]);
        params.add("attn.log_tau_td", &[], vec![-4.6]);
        let mut adam = Adam::new(AdamConfig::default(), &params);
        params.grads[0].iter_mut().for_each(|g| *g = 0.3);
        params.grads[1] = vec![-1.0, 2.0, 0.5];
        adam.update(&mut params);
        params.zero_grad();
        let model = ModelConfig {
            variant: Variant::V3,
            tau_td: 0.05,
            ..Default::default()
        };
        Checkpoint {
            params,
            adam,
            epoch: 42,
            train: TrainConfig {
                model,
                losses: Variant::V3.losses(),
                alpha: 0.1,
                beta: 1.0,
                joint_noise: 0.1,
                image_noise: 0.02,
                heatmap_sigma2: 0.01,
                learn_tau_td: true,
                blind_ticks: 7,
                blind_frames: true,
                joint_only_epochs: 30,
                tau_td_warm: 0.5,
                tau_td_warm_epochs: 20,
                fovea_border: Border::Zero,
            },
            bounds: JointBounds {
                min: [-1.0; cap::JOINTS],
                max: [2.0; cap::JOINTS],
            },
            run: RunInfo {
                seed: 9,
                batch: 5,
                threads: 2,
                gemm: None,
            },
            places: vec![[0.0, -0.1], [0.0, 0.0], [0.0, 0.1]],
        }
    }

    #[test]
    fn round_trip_gives_identical_params_optimizer_and_config() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ckpt.safetensors");
        let c = sample();
        c.save(&path).unwrap();
        let back = Checkpoint::load(&path).unwrap();
        assert_eq!(back, c);
        // The optional key: written only when not the paper's, read back.
        let mut edge = sample();
        edge.train.fovea_border = Border::Edge;
        let meta = |c: &Checkpoint| {
            let bytes = c.encode().unwrap();
            let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
            header.metadata().clone().unwrap()["train_config"].clone()
        };
        assert!(!meta(&c).contains("fovea_border"));
        assert!(meta(&edge).contains(r#""fovea_border":"edge""#));
        edge.save(&path).unwrap();
        assert_eq!(Checkpoint::load(&path).unwrap(), edge);
        // Bit-identical, not merely equal (−0.0 vs 0.0, subnormal-adjacent values).
        for (a, b) in back.params.values.iter().zip(&c.params.values) {
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(a), bits(b));
        }
    }

    #[test]
    fn the_same_checkpoint_is_the_same_bytes_every_time() {
        let dir = tempfile::tempdir().unwrap();
        let c = sample();
        let files: Vec<Vec<u8>> = (0..4)
            .map(|k| {
                let p = dir.path().join(format!("c{k}.safetensors"));
                c.save(&p).unwrap();
                std::fs::read(&p).unwrap()
            })
            .collect();
        assert!(
            files.windows(2).all(|w| w[0] == w[1]),
            "the header order moved"
        );
        // Still a plain safetensors file whose header is sorted JSON.
        let n = u64::from_le_bytes(files[0][..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&files[0][8..8 + n]).unwrap();
        assert!(header.starts_with("{\"__metadata__\""), "{}", &header[..40]);
        assert_eq!(
            Checkpoint::load(&dir.path().join("c3.safetensors")).unwrap(),
            c
        );
    }

    #[test]
    fn tensors_are_stored_under_param_names() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.safetensors");
        sample().save(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let mut names: Vec<&str> = st.names();
        names.sort();
        assert_eq!(
            names,
            [
                "adam.m.attn.log_tau_td",
                "adam.m.cnn.trunk1.weight",
                "adam.m.rec.per.bias",
                "adam.v.attn.log_tau_td",
                "adam.v.cnn.trunk1.weight",
                "adam.v.rec.per.bias",
                "attn.log_tau_td",
                "cnn.trunk1.weight",
                "rec.per.bias",
            ]
        );
        assert_eq!(
            st.tensor("cnn.trunk1.weight").unwrap().shape(),
            &[2, 1, 3, 3]
        );
    }

    #[test]
    fn garbage_and_foreign_files_are_refused_with_a_reason() {
        assert!(Checkpoint::from_bytes(b"not a checkpoint").is_err());
        // A valid safetensors file without our metadata.
        let data = le_bytes(&[1.0, 2.0]);
        let view = TensorView::new(Dtype::F32, vec![2], &data).unwrap();
        let bytes = safetensors::serialize([("w", view)], None).unwrap();
        let err = Checkpoint::from_bytes(&bytes).unwrap_err();
        assert!(format!("{err:#}").contains("no metadata"), "{err:#}");
    }

    #[test]
    fn a_non_finite_checkpoint_is_refused_with_its_reason_on_write_and_on_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ckpt.safetensors");
        sample().save(&path).unwrap();
        let good = std::fs::read(&path).unwrap();
        let mut bad = sample();
        bad.params.values[0][3] = f32::NAN;
        let err = format!("{:#}", bad.save(&path).unwrap_err());
        assert!(
            err.contains("tensor `cnn.trunk1.weight` element 3 is NaN"),
            "{err}"
        );
        assert_eq!(
            std::fs::read(&path).unwrap(),
            good,
            "the old file is intact"
        );
        let err = format!(
            "{:#}",
            Checkpoint::from_bytes(&bad.encode().unwrap()).unwrap_err()
        );
        assert!(err.contains("element 3 is NaN"), "{err}");

        let mut bad = sample();
        bad.adam.v[1][0] = f32::INFINITY;
        let err = format!(
            "{:#}",
            Checkpoint::from_bytes(&bad.encode().unwrap()).unwrap_err()
        );
        assert!(
            err.contains("`adam.v.rec.per.bias` element 0 is inf"),
            "{err}"
        );

        let mut bad = sample();
        bad.bounds.min[2] = 3.0;
        let err = format!(
            "{:#}",
            Checkpoint::from_bytes(&bad.encode().unwrap()).unwrap_err()
        );
        assert!(err.contains("dimension 2: min 3 max 2"), "{err}");

        // A non-finite recipe number would be `null` in the metadata: refused.
        let mut bad = sample();
        bad.train.image_noise = f32::NAN;
        let err = format!("{:#}", bad.save(&path).unwrap_err());
        assert!(err.contains("--image-noise NaN"), "{err}");
        assert!(bad
            .encode()
            .unwrap_err()
            .to_string()
            .contains("train_config.image_noise"));
        let mut bad = sample();
        bad.adam.cfg.lr = f32::INFINITY;
        assert!(format!("{:#}", bad.save(&path).unwrap_err()).contains("Adam lr inf"));
        assert_eq!(std::fs::read(&path).unwrap(), good);
    }

    /// ARCHITECTURE.md lists these keys as always present, stored exactly so.
    #[test]
    fn the_matrix_kernels_round_trip_and_an_older_checkpoint_reads_without_them() {
        let mut c = sample();
        c.run.gemm = Some(crate::arith::GemmKernels::Avx2Fma);
        let back = Checkpoint::from_bytes(&c.encode().unwrap()).unwrap();
        assert_eq!(back.run.gemm, Some(crate::arith::GemmKernels::Avx2Fma));
        let (_, header) = SafeTensors::read_metadata(&c.encode().unwrap()).unwrap();
        assert!(header.metadata().clone().unwrap()["run"].contains("\"gemm\":\"avx2-fma\""));
        // Written before the field existed: no `gemm` key, read as unknown.
        let old = sample();
        assert_eq!(old.run.gemm, None);
        let (_, header) = SafeTensors::read_metadata(&old.encode().unwrap()).unwrap();
        assert!(!header.metadata().clone().unwrap()["run"].contains("gemm"));
        assert_eq!(
            Checkpoint::from_bytes(&old.encode().unwrap())
                .unwrap()
                .run
                .gemm,
            None
        );
    }

    #[test]
    fn metadata_holds_the_documented_keys_in_the_documented_form() {
        let bytes = sample().encode().unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = header.metadata().clone().unwrap();
        let mut keys: Vec<&str> = meta.keys().map(String::as_str).collect();
        keys.sort();
        assert_eq!(
            keys,
            [
                "adam",
                "bounds",
                "epoch",
                "format",
                "model_config",
                "param_names",
                "places",
                "run",
                "train_config"
            ]
        );
        // `format` is the bare string, not JSON; `epoch` a bare integer.
        assert_eq!(meta["format"], "a3rnn-ckpt/1");
        assert_eq!(meta["epoch"], "42");
        let tc: serde_json::Value = serde_json::from_str(&meta["train_config"]).unwrap();
        let mut tk: Vec<&str> = tc.as_object().unwrap().keys().map(String::as_str).collect();
        tk.sort();
        assert_eq!(
            tk,
            [
                "alpha",
                "beta",
                "blind_frames",
                "blind_ticks",
                "heatmap_sigma2",
                "image_noise",
                "joint_noise",
                "joint_only_epochs",
                "learn_tau_td",
                "losses",
                "tau_td_warm",
                "tau_td_warm_epochs"
            ]
        );
        let adam: serde_json::Value = serde_json::from_str(&meta["adam"]).unwrap();
        assert_eq!(adam["step"], 1);
        assert!(adam["config"]["lr"].is_number());
        let mc: serde_json::Value = serde_json::from_str(&meta["model_config"]).unwrap();
        assert_eq!(mc["variant"], "V3");
        assert!(find_null(&mc, "model_config").is_none());
        // Older checkpoints without the named options still load (as off).
        let mut old = meta.clone();
        let mut t = tc.as_object().unwrap().clone();
        for k in [
            "blind_ticks",
            "blind_frames",
            "joint_only_epochs",
            "tau_td_warm",
            "tau_td_warm_epochs",
        ] {
            t.remove(k);
        }
        old.insert("train_config".into(), serde_json::to_string(&t).unwrap());
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let views: Vec<(String, TensorView)> = st.tensors();
        let again = safetensors::serialize(views, Some(old)).unwrap();
        let back = Checkpoint::from_bytes(&again).unwrap();
        assert_eq!((back.train.blind_ticks, back.train.tau_td_warm), (0, 0.0));
    }

    #[test]
    fn values_refuse_to_load_into_another_architecture() {
        let c = sample();
        let mut other = ParamStore::default();
        other.add("cnn.trunk1.weight", &[2, 1, 3, 3], vec![0.0; 18]);
        assert!(c.load_values_into(&mut other).is_err());
        let mut same = c.params.clone();
        same.values
            .iter_mut()
            .for_each(|v| v.iter_mut().for_each(|x| *x = 0.0));
        c.load_values_into(&mut same).unwrap();
        assert_eq!(same.values, c.params.values);
    }
}
