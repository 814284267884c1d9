//! Attention snapshots for the developmental analysis (paper Fig. 3 and 4).
//!
//! At chosen epochs the model runs [`Trainable::step`] over one fixed episode
//! of the training set, tick by tick with its state carried, fed the recorded
//! joints (open loop). For a few fixed frames it writes one PNG (Fig. 4
//! style): the input image upscaled, the BU attention maps as a heat overlay,
//! TD points as coloured circles, BU points as yellow dots and the ground-truth
//! cube pixel as a black cross; plus the points as JSON. Over the whole
//! episode it averages `query_bu_cos` (Fig. 3) into `query_bu_cos.csv` and
//! plots it.
use super::api::{ParamStore, Trainable};
use super::plot::{plot_panels, Panel};
use a3rnn_data::dataset::Episode;
use a3rnn_runtime::config::{cap, JointBounds};
use a3rnn_runtime::coords::feat_to_image_px;
use anyhow::{ensure, Context, Result};
use image::{Rgb, RgbImage};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Upscaling factor of the snapshot images (64 px → 256 px).
pub const SCALE: u32 = 4;

/// Which epochs, which episode, which frames.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SnapshotPlan {
    /// Epochs after which to take a snapshot (0 = before training).
    pub epochs: Vec<u64>,
    /// Index of the episode in the dataset.
    pub episode: usize,
    /// Ticks of that episode to draw.
    pub frames: Vec<usize>,
}

impl SnapshotPlan {
    /// Five frames spread over an episode of `len` ticks: first, quarters, last.
    pub fn default_frames(len: usize) -> Vec<usize> {
        let last = len.saturating_sub(1);
        let mut f: Vec<usize> = (0..5).map(|k| k * last / 4).collect();
        f.dedup();
        f
    }
}

/// The Fig. 3 number of one snapshot.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CosRecord {
    /// Epoch of the snapshot.
    pub epoch: u64,
    /// Mean over ticks and queries (NaN when the model reports none, A²RNN).
    pub mean: f64,
    /// Mean over ticks, per amalgamated query.
    pub per_query: Vec<f64>,
}

/// The points of one drawn frame, as written to `epoch_NNNNN.json`.
#[derive(Serialize)]
struct FramePoints {
    tick: usize,
    td_points: Vec<[f32; 2]>,
    bu_points: Vec<[f32; 2]>,
    cube_px: [f32; 2],
}

/// Colour of the BU dots.
const BU_COLOUR: [u8; 3] = [255, 220, 0];
/// Colour of the ground-truth cube cross.
const CUBE_COLOUR: [u8; 3] = [0, 0, 0];
/// Colours of the TD circles, one per query (cycled).
const TD_COLOURS: [[u8; 3]; 4] = [[0, 160, 255], [255, 0, 200], [0, 200, 60], [255, 128, 0]];

/// Point `(x, y)` in the `[0,1]` feature convention → upscaled pixel centre of a frame
/// `side` px wide (the convention is the model's image; other sides scale with it).
fn to_canvas(p: [f32; 2], side: u32) -> (f32, f32) {
    let k = side as f32 / cap::IMG as f32;
    let c = |v: f32| (feat_to_image_px(v) * k + 0.5) * SCALE as f32;
    (c(p[0]), c(p[1]))
}

fn blend(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3], a: f32) {
    if x < 0 || y < 0 || x >= img.width() as i64 || y >= img.height() as i64 {
        return;
    }
    let p = img.get_pixel_mut(x as u32, y as u32);
    for (v, c) in p.0.iter_mut().zip(c) {
        *v = (*v as f32 * (1.0 - a) + c as f32 * a).round() as u8;
    }
}

