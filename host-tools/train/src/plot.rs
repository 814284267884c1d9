//! PNG line plots over epochs (plotters, bitmap backend): `losses.png` with
//! one panel per loss term and attention metric, and the Fig. 3 curve.
//!
//! Text needs a system font (plotters' `ttf` feature, through fontconfig). On a
//! machine without one the plot is drawn again without any text rather than
//! failing the run: the curves are what matters.
use super::metrics_log::{EpochRow, COLUMNS};
use anyhow::{anyhow, Result};
use plotters::prelude::*;
use std::path::Path;

/// One panel: a title and its `(x, y)` points (non-finite points are skipped).
pub struct Panel {
    /// Panel caption.
    pub title: String,
    /// The curve.
    pub points: Vec<(f64, f64)>,
    /// Logarithmic y axis (losses span decades); ignored unless every y > 0.
    pub log_y: bool,
}

/// One curve of a [`MultiPanel`].
pub struct Series {
    /// The curve (non-finite points are skipped).
    pub points: Vec<(f64, f64)>,
    /// Its colour.
    pub colour: [u8; 3],
    /// Line width, px.
    pub width: u32,
}

/// A panel of several curves on shared axes (e.g. one per attention head).
pub struct MultiPanel {
    /// Panel caption.
    pub title: String,
    /// The curves, drawn in order.
    pub series: Vec<Series>,
    /// Logarithmic y axis; ignored unless every y > 0.
    pub log_y: bool,
}

/// Pixel size of one panel.
const PANEL: (u32, u32) = (360, 240);

/// Whether a plot was drawn with its captions and tick labels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Text {
    /// Captions and tick labels were rendered.
    Rendered,
    /// No usable font: drawn without text.
    Omitted,
}

/// Draw `panels` in a grid of `cols` columns into a PNG at `path` (drawn in
/// memory, written with [`a3rnn_data::fsutil::atomic_write_bytes`]: a failed plot
/// leaves the previous PNG as it was).
pub fn plot_panels(path: &Path, panels: &[Panel], cols: usize) -> Result<Text> {
    let multi: Vec<MultiPanel> = panels
        .iter()
        .map(|p| MultiPanel {
            title: p.title.clone(),
            series: vec![Series {
                points: p.points.clone(),
                colour: [0, 0, 255],
                width: 2,
            }],
            log_y: p.log_y,
        })
        .collect();
    plot_multi(path, &multi, cols)
}

/// [`plot_panels`] for panels of several curves.
pub fn plot_multi(path: &Path, panels: &[MultiPanel], cols: usize) -> Result<Text> {
    let (png, text) = match draw(path, panels, cols, true) {
        Ok(png) => (png, Text::Rendered),
        Err(_) => (draw(path, panels, cols, false)?, Text::Omitted),
    };
    a3rnn_data::fsutil::atomic_write_bytes(path, &png)?;
    Ok(text)
}

/// Encode an RGB image as PNG bytes.
pub fn png_bytes(img: &image::RgbImage) -> Result<Vec<u8>> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| anyhow!("encoding a PNG: {e}"))?;
    Ok(out.into_inner())
}

/// `losses.png`: one panel per loss term and attention metric of `losses.csv`.
pub fn plot_losses(rows: &[EpochRow], path: &Path) -> Result<Text> {
    let panels: Vec<Panel> = COLUMNS
        .iter()
        .filter(|(name, _)| *name != "seconds")
        .enumerate()
        .map(|(i, (name, get))| Panel {
            title: (*name).to_string(),
            points: rows.iter().map(|r| (r.epoch as f64, get(r))).collect(),
            log_y: i < LOSS_COLUMNS,
        })
        .collect();
    plot_panels(path, &panels, 4)
}

/// The first columns of [`COLUMNS`] are loss terms (log axis); the rest are metrics.
const LOSS_COLUMNS: usize = 9;

/// Tick label: plain for ordinary magnitudes, scientific otherwise.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a < 1e-12 {
        "0".into()
    } else if (1e-2..1e4).contains(&a) {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.1e}")
    }
}