fn ring(img: &mut RgbImage, (cx, cy): (f32, f32), r: f32, width: f32, c: [u8; 3]) {
    let reach = (r + width) as i64 + 1;
    for dy in -reach..=reach {
        for dx in -reach..=reach {
            let (x, y) = (cx.floor() as i64 + dx, cy.floor() as i64 + dy);
            let d = ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - cy).powi(2)).sqrt();
            if (d - r).abs() <= width / 2.0 {
                blend(img, x, y, c, 1.0);
            }
        }
    }
}

fn dot(img: &mut RgbImage, (cx, cy): (f32, f32), r: f32, c: [u8; 3]) {
    ring(img, (cx, cy), r / 2.0, r, c);
}

fn cross(img: &mut RgbImage, (cx, cy): (f32, f32), arm: i64, c: [u8; 3]) {
    for d in -arm..=arm {
        blend(img, cx as i64 + d, cy as i64, c, 1.0);
        blend(img, cx as i64, cy as i64 + d, c, 1.0);
    }
}

/// "Hot" colour map: black → red → yellow → white.
fn hot(v: f32) -> [u8; 3] {
    let v = v.clamp(0.0, 1.0) * 3.0;
    let ch = |x: f32| (x.clamp(0.0, 1.0) * 255.0) as u8;
    [ch(v), ch(v - 1.0), ch(v - 2.0)]
}

/// Draw one frame: image, BU heat overlay, points.
pub fn render_frame(
    frame: &[u8],
    bu_maps: &[f32],
    feat: usize,
    td: &[[f32; 2]],
    bu: &[[f32; 2]],
    cube_px: [f32; 2],
) -> RgbImage {
    // The frame's own side (square RGB: 64 px here, 16 px in the tests' synthetic sets).
    let side = ((frame.len() / 3) as f64).sqrt() as u32;
    let mut img = RgbImage::from_fn(side * SCALE, side * SCALE, |x, y| {
        let i = ((y / SCALE) * side + x / SCALE) as usize * 3;
        Rgb([frame[i], frame[i + 1], frame[i + 2]])
    });
    // BU overlay: the max over channels of the spatial-softmax maps, scaled to
    // this frame's peak, so a peaked map shows as one hot spot.
    let cells = feat * feat;
    if cells > 0 && bu_maps.len() >= cells && bu_maps.len().is_multiple_of(cells) {
        let mut comb = vec![0.0f32; cells];
        for m in bu_maps.chunks_exact(cells) {
            for (c, v) in comb.iter_mut().zip(m) {
                *c = c.max(*v);
            }
        }
        let peak = comb.iter().cloned().fold(0.0f32, f32::max);
        if peak > 0.0 {
            let px_per_cell = img.width() as usize / feat;
            for y in 0..img.height() as usize {
                for x in 0..img.width() as usize {
                    let v = comb
                        [(y / px_per_cell).min(feat - 1) * feat + (x / px_per_cell).min(feat - 1)]
                        / peak;
                    blend(&mut img, x as i64, y as i64, hot(v), 0.6 * v);
                }
            }
        }
    }
    for p in bu {
        dot(&mut img, to_canvas(*p, side), 3.0, BU_COLOUR);
    }
    let cube = (
        (cube_px[0] + 0.5) * SCALE as f32,
        (cube_px[1] + 0.5) * SCALE as f32,
    );
    cross(&mut img, cube, 5, CUBE_COLOUR);
    for (k, p) in td.iter().enumerate() {
        ring(
            &mut img,
            to_canvas(*p, side),
            10.0,
            2.5,
            TD_COLOURS[k % TD_COLOURS.len()],
        );
    }
    img
}