fn range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
        (lo.min(x), hi.max(x))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    // A flat curve (a term that is off, say) still needs a non-empty axis.
    let pad = ((hi - lo) * 0.05).max(1e-9 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// Draw into memory; the PNG's bytes (`path` only names it in errors).
fn draw(path: &Path, panels: &[MultiPanel], cols: usize, text: bool) -> Result<Vec<u8>> {
    let cols = cols.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(cols).max(1);
    let size = (PANEL.0 * cols as u32, PANEL.1 * rows as u32);
    let mut buf = vec![0u8; size.0 as usize * size.1 as usize * 3];
    draw_into(&mut buf, size, path, panels, cols, rows, text)?;
    let img = image::RgbImage::from_raw(size.0, size.1, buf)
        .ok_or_else(|| anyhow!("plot {}: buffer size", path.display()))?;
    png_bytes(&img)
}

fn draw_into(
    buf: &mut [u8],
    size: (u32, u32),
    path: &Path,
    panels: &[MultiPanel],
    cols: usize,
    rows: usize,
    text: bool,
) -> Result<()> {
    let root = BitMapBackend::with_buffer(buf, size).into_drawing_area();
    let e = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let areas = root.split_evenly((rows, cols));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let finite = |s: &Series| -> Vec<(f64, f64)> {
            s.points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect()
        };
        let mut curves: Vec<Vec<(f64, f64)>> = panel.series.iter().map(finite).collect();
        // Log axis by plotting log10(y) and labelling ticks 10^v.
        let all = || curves.iter().flatten();
        let log = panel.log_y && all().next().is_some() && all().all(|p| p.1 > 0.0);
        if log {
            curves.iter_mut().flatten().for_each(|p| p.1 = p.1.log10());
        }
        let ylab = |v: &f64| if log { tick(10f64.powf(*v)) } else { tick(*v) };
        let xlab = |v: &f64| format!("{v:.0}");
        let (x0, x1) = range(curves.iter().flatten().map(|p| p.0));
        let (y0, y1) = range(curves.iter().flatten().map(|p| p.1));
        let mut b = ChartBuilder::on(area);
        b.margin(8);
        if text {
            let title = if log {
                format!("{} (log)", panel.title)
            } else {
                panel.title.clone()
            };
            b.caption(title, ("sans-serif", 18))
                .x_label_area_size(24)
                .y_label_area_size(56);
        }
        let mut chart = b.build_cartesian_2d(x0..x1, y0..y1).map_err(|x| e(&x))?;
        if text {
            chart
                .configure_mesh()
                .x_labels(5)
                .y_labels(5)
                .x_label_formatter(&xlab)
                .y_label_formatter(&ylab)
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(|x| e(&x))?;
        } else {
            chart
                .configure_mesh()
                .disable_x_mesh()
                .disable_y_mesh()
                .x_labels(0)
                .y_labels(0)
                .draw()
                .map_err(|x| e(&x))?;
        }
        for (pts, s) in curves.into_iter().zip(&panel.series) {
            let c = RGBColor(s.colour[0], s.colour[1], s.colour[2]);
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(s.width)))
                .map_err(|x| e(&x))?;
        }
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::LossTerms;

    #[test]
    fn loss_plot_is_a_png_with_curves_and_text() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("losses.png");
        let rows: Vec<EpochRow> = (1..=20)
            .map(|e| EpochRow {
                epoch: e,
                loss: LossTerms {
                    body: 1.0 / e as f32,
                    total: 2.0 / e as f32,
                    ..Default::default()
                },
                ..Default::default()
            })
            .collect();
        let text = plot_losses(&rows, &path).unwrap();
        // This machine has DejaVu through fontconfig: text must render headless.
        assert_eq!(text, Text::Rendered);
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (4 * PANEL.0, 4 * PANEL.1));
        // Curves are drawn in pure blue; a blank canvas would have none.
        let blue = img.pixels().filter(|p| p.0 == [0, 0, 255]).count();
        assert!(blue > 200, "only {blue} curve pixels");
        let dark = img.pixels().filter(|p| p.0.iter().all(|&c| c < 60)).count();
        assert!(dark > 500, "only {dark} text/axis pixels");
    }

    #[test]
    fn loss_columns_come_first_and_ticks_read_well() {
        assert_eq!(COLUMNS[LOSS_COLUMNS - 1].0, "total");
        assert_eq!(COLUMNS[LOSS_COLUMNS].0, "td_px_dist");
        assert_eq!(tick(0.25), "0.25");
        assert_eq!(tick(12.0), "12");
        assert_eq!(tick(0.00123), "1.2e-3");
        assert_eq!(tick(-0.0), "0");
    }

    #[test]
    fn empty_and_flat_series_still_plot() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        let panels = [
            Panel {
                title: "flat".into(),
                points: vec![(1.0, 0.0), (2.0, 0.0)],
                log_y: true,
            },
            Panel {
                title: "none".into(),
                points: vec![(1.0, f64::NAN)],
                log_y: false,
            },
        ];
        plot_panels(&path, &panels, 2).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 0);
    }
}