/// Run the model over `episode` and write `dir/epoch_NNNNN.{png,json}`.
/// Returns the epoch's Fig. 3 number.
pub fn take<M: Trainable>(
    model: &M,
    params: &ParamStore,
    episode: &Episode,
    bounds: &JointBounds,
    frames: &[usize],
    epoch: u64,
    dir: &Path,
) -> Result<CosRecord> {
    ensure!(!episode.is_empty(), "snapshot episode has no ticks");
    ensure!(
        episode.images.len() == episode.len() * a3rnn_data::dataset::FRAME_BYTES
            && episode.cube_px.len() == episode.len(),
        "snapshots draw {}×{} RGB frames with a cube pixel per tick; this episode has {} image \
         bytes and {} cube pixels for {} ticks",
        cap::IMG,
        cap::IMG,
        episode.images.len(),
        episode.cube_px.len(),
        episode.len()
    );
    if let Some(&f) = frames.iter().find(|&&f| f >= episode.len()) {
        anyhow::bail!(
            "snapshot frame {f} is past the episode's last tick {}",
            episode.len() - 1
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut state = model.zero_state();
    let mut cos_sum: Vec<f64> = Vec::new();
    let mut drawn: Vec<RgbImage> = Vec::new();
    let mut points = Vec::new();
    for t in 0..episode.len() {
        let joints = bounds.normalize(&episode.joints[t]);
        let view = model.step(params, &mut state, episode.frame(t), &joints);
        if cos_sum.is_empty() {
            cos_sum = vec![0.0; view.query_bu_cos.len()];
        }
        for (s, c) in cos_sum.iter_mut().zip(&view.query_bu_cos) {
            *s += *c as f64;
        }
        if frames.contains(&t) {
            // Map side from the view itself: N_BU maps of feat² cells each.
            let n = view.bu_points.len().max(1);
            let feat = ((view.bu_maps.len() / n) as f64).sqrt().round() as usize;
            drawn.push(render_frame(
                episode.frame(t),
                &view.bu_maps,
                feat,
                &view.td_points,
                &view.bu_points,
                episode.cube_px[t],
            ));
            points.push(FramePoints {
                tick: t,
                td_points: view.td_points.clone(),
                bu_points: view.bu_points.clone(),
                cube_px: episode.cube_px[t],
            });
        }
    }
    // Frames side by side, 4 px apart, in the order of `frames`.
    let order: Vec<usize> = {
        let mut ticks: Vec<usize> = points.iter().map(|p| p.tick).collect();
        ticks.sort_unstable();
        frames
            .iter()
            .filter_map(|f| ticks.binary_search(f).ok())
            .collect()
    };
    let tile = cap::IMG as u32 * SCALE;
    let gap = 4;
    let n = order.len().max(1) as u32;
    let mut sheet = RgbImage::new(n * tile + (n - 1) * gap, tile);
    for (slot, &i) in order.iter().enumerate() {
        image::imageops::replace(
            &mut sheet,
            &drawn[i],
            (slot as u32 * (tile + gap)) as i64,
            0,
        );
    }
    let png = dir.join(format!("epoch_{epoch:05}.png"));
    a3rnn_data::fsutil::atomic_write_bytes(&png, &super::plot::png_bytes(&sheet)?)
        .with_context(|| format!("writing {}", png.display()))?;
    let json = dir.join(format!("epoch_{epoch:05}.json"));
    a3rnn_data::fsutil::atomic_write_bytes(
        &json,
        serde_json::to_string_pretty(&points)?.as_bytes(),
    )
    .with_context(|| format!("writing {}", json.display()))?;

    let per_query: Vec<f64> = cos_sum.iter().map(|s| s / episode.len() as f64).collect();
    let mean = if per_query.is_empty() {
        f64::NAN
    } else {
        per_query.iter().sum::<f64>() / per_query.len() as f64
    };
    Ok(CosRecord {
        epoch,
        mean,
        per_query,
    })
}

/// `query_bu_cos.csv` and `query_bu_cos.png` in the run folder.
pub struct CosLog {
    csv: PathBuf,
    png: PathBuf,
    records: Vec<CosRecord>,
}

impl CosLog {
    /// A log in `run_dir`; with `resume_after = Some(e)` the records of an
    /// earlier run up to epoch `e` are kept.
    pub fn open(run_dir: &Path, resume_after: Option<u64>) -> Result<CosLog> {
        let csv = run_dir.join("query_bu_cos.csv");
        let mut records = Vec::new();
        if let (Some(done), true) = (resume_after, csv.exists()) {
            let text = std::fs::read_to_string(&csv)?;
            for line in text.lines().skip(1).filter(|l| !l.is_empty()) {
                let f: Vec<&str> = line.split(',').collect();
                let parse = |s: &str| s.parse::<f64>().unwrap_or(f64::NAN);
                let epoch: u64 = f[0]
                    .parse()
                    .with_context(|| format!("{}: bad epoch `{}`", csv.display(), f[0]))?;
                if epoch <= done {
                    records.push(CosRecord {
                        epoch,
                        mean: f.get(1).map_or(f64::NAN, |s| parse(s)),
                        per_query: f.iter().skip(2).map(|s| parse(s)).collect(),
                    });
                }
            }
        }
        Ok(CosLog {
            png: run_dir.join("query_bu_cos.png"),
            csv,
            records,
        })
    }

    /// Add a record and rewrite the CSV and the plot.
    pub fn push(&mut self, r: CosRecord) -> Result<()> {
        self.records.push(r);
        let nq = self
            .records
            .iter()
            .map(|r| r.per_query.len())
            .max()
            .unwrap_or(0);
        let mut text = String::from("epoch,mean");
        for q in 0..nq {
            text.push_str(&format!(",q{q}"));
        }
        text.push('\n');
        for r in &self.records {
            text.push_str(&format!("{},{}", r.epoch, r.mean));
            for v in &r.per_query {
                text.push_str(&format!(",{v}"));
            }
            text.push('\n');
        }
        a3rnn_data::fsutil::atomic_write_bytes(&self.csv, text.as_bytes())
            .with_context(|| format!("writing {}", self.csv.display()))?;
        let panel = Panel {
            title: "mean cos(q_A, q_BU) (Fig. 3)".into(),
            points: self
                .records
                .iter()
                .map(|r| (r.epoch as f64, r.mean))
                .collect(),
            log_y: false,
        };
        plot_panels(&self.png, &[panel], 1)?;
        Ok(())
    }

    /// Records so far.
    pub fn records(&self) -> &[CosRecord] {
        &self.records
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn td_point_circle_is_centred_on_its_pixel() {
        let frame = vec![0u8; a3rnn_data::dataset::FRAME_BYTES];
        // Feature point (0.5, 0.5) → image px 31.5 → canvas 128.
        let img = render_frame(&frame, &[], 32, &[[0.5, 0.5]], &[], [-100.0, -100.0]);
        let c = TD_COLOURS[0];
        assert_eq!(img.get_pixel(128 + 10, 128).0, c);
        assert_eq!(img.get_pixel(128 - 10, 128).0, c);
        assert_eq!(img.get_pixel(128, 128 + 10).0, c);
        assert_eq!(img.get_pixel(128, 128).0, [0, 0, 0], "centre stays clear");
    }

    #[test]
    fn bu_heat_sits_where_the_map_peaks() {
        let frame = vec![0u8; a3rnn_data::dataset::FRAME_BYTES];
        let mut map = vec![0.0f32; 32 * 32];
        map[5 * 32 + 20] = 1.0; // row 5, column 20
        let img = render_frame(&frame, &map, 32, &[], &[], [-100.0, -100.0]);
        // Cell (20, 5) covers canvas x 160..168, y 40..48.
        assert!(img.get_pixel(164, 44).0[0] > 100);
        assert_eq!(img.get_pixel(100, 100).0, [0, 0, 0]);
    }

    #[test]
    fn default_frames_span_the_episode() {
        assert_eq!(SnapshotPlan::default_frames(120), [0, 29, 59, 89, 119]);
        assert_eq!(SnapshotPlan::default_frames(1), [0]);
    }
}
